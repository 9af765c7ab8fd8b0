"""A force-fed observer of the nominal model (34), with a guaranteed bound on its rate errors.

The TANH tracking differentiator (4) estimates a rate from positions alone, so under a
hard acceleration it lags (an 80 N step on the rig: 1.6 m/s read where the cart ran at
2.2-2.65 m/s). This observer is told the force that acted (the loop knows the current it
really sent) and predicts with the model, so an acceleration the model explains causes no
lag; the measured positions only correct what the model gets wrong.

Per channel (θ and x_c) a two-state discrete Luenberger observer. Over the period from
sample k-1 to sample k the force was, with the command-to-force delay δ,

    F = (δ/h)·u_{k-2} + (1 - δ/h)·u_{k-1}

(u_j: the force of the current sent after sample j). With ``(f', b)`` of (34) at the
estimate of sample k-1 (``f1', b1`` for θ, ``f2', b2`` for x_c)::

    a  = f' + b·F                                    the nominal acceleration (34)
    p⁻ = p̂ + h·v̂ + ½·h²·a,   v⁻ = v̂ + h·a           predict
    r  = z - p⁻                                      the measured position z (θ wrapped)
    p̂  = p⁻ + α·r,           v̂ = v⁻ + (β/h)·r       correct (skipped without a sample)

Both poles of the error dynamics sit at ``z = exp(-ω·h)`` (ω the bandwidth, rad/s):
``α = 1 - exp(-2ωh)``, ``β = (1 - exp(-ωh))²``.

**The bound.** The true acceleration differs from ``a`` by a model error ``w``, taken to
be bounded by

    |w| <= g = ε_rel·(|f'| + |b·F|) + ε_abs + ½·|b|·|u_{k-1} - u_{k-2}|

(ε_rel: the relative error of the plant's parameters and force constant; ε_abs:
friction and disturbances, rad/s² or m/s²; the last term: the delay known to within
half a period). The estimation error obeys the same linear recursion driven by ``w``,
and its impulse responses from ``w`` to both errors are non-negative (checked at
construction), so the recursion driven by ``g`` instead bounds |error| componentwise.

A measurement error adds the l1 norm of the response from the measurement to the rate
error, times the error's bound: half a count, and, for a sample taken up to ``late`` s
off its instant (a real-time loop's wake jitter; a cycle after an overrun), the distance
the channel moves meanwhile, ``late·(|v̂| + bound)``. That bound varies, so it is held at
its peak with a slow decay ρ (0.2 s) and the l1 norm weighted by ρ^-i (a few % more).
The late term feeds the bound back into itself with the gain ``l1·late``, so the bound is
finite only while that gain is below 1: a sample later than :func:`late_limit` (gain
``MAX_LATE_GAIN``, the bound at most doubled) is not corrected with but predicted over,
as a missing one is (a cycle after a long overrun), and a regular sample's ``jitter`` must
be within it (checked at construction).
A period without a sample (a lost frame, or periods the loop skipped) is a prediction
without correction. The bound holds once the start-up transient has passed (about 5/ω
after :meth:`ModelObserver.reset`); it is what the supervisor's model monitors judge
against (``hil.model_monitors``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.checks import finite_positive
from controller.model import CartPoleParams, NominalModel

_PI = math.pi
_NEG_PI = -math.pi
_TWO_PI = 2.0 * math.pi
_remainder = math.remainder
#: the command-to-force delay is known to within this fraction of a period
DELAY_TOLERANCE = 0.5


@dataclass(frozen=True, slots=True)
class ModelTolerance:
    """How far the true plant may be from the nominal model (34), per channel.

    Attributes:
        rel_theta, rel_x: relative error of the model's terms (|f'| + |b·F|) in θ̈ and
            ẍ_c, in [0, 1): parameters, force constant.
        abs_theta: what the model leaves out of θ̈ (friction, disturbances), rad/s².
        abs_x: ... of ẍ_c, m/s².
    """

    rel_theta: float = 0.6
    rel_x: float = 0.3
    abs_theta: float = 1.0
    abs_x: float = 1.0

    def __post_init__(self) -> None:
        for name in ("rel_theta", "rel_x"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 <= v < 1):
                raise ValueError(f"ModelTolerance.{name} = {v!r}: must be in [0, 1)")
        finite_positive("ModelTolerance.abs_theta", self.abs_theta, allow_zero=True,
                        unit="rad/s²")
        finite_positive("ModelTolerance.abs_x", self.abs_x, allow_zero=True, unit="m/s²")


def observer_gains(bandwidth: float, dt: float) -> tuple[float, float]:
    """``(α, β)`` that put both error poles at ``exp(-bandwidth·dt)``."""
    p = math.exp(-bandwidth * dt)
    return 1.0 - p * p, (1.0 - p) ** 2


#: the decay time of the held peak of the measurement error's bound, s
NOISE_HOLD = 0.2
#: the largest gain ``l1·late`` of the bound's feedback through a late sample
MAX_LATE_GAIN = 0.5


def _responses(alpha: float, beta: float, dt: float,
               rho: float = 1.0) -> tuple[float, float]:
    """The error recursion's impulse responses: the smallest value of the responses from
    the model error ``w`` to either error (it must be >= 0 for the bound to hold), and the
    l1 norm of the response from a measurement error to the rate error (per unit), its
    i-th term weighted by ``rho**-i``."""
    h = dt
    ex = ev = nx = nv = 0.0
    smallest = math.inf
    l1 = 0.0
    weight = 1.0
    w = 1.0  # the impulse, at the first step only
    for k in range(1_000_000):
        exm = ex + h * ev + 0.5 * h * h * w
        evm = ev + h * w
        ex = (1.0 - alpha) * exm
        ev = evm - (beta / h) * exm
        smallest = min(smallest, ex, ev)
        nxm = nx + h * nv
        nx = (1.0 - alpha) * nxm - alpha * w
        nv = nv - (beta / h) * (nxm + w)
        l1 += abs(nv) * weight
        weight /= rho
        w = 0.0
        if k > 10 and abs(nv) * weight <= 1e-12 * l1 and abs(ev) <= 1e-12 * h:
            break
    return smallest, l1


def late_limit(bandwidth: float, dt: float) -> float:
    """How late, s, a sample may be and still be corrected with, for poles at
    ``exp(-bandwidth·dt)``: ``MAX_LATE_GAIN / l1`` (l1 the measurement-to-rate response's
    norm, 1/s)."""
    alpha, beta = observer_gains(bandwidth, dt)
    return MAX_LATE_GAIN / _responses(alpha, beta, dt, math.exp(-dt / NOISE_HOLD))[1]


class ModelObserver:
    """The observer of the module docstring, for θ and x_c together (plain floats; one
    evaluation of (34) a step).

    Args:
        params: the nominal plant (34) (the controller's).
        dt: sample period, s.
        bandwidth: ω, rad/s, at most 2/dt.
        delay: command-to-force delay δ, s, in [0, dt].
        tolerance: the model's error bounds.
        theta_quantum: the angle encoder's resolution, rad per count.
        x_quantum: the cart encoder's resolution, m per count.
        jitter: how far, s, a regular sample may be off its instant (a real-time loop's
            wake jitter; 0 in lockstep): what the loop passes as ``late`` for it. At most
            :attr:`late_limit`.

    Attributes (after each step; rates in rad/s and m/s):
        theta, theta_dot, x, x_dot: the estimates.
        theta_dot_bound, x_dot_bound: guaranteed bounds on |rate error|.
        theta_accel, x_accel: the nominal accelerations a of the last period (rad/s², m/s²).
        theta_accel_tol, x_accel_tol: their error bounds g.
        late_limit: a sample later than this (s) is predicted over, not corrected with.

    Raises:
        ValueError: for a parameter out of range.
    """

    __slots__ = ("_alpha", "_beta_h", "_d_new", "_d_old", "_hh2", "_l1", "_model", "_nb_th",
                 "_nb_x", "_q2_th", "_q2_x", "_rho", "_tol", "_u_prev", "dt", "ev_theta",
                 "ev_x", "ex_theta", "ex_x", "jitter", "late_limit", "theta", "theta_accel",
                 "theta_accel_tol",
                 "theta_dot", "theta_dot_bound", "x", "x_accel", "x_accel_tol", "x_dot",
                 "x_dot_bound")

    def __init__(self, params: CartPoleParams, dt: float, bandwidth: float, delay: float,
                 tolerance: ModelTolerance, theta_quantum: float, x_quantum: float,
                 jitter: float = 0.0) -> None:
        finite_positive("ModelObserver.dt", dt, unit="s")
        finite_positive("ModelObserver.bandwidth", bandwidth, unit="rad/s")
        if bandwidth * dt > 2.0:
            raise ValueError(f"ModelObserver.bandwidth = {bandwidth!r} rad/s: at most 2/dt ="
                             f" {2.0 / dt:g} rad/s (faster poles only pass the quantisation"
                             " through)")
        finite_positive("ModelObserver.delay", delay, allow_zero=True, unit="s")
        if delay > dt:
            raise ValueError(f"ModelObserver.delay = {delay!r} s: at most the period {dt} s")
        finite_positive("ModelObserver.theta_quantum", theta_quantum, unit="rad")
        finite_positive("ModelObserver.x_quantum", x_quantum, unit="m")
        finite_positive("ModelObserver.jitter", jitter, allow_zero=True, unit="s")
        self.dt = dt
        self.jitter = jitter
        self._model = NominalModel(params)
        self._tol = tolerance
        alpha, beta = observer_gains(bandwidth, dt)
        self._rho = math.exp(-dt / NOISE_HOLD)
        smallest, l1 = _responses(alpha, beta, dt, self._rho)
        # the bound rests on this (true for two real poles in (0, 1); asserted, not assumed)
        assert smallest >= 0.0, smallest
        self._alpha = alpha
        self._beta_h = beta / dt
        self._hh2 = 0.5 * dt * dt
        self._d_old = delay / dt  # the share of the period the older command still acted
        self._d_new = 1.0 - self._d_old
        self._l1 = l1
        self.late_limit = MAX_LATE_GAIN / l1
        if jitter > self.late_limit:
            raise ValueError(
                f"ModelObserver.jitter = {jitter!r} s: at most {self.late_limit:.3g} s for"
                f" poles at {bandwidth:g} rad/s and a {dt:g} s period (later samples feed the"
                " rate bound back into itself); lower the bandwidth or the jitter")
        self._q2_th = 0.5 * theta_quantum  # half a count
        self._q2_x = 0.5 * x_quantum
        self.reset(0.0, 0.0)

    def reset(self, theta: float, x: float) -> None:
        """Start at the measured positions (rad, m), at rest, with no force applied."""
        self.theta, self.x = theta, x
        self.theta_dot = self.x_dot = 0.0
        self.theta_accel = self.x_accel = 0.0
        self.theta_accel_tol = self.x_accel_tol = 0.0
        self.ex_theta = self.ev_theta = self.ex_x = self.ev_x = 0.0
        self._nb_th, self._nb_x = self._q2_th, self._q2_x  # the held measurement errors
        self.theta_dot_bound = self._l1 * self._nb_th
        self.x_dot_bound = self._l1 * self._nb_x
        self._u_prev = 0.0

    def advance(self, periods: int, force: float, theta: float, x: float, valid: bool,
                late: float = 0.0) -> None:
        """A sample ``periods`` periods after the last one (a loop that skipped periods):
        the skipped ones are predicted without a sample (the force held), then
        :meth:`step`."""
        for _ in range(periods - 1):
            self.step(force, theta, x, False)
        self.step(force, theta, x, valid, late)

    def step(self, force: float, theta: float, x: float, valid: bool,
             late: float = 0.0) -> None:
        """One sample: predict over the period that ended with it, then correct with the
        measured ``theta`` (rad) and ``x`` (m) if ``valid`` (otherwise predict only).

        Args:
            force: u_{k-1}, the force of the current sent after the previous sample, N.
            late: how far, s, the sample may be off its instant (0 in lockstep).
        """
        h = self.dt
        hh2 = self._hh2
        tol = self._tol
        u_prev = self._u_prev
        F = self._d_old * u_prev + self._d_new * force
        du = DELAY_TOLERANCE * abs(force - u_prev)
        self._u_prev = force
        th_hat, th_dot = self.theta, self.theta_dot  # (the last estimates, read once)
        f1, b1, f2, b2 = self._model.terms(th_hat, th_dot)
        bF1 = b1 * F
        bF2 = b2 * F
        a1 = self.theta_accel = f1 + bF1
        a2 = self.x_accel = f2 + bF2
        g1 = self.theta_accel_tol = (tol.rel_theta * (abs(f1) + abs(bF1)) + tol.abs_theta
                                     + abs(b1) * du)
        g2 = self.x_accel_tol = tol.rel_x * (abs(f2) + abs(bF2)) + tol.abs_x + abs(b2) * du
        # predict: the estimates and their error bounds
        x_dot = self.x_dot
        pt = th_hat + h * th_dot + hh2 * a1
        vt = th_dot + h * a1
        px = self.x + h * x_dot + hh2 * a2
        vx = x_dot + h * a2
        ev_theta, ev_x = self.ev_theta, self.ev_x
        et = self.ex_theta + h * ev_theta + hh2 * g1
        evt = ev_theta + h * g1
        ex = self.ex_x + h * ev_x + hh2 * g2
        evx = ev_x + h * g2
        rho = self._rho
        q2_th, q2_x = self._q2_th, self._q2_x
        nb_th, nb_x = self._nb_th * rho, self._nb_x * rho
        if late > self.late_limit:  # its instant is too uncertain: predicted over
            valid = False
        elif late:  # the distance the channels move while the sample is off its instant
            n = q2_th + late * (abs(th_dot) + self.theta_dot_bound)
            if n > nb_th:
                nb_th = n
            n = q2_x + late * (abs(x_dot) + self.x_dot_bound)
            if n > nb_x:
                nb_x = n
        if nb_th < q2_th:
            nb_th = q2_th
        if nb_x < q2_x:
            nb_x = q2_x
        self._nb_th, self._nb_x = nb_th, nb_x
        if valid:
            al, bh = self._alpha, self._beta_h
            r = theta - pt
            if r > _PI or r < _NEG_PI:  # the measured angle wrapped at ±π
                r = _remainder(r, _TWO_PI)
            pt += al * r
            vt += bh * r
            r = x - px
            px += al * r
            vx += bh * r
            evt -= bh * et
            et -= al * et
            evx -= bh * ex
            ex -= al * ex
        if pt > _PI or pt < _NEG_PI:
            pt = _remainder(pt, _TWO_PI)
        self.theta, self.theta_dot, self.x, self.x_dot = pt, vt, px, vx
        self.ex_theta, self.ev_theta, self.ex_x, self.ev_x = et, evt, ex, evx
        self.theta_dot_bound = evt + self._l1 * nb_th
        self.x_dot_bound = evx + self._l1 * nb_x

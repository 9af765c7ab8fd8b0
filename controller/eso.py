"""Extended state observers on the measured positions: rates and disturbances from θ and x.

NOT PART OF THE PAPER. The paper estimates rates with the TANH tracking differentiators
(4) and the disturbance with the TANH DOB (5) on those rates. On an encoder of 10,000
counts per revolution that chain differentiates the angle's quantum twice, and n̂1 is then
several times the true n1 (README, "The observer on the bus"). This is the well-known
alternative of active disturbance rejection control (Han; Gao's bandwidth
parameterisation): a linear observer per channel that innovates on the measured position
itself, with the model's acceleration fed forward, so each encoder's quantum passes one
filter of a chosen bandwidth, once. ``[controller] observer = "eso"`` selects it (off by
default).

Per channel, with y the measured position, a the model's acceleration for the force
actually applied, and e = y − z1:

    ż1 = z2 + l1·e            position
    ż2 = a + z3 + l2·e        rate (the law's θ̇ or ẋ_c)
    ż3 = z4 + l3·e            the channel's disturbance
    ż4 = l4·e                 its rate

This is the generalised (fourth-order) ESO: modelling the disturbance's rate as a state
makes the estimate follow a ramp, and a slow sinusoid such as the paper's d = 0.0873·sin t,
without the lag of a third-order ESO (whose error grows with ω_d/ω; this one's with
(ω_d/ω)²). A channel's four poles sit at −ω: ``(s + ω)⁴`` gives l = (4ω, 6ω², 4ω³, ω⁴).

The two channels are coupled through the model, once: a force on the cart (its friction,
an error of the force constant) moves θ̈ by b1·F and ẍ by b2·F, both known from (34).
So the cart's observer, fast on its fine encoder, estimates n2 as a force b2·F̂ would
(``a = f2' + b2·u``), and the angle's observer predicts with that force too
(``a = f1' + b1·u + (b1/b2)·n̂2``), leaving its own, slow estimate z3 only what is the
pole's alone (the pivot's friction, the paper's d1 and Δf1). The law gets
``n̂1 = z3_θ + (b1/b2)·n̂2`` and ``n̂2 = z3_x``. Without the coupling the angle's observer
would have to follow a cart's dry friction, which flips at every reversal, through the
angle's quantum (README: on ``rig-sim`` that left n̂1 no better than 0).

Discrete form: per period, the chain of integrators is stepped exactly for the force
applied over it (zero-order hold, the transition Φ), then corrected with the innovation on
that predicted position ("current" estimator, x̂ = x̄ + K·(y − x̄1)); K places the four
poles of the error map (I − K·C)·Φ at e^(−ω·dt), the discrete image of (s + ω)⁴
(Ackermann's formula, once at construction).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from controller.checks import finite_positive

#: Largest ω·dt allowed: Euler's map of ``(s + ω)⁴`` has its eigenvalues at 1 − ω·dt, and
#: beyond ~0.3 the step no longer resembles the continuous observer.
MAX_OMEGA_DT = 0.3


@dataclass(frozen=True, slots=True)
class ESOGains:
    """Bandwidths of the two extended state observers (each channel's poles at −ω).

    Attributes:
        omega_theta: the angle channel's bandwidth, rad/s: slow, since its encoder's
            quantum (0.63 mrad at 10,000 counts/rev) would otherwise pass into n̂1.
        omega_x: the cart channel's, rad/s: fast, on a 1 µm encoder, so that n̂2 follows
            the cart's dry friction.

    The defaults are this project's choice, not the paper's: ω_θ = 8 rad/s from an offline
    sweep (8, 12, 16 rad/s; scenario 1, the angle quantised to 10,000 counts/rev),
    ω_x = 100 rad/s, a tenth of the 1 kHz sample rate. The README ("The observer on the
    bus") gives the sweep on the lockstep bus, where ω_θ = 4 did better still on both
    virtual rigs.
    """

    omega_theta: float = 8.0
    omega_x: float = 100.0

    def __post_init__(self) -> None:
        finite_positive("ESOGains.omega_theta", self.omega_theta, unit="rad/s")
        finite_positive("ESOGains.omega_x", self.omega_x, unit="rad/s")

    def check_sample_period(self, dt: float) -> None:
        """Raise ``ValueError`` when ω·dt is too large for the Euler step."""
        finite_positive("ExtendedStateObserver.dt", dt, unit="s")
        for name, w in (("omega_theta", self.omega_theta), ("omega_x", self.omega_x)):
            if w * dt > MAX_OMEGA_DT:
                raise ValueError(
                    f"ExtendedStateObserver: {name} = {w} rad/s at dt = {dt} s gives"
                    f" ω·dt = {w * dt:.3g} > {MAX_OMEGA_DT}; use a lower bandwidth or a"
                    " shorter control period"
                )


def _discrete_gains(omega: float, dt: float) -> tuple[float, float, float, float]:
    """K of the current estimator with all four error poles at e^(−ω·dt) (Ackermann's
    formula for the pair (Φ, C·Φ): K = p(Φ)·O⁻¹·e4, O the observability matrix of C·Φ)."""
    import numpy as np  # once per observer; the hot path is plain floats

    h = dt
    phi = np.array([[1.0, h, h * h / 2, h**3 / 6], [0.0, 1.0, h, h * h / 2],
                    [0.0, 0.0, 1.0, h], [0.0, 0.0, 0.0, 1.0]])
    c = np.array([[1.0, 0.0, 0.0, 0.0]])
    obs = np.vstack([c @ np.linalg.matrix_power(phi, k) for k in range(1, 5)])
    pole = np.exp(-omega * dt)
    eye = np.eye(4)
    p_phi = np.linalg.matrix_power(phi - pole * eye, 4)
    k = p_phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 0.0, 1.0]))
    return float(k[0]), float(k[1]), float(k[2]), float(k[3])


class _Channel:
    """One channel's four states and gains (module docstring), forward Euler."""

    __slots__ = ("a", "dt", "k1", "k2", "k3", "k4", "l1", "l2", "l3", "l4", "z1", "z2", "z3",
                 "z4")

    def __init__(self, omega: float, dt: float) -> None:
        w = omega
        self.dt = dt
        #: the continuous gains of (s + ω)⁴, for the continuous realisation (rhs)
        self.l1, self.l2, self.l3, self.l4 = 4.0 * w, 6.0 * w * w, 4.0 * w**3, w**4
        self.k1, self.k2, self.k3, self.k4 = _discrete_gains(omega, dt)
        self.z1 = self.z2 = self.z3 = self.z4 = 0.0
        self.a = 0.0  # the model's acceleration over the coming period

    def reset(self, y: float, rate: float) -> None:
        self.z1 = y
        self.z2 = rate
        self.z3 = self.z4 = self.a = 0.0

    def rhs(self, z: Sequence[float], y: float, a: float) -> list[float]:
        """ż for state z = (z1..z4), position y, model acceleration a."""
        e = y - z[0]
        return [z[1] + self.l1 * e, a + z[2] + self.l2 * e, z[3] + self.l3 * e, self.l4 * e]

    def predict(self, n: int) -> None:
        """Advance n periods with the model alone (no sample: no correction)."""
        for _ in range(n):
            self.z1, self.z2, self.z3 = self._predicted()

    def _predicted(self) -> tuple[float, float, float]:
        """z1..z3 one period on: the chain of integrators stepped exactly for the force
        held over the period (zero-order hold), the disturbance's rate z4 held."""
        dt = self.dt
        z2, z3, z4 = self.z2, self.z3, self.z4
        acc = self.a + z3
        h2 = 0.5 * dt * dt
        return (self.z1 + dt * z2 + h2 * acc + h2 * dt / 3.0 * z4,
                z2 + dt * acc + h2 * z4,
                z3 + dt * z4)

    def update(self, y: float) -> float:
        """Advance one sample with the measured position y; return the rate z2.

        Predict, then correct with the innovation on the predicted position. (Forward
        Euler, which innovates on the last estimate and steps the position by dt·z2
        alone, misses ½·dt²·a of a hard push every period: with it the first second of
        a run was 17 / 8 times RMS(n) offline, with this 0.65 / 0.01.)"""
        p1, p2, p3 = self._predicted()
        e = y - p1
        self.z1 = p1 + self.k1 * e
        self.z2 = z2 = p2 + self.k2 * e
        self.z3 = p3 + self.k3 * e
        self.z4 += self.k4 * e
        return z2


class ExtendedStateObserver:
    """The two coupled channels of the module docstring, as a discrete-time filter.

    Per sample: ``update(x1, x3)`` with the measured angle and cart position; then
    ``x2``, ``x4`` are the rates and ``n1``, ``n2`` the disturbance estimates; then
    ``set_applied(u)`` with the force applied over the coming period.

    Args:
        gains: the two bandwidths.
        dt: sample period, s.
        model: the nominal model (34): ``model.terms(x1, x2) -> (f1', b1, f2', b2)``.
    """

    __slots__ = ("_fb", "_ratio", "_terms", "gains", "n1", "n2", "th", "x", "x2", "x4")

    def __init__(self, gains: ESOGains, dt: float, model: _Terms) -> None:
        gains.check_sample_period(dt)
        self.gains = gains
        self.th = _Channel(gains.omega_theta, dt)
        self.x = _Channel(gains.omega_x, dt)
        self._terms = model.terms
        self._fb = (0.0, 0.0, 0.0, 0.0)
        self._ratio = 0.0  # b1/b2 at the last sample
        self.x2 = self.x4 = self.n1 = self.n2 = 0.0

    def _outputs(self, x1: float) -> None:
        th, x = self.th, self.x
        fb = self._fb = self._terms(x1, th.z2)
        self._ratio = r = fb[1] / fb[3]  # b1/b2 = 3·cos x1/(4L): b2 > 0 always
        self.x2 = th.z2
        self.x4 = x.z2
        self.n2 = x.z3
        self.n1 = th.z3 + r * x.z3

    def reset(self, x1: float, x2: float, x3: float, x4: float) -> None:
        """Start at the positions with the given rates and no disturbance."""
        self.th.reset(x1, x2)
        self.x.reset(x3, x4)
        self._outputs(x1)

    def update(self, x1: float, x3: float) -> None:
        """Advance one sample with the measured positions (rad, m)."""
        self.th.update(x1)
        self.x.update(x3)
        self._outputs(x1)

    def predict(self, n: int) -> None:
        """Advance n periods without a sample, with the force last applied."""
        self.th.predict(n)
        self.x.predict(n)

    def set_applied(self, u: float) -> None:
        """The force applied from this sample on, N: both channels predict with it, the
        angle's also with the cart's disturbance force through the model."""
        f1, b1, f2, b2 = self._fb
        self.th.a = f1 + b1 * u + self._ratio * self.x.z3
        self.x.a = f2 + b2 * u

    # -- continuous-time realisation (the simulator's ``continuous`` mode) ---------------
    @staticmethod
    def ct_init(x1: float, x3: float) -> list[float]:
        """State (z1..z4 of the angle, then of the cart) at rest at the positions."""
        return [x1, 0.0, 0.0, 0.0, x3, 0.0, 0.0, 0.0]

    def ct_estimates(self, z: Sequence[float], x1: float) -> tuple[float, float, float, float]:
        """``(x2, x4, n1, n2)`` of state z at angle x1 (records b1/b2 and f', b)."""
        fb = self._fb = self._terms(x1, z[1])
        r = self._ratio = fb[1] / fb[3]
        return z[1], z[5], z[2] + r * z[6], z[6]

    def ct_rhs(self, z: Sequence[float], x1: float, x3: float, u: float) -> list[float]:
        """ż of state z for measured positions x1, x3 and applied force u (after
        :meth:`ct_estimates` of the same z and x1)."""
        f1, b1, f2, b2 = self._fb
        return (self.th.rhs(z[0:4], x1, f1 + b1 * u + self._ratio * z[6])
                + self.x.rhs(z[4:8], x3, f2 + b2 * u))


class _Terms(Protocol):
    def terms(self, x1: float, x2: float) -> tuple[float, float, float, float]: ...

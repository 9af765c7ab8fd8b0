"""The model monitors: what the frames say against the controller's nominal model (34).

* :class:`ModelConsistency`: an encoder that reads still where the model, for the force
  that acted, says the pole or the cart must move (MODEL_MISMATCH); and, as plausibility,
  both encoders, or the cart's alone, reading still for too long;
* :class:`StoppingDistance`: the cart could not stop inside its soft limit at the quick
  stop's deceleration (STOPPING_DISTANCE).

They judge the force-fed model observer's estimates and error bounds
(:mod:`controller.model_observer`), which the loop puts in the :class:`~hil.monitors.Observation`,
against what the rig's calibration and quick stop say (:class:`ModelFacts`). Pure logic,
as every monitor (:mod:`hil.monitors`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from hil.monitors import Finding, Monitor, Observation, Trip, fields_of

#: what :class:`ModelConsistency` judges each cycle, and :class:`StoppingDistance`, read at
#: once (:func:`~hil.monitors.fields_of`)
_CONSISTENCY_FIELDS = fields_of(
    "t", "encoder_ok", "overrun", "late", "theta", "x", "theta_dot_model", "theta_dot_bound",
    "theta_accel", "theta_accel_tol", "x_dot_model", "x_dot_bound", "x_accel", "x_accel_tol")
_STOPPING_FIELDS = fields_of("encoder_ok", "x", "x_dot_model", "x_dot_bound", "x_accel",
                             "x_accel_tol")


class ModelFacts(NamedTuple):
    """What the model monitors know of the rig beyond the supervisor's configuration.

    Attributes:
        theta_quantum: the angle encoder's resolution, rad per count.
        x_quantum: the cart encoder's resolution, m per count.
        brake_decel: the deceleration the drive's quick stop guarantees, m/s²
            (:func:`brake_deceleration`).
        jitter: how far a sample may be off its instant, s (a real-time loop's wake
            jitter; 0 in lockstep).
    """

    theta_quantum: float
    x_quantum: float
    brake_decel: float
    jitter: float = 0.0


def brake_deceleration(brake_current: float, force_constant: float, total_mass: float,
                       rel_tol_x: float, accel_tol_x: float) -> float:
    """The deceleration a quick stop at ``brake_current`` (A) guarantees, m/s²: the force
    ``brake_current · force_constant`` (N/A) over the nominal cart-and-pole mass (kg),
    less the model's relative and absolute tolerances of ẍ (what an unmodelled force
    may take away)."""
    return (1.0 - rel_tol_x) * brake_current * force_constant / total_mass - accel_tol_x


class _StillRun:
    """One channel's run of samples that read still (within ``still_counts`` of the
    run's first), judged over two windows.

    A window starting at sample s predicts the displacement ``v_s·τ + ∬a`` (v_s the
    observer's rate there, a the nominal accelerations since), wrong by at most
    ``e_s·τ + ∬g`` (e_s the rate's error bound, g the accelerations'); still readings
    allow a true displacement of at most ``band`` (the still counts plus one count of
    quantisation), so a window whose least displacement exceeds it is no still motion.

    Both windows start at the run's first sample; from then on each restarts (from the
    observer's state at that sample) once it is ``every`` samples old, the second half a
    window after the first. So the prediction is judged over at most ``every`` periods
    (over longer ones its error bound, which grows as τ², would hide any evidence), and
    always over one that began at most half a window before any instant.

    The double integrals are kept once, since the first window's start (``P`` = ∬a,
    ``V`` = ∫a, ``EX`` = ∬g, ``EV`` = ∫g); a window is four numbers and its start:
    displacement ``d + c·τ + P``, error bound ``de + ce·τ + EX``. In real time a sample
    may be off its instant by up to ``jitter`` s: a window's two ends then allow the
    distance moved meanwhile too (its speed at the start and the prediction's now, each
    with its bound), weighed only when a window would find something.
    """

    __slots__ = ("EV", "EX", "P", "V", "band", "c1", "c2", "ce1", "ce2", "d1", "d2", "de1",
                 "de2", "every", "found", "h", "half", "hh2", "jitter", "n", "n1", "n2", "r1",
                 "r2", "ref", "still")

    def __init__(self, quantum: float, still_counts: int, window: int, period: float,
                 jitter: float = 0.0) -> None:
        self.jitter = jitter
        self.still = (still_counts + 1e-6) * quantum
        self.band = (still_counts + 1) * quantum
        self.every = max(2, window)
        self.half = self.every // 2
        self.h = period
        self.hh2 = 0.5 * period * period
        self.ref = math.nan
        self.found = (0.0, 0.0, 0.0)  # (window length, predicted, least displacement)
        self._restart(0.0, 0.0)

    def _restart(self, v: float, e: float) -> None:
        """A new run here (both windows from this sample, at rate v ± e)."""
        self.n = self.n1 = self.n2 = 0
        self.P = self.V = self.EX = self.EV = 0.0
        self.d1 = self.d2 = self.de1 = self.de2 = 0.0
        self.c1 = self.c2 = v
        self.ce1 = self.ce2 = e
        self.r1 = self.r2 = abs(v) + e  # the speed at each window's start, at most

    def margin(self, z: float, v: float, e: float, a: float, g: float) -> float:
        """Judge a valid sample z (rate estimate v ± e; accelerations a ± g over the
        period that ended with it); returns how far the model's least motion exceeds
        what still readings allow (<= 0: consistent)."""
        if not abs(z - self.ref) <= self.still:  # it moved (or a new run): start here
            self.ref = z
            self._restart(v, e)
            return -1.0
        h = self.h
        hh2 = self.hh2
        P = self.P = self.P + h * self.V + hh2 * a
        self.V += h * a
        EX = self.EX = self.EX + h * self.EV + hh2 * g
        self.EV += h * g
        n = self.n = self.n + 1
        t1 = (n - self.n1) * h
        m1 = abs(self.d1 + self.c1 * t1 + P) - (self.de1 + self.ce1 * t1 + EX)
        t2 = (n - self.n2) * h
        m2 = abs(self.d2 + self.c2 * t2 + P) - (self.de2 + self.ce2 * t2 + EX)
        m = m1 if m1 >= m2 else m2
        if m > self.band:  # a finding, unless the jitter allows it; say what it saw
            first = m1 >= m2
            d, c, ce, r, tau = ((self.d1, self.c1, self.ce1, self.r1, t1) if first else
                                (self.d2, self.c2, self.ce2, self.r2, t2))
            m -= self.jitter * (r + abs(c + self.V) + ce + self.EV)
            self.found = (tau, abs(d + c * tau + P), m)
        k = n % self.every
        if k == 0:
            self._rebase_and_restart_first(v, e)
        elif k == self.half:  # the second window starts here
            self.n2 = n
            self.d2, self.c2 = -P, v - self.V
            self.de2, self.ce2 = -EX, e - self.EV
            self.r2 = abs(v) + e
        return m - self.band

    def _rebase_and_restart_first(self, v: float, e: float) -> None:
        """The first window starts again here, and so do the integrals (the second
        window's numbers carried over), so that they never grow with the run's length."""
        n, h = self.n, self.h
        t2 = (n - self.n2) * h  # the second window's age
        self.d2 += self.P - self.V * t2
        self.c2 += self.V
        self.de2 += self.EX - self.EV * t2
        self.ce2 += self.EV
        self.P = self.V = self.EX = self.EV = 0.0
        self.n1 = n
        self.d1 = self.de1 = 0.0
        self.c1, self.ce1 = v, e
        self.r1 = abs(v) + e

    def explain(self, what: str, unit: str) -> str:
        """The finding of the last :meth:`margin` > 0 in words."""
        tau, moved, least = self.found
        return (f"{what} reads still ({self.ref:.6g} {unit}, within {self.band:.3g}) for"
                f" {self.n * self.h * 1e3:.0f} ms while the model moves it {moved:.3g} {unit}"
                f" in {tau * 1e3:.0f} ms, at least {least:.3g}")


class _Stillness:
    """How long one channel's reading has stayed within ``band`` of where it last moved
    to, in time (the stillness rules of :class:`ModelConsistency`)."""

    __slots__ = ("band", "ref", "since")

    def __init__(self, band: float) -> None:
        self.band = band
        self.ref = math.nan
        self.since = 0.0

    def seen(self, z: float, t: float) -> float:
        """A valid reading z at time t; returns how long, s, it has read still."""
        if not abs(z - self.ref) <= self.band:  # it moved (or a new start): from here
            self.ref = z
            self.since = t
        return t - self.since


class ModelConsistency(Monitor):
    """A sensor that reads still where the nominal model says it must move:
    MODEL_MISMATCH (a frozen, stuck or lying encoder that keeps sending valid frames).

    Per channel (θ, x) a run of still samples (:class:`_StillRun`) starts at the last
    sample that moved; over windows of it (at most ``window`` s long) the model
    observer's rate at the window's start and the nominal accelerations of the force that
    acted predict a displacement, and their error bounds bound how wrong that can be.
    Only what the model guarantees is judged: a force within the tolerances (friction,
    disturbances) guarantees nothing, so a cart that sticks under a small force is no
    finding. A missing sample ends a run, and so does a sample of irregular timing (the
    last cycle overran, the loop skipped periods, or it woke more than ``facts.jitter``
    late: the sample's instant is not the grid's), and the next run starts at the next
    regular sample, not at it (a run's first sample is the reference its still samples
    are measured from); a regular sample may be ``facts.jitter`` s off its instant. Judged
    from ``holdoff`` s after each arming (:meth:`reset`): while the current ramps, the
    operator's hand may still hold the pole, a force the model does not know.

    And one plausibility rule that is no guarantee of the model: both channels reading
    still for ``still_timeout`` s (0: never). A frozen encoder of a pendulum caught
    near rest leaves the controller a still world, which it holds with a constant small
    force: the model cannot tell that from a perfect balance (the force is within the
    tolerance, and on a rig with dry friction the cart truly sticks), while the real pole
    falls. An inverted pendulum in closed loop is never that still: it balances through
    the cart (``rig-sim`` and ``sim``, scenarios 0-2, ±20 % plants, every controller: both
    still for at most 0.11 s in every balanced run measured). And so the cart's alone,
    for ``still_timeout_x`` s: it must move to balance the pole (at most 0.10 s measured:
    20 s runs of every controller and scenario on ``rig-sim`` and ``sim``). Without it a
    frozen cart count beside a live pole was caught only 936 ms later, when the pole too
    read still. The pole's alone is no such rule: a balanced pole reads still for long
    (1.6 s on ``rig-sim`` with a cart 20 % lighter than the model's). These rules count
    time since a reading last moved, which irregular timing does not reset: a frozen
    count is frozen however late its samples come (a missing sample does reset them).
    """

    def __init__(self, facts: ModelFacts, still_counts: int, window: float, holdoff: float,
                 period: float, still_timeout: float = 0.0,
                 still_timeout_x: float = 0.0) -> None:
        self.holdoff = holdoff

        def limit(timeout: float) -> float:  # (half a period early: no rounding misses it)
            return timeout - 0.5 * period if timeout > 0 else math.inf

        #: both channels still for this long is a finding (s; 0: never)
        self.still_limit = limit(still_timeout)
        #: ... or the cart's alone
        self.x_still_limit = limit(still_timeout_x)
        self.period = period
        n = round(window / period)
        self._theta = _StillRun(facts.theta_quantum, still_counts, n, period, facts.jitter)
        self._x = _StillRun(facts.x_quantum, still_counts, n, period, facts.jitter)
        # the stillness rules' own record of each reading (timing plays no part in them: a
        # frozen count is frozen however late its samples come)
        self._still_th = _Stillness(self._theta.still)
        self._still_x = _Stillness(self._x.still)
        self._t_prev = math.nan  # (the first observation skipped nothing)
        self._gap = 1.5 * period  # a longer step between observations skipped periods
        self._jitter = facts.jitter  # a later wake makes a sample irregular
        self._t_armed = math.nan

    def check(self, o: Observation) -> Finding | None:
        """Extend or restart each channel's run; trip when one cannot be still."""
        (t, encoder_ok, overrun, late, theta, x, theta_dot_model, theta_dot_bound,
         theta_accel, theta_accel_tol, x_dot_model, x_dot_bound, x_accel,
         x_accel_tol) = _CONSISTENCY_FIELDS(o)
        if self._t_armed != self._t_armed:  # NaN: the first cycle since reset()
            self._t_armed = t
        run_th, run_x = self._theta, self._x
        st_th, st_x = self._still_th, self._still_x
        irregular = overrun or t - self._t_prev > self._gap or late > self._jitter
        self._t_prev = t
        if not encoder_ok:  # the runs end; the next valid sample starts them
            run_th.ref = run_x.ref = st_th.ref = st_x.ref = math.nan
            return None
        d_th = st_th.seen(theta, t)
        d_x = st_x.seen(x, t)
        if irregular:  # no model window starts or goes on at it: the next regular sample
            run_th.ref = run_x.ref = math.nan  # starts them (this one may be up to a period off)
            m_th = m_x = -1.0
        else:
            m_th = run_th.margin(theta, theta_dot_model, theta_dot_bound, theta_accel,
                             theta_accel_tol)
            m_x = run_x.margin(x, x_dot_model, x_dot_bound, x_accel, x_accel_tol)
        limit = self.still_limit
        if (m_th <= 0.0 and m_x <= 0.0 and (d_th < limit or d_x < limit)
                and d_x < self.x_still_limit):
            return None
        if t - self._t_armed < self.holdoff:
            return None
        if m_x > 0.0:
            return Finding(Trip.MODEL_MISMATCH, run_x.explain("x", "m"))
        if m_th > 0.0:
            return Finding(Trip.MODEL_MISMATCH, run_th.explain("theta", "rad"))
        if d_th >= limit and d_x >= limit:
            return Finding(Trip.MODEL_MISMATCH,
                           f"theta and x both read still for {min(d_th, d_x):.2f} s (theta"
                           f" {st_th.ref:.6g} rad, x {st_x.ref:.6g} m) while the pendulum is"
                           " balanced: a pendulum in closed loop is never that still")
        return Finding(Trip.MODEL_MISMATCH,
                       f"x reads still for {d_x:.2f} s ({st_x.ref:.6g} m) while the pendulum"
                       " is balanced: the cart must move to balance it")

    def reset(self) -> None:
        """A new enable: the hold-off starts again, and so do both runs."""
        self._t_armed = math.nan
        self._theta.ref = self._x.ref = self._still_th.ref = self._still_x.ref = math.nan


class StoppingDistance(Monitor):
    """The cart could not stop inside ``cart_soft_limit``: STOPPING_DISTANCE, before x
    itself gets there.

    Towards each end, on a valid sample: the worst speed the model observer allows
    (its estimate plus its error bound) and the worst acceleration of the force that is
    acting (nominal plus tolerance) go on for the reaction ``latency`` (detection,
    command, the drive starting its quick stop), then the drive brakes at
    ``brake_decel``::

        reach = |x| + v·T + ½·a·T² + (v + a·T)² / (2·a_brake)     (v, a >= 0 towards it)

    and ``reach`` beyond the soft limit trips.
    """

    def __init__(self, cart_soft_limit: float, brake_decel: float, latency: float) -> None:
        if not brake_decel > 0:
            raise ValueError(f"brake_decel = {brake_decel!r} m/s²: must be > 0")
        self.cart_soft_limit = cart_soft_limit
        self.brake_decel = brake_decel
        self.latency = latency
        self._inv_2a = 0.5 / brake_decel

    def reach(self, x: float, v: float, a: float) -> float:
        """How far from the centre a cart at x (m) reaches, going at v (m/s) and
        accelerating at a (m/s²) towards +x (both clipped at 0), when it brakes after the
        latency."""
        T = self.latency
        if v < 0.0:
            v = 0.0
        if a < 0.0:
            a = 0.0
        v_T = v + a * T
        return x + (v + 0.5 * a * T) * T + v_T * v_T * self._inv_2a

    def check(self, o: Observation) -> Finding | None:
        """Judge both directions (first both at once, with the larger speed and
        acceleration: the usual cycle, far from the limits, ends there)."""
        encoder_ok, x, v, e, a, g = _STOPPING_FIELDS(o)
        if not encoder_ok:
            return None
        if self.reach(abs(x), abs(v) + e, abs(a) + g) <= self.cart_soft_limit:
            return None
        up = self.reach(x, v + e, a + g)
        down = self.reach(-x, e - v, g - a)
        limit = self.cart_soft_limit
        if up <= limit and down <= limit:
            return None
        side, r, vt = ("+", up, v + e) if up > limit else ("-", down, e - v)
        return Finding(Trip.STOPPING_DISTANCE,
                       f"the cart at x = {x:.3f} m, {vt:.2f} m/s towards {side}x, would stop"
                       f" at |x| = {r:.3f} m > {limit} (quick stop {self.brake_decel:.3g}"
                       f" m/s² after {self.latency * 1e3:.3g} ms)")

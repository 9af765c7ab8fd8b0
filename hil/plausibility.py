"""Sensor plausibility: an encoder sample must move no further than the plant can.

A frame can pass every link check (CRC, alive counter, the SYNC it answers) and still say
something impossible: a forged frame from a third node, or a sensor that jumps. One such
sample (+0.1 rad) made the controller command full scale for a period. The loop's
convert phase asks :class:`SamplePlausibility` about every valid sample before it reaches
the rate estimates and the controller; a refused sample is counted like a bad frame and
treated like a missing one (the last values hold, and it counts towards the staleness
trip); repeated refusals trip IMPLAUSIBLE_SENSOR (:class:`hil.monitors.ImplausibleSensor`).

The bounds, per axis (θ in rad, x in m): the plant's largest rate V and acceleration A
(configuration), and the largest error e of one sample: ``count_error`` counts of the
encoder's quantum (the calibration's), plus V·δ for a sample time known to within δ.
With the last accepted sample p_a, Δt before, and, when there is one, the accepted
sample before it, p_b, Δt_b before p_a, a sample m is accepted when

* (rate)          |m − p_a| ≤ V·Δt + 2e, and
* (acceleration)  |m − p_a − (p_a − p_b)·Δt/Δt_b| ≤ ½·A·Δt·(Δt + Δt_b) + 2e·(1 + Δt/Δt_b).

The second is exact for any motion with |p̈| ≤ A (Taylor at p_a: the true part is
½p̈₁Δt² + ½p̈₂·Δt·Δt_b) plus the three samples' errors. The first bounds what the second
cannot: a forged drift that keeps its acceleration small. θ's differences are taken on
the circle (the angle wraps at ±π). Both grow with the time since the last accepted
sample, so a sample after a gap gets the room the plant had.

**When a sample was taken.** In lockstep the rig samples at the deadline of the SYNC it
answers, so the time is the cycle's (Δt = whole periods, δ = 0). In real time a cycle
can wake late by up to a period without skipping one (more on a loaded machine), and
the SYNC, and so the sample, goes out as late: at a cart speed of 3 m/s a 1 ms late
sample is 3 mm off where its deadline puts it, ten times the acceleration bound. There
the time is the frame's receive timestamp (python-can's, which the run log keeps, so a
replay judges the same), known to within δ (``time_error``: the node's latency and the
bus's arbitration); Δt is kept within (0.01, k − k_a + 2] periods of the deadlines, so a
clock that steps never widens a bound by more than two periods.

**The first sample, and after a gap.** With no accepted sample yet there is nothing to
compare with: the first one is accepted (and the one after it gets the rate bound only,
having no slope to extrapolate). This is never blind acceptance while running: at the
start the drive is disabled, and CHECKING needs ``check_time`` of samples that agree with
each other and no refused frame before it arms, so a wrong first value only delays the
start (its successors are refused, then one of them becomes the new reference, below).
The reference is given up only after **more than ``stale_periods`` cycles in a row
without an accepted sample** (refused ones included): exactly the gap after which the
staleness monitor has tripped (it trips on the ``stale_periods + 1``-th cycle without a
valid sample) if the drive could be enabled. So an arbitrary jump is accepted only by a
supervisor that has already latched ESTOP, or one whose drive is disabled (CHECKING,
after a trip, a sensor restart); while running, a sample is always judged against a
reference at most ``stale_periods`` cycles old. Counting cycles, not deadlines, matches
the staleness monitor also when a real-time cycle skips periods.

Pure logic, a few float operations a sample; no allocation, no I/O, no clock.
"""

from __future__ import annotations

import math

_PI = math.pi
_TWO_PI = 2.0 * math.pi


class SamplePlausibility:
    """Judge each valid sample against the last accepted ones (module docstring).

    Args:
        period: the control period T, s.
        theta_rate_max, theta_accel_max: the pendulum's largest |θ̇| (rad/s) and |θ̈|
            (rad/s²) the plant can reach.
        x_rate_max, x_accel_max: the cart's largest |ẋ| (m/s) and |ẍ| (m/s²).
        theta_error, x_error: the largest error of one sample's value, rad and m (the
            encoder's quantum times the counts of error allowed).
        time_error: the largest error of a sample's time, s (0 for deadlines in lockstep).
        stale_periods: the supervisor's staleness limit: after more cycles than this
            without an accepted sample the reference is given up.

    Attributes:
        rejects: samples refused so far.
        reanchors: times a sample was accepted with no reference (the first, and after
            a gap of more than ``stale_periods`` cycles).
    """

    __slots__ = ("_T", "_a_th", "_a_x", "_dt_b", "_e_th", "_e_x", "_k_a", "_misses",
                 "_s_th", "_s_x", "_stale", "_t_a", "_th_a", "_v_th", "_v_x", "_x_a",
                 "reanchors", "rejects")

    def __init__(self, *, period: float, theta_rate_max: float, theta_accel_max: float,
                 x_rate_max: float, x_accel_max: float, theta_error: float, x_error: float,
                 time_error: float = 0.0, stale_periods: int) -> None:
        for name, v in (("period", period), ("theta_rate_max", theta_rate_max),
                        ("theta_accel_max", theta_accel_max), ("x_rate_max", x_rate_max),
                        ("x_accel_max", x_accel_max), ("theta_error", theta_error),
                        ("x_error", x_error)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SamplePlausibility: {name} = {v!r}: must be finite and > 0")
        if not (math.isfinite(time_error) and time_error >= 0):
            raise ValueError(f"SamplePlausibility: time_error = {time_error!r}: must be finite"
                             " and >= 0")
        if not (isinstance(stale_periods, int) and stale_periods >= 1):
            raise ValueError(f"SamplePlausibility: stale_periods = {stale_periods!r}: must be"
                             " an integer >= 1")
        self._T = period
        self._v_th, self._v_x = theta_rate_max, x_rate_max
        self._a_th, self._a_x = theta_accel_max, x_accel_max
        # 2e per axis: the value's error and what the time's error can move it
        self._e_th = 2.0 * (theta_error + theta_rate_max * time_error)
        self._e_x = 2.0 * (x_error + x_rate_max * time_error)
        self._stale = stale_periods
        self.rejects = 0
        self.reanchors = 0
        self.reset()

    def reset(self) -> None:
        """Forget every reference: the next sample is accepted as the first."""
        self._k_a = -1  # the cycle of the last accepted sample (-1: none)
        self._t_a = self._th_a = self._x_a = 0.0  # its time and values
        self._s_th = self._s_x = 0.0  # the rates from the one before to it, per s
        self._dt_b = 0.0  # the time between the two (0: only one reference)
        self._misses = 0  # cycles without an accepted sample since

    def missed(self) -> None:
        """A cycle without a valid sample (none arrived, or its status flags it)."""
        self._misses += 1

    def accept(self, k: int, t: float, theta: float, x: float) -> bool:
        """Judge the valid sample of cycle ``k`` (the deadline's index), taken at ``t`` s:
        True to use it, False to refuse it (counted in :attr:`rejects` and as a missed
        cycle)."""
        k_a = self._k_a
        if k_a < 0 or self._misses > self._stale or k <= k_a:
            self.reanchors += 1
            self._k_a, self._t_a, self._th_a, self._x_a = k, t, theta, x
            self._dt_b = 0.0
            self._misses = 0
            return True
        dt = t - self._t_a
        cap = (k - k_a + 2) * self._T
        if not dt <= cap:  # (NaN too)
            dt = cap
        elif dt < 0.01 * self._T:
            dt = 0.01 * self._T
        dth = theta - self._th_a
        if dth > _PI:
            dth -= _TWO_PI
        elif dth < -_PI:
            dth += _TWO_PI
        dx = x - self._x_a
        e_th, e_x = self._e_th, self._e_x
        ok = abs(dth) <= self._v_th * dt + e_th and abs(dx) <= self._v_x * dt + e_x
        dt_b = self._dt_b
        if ok and dt_b > 0.0:
            spread = 0.5 * dt * (dt + dt_b)
            errs = 1.0 + dt / dt_b
            ok = (abs(dth - self._s_th * dt) <= self._a_th * spread + e_th * errs
                  and abs(dx - self._s_x * dt) <= self._a_x * spread + e_x * errs)
        if not ok:
            self.rejects += 1
            self._misses += 1
            return False
        self._s_th, self._s_x, self._dt_b = dth / dt, dx / dt, dt
        self._k_a, self._t_a, self._th_a, self._x_a = k, t, theta, x
        self._misses = 0
        return True

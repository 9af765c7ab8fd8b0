"""Sensor plausibility: an encoder sample must move no further than the plant can.

A frame can pass every link check (CRC, alive counter, the SYNC it answers) and still say
something impossible: a forged frame from a third node, or a sensor that jumps. One such
sample (+0.1 rad) made the controller command full scale for a period. The loop's
convert phase asks :class:`SamplePlausibility` about every valid sample before it reaches
the rate estimates and the controller; a refused sample is counted like a bad frame and
treated like a missing one (the last values hold, and it counts towards the staleness
trip); repeated refusals trip IMPLAUSIBLE_SENSOR (:class:`hil.monitors.ImplausibleSensor`).

The bounds, per axis (θ in rad, x in m): the plant's largest rate V and acceleration A
(configuration), and the largest error e_i of sample i: ``count_error`` counts of the
encoder's quantum (the calibration's), plus V·τ_i for a sample time known to within τ_i
(below). With the last accepted sample p_a, Δt before, and, when there is one, the
accepted sample before it, p_b, Δt_b before p_a, a sample m is accepted when

* (rate)          |m − p_a| ≤ V·Δt + e + e_a, and
* (acceleration)  |m − p_a − (p_a − p_b)·Δt/Δt_b|
                      ≤ ½·A·Δt·(Δt + Δt_b) + e + e_a·(1 + Δt/Δt_b) + e_b·Δt/Δt_b.

The second is exact for any motion with |p̈| ≤ A (Taylor at p_a: the true part is
½p̈₁Δt² + ½p̈₂·Δt·Δt_b) plus the three samples' errors. The first bounds what the second
cannot: a forged drift that keeps its acceleration small. θ's differences are taken on
the circle (the angle wraps at ±π). Both grow with the time since the last accepted
sample, so a sample after a gap gets the room the plant had.

**When a sample was taken.** In lockstep the rig samples at the deadline of the SYNC it
answers: the time is the deadline's, exactly (τ = 0). In real time it is not: a cycle
can wake late by up to a period without skipping one (more on a loaded machine), and the
SYNC, and so the sample, goes out as late (at 3 m/s a sample 1 ms late is 3 mm from
where its deadline puts it, ten times the acceleration bound); and the frame's receive
timestamp can be late instead, when its sender stalls between sampling and sending
(the in-process rig does, when the host's process does). Both are known, and the run
log keeps both (a replay judges alike): the deadline d_i, and the receive timestamp r_i
on the bus's clock. The sample was taken after its deadline and before its timestamp, so
with D_i = r_i − d_i and m the least D of the recent samples (the one with the least
lateness and latency), it was taken within λ_i = D_i − m of d_i plus that least latency,
which every sample shares. So Δt is the mean of the deadlines' and the timestamps'
differences, and τ_i = λ_i/2 plus ``time_error`` (what the least sample's own latency may
vary, e.g. a frame's arbitration wait): a sample of a disturbed cycle is judged with the
room its uncertainty needs, the others tightly. m is the least of the last 500 to 1000
samples (the two clocks drift apart slowly: NTP slews the bus's). A sample's time is
taken as uncertain by at most 10 periods: a lateness beyond that is a stall of the host
(its sample then judged with 5 ms of room each way) or a step of the bus's clock, after
which m is learnt anew from that sample (the next ones are judged tightly again at once;
after a stall the next sample's own lateness brings m back). Δt is kept within
(0.01, k − k_a + 2] periods whatever the stamps say.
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
_INF = math.inf
#: samples per block of the least lateness (the least of this block and the last one)
_BLOCK = 500
#: a lateness beyond this many periods is a step of the bus's clock
_STEP_PERIODS = 10


class SamplePlausibility:
    """Judge each valid sample against the last accepted ones (module docstring).

    Args:
        period: the control period T, s.
        theta_rate_max, theta_accel_max: the pendulum's largest |θ̇| (rad/s) and |θ̈|
            (rad/s²) the plant can reach.
        x_rate_max, x_accel_max: the cart's largest |ẋ| (m/s) and |ẍ| (m/s²).
        theta_error, x_error: the largest error of one sample's value, rad and m (the
            encoder's quantum times the counts of error allowed).
        time_error: what the time of the least late sample may be off by, s (in real
            time; with deadlines alone, lockstep, 0).
        stale_periods: the supervisor's staleness limit: after more cycles than this
            without an accepted sample the reference is given up.

    Attributes:
        rejects: samples refused so far.
        reanchors: times a sample was accepted with no reference (the first, and after
            a gap of more than ``stale_periods`` cycles).
    """

    __slots__ = ("_bounds", "_least", "_least_cur", "_least_n", "_misses", "_ref", "_stale",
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
        # read once a sample, as one tuple: T; V and ½A per axis; each sample's error per
        # axis, and what one second of its time's uncertainty adds to it (V)
        self._bounds = (period, theta_rate_max, x_rate_max, 0.5 * theta_accel_max,
                        0.5 * x_accel_max, theta_error + theta_rate_max * time_error,
                        x_error + x_rate_max * time_error, _STEP_PERIODS * period)
        self._stale = stale_periods
        self.rejects = 0
        self.reanchors = 0
        # the least D = timestamp − deadline of the last block of samples, and of this one
        self._least = self._least_cur = math.inf
        self._least_n = 0
        self.reset()

    def reset(self) -> None:
        """Forget every reference: the next sample is accepted as the first."""
        # the last accepted sample: its cycle (-1: none), deadline, D, values, the rates
        # from the one before to it (per s), the time between the two (0: none) and the
        # D of that one
        self._ref: tuple[int, float, float, float, float, float, float, float, float] = (
            -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._misses = 0  # cycles without an accepted sample since

    def missed(self) -> None:
        """A cycle without a valid sample (none arrived, or its status flags it)."""
        self._misses += 1

    def accept(self, k: int, deadline: float, stamp: float, theta: float, x: float) -> bool:
        """Judge the valid sample of cycle ``k``, whose deadline was ``deadline`` s and
        whose frame was received at ``stamp`` (s, the bus's clock; ``deadline`` itself
        where there is none to trust, lockstep): True to use it, False to refuse it
        (counted in :attr:`rejects` and as a missed cycle)."""
        # D and the least of the recent ones (this block's and the last one's)
        step = self._bounds[7]
        big_d = stamp - deadline
        least_last, least_cur = self._least, self._least_cur
        least = least_last if least_last < least_cur else least_cur
        if big_d != big_d:  # NaN: no timestamp; as late as the least
            big_d = least if least < _INF else 0.0
        elif big_d - least > step:  # a stall, or the bus's clock stepped
            self._least = self._least_cur = big_d  # (for the next: judged by the last)
            self._least_n = 0
        else:
            if big_d < least_cur:
                self._least_cur = big_d
                if big_d < least:
                    least = big_d
            n = self._least_n = self._least_n + 1
            if n >= _BLOCK:  # the block is full: it becomes the last one
                self._least, self._least_cur, self._least_n = self._least_cur, _INF, 0
        # half of each sample's lateness beyond the least, at most 10 periods: its
        # time's uncertainty (this one's, the reference's, the one before it)
        big_d_a, big_d_b = self._ref[2], self._ref[8]
        late = big_d - least
        u = 0.0 if not late > 0.0 else 0.5 * (late if late < step else step)
        late = big_d_a - least
        u_a = 0.0 if not late > 0.0 else 0.5 * (late if late < step else step)
        late = big_d_b - least
        u_b = 0.0 if not late > 0.0 else 0.5 * (late if late < step else step)
        return self._judge(k, deadline, big_d, u, u_a, u_b, theta, x)

    def accept_at_deadline(self, k: int, deadline: float, theta: float, x: float) -> bool:
        """:meth:`accept` of a sample taken exactly at its deadline (lockstep: the stamp
        is the deadline), for a check that is only ever asked so: every lateness is then
        0 and so is every time's uncertainty, and the least lateness is not kept. The same
        verdicts and counts as ``accept(k, deadline, deadline, theta, x)`` (the judgement
        is the same code, on the same zeros), without the lateness's bookkeeping."""
        return self._judge(k, deadline, 0.0, 0.0, 0.0, 0.0, theta, x)

    def _judge(self, k: int, deadline: float, big_d: float, u: float, u_a: float, u_b: float,
               theta: float, x: float) -> bool:
        """The rate and acceleration bounds (module docstring) of a sample whose lateness
        is ``big_d`` and whose time, the reference's and the one's before it are uncertain
        by ``u``, ``u_a``, ``u_b`` s."""
        T, v_th, v_x, ha_th, ha_x, e_th, e_x, _ = self._bounds
        k_a, d_a, big_d_a, th_a, x_a, s_th, s_x, dt_b, _ = self._ref
        if k_a < 0 or self._misses > self._stale or k <= k_a:
            self.reanchors += 1
            self._ref = (k, deadline, big_d, theta, x, 0.0, 0.0, 0.0, 0.0)
            self._misses = 0
            return True
        dt = deadline - d_a + u - u_a  # the mean of the deadlines' and stamps' steps
        cap = (k - k_a + 2) * T
        if not dt <= cap:  # (NaN too)
            dt = cap
        elif dt < 0.01 * T:
            dt = 0.01 * T
        dth = theta - th_a
        if dth > _PI:
            dth -= _TWO_PI
        elif dth < -_PI:
            dth += _TWO_PI
        dx = x - x_a
        b_th = v_th * (dt + u + u_a) + 2.0 * e_th  # the rate bounds
        b_x = v_x * (dt + u + u_a) + 2.0 * e_x
        ok = -b_th <= dth <= b_th and -b_x <= dx <= b_x
        if ok and dt_b > 0.0:  # the acceleration bounds, about the extrapolation
            rho = dt / dt_b
            spread = dt * (dt + dt_b)
            unsure = u + u_a * (1.0 + rho) + u_b * rho  # the times' uncertainties, s
            errs = 2.0 + 2.0 * rho
            b_th = ha_th * spread + e_th * errs + v_th * unsure
            b_x = ha_x * spread + e_x * errs + v_x * unsure
            r_th, r_x = dth - s_th * dt, dx - s_x * dt
            ok = -b_th <= r_th <= b_th and -b_x <= r_x <= b_x
        if not ok:
            self.rejects += 1
            self._misses += 1
            return False
        self._ref = (k, deadline, big_d, theta, x, dth / dt, dx / dt, dt, big_d_a)
        self._misses = 0
        return True

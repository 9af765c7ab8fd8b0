"""The supervisor's safety monitors: each one observation in, a trip or None out.

A monitor is a small object with one method, :meth:`Monitor.check`, which the supervisor
calls **every cycle, in every state** (so that a monitor that counts, e.g. cycles without
a valid encoder frame, counts all of them), in list order. While the drive may be enabled
(ARMING, RUNNING) the first :class:`Finding` of the list trips ESTOP with its
:class:`Trip` and detail; in the other states findings are ignored (the drive is
disabled; the startup checks of CHECKING are the supervisor's own). ``reset()`` is
called when the drive is about to be enabled (entering ARMING).

Today's trips (DESIGN.md, "Safety"), in the order they are judged:

* :class:`ForeignSender`: a frame on the host's own identifiers that another node sent
  (the host never receives its own);
* :class:`StaleEncoder`: no valid encoder frame for more than ``stale_periods``;
* :class:`ImplausibleSensor`: ``sensor_reject_max`` samples refused as implausible
  (:mod:`hil.plausibility`) within ``sensor_reject_window``;
* :class:`LinkErrors`: more than ``e2e_max_errors`` refused frames in ``e2e_window``
  cycles;
* :class:`DriveHealth`: a drive fault, a stale drive status, the drive leaving operation
  enabled once it had reported it;
* :class:`ActuatorTracking`: the drive's measured current does not follow the commands
  through its current loop's known response;
* :class:`NonFiniteOutput`: the controller's output is not finite;
* :class:`MotionLimits`: |θ|, |x| or |ẋ| beyond its limit (judged on a valid sample; ẋ
  is the force-fed model observer's, which does not lag under hard acceleration);
* :class:`Overruns`: an overrun streak, or too many overruns in a window (those in the
  startup grace are forgiven);

and what the frames say against the nominal model (issue 12; in the list when the rig's
resolutions and quick stop are known, :class:`ModelFacts`):

* :class:`ModelConsistency`: an encoder that reads still where the model, for the force
  that acted, says the pole or the cart must move (MODEL_MISMATCH);
* :class:`StoppingDistance`: the cart could not stop inside its soft limit at the quick
  stop's deceleration (STOPPING_DISTANCE).

Monitors are pure logic: no bus, no clock (time is ``Observation.t``), no I/O. A monitor
keeps the values it needs, never the observation object.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from enum import Enum
from typing import Any, NamedTuple

from drivers.protocol import EstopReason, encoder_status_names


class Trip(Enum):
    """Why the supervisor stopped; each maps onto the DBC's ESTOP reason."""

    THETA_LIMIT = EstopReason.THETA_LIMIT
    CART_LIMIT = EstopReason.CART_LIMIT
    CART_SPEED = EstopReason.CART_SPEED
    STALE_ENCODER = EstopReason.STALE_ENCODER
    E2E_ERRORS = EstopReason.E2E_ERRORS
    OVERRUN = EstopReason.OVERRUN
    NON_FINITE_OUTPUT = EstopReason.NON_FINITE_OUTPUT
    DRIVE_FAULT = EstopReason.DRIVE_FAULT
    ESTOP_FRAME = EstopReason.BUTTON
    OPERATOR = EstopReason.OPERATOR
    FOREIGN_SENDER = EstopReason.FOREIGN_SENDER
    ACTUATOR_TRACKING = EstopReason.ACTUATOR_TRACKING
    IMPLAUSIBLE_SENSOR = EstopReason.IMPLAUSIBLE_SENSOR
    # what the frames say against the model (issue 12)
    MODEL_MISMATCH = EstopReason.MODEL_MISMATCH
    STOPPING_DISTANCE = EstopReason.STOPPING_DISTANCE


class Observation(NamedTuple):
    """What the loop saw this cycle (SI units). Build it with keywords, or with
    :func:`observation` on the hot path.

    Attributes:
        t: loop time since start, s.
        encoder_ok: a valid encoder sample answered this cycle's SYNC (the frame passed
            its checks and its status flags no invalid sample).
        encoder_status: the status bits of this cycle's encoder sample (0 = clean, or
            none arrived).
        theta, x: measured angle (rad) and cart position (m).
        theta_dot, x_dot: rate estimates (rad/s, m/s).
        link_errors: cumulative count of refused frames (all reasons).
        overrun: the previous cycle overran its period.
        drive_seen: a valid drive status has been received and is fresh.
        drive_enabled: the drive reports operation enabled.
        drive_fault: the drive reports a fault (state FAULT or fault bits).
        estop_frame: an ESTOP frame from another node arrived (its reason) or None.
        output_finite: the controller's output this cycle is finite (True if none ran).
        foreign_frames: cumulative count of frames on the host's own identifiers (its
            commands, its e-stop) that another node sent (the host never hears its own).
        drive_current: the measured current of the drive's last status report, A.
        drive_reports: cumulative count of the drive's valid status reports (a new
            report when it changes).
        current_sent: the current of the last command the host sent (the previous
            cycle's, the wire's whole mA; 0 while the drive is not told to be enabled), A.
        sensor_rejects: cumulative count of encoder samples the loop refused as
            implausible (:mod:`hil.plausibility`).
        drive_braking: the drive reports it is braking the cart to rest on its own
            (quick stop active, SS1).
        theta_dot_model, x_dot_model: the force-fed model observer's rate estimates
            (:class:`controller.model_observer.ModelObserver`; rad/s, m/s).
        theta_dot_bound, x_dot_bound: guaranteed bounds on their errors (rad/s, m/s).
        theta_accel, x_accel: the nominal model's accelerations over the last period for
            the force that acted (rad/s², m/s²).
        theta_accel_tol, x_accel_tol: bounds on how far the true accelerations can be
            from them (rad/s², m/s²).
        late: how late the loop woke for this cycle, past its deadline, s (the SYNC and
            so the sample are at least that late; 0 in lockstep).
    """

    t: float
    encoder_ok: bool
    encoder_status: int
    theta: float
    x: float
    theta_dot: float
    x_dot: float
    link_errors: int
    overrun: bool
    drive_seen: bool
    drive_enabled: bool
    drive_fault: bool
    estop_frame: int | None
    output_finite: bool
    # the content monitors' inputs (foreign sender, actuator tracking, sensor plausibility)
    foreign_frames: int = 0
    drive_current: float = 0.0
    drive_reports: int = 0
    current_sent: float = 0.0
    sensor_rejects: int = 0
    drive_braking: bool = False
    # the model monitors' inputs (model consistency, stopping distance)
    theta_dot_model: float = 0.0
    x_dot_model: float = 0.0
    theta_dot_bound: float = 0.0
    x_dot_bound: float = 0.0
    theta_accel: float = 0.0
    x_accel: float = 0.0
    theta_accel_tol: float = 0.0
    x_accel_tol: float = 0.0
    late: float = 0.0


_new_tuple = tuple.__new__


def observation_head(*, t: float, encoder_ok: bool, encoder_status: int, theta: float,
                     x: float, theta_dot: float, x_dot: float, link_errors: int,
                     overrun: bool, drive_seen: bool, drive_enabled: bool, drive_fault: bool,
                     estop_frame: int | None, output_finite: bool) -> tuple[Any, ...]:
    """The first 14 fields of an :class:`Observation` (the link's and the drive's, up to
    ``output_finite``), in order, by keyword: the ``head`` of :func:`observation_from`."""
    return (t, encoder_ok, encoder_status, theta, x, theta_dot, x_dot, link_errors, overrun,
            drive_seen, drive_enabled, drive_fault, estop_frame, output_finite)


def observation_from(*, head: tuple[Any, ...], foreign_frames: int, drive_current: float,
                     drive_reports: int, current_sent: float, sensor_rejects: int,
                     drive_braking: bool, theta_dot_model: float, x_dot_model: float,
                     theta_dot_bound: float, x_dot_bound: float, theta_accel: float,
                     x_accel: float, theta_accel_tol: float,
                     x_accel_tol: float, late: float) -> Observation:
    """An :class:`Observation` of its :func:`observation_head` and the content and model
    monitors' 15 inputs, every field by keyword: the loop's hot path. One call of 29
    keywords (:func:`observation`) is compiled into a dict built key by key and matched
    back to the parameters by name (~17 k instructions, 3-4 times a positional tuple); two
    calls of at most 16 keywords each pass them on the stack (~8 k)."""
    return _new_tuple(Observation, (*head, foreign_frames, drive_current, drive_reports,
                                    current_sent, sensor_rejects, drive_braking,
                                    theta_dot_model, x_dot_model, theta_dot_bound,
                                    x_dot_bound, theta_accel, x_accel, theta_accel_tol,
                                    x_accel_tol, late))


def observation(*, t: float, encoder_ok: bool, encoder_status: int, theta: float, x: float,
                theta_dot: float, x_dot: float, link_errors: int, overrun: bool,
                drive_seen: bool, drive_enabled: bool, drive_fault: bool,
                estop_frame: int | None, output_finite: bool,
                foreign_frames: int = 0, drive_current: float = 0.0, drive_reports: int = 0,
                current_sent: float = 0.0, sensor_rejects: int = 0,
                drive_braking: bool = False, theta_dot_model: float = 0.0,
                x_dot_model: float = 0.0, theta_dot_bound: float = 0.0,
                x_dot_bound: float = 0.0,
                theta_accel: float = 0.0, x_accel: float = 0.0, theta_accel_tol: float = 0.0,
                x_accel_tol: float = 0.0, late: float = 0.0) -> Observation:
    """An :class:`Observation` from keywords: calling the class itself costs 3-6 times
    more (a NamedTuple's generated ``__new__``), and a positional call would leave the
    five adjacent bools unnamed. Equal to ``Observation(...)`` of the same keywords
    (tested); the content monitors' inputs default as in the class. (The loop builds its
    every-cycle one in two parts, :func:`observation_from`, which is cheaper still.)"""
    return observation_from(
        head=observation_head(
            t=t, encoder_ok=encoder_ok, encoder_status=encoder_status, theta=theta, x=x,
            theta_dot=theta_dot, x_dot=x_dot, link_errors=link_errors, overrun=overrun,
            drive_seen=drive_seen, drive_enabled=drive_enabled, drive_fault=drive_fault,
            estop_frame=estop_frame, output_finite=output_finite),
        foreign_frames=foreign_frames, drive_current=drive_current,
        drive_reports=drive_reports, current_sent=current_sent,
        sensor_rejects=sensor_rejects, drive_braking=drive_braking,
        theta_dot_model=theta_dot_model, x_dot_model=x_dot_model,
        theta_dot_bound=theta_dot_bound, x_dot_bound=x_dot_bound, theta_accel=theta_accel,
        x_accel=x_accel, theta_accel_tol=theta_accel_tol, x_accel_tol=x_accel_tol,
        late=late)


# the two parts name every field once, in the class's order
assert (*observation_head.__code__.co_varnames[:14],
        *observation_from.__code__.co_varnames[1:16]) == Observation._fields, (
    "observation_head / observation_from do not name Observation's fields in order")


class Finding(NamedTuple):
    """A monitor's verdict: trip ``trip``, for the reason ``detail`` (for the log)."""

    trip: Trip
    detail: str


class Monitor(ABC):
    """One safety check. Subclasses implement :meth:`check`; see the module docstring."""

    @abstractmethod
    def check(self, o: Observation) -> Finding | None:
        """Judge one cycle (called every cycle, in every state).

        Returns:
            A finding if the observation calls for a trip (acted on while the drive may
            be enabled), else None.
        """

    def reset(self) -> None:
        """The drive is about to be enabled: forget what only held for the last enable."""
        return None


class StaleEncoder(Monitor):
    """More than ``stale_periods`` cycles in a row without a valid encoder sample trips
    STALE_ENCODER; the detail names the status bits the last frames carried, if any (a
    frame whose status flags its sample counts as no sample)."""

    def __init__(self, stale_periods: int) -> None:
        self.stale_periods = stale_periods
        #: consecutive cycles without a valid sample, up to this one
        self.stale = 0
        self._last_status = 0

    def check(self, o: Observation) -> Finding | None:
        """Count this cycle; trip past the limit."""
        self.stale = 0 if o.encoder_ok else self.stale + 1
        if o.encoder_status:
            self._last_status = o.encoder_status
        elif o.encoder_ok:
            self._last_status = 0
        if self.stale <= self.stale_periods:
            return None
        bits = self._last_status
        flagged = (f" (the last frames' status flags {bits:#x}: "
                   f"{encoder_status_names(bits)})" if bits else "")
        return Finding(Trip.STALE_ENCODER, f"no valid encoder frame for {self.stale} periods"
                                           f"{flagged}")


class LinkErrors(Monitor):
    """More than ``max_errors`` refused frames in the last ``window`` cycles trips
    E2E_ERRORS (from the cumulative count the link keeps)."""

    def __init__(self, window: int, max_errors: int) -> None:
        self.window = window
        self.max_errors = max_errors
        self._hist: deque[int] = deque(maxlen=window + 1)

    def check(self, o: Observation) -> Finding | None:
        """Keep the window's counts; trip past the limit."""
        h = self._hist
        h.append(o.link_errors)
        errors = h[-1] - h[0]
        if errors <= self.max_errors:
            return None
        return Finding(Trip.E2E_ERRORS, f"{errors} link errors in the last {self.window} cycles")


class DriveHealth(Monitor):
    """The drive reports a fault; its status went stale; or it left operation enabled
    once it had reported it (since the last :meth:`reset`): DRIVE_FAULT."""

    def __init__(self) -> None:
        self._was_enabled = False

    def check(self, o: Observation) -> Finding | None:
        """Judge the drive's report; remember that it was enabled."""
        left = self._was_enabled and not o.drive_enabled
        if o.drive_enabled:
            self._was_enabled = True
        if o.drive_fault:
            return Finding(Trip.DRIVE_FAULT, "drive reports a fault")
        if not o.drive_seen:
            return Finding(Trip.DRIVE_FAULT, "drive status is stale (no fresh DRIVE_STATUS)")
        if left:
            return Finding(Trip.DRIVE_FAULT, "drive left operation enabled")
        return None

    def reset(self) -> None:
        """A new enable: the drive has not reported operation enabled for it yet."""
        self._was_enabled = False


class NonFiniteOutput(Monitor):
    """The controller's output this cycle is NaN or infinite: NON_FINITE_OUTPUT."""

    def check(self, o: Observation) -> Finding | None:
        """Judge the output."""
        if o.output_finite:
            return None
        return Finding(Trip.NON_FINITE_OUTPUT, "controller output is not finite")


class MotionLimits(Monitor):
    """|θ| beyond ``theta_balance`` (THETA_LIMIT), |x| beyond ``cart_soft_limit``
    (CART_LIMIT), |ẋ| beyond ``cart_speed_limit`` (CART_SPEED), judged only on a cycle
    with a valid sample (otherwise the values are the last good ones, already judged).
    The speed is the force-fed model observer's (``x_dot_model``), which does not lag
    under hard acceleration as the tracking differentiator's ``x_dot`` does."""

    def __init__(self, theta_balance: float, cart_soft_limit: float,
                 cart_speed_limit: float) -> None:
        self.theta_balance = theta_balance
        self.cart_soft_limit = cart_soft_limit
        self.cart_speed_limit = cart_speed_limit

    def check(self, o: Observation) -> Finding | None:
        """Judge the measurement against the limits."""
        if not o.encoder_ok:
            return None
        if abs(o.theta) > self.theta_balance:
            return Finding(Trip.THETA_LIMIT,
                           f"|theta| = {abs(o.theta):.3f} rad > {self.theta_balance}")
        if abs(o.x) > self.cart_soft_limit:
            return Finding(Trip.CART_LIMIT, f"|x| = {abs(o.x):.3f} m > {self.cart_soft_limit}")
        if abs(o.x_dot_model) > self.cart_speed_limit:
            return Finding(Trip.CART_SPEED,
                           f"|x_dot| = {abs(o.x_dot_model):.3f} m/s > {self.cart_speed_limit}")
        return None


class Overruns(Monitor):
    """``streak`` overrun cycles in a row, or more than ``window_max`` overruns in the
    last ``window`` cycles: OVERRUN. Overruns within ``grace`` s of the first
    observation are forgiven: they never count (the first cycles of a process are slow)."""

    def __init__(self, grace: float, streak: int, window: int, window_max: int) -> None:
        self.grace = grace
        self.streak = streak
        self.window = window
        self.window_max = window_max
        self._t_start = math.nan
        self._window: deque[bool] = deque(maxlen=window)
        self._count = 0
        self._streak = 0

    def check(self, o: Observation) -> Finding | None:
        """Count this cycle's overrun; trip past a limit."""
        if self._t_start != self._t_start:  # the first observation (NaN until then)
            self._t_start = o.t
        overrun = o.overrun and o.t - self._t_start >= self.grace
        w = self._window
        if len(w) == self.window and w[0]:
            self._count -= 1
        w.append(overrun)
        self._count += overrun
        self._streak = self._streak + 1 if overrun else 0
        if self._streak >= self.streak:
            return Finding(Trip.OVERRUN, f"{self._streak} consecutive overruns")
        if self._count > self.window_max:
            return Finding(Trip.OVERRUN,
                           f"{self._count} overruns in the last {self.window} cycles")
        return None


# -- content monitors: what the frames say, not only that they are intact (issue 12) --------


class ForeignSender(Monitor):
    """A frame on one of the host's own identifiers (its current command, its e-stop, its
    SYNC) that the host did not send trips FOREIGN_SENDER in the cycle that received it.

    The host never receives its own frames (python-can buses do not echo a node's own
    frames), so every such frame is another node's: a second commander, which neither the
    CRC nor the alive counter can tell from the host (a node that follows the host's
    counter passes both, and makes the drive refuse the host's next frame instead). The
    drive adapter counts them, whatever their payload (``foreign_frames``). Before arming
    the supervisor holds CHECKING on them itself: the drive is never enabled on a bus with
    a second commander.
    """

    def __init__(self) -> None:
        self._seen = 0

    def check(self, o: Observation) -> Finding | None:
        """Trip on any foreign frame received since the last cycle."""
        n = o.foreign_frames
        if n <= self._seen:  # (a count never falls; an observation without one says 0)
            return None
        new, self._seen = n - self._seen, n
        return Finding(Trip.FOREIGN_SENDER,
                       f"{new} frame(s) on the host's own identifiers sent by another node"
                       f" ({n} since the start; the host never receives its own): a second"
                       " commander on the bus")


def _decay(dt: float, tau: float) -> float:
    """The first-order lag's factor e^(−dt/τ) over ``dt`` s (1 for no time, 0 for τ = 0)."""
    if dt <= 0.0:
        return 1.0
    return math.exp(-dt / tau) if tau > 0.0 else 0.0


class ActuatorTracking(Monitor):
    """The drive's measured current against the current it was told, through the drive's
    known current-loop response: a report outside the expected band by more than
    ``tolerance`` A, in every report for ``window`` s, trips ACTUATOR_TRACKING. Judged on
    each new status report while the drive reports operation enabled.

    The model of the drive (all from config): it takes the host's command ``delay`` s
    after the start of the cycle that sent it (the host's compute and the frame's time on
    the bus), saturates it at ``limit`` A (its peak current; the host knows it from its own
    current limit, which it never commands beyond) and follows it as a first-order lag,
    ``di/dt = (c − i)/tau`` (``tau = 0``: at once). Each cycle the monitor advances the
    model exactly over one period with the commands the host sent (zero-order hold, the
    new one switching in ``delay`` into the period; ``delay`` may exceed a period). Between
    switches the response is monotonic, so its extremes over a period are at the period's
    ends and at the switch. A report read in cycle j was measured within the two periods
    before (in lockstep at the start of cycle j; in real time a frame can be read a cycle
    after it was sent), so it is judged against the band the model spans over those two
    periods, widened by ``tolerance``: timing within that window is no mismatch, and a
    current that does not follow (another node's command, a failing power stage, a wrong
    scale) is. A single mismatching report is not a trip: the mismatch must persist.
    """

    def __init__(self, period: float, tau: float, delay: float, limit: float,
                 tolerance: float, window: float) -> None:
        self.tolerance = tolerance
        self.window = window
        self.limit = limit
        whole = math.floor(delay / period + 1e-9)  # whole periods of the delay
        rest = max(0.0, delay - whole * period)  # and the part of one
        self._a_first = _decay(rest, tau)  # over [t_j-1, t_j-1 + rest): the older command
        self._a_rest = _decay(period - rest, tau)  # then to t_j: the newer one
        # the commands still to act: the last one only, or a queue for a longer delay
        self._cmds: deque[float] | None = (deque([0.0] * (whole + 2), maxlen=whole + 2)
                                           if whole else None)
        self._u_last = 0.0  # (without the queue) the command before the newest
        self._i = 0.0  # the model's current at the start of this cycle, A
        self._lo_prev = self._hi_prev = 0.0  # its extremes over the previous period
        self._reports = 0
        self._since = math.nan  # the first report of the current run of mismatches

    def check(self, o: Observation) -> Finding | None:
        """Advance the model by one period; judge a new report."""
        u, lim = o.current_sent, self.limit
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        cmds = self._cmds
        if cmds is None:  # the switch within this period: from the last command to u
            u0, u1 = self._u_last, u
            self._u_last = u
        else:
            cmds.append(u)  # [0]: the command before the switch, [1]: the one after it
            u0, u1 = cmds[0], cmds[1]
        i0 = self._i
        mid = u0 + (i0 - u0) * self._a_first
        i1 = self._i = u1 + (mid - u1) * self._a_rest
        lo = i0 if i0 < mid else mid
        hi = mid if i0 < mid else i0
        if i1 < lo:
            lo = i1
        elif i1 > hi:
            hi = i1
        band_lo = lo if lo < self._lo_prev else self._lo_prev
        band_hi = hi if hi > self._hi_prev else self._hi_prev
        self._lo_prev, self._hi_prev = lo, hi
        n = o.drive_reports
        if n == self._reports:
            return None
        self._reports = n
        m, tol = o.drive_current, self.tolerance
        if not o.drive_enabled or band_lo - tol <= m <= band_hi + tol:
            self._since = math.nan
            return None
        if self._since != self._since:  # NaN: the first report of a mismatch
            self._since = o.t
        held = o.t - self._since
        if held < self.window - 1e-9:
            return None
        return Finding(Trip.ACTUATOR_TRACKING,
                       f"drive current {m:+.3f} A where {band_lo:+.3f}..{band_hi:+.3f} A"
                       f" (± {tol} A) was expected from the commands, in every report for"
                       f" {held:.3f} s")

    def reset(self) -> None:
        """A new enable: the drive starts from zero current."""
        if self._cmds is not None:
            self._cmds.extend([0.0] * len(self._cmds))
        self._i = self._lo_prev = self._hi_prev = self._u_last = 0.0
        self._since = math.nan


class ImplausibleSensor(Monitor):
    """``max_rejects`` encoder samples refused as implausible (moving further than the plant
    can, :mod:`hil.plausibility`) within ``window`` s trip IMPLAUSIBLE_SENSOR. One refused
    sample trips nothing by itself: it is held like a lost one (and counts towards the
    staleness trip), and never reaches the controller; repeated ones mean a sensor, or a
    node, that lies. Rejections before the enable (:meth:`reset`) do not count."""

    def __init__(self, max_rejects: int, window: float) -> None:
        self.max_rejects = max_rejects
        self.window = window
        self._n = 0
        self._times: deque[float] = deque(maxlen=max_rejects)

    def check(self, o: Observation) -> Finding | None:
        """Remember when samples were refused; trip on the last ``max_rejects``."""
        n = o.sensor_rejects
        if n <= self._n:  # (a count never falls; an observation without one says 0)
            return None
        times = self._times
        for _ in range(min(n - self._n, self.max_rejects)):
            times.append(o.t)
        self._n = n
        if len(times) < self.max_rejects or o.t - times[0] > self.window + 1e-9:
            return None
        return Finding(Trip.IMPLAUSIBLE_SENSOR,
                       f"{self.max_rejects} encoder samples refused as implausible within"
                       f" {o.t - times[0]:.3f} s (a step beyond what the plant can do; the"
                       f" limit is {self.max_rejects} in {self.window} s)")

    def reset(self) -> None:
        """A new enable: the refusals before it held the startup; they do not count."""
        self._times.clear()


# -- what the frames say against the model (issue 12) ------------------------------------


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
    from
    ``holdoff`` s after each arming
    (:meth:`reset`): while the current ramps, the operator's hand may still hold the
    pole, a force the model does not know.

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
    (1.5 s and more on ``rig-sim`` with a cart 20 % lighter than the model's).
    """

    def __init__(self, facts: ModelFacts, still_counts: int, window: float, holdoff: float,
                 period: float, still_timeout: float = 0.0,
                 still_timeout_x: float = 0.0) -> None:
        self.holdoff = holdoff

        def samples(timeout: float) -> int:
            return round(timeout / period) if timeout > 0 else 1 << 62

        #: both channels still for this many samples is a finding (0: never)
        self.still_limit = samples(still_timeout)
        #: ... or the cart's alone
        self.x_still_limit = samples(still_timeout_x)
        self.period = period
        n = round(window / period)
        self._theta = _StillRun(facts.theta_quantum, still_counts, n, period, facts.jitter)
        self._x = _StillRun(facts.x_quantum, still_counts, n, period, facts.jitter)
        self._t_prev = math.nan  # (the first observation skipped nothing)
        self._gap = 1.5 * period  # a longer step between observations skipped periods
        self._jitter = facts.jitter  # a later wake makes a sample irregular
        self._t_armed = math.nan

    def check(self, o: Observation) -> Finding | None:
        """Extend or restart each channel's run; trip when one cannot be still."""
        if self._t_armed != self._t_armed:  # NaN: the first cycle since reset()
            self._t_armed = o.t
        th, x = self._theta, self._x
        t = o.t
        irregular = o.overrun or t - self._t_prev > self._gap or o.late > self._jitter
        self._t_prev = t
        if not o.encoder_ok or irregular:  # the runs end; the next regular sample starts
            th.ref = x.ref = math.nan  # them (this one may be up to a period off its instant)
            return None
        m_th = th.margin(o.theta, o.theta_dot_model, o.theta_dot_bound, o.theta_accel,
                         o.theta_accel_tol)
        m_x = x.margin(o.x, o.x_dot_model, o.x_dot_bound, o.x_accel, o.x_accel_tol)
        limit = self.still_limit
        if (m_th <= 0.0 and m_x <= 0.0 and (th.n < limit or x.n < limit)
                and x.n < self.x_still_limit):
            return None
        if o.t - self._t_armed < self.holdoff:
            return None
        if m_x > 0.0:
            return Finding(Trip.MODEL_MISMATCH, x.explain("x", "m"))
        if m_th > 0.0:
            return Finding(Trip.MODEL_MISMATCH, th.explain("theta", "rad"))
        if th.n >= limit and x.n >= limit:
            return Finding(Trip.MODEL_MISMATCH,
                           f"theta and x both read still for {min(th.n, x.n) * self.period:.2f}"
                           f" s (theta {th.ref:.6g} rad, x {x.ref:.6g} m) while the pendulum is"
                           " balanced: a pendulum in closed loop is never that still")
        return Finding(Trip.MODEL_MISMATCH,
                       f"x reads still for {x.n * self.period:.2f} s ({x.ref:.6g} m) while the"
                       " pendulum is balanced: the cart must move to balance it")

    def reset(self) -> None:
        """A new enable: the hold-off starts again, and so do both runs."""
        self._t_armed = math.nan
        self._theta.ref = self._x.ref = math.nan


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
        if not o.encoder_ok:
            return None
        v, e, a, g = o.x_dot_model, o.x_dot_bound, o.x_accel, o.x_accel_tol
        if self.reach(abs(o.x), abs(v) + e, abs(a) + g) <= self.cart_soft_limit:
            return None
        up = self.reach(o.x, v + e, a + g)
        down = self.reach(-o.x, e - v, g - a)
        limit = self.cart_soft_limit
        if up <= limit and down <= limit:
            return None
        side, r, vt = ("+", up, v + e) if up > limit else ("-", down, e - v)
        return Finding(Trip.STOPPING_DISTANCE,
                       f"the cart at x = {o.x:.3f} m, {vt:.2f} m/s towards {side}x, would stop"
                       f" at |x| = {r:.3f} m > {limit} (quick stop {self.brake_decel:.3g}"
                       f" m/s² after {self.latency * 1e3:.3g} ms)")

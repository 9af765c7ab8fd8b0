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

and what the frames say against the nominal model, in :mod:`hil.model_monitors` (in the
list when the rig's resolutions and quick stop are known):
:class:`~hil.model_monitors.ModelConsistency` (MODEL_MISMATCH) and
:class:`~hil.model_monitors.StoppingDistance` (STOPPING_DISTANCE).

Monitors are pure logic: no bus, no clock (time is ``Observation.t``), no I/O. A monitor
keeps the values it needs, never the observation object.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from enum import Enum
from operator import itemgetter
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


def fields_of(*names: str) -> Callable[[Observation], tuple[Any, ...]]:
    """A getter of the named fields of an :class:`Observation`, in the order given, as one
    tuple: for a monitor that reads many of them each cycle (a NamedTuple's field read as
    an attribute is a generic attribute lookup in 3.11, ~0.1 k instructions; the getter
    reads them all in one C call).

    Raises:
        ValueError: for a name that is not an Observation field.
    """
    unknown = [n for n in names if n not in Observation._fields]
    if unknown:
        raise ValueError(f"fields_of: {unknown} are not Observation fields"
                         f" ({', '.join(Observation._fields)})")
    getter = itemgetter(*(Observation._fields.index(n) for n in names))
    if len(names) == 1:  # (itemgetter of one index returns the value, not a 1-tuple)
        return lambda o: (getter(o),)
    return getter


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

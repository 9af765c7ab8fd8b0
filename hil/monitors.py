"""The supervisor's safety monitors: each one observation in, a trip or None out.

A monitor is a small object with one method, :meth:`Monitor.check`, which the supervisor
calls **every cycle, in every state** (so that a monitor that counts, e.g. cycles without
a valid encoder frame, counts all of them), in list order. While the drive may be enabled
(ARMING, RUNNING) the first :class:`Finding` of the list trips ESTOP with its
:class:`Trip` and detail; in the other states findings are ignored (the drive is
disabled; the startup checks of CHECKING are the supervisor's own). ``reset()`` is
called when the drive is about to be enabled (entering ARMING).

Today's trips (DESIGN.md, "Safety"), in the order they are judged:

* :class:`StaleEncoder`: no valid encoder frame for more than ``stale_periods``;
* :class:`LinkErrors`: more than ``e2e_max_errors`` refused frames in ``e2e_window``
  cycles;
* :class:`DriveHealth`: a drive fault, a stale drive status, the drive leaving operation
  enabled once it had reported it;
* :class:`NonFiniteOutput`: the controller's output is not finite;
* :class:`MotionLimits`: |θ|, |x| or |ẋ| beyond its limit (judged on a valid sample);
* :class:`Overruns`: an overrun streak, or too many overruns in a window (those in the
  startup grace are forgiven).

Monitors are pure logic: no bus, no clock (time is ``Observation.t``), no I/O. A monitor
keeps the values it needs, never the observation object.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from enum import Enum
from typing import NamedTuple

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
        drive_braking: the drive reports it is braking the cart to rest on its own
            (quick stop active, SS1).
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
    drive_braking: bool = False


_new_tuple = tuple.__new__


def observation(*, t: float, encoder_ok: bool, encoder_status: int, theta: float, x: float,
                theta_dot: float, x_dot: float, link_errors: int, overrun: bool,
                drive_seen: bool, drive_enabled: bool, drive_fault: bool,
                estop_frame: int | None, output_finite: bool,
                drive_braking: bool) -> Observation:
    """An :class:`Observation` from keywords, for the loop's hot path: calling the class
    itself costs 3-6 times more (a NamedTuple's generated ``__new__``), and a positional
    call would leave the five adjacent bools unnamed. Equal to ``Observation(...)`` of the
    same keywords (tested)."""
    return _new_tuple(Observation, (t, encoder_ok, encoder_status, theta, x, theta_dot,
                                    x_dot, link_errors, overrun, drive_seen, drive_enabled,
                                    drive_fault, estop_frame, output_finite,
                                    drive_braking))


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
    with a valid sample (otherwise the values are the last good ones, already judged)."""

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
        if abs(o.x_dot) > self.cart_speed_limit:
            return Finding(Trip.CART_SPEED,
                           f"|x_dot| = {abs(o.x_dot):.3f} m/s > {self.cart_speed_limit}")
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

"""The quick stop (SS1) both virtual drives brake with: the rig protocol's
(``drive.py``) and the CiA 402 one (``cia402_drive.py``).

The brake reads only the drive's *own* motor encoder (``PlantPort.motor_position``, the
cart position quantised to ``[nodes] motor_counts_per_m``) at every period boundary and
differences the speed over the last period. The braking current asks for
``-quick_stop_gain · v`` within ``±quick_stop_current`` and moves towards it by at most
``quick_stop_ramp`` (A/s) per step. The cart is at rest when the mean speed over the last
one to two ``quick_stop_rest_time`` is at or below ``quick_stop_rest_speed`` (a mean, so
that a coarse encoder's one-period speed, a whole number of counts, cannot look like
rest); after ``quick_stop_timeout`` the brake gives up. Either way the drive then demands
0 A and disables (its own state machine's business, not the brake's).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from virtual_rig.nodes.base import TIME_EPS
from virtual_rig.profiles.schema import NodeParams


class QuickStopBrake:
    """The motor encoder's speed estimate and the braking steps of a quick stop.

    Args:
        params: the profile's ``[nodes]`` (the ``quick_stop_*`` parameters).
        motor_position: the drive's motor encoder, m (quantised).

    Attributes:
        speed: the drive's own cart speed estimate, m/s.
        start: rig time the present quick stop began, s (``-inf``: none yet).
        last_step: rig time of the last braking step, s.
    """

    def __init__(self, params: NodeParams, motor_position: Callable[[], float]) -> None:
        self.params = params
        self._motor_position = motor_position
        self._rest_time = params.quick_stop_rest_time
        self._pos = 0.0
        self._pos_t = -math.inf
        self.speed = 0.0
        self._speed_ok = False  # two readings taken: the speed means something
        # a reading kept every rest time, and the one before it: the rest test's mean
        # speed is taken from the older, between one and two rest times back
        self._mark_t = self._old_t = -math.inf
        self._mark_x = self._old_x = 0.0
        self.start = -math.inf
        self.last_step = -math.inf

    def forget(self) -> None:
        """A new enable: no reading of the motor encoder yet."""
        self._pos_t = self._mark_t = self._old_t = -math.inf
        self._speed_ok = False

    def read(self, t: float) -> None:
        """Read the motor encoder at rig time ``t`` (s); the speed over the time since the
        last reading."""
        dt = t - self._pos_t
        if dt > TIME_EPS:
            pos = self._motor_position()
            if dt < math.inf:
                self.speed = (pos - self._pos) / dt
                self._speed_ok = True
            self._pos, self._pos_t = pos, t
            if t - self._mark_t >= self._rest_time - TIME_EPS:
                self._old_t, self._old_x = self._mark_t, self._mark_x
                self._mark_t, self._mark_x = t, pos

    def at_rest(self) -> bool:
        """The mean speed over the last one to two ``quick_stop_rest_time`` is the rest
        speed or less."""
        span = self._pos_t - self._old_t
        return span < math.inf \
            and abs(self._pos - self._old_x) <= self.params.quick_stop_rest_speed * span

    def begin(self, t: float) -> None:
        """A quick stop begins at rig time ``t``; braking starts at the next step."""
        self.start = self.last_step = t

    def step(self, t: float, demand: float) -> tuple[float, str | None]:
        """One braking step at rig time ``t`` from the present ``demand`` (A).

        Returns:
            ``(new demand A, None)`` while braking, or ``(0.0, "rest")`` /
            ``(0.0, "timeout")`` when the quick stop is over.
        """
        p = self.params
        if self.at_rest():
            return 0.0, "rest"
        if t - self.start >= p.quick_stop_timeout - TIME_EPS:
            return 0.0, "timeout"
        limit = p.quick_stop_current
        target = -p.quick_stop_gain * self.speed if self._speed_ok else 0.0
        target = min(max(target, -limit), limit)
        ramp = p.quick_stop_ramp * (t - self.last_step)
        self.last_step = t
        return demand + min(max(target - demand, -ramp), ramp), None

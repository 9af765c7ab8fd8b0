"""The rig's two clocks behind one small contract, picked by name (``RIG_CLOCKS``).

What differs between them is only *when* things happen in rig time:

================================  ==========================  ===========================
                                  ``lockstep``                ``realtime``
================================  ==========================  ===========================
rig time                          t_k = k·period at SYNC k    monotonic wall time since
                                                              the rig's start
physics                           exactly one period per      integrated up to the wall
                                  SYNC frame on the bus       time of every event
a frame arriving in period k      is stamped t_k              is stamped on arrival
a command it carries acts at      t_k + command_delay (the    arrival
                                  period integrated in two
                                  pieces)
encoder sample                    t_k                         SYNC arrival
encoder reply                     at once                     reply_latency later
timers (status, watchdog, ...)    at period boundaries        when due
================================  ==========================  ===========================

In lockstep the SYNC frame is the simulation's time source: it advances the physics
even when a fault keeps it from the nodes (a dropped SYNC leaves the encoder silent,
not time frozen), and nothing else does, so a host that stops sending SYNC stops time.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar


class RigClock(ABC):
    """When rig time passes. The rig asks; the clock never calls into the rig.

    Args:
        period: control period, s.
    """

    name: ClassVar[str] = "clock"
    #: True when rig time follows the wall clock.
    realtime: ClassVar[bool] = False

    def __init__(self, period: float) -> None:
        self.period = period

    @abstractmethod
    def start(self, rig_time: float) -> None:
        """Begin (or resume) counting at rig time ``rig_time``, s."""

    @abstractmethod
    def now(self, rig_time: float) -> float:
        """Rig time now, s, given the rig's last event time ``rig_time``."""

    @abstractmethod
    def effect_delay(self, command_delay: float) -> float:
        """Delay from a frame's arrival to its command taking effect, s."""


class LockstepRigClock(RigClock):
    """Virtual time: advanced by SYNC frames only; ``now`` is the period's start."""

    name = "lockstep"
    realtime = False

    def start(self, rig_time: float) -> None:
        """Nothing to do: lockstep time is the SYNC count."""

    def now(self, rig_time: float) -> float:
        """The start of the present period, s."""
        return rig_time

    def effect_delay(self, command_delay: float) -> float:
        """The profile's modelled I/O delay."""
        return command_delay


class RealTimeRigClock(RigClock):
    """Wall time: ``time.perf_counter`` (monotonic) since :meth:`start`.

    Args:
        period: control period, s.
        now: monotonic time source, s (injectable for tests).
    """

    name = "realtime"
    realtime = True

    def __init__(self, period: float, now: Callable[[], float] = time.perf_counter) -> None:
        super().__init__(period)
        self._now = now
        self._t0 = 0.0

    def start(self, rig_time: float) -> None:
        """Let rig time continue from ``rig_time`` as wall time runs."""
        self._t0 = self._now() - rig_time

    def now(self, rig_time: float) -> float:
        """Wall time since the start, s (never before the last event)."""
        return max(self._now() - self._t0, rig_time)

    def effect_delay(self, command_delay: float) -> float:
        """Zero: real delays are real."""
        return 0.0


#: Clock name (``--clock``) → class.
RIG_CLOCKS: dict[str, type[RigClock]] = {
    LockstepRigClock.name: LockstepRigClock,
    RealTimeRigClock.name: RealTimeRigClock,
}


def make_rig_clock(name: str, period: float) -> RigClock:
    """Create the clock configured as ``name``.

    Raises:
        ValueError: if the name is unknown (the message lists the known ones).
    """
    cls = RIG_CLOCKS.get(name)
    if cls is None:
        raise ValueError(f"unknown rig clock {name!r}; expected one of {sorted(RIG_CLOCKS)}")
    return cls(period)

"""The loop's two clocks behind one small interface (DESIGN.md, "Time").

* :class:`RealTimeClock`: absolute deadlines ``t0 + k·period`` on a monotonic clock.
  It sleeps until shortly before the deadline, then spins the last stretch calling
  :func:`release_gil` on every turn: a zero-timeout ``select``, which lets the GIL go
  (for about a µs) so that another thread of the process is not starved while the loop
  waits, without asking the kernel to run something else. (``os.sched_yield()`` releases
  it too, but hands the CPU to any task queued on it, the log's writer process
  included; ``time.sleep(0)`` costs 25-80 µs a call on a VM.) A late cycle counts the
  periods it missed and skips ahead; it never bursts to catch up.
* :class:`LockstepClock`: nothing sleeps; tick k is at virtual time ``k·period``. The
  virtual rig advances its physics by exactly one period per SYNC, so runs are
  bit-for-bit repeatable and as fast as the CPU allows.

Chosen by configuration name (``CLOCKS``), never by code path.
"""

from __future__ import annotations

import select
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import NamedTuple

from controller.checks import finite_positive


def release_gil() -> None:
    """Let other threads of the process take the GIL for a moment, without yielding the
    CPU: a ``select`` on nothing with a zero timeout (one short system call, ~1 µs)."""
    select.select((), (), (), 0)


class Tick(NamedTuple):
    """One cycle's timing.

    Attributes:
        k: cycle index (0 at start; jumps by ``missed + 1`` after a late cycle).
        deadline: the cycle's scheduled start, s on the clock's time base.
        woke: when the wait returned, s on the same base.
        missed: whole periods skipped before this cycle because the previous one overran.
    """

    k: int
    deadline: float
    woke: float
    missed: int

    @property
    def jitter(self) -> float:
        """Wake lateness ``woke - deadline``, s (>= 0 for a real-time clock)."""
        return self.woke - self.deadline


#: Ticks are built with ``tuple.__new__`` in field order (k, deadline, woke, missed): a
#: NamedTuple's generated ``__new__`` costs ~1 µs on the CI machine, once a cycle.
_new_tick = tuple.__new__


class Clock(ABC):
    """A source of cycle deadlines at a fixed period (s)."""

    name: str = "clock"
    #: True when time passes by itself (real time), False in lockstep.
    realtime: bool = False

    def __init__(self, period: float) -> None:
        self.period = finite_positive(f"{type(self).__name__}.period", period, unit="s")
        self._k = -1
        self._t0 = 0.0

    @abstractmethod
    def now(self) -> float:
        """The current time on this clock's base, s."""

    def start(self) -> None:
        """Begin at tick 0 (the first ``wait`` returns at once)."""
        self._k = -1
        self._t0 = self.now()

    @abstractmethod
    def wait(self) -> Tick:
        """Block until the next deadline (real time) or return it at once (lockstep)."""

    def time_of(self, k: int) -> float:
        """Scheduled start of cycle k, s."""
        return self._t0 + k * self.period

    def overran(self, tick: Tick) -> bool:
        """Whether the cycle of ``tick`` overran, asked when all its work is done (the
        loop asks just before it waits for the next tick): it ended after the next
        deadline. Virtual time never runs late: False."""
        return False


class LockstepClock(Clock):
    """Virtual time: tick k is at ``k·period`` and ``wait`` never blocks."""

    name = "lockstep"
    realtime = False

    def now(self) -> float:
        """Virtual time of the current tick, s."""
        return max(self._k, 0) * self.period

    def start(self) -> None:
        """Begin at tick 0 at virtual time 0."""
        self._k = -1
        self._t0 = 0.0

    def wait(self) -> Tick:
        """The next tick, at once."""
        self._k += 1
        t = self._k * self.period
        return _new_tick(Tick, (self._k, t, t, 0))


class RealTimeClock(Clock):
    """Absolute deadlines on ``time.perf_counter`` (monotonic).

    Args:
        period: cycle period, s.
        spin: how long before each deadline to stop sleeping and spin, s, at most the
            period. The OS sleep overshoots by tens of µs (on a VM, whose idle vCPU the
            host deschedules, by up to milliseconds); the spin absorbs that. ``spin =
            period`` never sleeps: a busy wait, calling ``yield_`` on every turn.
        now: the monotonic time source (injectable for tests), s.
        sleep: the sleep function (injectable for tests).
        yield_: called on every spin turn (injectable for tests).
    """

    name = "realtime"
    realtime = True

    def __init__(
        self,
        period: float,
        spin: float = 400e-6,
        now: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        yield_: Callable[[], None] = release_gil,
    ) -> None:
        super().__init__(period)
        if not (0 <= spin <= period):
            raise ValueError(f"spin = {spin!r} s must be in [0, period = {period} s]")
        self.spin = spin
        self._now = now
        self._sleep = sleep
        self._yield = yield_

    def now(self) -> float:
        """Monotonic time, s."""
        return self._now()

    def overran(self, tick: Tick) -> bool:
        """The cycle of ``tick`` is past the next deadline now. (The periods skipped
        after it are the next tick's ``missed``: one overrun, however long.)"""
        return self._now() > tick.deadline + self.period

    def wait(self) -> Tick:
        """Sleep, then spin, until the next deadline; skip periods that are already past,
        before the wait or (the process descheduled meanwhile) after it."""
        now = self._now
        k = self._k + 1
        deadline = self._t0 + k * self.period
        t = now()
        missed = 0
        if t >= deadline + self.period:
            # Overran by one period or more: skip the deadlines that passed, never burst.
            missed = int((t - deadline) / self.period)
            k += missed
            deadline = self._t0 + k * self.period
        remaining = deadline - t
        if remaining > self.spin:
            self._sleep(remaining - self.spin)
        t = now()
        spin_turn = self._yield
        while t < deadline:
            spin_turn()  # releases the GIL: other threads may run during the spin
            t = now()
        if t >= deadline + self.period:
            # Descheduled in the sleep or the spin (a loaded machine) until deadlines passed:
            # skip them as after an overrun, so that the tick is never a period or more late.
            late = int((t - deadline) / self.period)
            missed += late
            k += late
            deadline = self._t0 + k * self.period
        self._k = k
        return _new_tick(Tick, (k, deadline, t, missed))


#: Clock name (``[run] clock``) → class.
CLOCKS: dict[str, type[Clock]] = {"lockstep": LockstepClock, "realtime": RealTimeClock}


def make_clock(name: str, period: float, *, spin: float | None = None) -> Clock:
    """The clock called ``name`` (a key of :data:`CLOCKS`) at ``period`` s.

    Args:
        name: ``lockstep`` or ``realtime``.
        period: the control period, s.
        spin: a real-time clock's spin before each deadline, s (default its own); a
            clock that never waits ignores it.

    Raises:
        ValueError: for an unknown name, listing the known ones, or a bad period or spin.
    """
    try:
        cls = CLOCKS[name]
    except KeyError:
        raise ValueError(f"clock {name!r}: choose one of {', '.join(CLOCKS)}") from None
    if cls.realtime and spin is not None:
        return cls(period, spin=spin)  # type: ignore[call-arg]
    return cls(period)

"""The writer process's CPU: never in the loop's way, and not starved by other work.

The writer runs under SCHED_IDLE (Linux): it gets only CPU time nothing else wants, so a
waking loop never waits for it; it is never SCHED_FIFO (a real-time loop thread's policy
would be inherited: :func:`leave_the_loop_alone` undoes it), and it runs off the loop's
CPUs if the loop is pinned (:func:`writer_cpus`).

On a machine whose other processes keep every core busy, a SCHED_IDLE writer gets no CPU
at all: a SIGKILL would then lose far more than the last flush window (or nothing of the
run would reach the file), and close() would wait minutes for the drain (a 2 s lockstep
``hil sim`` under two CPU hogs closed in 60 s; with the lift, in 2 s). So the loop's
process watches it (:class:`SchedulingWatch`): once records handed to it more than
``lift_after_s`` (0.1 s) ago are still not consumed and it is starved (runnable, getting
under half a CPU: not merely busy, as at its cold start), it is raised to SCHED_OTHER at
nice ``writer_nice`` (+5) for the rest of the run, and the run's statistics say so
(:attr:`RunStats.writer_priority <hil.runlog.stats.RunStats.writer_priority>`). The final
drain at close() is raised the same way, without a word. Leaving SCHED_IDLE needs root,
CAP_SYS_NICE or a high enough RLIMIT_NICE (``ulimit -e``); without them a warning says
the writer stays idle.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import time
from collections.abc import Iterable

_log = logging.getLogger(__name__)

#: How long a lagging writer's CPU and run-queue times are watched before it is judged
#: starved (see :meth:`SchedulingWatch.starved`), s.
STARVED_WINDOW_S = 0.05


def writer_cpus(requested: Iterable[int] | None) -> tuple[int, ...] | None:
    """The writer's CPUs: as requested, else those the calling thread is not pinned to
    (None: all of them, when it is not pinned or that cannot be known)."""
    if requested is not None:
        return tuple(sorted(set(requested)))
    try:
        mine = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        return None
    rest = set(range(os.cpu_count() or 1)) - mine
    return tuple(sorted(rest)) if rest else None


def leave_the_loop_alone(idle: bool, nice: int, cpus: tuple[int, ...] | None) -> None:
    """In the writer process: undo what it inherited from a real-time loop thread,
    SCHED_FIFO and CPU pinning (the writer must not compete with the loop at its priority
    or on its core), then take SCHED_IDLE (``idle``: a waking loop always preempts the
    writer at once) or lower the priority by ``nice``. ``cpus``: where it may run (None:
    all)."""
    with contextlib.suppress(OSError, AttributeError):
        if idle:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        elif os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError, AttributeError, ValueError):
        os.sched_setaffinity(0, set(cpus) if cpus is not None
                             else set(range(os.cpu_count() or 1)))
    if nice:
        with contextlib.suppress(OSError, AttributeError):
            os.nice(nice)


class SchedulingWatch:
    """Watches a SCHED_IDLE writer from the loop's process and raises it when it starves.

    The shipper calls :meth:`handed` after each hand-over and :meth:`check` at each
    wake-up, both only while :attr:`watching`.

    Args:
        pid: the writer process.
        name: the run's file name, for the warnings.
        idle: whether the writer runs under SCHED_IDLE.
        nice: the nice value added when it is raised.
        lift_after_s: how far behind (s) it may fall before it is raised; None: only for
            the final drain (:meth:`lift_for_close`).
        t_open: ``time.perf_counter()`` when the log opened (the warnings say when).
    """

    def __init__(self, pid: int, name: str, *, idle: bool, nice: int,
                 lift_after_s: float | None, t_open: float) -> None:
        self.pid = pid
        self.idle = idle
        self._name = name
        self._nice = nice
        self._lift_after_s = lift_after_s
        self._t_open = t_open
        #: whether the lag is watched (until the writer is raised, or could not be)
        self.watching = idle and lift_after_s is not None and hasattr(os, "SCHED_IDLE")
        #: what happened to the writer's policy during the run ("" nothing)
        self.priority = ""
        # (when, records handed over by then) marks not yet consumed, oldest first
        self._marks: collections.deque[tuple[float, int]] = collections.deque()
        self._sample: tuple[float, int] | None = None  # (when, CPU ns so far)
        self._starved_seen = False  # the verdict of the last complete window

    def handed(self, handed: int) -> None:
        """``handed`` records have been handed to the writer by now (a running total)."""
        marks = self._marks
        if not marks or marks[-1][1] < handed:
            marks.append((time.perf_counter(), handed))

    def check(self, consumed: int) -> None:
        """The writer has consumed ``consumed`` records: once those handed to it more than
        ``lift_after_s`` ago are still not consumed and it is starved (:meth:`starved`),
        raise it (:meth:`lift`)."""
        marks = self._marks
        while marks and marks[0][1] <= consumed:
            marks.popleft()
        if not marks:
            self._sample = None  # caught up: a later lag is judged afresh
            self._starved_seen = False
            return
        behind = time.perf_counter() - marks[0][0]
        limit: float = self._lift_after_s  # type: ignore[assignment]
        # the scheduler times are watched from half the limit on, so that the verdict is
        # there when the lag reaches it
        if behind > 0.5 * limit and self.starved() and behind > limit:
            marks.clear()
            self.lift(f"{behind * 1e3:.0f} ms behind", during_run=True)

    def sched_times(self) -> tuple[int, bool] | None:
        """The writer's CPU time so far, ns (``/proc/<pid>/schedstat``), and whether it is
        runnable now (state R in ``/proc/<pid>/stat``: running, or waiting for a CPU), or
        None where Linux's /proc cannot tell."""
        pid = self.pid
        try:
            with open(f"/proc/{pid}/schedstat", "rb") as f:
                ran = int(f.read().split()[0])
            with open(f"/proc/{pid}/stat", "rb") as f:
                state = f.read().rsplit(b")", 1)[1].split()[0]
            return ran, state == b"R"
        except (OSError, ValueError, IndexError):
            return None

    def starved(self) -> bool:
        """Whether the lagging writer is runnable but got less than half of a CPU over the
        last complete window of at least :data:`STARVED_WINDOW_S` (the first call starts
        one; until one is complete, False). A writer that is behind because it is busy
        (its cold start, a burst) runs instead, and one blocked on the disk is not
        runnable: raising either would not help. Where /proc cannot tell, the lag alone
        decides. (Its run-queue wait is no measure: Linux adds it up only when the task
        gets a CPU, which a starved one does not.)"""
        times = self.sched_times()
        if times is None:
            return True
        now = time.perf_counter()
        prev = self._sample
        if prev is None:
            self._sample = (now, times[0])
        elif now - prev[0] >= STARVED_WINDOW_S:
            self._sample = (now, times[0])
            self._starved_seen = times[1] and (times[0] - prev[1]) < 0.5e9 * (now - prev[0])
        return self._starved_seen

    def lift_for_close(self) -> None:
        """The loop is done: the final drain need not wait for idle CPU time (minutes
        under two CPU hogs). Not said in :attr:`priority`."""
        if self.idle and not self.priority:
            self.lift("closing", during_run=False)

    def lift(self, why: str, during_run: bool) -> None:
        """SCHED_IDLE → SCHED_OTHER at nice ``nice`` (Linux allows leaving SCHED_IDLE with
        CAP_SYS_NICE or a high enough RLIMIT_NICE, ``ulimit -e``). During the run it is
        said in the log and kept in :attr:`priority`; the watch ends either way."""
        self.watching = False
        pid = self.pid
        at = f"{time.perf_counter() - self._t_open:.1f} s"
        try:
            if os.sched_getscheduler(pid) != os.SCHED_IDLE:
                return
            os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError) as e:
            if during_run:
                self.priority = f"SCHED_IDLE; {why} at {at}, could not be raised ({e})"
                _log.warning("run log %s: the writer is %s and stays SCHED_IDLE (%s; raising "
                             "it needs CAP_SYS_NICE or RLIMIT_NICE): records may be dropped",
                             self._name, why, e)
            return
        nice = ""
        if self._nice > 0:
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, pid,
                               os.getpriority(os.PRIO_PROCESS, pid) + self._nice)
                nice = f" nice +{self._nice}"
        if during_run:
            self.priority = f"SCHED_IDLE, then SCHED_OTHER{nice} ({why} at {at})"
            # info, not a warning: nothing is lost (the writer catches up; a record that
            # is dropped all the same is counted in the summary, which says so)
            _log.info("run log %s: the writer was %s under SCHED_IDLE: raised to "
                      "SCHED_OTHER%s for the rest of the run", self._name, why, nice)

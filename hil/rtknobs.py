"""Optional real-time knobs for the loop, applied when permitted.

Each knob reports whether it took effect and why not, so the run log can say exactly
what the loop ran with. None of them is required: a desktop without privileges still
runs, just with more jitter.

Scope, on Linux: the scheduling policy (SCHED_FIFO), the CPU affinity and the timer
slack are per thread, and are applied to the *calling* thread only: the bridge calls
:func:`apply_knobs` on the thread that then runs the loop. Threads that already exist
keep theirs (e.g. the operator-key reader; the log writer is another process), and
threads the loop's thread starts afterwards inherit them. That is
deliberate: only the loop should run SCHED_FIFO on the pinned CPUs. The memory lock
is per process; the GIL switch interval and the garbage collector are per interpreter.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
import threading
from dataclasses import dataclass, field

_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30


@dataclass
class KnobReport:
    """What was asked and what took effect (``name -> "applied ..."`` or ``"not applied: why"``)."""

    results: dict[str, str] = field(default_factory=dict)
    _old_switch: float | None = None
    _old_sched: tuple[int, int] | None = None
    _libc: ctypes.CDLL | None = None
    _old_slack: int | None = None
    _gc_was_enabled: bool | None = None
    _libc_slack: ctypes.CDLL | None = None

    def restore(self) -> None:
        """Undo what was applied (the switch interval, the calling thread's policy and
        timer slack, the memory lock, the collector); call it on the thread that applied
        them. A pinned CPU affinity stays (the thread's loop is over)."""
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
        if self._old_sched is not None:
            policy, prio = self._old_sched
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, os.sched_param(prio))
            self._old_sched = None
        if self._libc is not None:
            self._libc.munlockall()
            self._libc = None
        if self._gc_was_enabled is not None:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
            self._gc_was_enabled = None
        if self._libc_slack is not None and self._old_slack is not None:
            self._libc_slack.prctl(_PR_SET_TIMERSLACK, self._old_slack, 0, 0, 0)
            self._libc_slack = None


def apply_knobs(
    sched_fifo_priority: int = 0,
    cpu_affinity: tuple[int, ...] = (),
    mlockall: bool = False,
    switch_interval: float | None = None,
    timer_slack_ns: int = 0,
    gc_freeze: bool = False,
) -> KnobReport:
    """Apply the requested knobs; never raises for a refused one. Call it on the loop's
    thread, and :meth:`KnobReport.restore` on the same thread.

    Args:
        sched_fifo_priority: SCHED_FIFO priority 1..99 for the calling thread, or 0 to
            leave the policy alone.
        cpu_affinity: CPUs to pin the calling thread to, or empty.
        mlockall: lock all current and future pages of the process.
        switch_interval: the GIL switch interval to use during the run, s, or None.
        timer_slack_ns: the calling thread's timer slack (``prctl(PR_SET_TIMERSLACK)``),
            ns, or 0.
        gc_freeze: collect, freeze the survivors and disable the cyclic collector until
            :meth:`KnobReport.restore`.
    """
    rep = KnobReport()
    me = threading.current_thread()
    thread = f"thread {me.name!r} (tid {threading.get_native_id()}) only"
    if gc_freeze:
        gc.collect()
        gc.freeze()
        rep._gc_was_enabled = gc.isenabled()
        gc.disable()
        rep.results["gc"] = f"frozen {gc.get_freeze_count()} objects; collector paused"
    if timer_slack_ns:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            old = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
            if libc.prctl(_PR_SET_TIMERSLACK, timer_slack_ns, 0, 0, 0) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            rep._old_slack = old
            rep._libc_slack = libc
            rep.results["timer_slack"] = (f"applied {timer_slack_ns} ns (was {old} ns)"
                                          f" to {thread}")
        except (OSError, AttributeError) as exc:
            rep.results["timer_slack"] = f"not applied: {exc}"
    if switch_interval is not None:
        rep._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(switch_interval)
        rep.results["switch_interval"] = f"applied {switch_interval * 1e3:g} ms"
    if sched_fifo_priority:
        try:
            rep._old_sched = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(sched_fifo_priority))
            rep.results["sched_fifo"] = f"applied priority {sched_fifo_priority} to {thread}"
        except (OSError, AttributeError) as exc:
            rep._old_sched = None
            rep.results["sched_fifo"] = f"not applied: {exc}"
    if cpu_affinity:
        try:
            os.sched_setaffinity(0, set(cpu_affinity))
            rep.results["cpu_affinity"] = f"applied CPUs {sorted(cpu_affinity)} to {thread}"
        except (OSError, AttributeError, ValueError) as exc:
            rep.results["cpu_affinity"] = f"not applied: {exc}"
    if mlockall:
        name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(name, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                rep.results["mlockall"] = f"not applied: {os.strerror(err)}"
            else:
                rep.results["mlockall"] = "applied (the whole process)"
                rep._libc = libc
        except (OSError, AttributeError) as exc:
            rep.results["mlockall"] = f"not applied: {exc}"
    return rep

"""Real-time knobs: each reports what took effect, none raises when refused."""

from __future__ import annotations

import os
import sys

from hil.rtknobs import apply_knobs


def test_switch_interval_is_applied_and_restored() -> None:
    before = sys.getswitchinterval()
    rep = apply_knobs(switch_interval=0.0007)
    try:
        assert abs(sys.getswitchinterval() - 0.0007) < 1e-9
        assert rep.results["switch_interval"].startswith("applied")
    finally:
        rep.restore()
    assert sys.getswitchinterval() == before


def test_refused_or_granted_knobs_report_and_never_raise() -> None:
    cpus = sorted(os.sched_getaffinity(0))
    rep = apply_knobs(sched_fifo_priority=10, cpu_affinity=(cpus[0],), mlockall=True)
    try:
        for knob in ("sched_fifo", "cpu_affinity", "mlockall"):
            assert rep.results[knob].startswith(("applied", "not applied: ")), rep.results
        if rep.results["cpu_affinity"].startswith("applied"):
            assert os.sched_getaffinity(0) == {cpus[0]}
    finally:
        rep.restore()
        os.sched_setaffinity(0, set(cpus))


def test_impossible_affinity_is_reported_not_raised() -> None:
    rep = apply_knobs(cpu_affinity=(10_000,))
    assert rep.results["cpu_affinity"].startswith("not applied: ")


def test_timer_slack_is_applied_and_restored() -> None:
    import ctypes

    libc = ctypes.CDLL(None)
    before = libc.prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK
    rep = apply_knobs(timer_slack_ns=1000)
    try:
        assert rep.results["timer_slack"].startswith(("applied", "not applied: "))
        if rep.results["timer_slack"].startswith("applied"):
            assert libc.prctl(30, 0, 0, 0, 0) == 1000
    finally:
        rep.restore()
    assert libc.prctl(30, 0, 0, 0, 0) == before


def test_gc_freeze_pauses_the_collector_and_restores_it() -> None:
    import gc

    assert gc.isenabled()
    rep = apply_knobs(gc_freeze=True)
    try:
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
        assert rep.results["gc"].startswith("frozen")
    finally:
        rep.restore()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_policy_and_affinity_apply_to_the_calling_thread_only() -> None:
    import threading

    cpus = sorted(os.sched_getaffinity(0))
    seen: dict[str, object] = {}

    def loop_thread() -> None:
        rep = apply_knobs(sched_fifo_priority=10, cpu_affinity=(cpus[-1],))
        try:
            seen.update(rep.results)
            seen["affinity"] = os.sched_getaffinity(0)
            seen["main_during"] = os.sched_getaffinity(threading.main_thread().native_id or 0)
        finally:
            rep.restore()
            os.sched_setaffinity(0, set(cpus))

    t = threading.Thread(target=loop_thread, name="loop")
    t.start()
    t.join()
    tid = f"thread 'loop' (tid {t.native_id}) only"
    if str(seen["cpu_affinity"]).startswith("applied"):
        assert seen["cpu_affinity"] == f"applied CPUs [{cpus[-1]}] to {tid}"
        assert seen["affinity"] == {cpus[-1]}
        assert seen["main_during"] == set(cpus)  # this thread was not pinned
    if str(seen["sched_fifo"]).startswith("applied"):
        assert seen["sched_fifo"] == f"applied priority 10 to {tid}"
    assert os.sched_getaffinity(0) == set(cpus) and os.sched_getscheduler(0) == os.SCHED_OTHER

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

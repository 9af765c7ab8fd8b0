"""A long run holds no more memory than a short one: the loop's process (bridge, drive
adapter, supervisor, in-process rig, bus) traced with ``tracemalloc`` after N and after
10·N cycles, in lockstep and in real time (on an injected clock), without a run log (the
log's bounds are tested with the run log, and measured by ``hil bench --only memory``).

The timing sample (:data:`hil.loop_stats.SAMPLE_CYCLES`) is made small here, so that
the runs go well past it in a few seconds; at its full size it would take 10·33 000
cycles to show the same. The cyclic garbage collector is off, as in a run
(``[realtime] gc_freeze``), so that garbage in reference cycles would count too.
"""

from __future__ import annotations

import gc
import itertools
import tracemalloc
from typing import Any

import can
import pytest
from fake_time import FakeTime

import hil.loop_stats
from hil import app
from hil.clock import RealTimeClock
from hil.config import load_config
from virtual_rig.rig import VirtualRig

pytestmark = pytest.mark.slow

_channels = itertools.count()
N = 300
#: what the traced memory may grow by between N and 10·N cycles, bytes: the per-cycle
#: lists before were ~5 × 32 B a cycle (9000 cycles: ~1.4 MB)
SLACK = 64 * 1024


def _bridge(clock: str) -> tuple[Any, list[Any]]:
    cfg = load_config("sim", {
        "run": {"clock": clock, "duration": 0.0},
        "bus": {"channel": f"test-memory-{next(_channels)}", "ignore_config": True},
        "log": {"enabled": False}})
    if clock == "lockstep":
        s = app.build(cfg)
        return s.bridge, [s.close]
    fake = FakeTime()
    rt = RealTimeClock(cfg.run.period, spin=cfg.realtime.spin, now=fake.now,
                       sleep=fake.sleep, yield_=fake.spin_turn)
    host = can.Bus(interface="virtual", channel=cfg.bus.channel, ignore_config=True)
    rig = VirtualRig(can.Bus(interface="virtual", channel=cfg.bus.channel,
                             ignore_config=True),
                     cfg.rig.profile, clock="lockstep", period=cfg.run.period,
                     initial=(0.05, 0.0, 0.0, 0.0), own_bus=True, hold=True)
    return app.make_bridge(cfg, host, rt, peer=rig), [rig.close, host.shutdown]


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_the_loop_holds_as_much_after_10_n_cycles_as_after_n(
        clock: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(hil.loop_stats, "SAMPLE_CYCLES", 256, raising=False)
    bridge, closers = _bridge(clock)
    traced: dict[int, int] = {}
    sizes: dict[int, int] = {}

    def status(_: dict[str, Any]) -> None:
        n = len(traced) + 1
        traced[n * N] = tracemalloc.get_traced_memory()[0]
        timings = getattr(bridge, "timings", None)
        sizes[n * N] = timings.footprint() if timings is not None else -1
        if n * N >= 10 * N:
            bridge.stop_event.set()

    # as a run does (``[realtime] gc_freeze``, the default): the cyclic collector off, so
    # that cyclic garbage made every cycle would pile up here too
    gc.collect()
    gc.freeze()
    gc.disable()
    tracemalloc.start()
    try:
        stats = bridge.run(duration=0.0, on_status=status, status_every=N)
    finally:
        tracemalloc.stop()
        gc.enable()
        gc.unfreeze()
        for close in closers:
            close()
    assert stats.cycles == 10 * N
    growth = traced[10 * N] - traced[N]
    assert growth < SLACK, f"{growth} B more after {10 * N} cycles than after {N}"
    assert sizes[N] == sizes[10 * N] > 0

"""``--duration`` is seconds of the run's clock: in lockstep simulated seconds (cycles ·
period), in real time the clock's time since the start, however many cycles ran in it.

The real-time runs here use a :class:`~hil.clock.RealTimeClock` on an injected time
source and an in-process lockstep rig, so that they are deterministic on any machine:
the clock's time passes only when the loop sleeps or spins, and when the slow rig works.
"""

from __future__ import annotations

import itertools
from typing import Any

import can
import pytest
from fake_time import FakeTime

from controller.model_observer import ModelObserver
from drivers.protocol import DriveState
from hil import app
from hil.clock import RealTimeClock
from hil.config import Config, load_config
from virtual_rig.rig import VirtualRig

_channels = itertools.count()


class SlowRig:
    """The in-process rig, each of whose ``service`` calls takes ``cost`` s of the clock
    (the loop calls it twice a cycle in real time: after SYNC and after the command)."""

    def __init__(self, rig: VirtualRig, time: FakeTime, cost: float) -> None:
        self.rig, self.time, self.cost = rig, time, cost

    def service(self) -> object:
        self.time.t += self.cost
        return self.rig.service()


def _config() -> Config:
    return load_config("sim", {
        "run": {"clock": "realtime", "duration": 0.0},
        "bus": {"channel": f"test-duration-{next(_channels)}", "ignore_config": True},
        "log": {"enabled": False}})


def _host_and_rig(cfg: Any) -> tuple[can.BusABC, VirtualRig]:
    """The host's bus and a lockstep rig on the run's channel, the pole at 0.1 rad."""
    host = can.Bus(interface="virtual", channel=cfg.bus.channel, ignore_config=True)
    rig = VirtualRig(can.Bus(interface="virtual", channel=cfg.bus.channel,
                             ignore_config=True),
                     cfg.rig.profile, clock="lockstep", period=cfg.run.period,
                     initial=(0.1, 0.0, 0.0, 0.0), own_bus=True)
    return host, rig


def _real_time_run(duration: float, cost: float) -> tuple[Any, float, VirtualRig]:
    """A real-time run of ``duration`` s on the fake clock, the rig's service taking
    ``cost`` s; returns the statistics, the clock's time since the start when the loop
    had stopped, and the rig."""
    cfg = _config()
    fake = FakeTime()
    clock = RealTimeClock(cfg.run.period, spin=cfg.realtime.spin, now=fake.now,
                          sleep=fake.sleep, yield_=fake.spin_turn)
    host, rig = _host_and_rig(cfg)
    try:
        bridge = app.make_bridge(cfg, host, clock, peer=SlowRig(rig, fake, cost))
        stats = bridge.run(duration=duration)
        return stats, fake.t - bridge.t0, rig
    finally:
        rig.close()
        host.shutdown()


def test_a_real_time_run_that_misses_cycles_ends_at_its_duration_of_wall_time() -> None:
    period = 1e-3
    # every cycle takes 2.6 periods: it overruns, and the clock skips what passed
    stats, elapsed, rig = _real_time_run(0.2, cost=1.3 * period)
    assert elapsed >= 0.2  # the clock's time reached the duration ...
    assert elapsed < 0.2 + 4 * period  # ... and the run stopped then, not 200 cycles later
    assert stats.cycles < 100  # ~77 cycles ran in it (200 did, before: ~0.52 s)
    # the counts are honest: every period of the 0.2 s was run or counted as missed
    assert stats.cycles + stats.missed_cycles == 200
    assert stats.overruns >= stats.cycles - 1 and stats.missed_cycles > 100
    # and it ended safe: the drive disabled
    assert rig.drive.state is not DriveState.OPERATION_ENABLED


def test_a_real_time_run_that_keeps_up_runs_every_period_of_its_duration() -> None:
    stats, elapsed, _ = _real_time_run(0.2, cost=0.0)
    assert stats.cycles == 200 and stats.missed_cycles == 0 and stats.overruns == 0
    # cycle 199 began at 0.199 s; the run ended at the next deadline, 0.2 s
    assert elapsed == pytest.approx(0.2, abs=1e-5)


def test_a_lockstep_run_lasts_its_duration_of_simulated_time() -> None:
    cfg = load_config("sim", {
        "run": {"clock": "lockstep", "duration": 0.25},
        "bus": {"channel": f"test-duration-{next(_channels)}", "ignore_config": True},
        "log": {"enabled": False}})
    stats = app.run(app.build(cfg))
    assert stats.cycles == 250 and stats.missed_cycles == 0


def test_a_late_wake_reaches_the_monitors_and_the_observer_predicts_over_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # every 10th cycle's spin is descheduled for 0.6 ms (no period skipped): the loop must
    # tell the supervisor how late it woke (model consistency starts no run at such a
    # sample) and predict the model observer over it instead of correcting with it
    cfg = _config()
    fake = FakeTime()
    period = cfg.run.period
    waits = 0

    def spin_turn() -> None:  # the last turn before every 10th deadline loses the CPU
        fake.spin_turn()
        to_deadline = clock.time_of(clock._k + 1) - fake.t
        if waits % 10 == 5 and 0 < to_deadline <= 1e-6:
            fake.t += 0.6e-3

    clock = RealTimeClock(period, spin=cfg.realtime.spin, now=fake.now,
                          sleep=fake.sleep, yield_=spin_turn)
    wait = clock.wait

    def counted_wait() -> Any:
        nonlocal waits
        waits += 1
        return wait()

    clock.wait = counted_wait  # type: ignore[method-assign]
    host, rig = _host_and_rig(cfg)
    try:
        bridge = app.make_bridge(cfg, host, clock, peer=rig)
        seen: list[float] = []
        step, advance = bridge.sup.step, ModelObserver.advance
        advanced: list[float] = []

        def record(o: Any) -> Any:
            seen.append(o.late)
            return step(o)

        def record_advance(mo: ModelObserver, periods: int, *a: Any) -> None:
            advanced.append(a[-1])
            advance(mo, periods, *a)

        bridge.sup.step = record  # type: ignore[method-assign]
        monkeypatch.setattr(ModelObserver, "advance", record_advance)
        bridge.run(duration=0.1)
    finally:
        rig.close()
        host.shutdown()
    jitter = cfg.supervisor.model_jitter
    late = [x for x in seen if x > jitter]
    assert len(late) == 10 and all(0.599e-3 < x < 0.601e-3 for x in late), seen
    assert advanced == [period] * 10  # each late sample predicted over (as after a gap)
    assert all(x < 2e-6 for x in seen if x <= jitter)

"""The bridge over python-can's virtual bus, in lockstep (HIL tests: everything goes
through the bus, the in-process rig is stepped inline)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from controller.model import CartPoleParams
from controller.observer import TanhGains
from controller.registry import make_controller
from controller.scenarios import SCENARIO_1
from controller.simulate import simulate
from drivers.calibration import amps_to_mA
from hil import app
from hil.config import Config, load_config

_channels = itertools.count()


def config(profile: str, **sections: dict[str, Any]) -> Config:
    """A shipped profile in lockstep on a private virtual channel, without a run log."""
    o: dict[str, dict[str, Any]] = {
        "run": {"clock": "lockstep"},
        "bus": {"channel": f"test-bridge-{next(_channels)}", "ignore_config": True},
        "log": {"enabled": False},
    }
    for k, v in sections.items():
        o.setdefault(k, {}).update(v)
    return load_config(profile, o)


def test_same_code_same_result_as_the_offline_sampled_simulation() -> None:
    """Bridge + virtual rig (paper profile, ideal actuator) against controller.simulate in
    sampled mode. The two paths share the controller object's code and nothing else: the
    rig's plant is its own mass-matrix model, every sample crosses the CAN bus as counts,
    every command as mA. The offline run gets the same sensor and actuator resolution
    (the drivers' calibration), so what differs is only the plant's arithmetic."""
    duration = 3.0
    cfg = config("sim", run={"duration": 0.0})
    s = app.build(cfg)
    assert s.rig is not None
    truth = s.rig.record_truth()
    s.bridge.run(duration=duration + 1.0)  # checks, capture and arming come first
    s.close()
    t_r = s.rig.released_at
    assert t_r is not None and s.bridge.sup.trip is None
    states = [st for st in truth.states if st.t >= t_r - 1e-9]
    n = round(duration / cfg.run.period)
    states = states[: n + 1]
    assert len(states) == n + 1

    cal = cfg.calibration
    assert cal is not None
    dc = cal.drive

    def sensor(th: float, x: float) -> tuple[float, float]:
        return cal.angle.to_rad(cal.angle.to_counts(th)), cal.cart.to_m(cal.cart.to_counts(x))

    def actuator(u: float) -> float:
        return dc.force_for_current(amps_to_mA(dc.current_for_force(u))[0] / 1000.0)

    ctrl = make_controller("doshftsm", CartPoleParams.paper(), cfg.run.period, "td",
                           td_gains=TanhGains(R=cfg.controller.td_R) if cfg.controller.td_R
                           else None)
    scen = replace(SCENARIO_1, x0=(math.radians(cfg.rig.theta0_deg), 0.0, 0.0, 0.0))
    off = simulate(ctrl, scen, mode="sampled", dt=cfg.run.period / 2,
                   control_period=cfg.run.period, duration=duration, sensor=sensor,
                   actuator=actuator)
    x1_off, x3_off = off.x[::2, 0], off.x[::2, 2]
    x1_hil = np.array([st.theta for st in states])
    x3_hil = np.array([st.x for st in states])
    assert len(x1_off) == len(x1_hil)
    # the run is a real closed loop, not a resting pendulum
    assert np.ptp(x1_hil) > 0.5 and np.ptp(x3_hil) > 0.5
    np.testing.assert_allclose(x1_hil, x1_off, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x3_hil, x3_off, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_realistic_rig_stays_balanced_for_30_s() -> None:
    """rig-sim: quantised encoders, current loop with limits, friction, end stops; rates
    from the TDs; 5° start under the paper's scenario 1 disturbances."""
    cfg = config("rig-sim", run={"duration": 0.0})
    assert cfg.rig.theta0_deg == 5.0 and cfg.rig.scenario == 1
    assert cfg.controller.velocity == "td"
    s = app.build(cfg)
    assert s.rig is not None
    truth = s.rig.record_truth()
    s.bridge.run(duration=31.5)
    s.close()
    t_r = s.rig.released_at
    assert t_r is not None
    assert s.bridge.sup.trip is None, s.bridge.sup.trip_detail
    running = [st for st in truth.states if st.t >= t_r]
    assert running[-1].t - t_r >= 30.0
    soft = cfg.supervisor.cart_soft_limit
    assert max(abs(st.x) for st in running) < soft
    assert max(abs(st.theta) for st in running) < cfg.supervisor.theta_balance
    limit = cfg.supervisor.current_limit
    assert max(abs(st.current) for st in running) <= limit + 1e-9
    # balanced at the end, not merely not yet fallen
    tail = [st for st in running if st.t > running[-1].t - 5.0]
    assert max(abs(st.theta) for st in tail) < math.radians(2.0)


def test_lockstep_runs_are_bit_identical() -> None:
    def run_once() -> list[tuple[float, ...]]:
        cfg = config("rig-sim", run={"duration": 0.0})
        s = app.build(cfg)
        assert s.rig is not None
        truth = s.rig.record_truth()
        s.bridge.run(duration=2.0)
        s.close()
        return [(st.theta, st.omega, st.x, st.v, st.current) for st in truth.states]

    assert run_once() == run_once()


@pytest.mark.parametrize("name", ["hsm", "hftsm", "lqr"])
def test_every_controller_runs_on_the_bridge(name: str) -> None:
    cfg = config("sim", controller={"name": name})
    s = app.build(cfg)
    stats = s.bridge.run(duration=3.0)
    s.close()
    assert stats.final_state == "STOPPED", stats.trip_detail
    assert s.rig is not None and abs(s.rig.truth().theta) < 0.2


@pytest.mark.parametrize("bitrate", [0, 500_000])
def test_the_bus_load_is_the_dbc_schedule_at_the_bus_bitrate(bitrate: int) -> None:
    """Counted frame by frame (worst-case stuffing): SYNC, ENCODER and CURRENT_CMD every
    period, DRIVE_STATUS every 10th; the DBC's 34.55 % at 1 Mbit/s (also when no bitrate
    is set: the DBC's), twice that at 500 kbit/s."""
    s = app.build(config("sim", bus={"bitrate": bitrate}))
    st = s.bridge.run(duration=1.0)
    s.close()
    assert st.bus_bitrate == (bitrate or 1_000_000)
    expected = 0.3455 * 1_000_000 / st.bus_bitrate
    assert st.bus_load == pytest.approx(expected, rel=0.01)

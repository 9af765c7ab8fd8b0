"""Lockstep: one period per SYNC, the command delay, the service() seam, determinism."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import can
import pytest

from drivers.codec import decode_encoder
from drivers.frames import FrameTransmitter
from drivers.protocol import ENCODER_ID, SYNC_ID
from virtual_rig.faults import FaultSchedule
from virtual_rig.plant import CartPolePlant
from virtual_rig.probe import LockstepSession
from virtual_rig.profiles import load_profile
from virtual_rig.rig import VirtualRig

T = 1e-3


def _commands(k: int) -> tuple[int, bool, bool]:
    """(mA, enable, switch_on): shutdown, switch on at cycle 2, enabled from cycle 3."""
    enable = k >= 3
    return ((round(900 * math.sin(0.013 * k) + 300 * math.cos(0.05 * k)) if enable else 0),
            enable, k >= 2)


def _run(seed: int, cycles: int = 400) -> tuple[list[tuple[float, ...]], list[tuple[int, bytes]]]:
    base = load_profile("rig")
    noisy = replace(
        base,
        sensors=replace(base.sensors, angle_noise_std_counts=1.5, position_noise_std_counts=4.0),
    )
    schedule = FaultSchedule.from_entries(
        [
            {"fault": "drop", "message": "ENCODER", "probability": 0.1, "burst": 2},
            {"fault": "bit_flip", "message": "DRIVE_STATUS", "probability": 0.3},
            {"fault": "delay", "message": "CURRENT_CMD", "start_cycle": 150, "duration": 5},
            {"fault": "babble", "start_cycle": 200, "duration": 10},
        ],
        seed=seed,
    )
    with LockstepSession(noisy, faults=schedule, seed=seed, initial=(0.2, 0.0, 0.0, 0.0)) as s:
        s.probe.received = []
        truth = s.rig.record_truth()
        for k in range(cycles):
            current, enable, switch_on = _commands(k)
            s.cycle(current, enable=enable, switch_on=switch_on)
        frames = [(msg.arbitration_id, bytes(msg.data)) for _, msg in s.probe.received]
        return [tuple(state) for state in truth.states], frames


def test_lockstep_runs_are_bit_identical() -> None:
    states_a, frames_a = _run(seed=9)
    states_b, frames_b = _run(seed=9)
    assert states_a == states_b  # exact float equality, every period
    assert frames_a == frames_b  # the same bytes on the wire, in the same order
    _, frames_c = _run(seed=10)
    assert frames_c != frames_a  # the seed does matter (noise, fault draws)
    assert len(states_a) == 400


def test_the_physics_advances_one_period_per_sync_and_only_then() -> None:
    with LockstepSession("rig", initial=(0.3, 0.0, 0.0, 0.0)) as s:
        s.cycle()
        t0 = s.rig.truth()
        for _ in range(20):  # commands, e-stops, garbage: no SYNC, no time
            s.probe.command()
            s.host_bus.send(can.Message(arbitration_id=0x123, data=b"x", is_extended_id=False))
        s.rig.service()
        assert s.rig.truth() == t0 and s.rig.cycle == 0
        for _ in range(49):
            s.cycle()
        assert s.rig.cycle == 49
        assert s.rig.truth().t == pytest.approx(49 * T, abs=1e-15)
        assert s.rig.health.unknown_id == 20


#: frames with SYNC's identifier that are no SYNC: (kind, can.Message keywords besides
#: an 11-bit id 0x080)
_NOT_SYNC: list[tuple[str, dict[str, Any]]] = [
    ("bad_frame_type", {"is_extended_id": True, "data": b"\x05"}),  # 29-bit, id 0x080
    ("bad_frame_type", {"is_remote_frame": True, "dlc": 1, "data": b""}),
    ("bad_frame_type", {"is_error_frame": True, "data": b"\x05"}),
    ("bad_frame_type", {"is_fd": True, "data": b"\x05"}),
    ("wrong_dlc", {"data": b""}),
    ("wrong_dlc", {"data": b"\x05\x00"}),
]


def _forge(bus: can.BusABC) -> None:
    for _, fields in _NOT_SYNC:
        bus.send(can.Message(arbitration_id=SYNC_ID, **{"is_extended_id": False, **fields}))


def _lockstep_trace(forge: bool) -> tuple[LockstepSession, list[tuple[float, ...]],
                                          list[tuple[int, bytes]]]:
    with LockstepSession("rig", initial=(0.3, 0.0, 0.0, 0.0)) as s:
        s.probe.received = []
        truth = s.rig.record_truth()
        for k in range(60):
            if forge and k % 10 == 5:  # between the command of k-1 and SYNC(k)
                _forge(s.host_bus)
                s.rig.service()
            current, enable, switch_on = _commands(k)
            s.cycle(current, enable=enable, switch_on=switch_on)
        frames = [(m.arbitration_id, bytes(m.data)) for _, m in s.probe.received]
        return s, [tuple(st) for st in truth.states], frames


def test_only_a_valid_sync_advances_lockstep_time() -> None:
    clean, clean_truth, clean_frames = _lockstep_trace(forge=False)
    forged, forged_truth, forged_frames = _lockstep_trace(forge=True)
    # 6 × 6 frames with SYNC's id that are no SYNC: no period, no sample, no answer
    assert forged.rig.cycle == clean.rig.cycle == 59
    assert forged.rig.time == clean.rig.time
    assert forged_truth == clean_truth  # bit for bit
    assert forged_frames == clean_frames
    assert forged.rig.encoder.samples == 60
    # each counted as a bad frame where the rig judged it, none as a good SYNC
    h = forged.rig.health
    assert h.bad_frame_type == 6 * sum(kind == "bad_frame_type" for kind, _ in _NOT_SYNC)
    assert h.stream("SYNC").wrong_dlc == 6 * sum(kind == "wrong_dlc" for kind, _ in _NOT_SYNC)
    assert forged.rig.encoder.health.stream("SYNC").good == 60


def test_only_a_valid_sync_starts_a_real_time_period() -> None:
    channel = f"test_rig_lockstep-rt-sync-{id(object())}"
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    rig = VirtualRig(can.Bus(interface="virtual", channel=channel, ignore_config=True), "rig",
                     clock="realtime", own_bus=True)
    tx = FrameTransmitter()
    try:
        for k in range(3):
            _forge(host)
            host.send(tx.sync(k))
            rig.service()
        assert rig.cycle == 2  # three SYNCs, 18 forged frames between them
        assert rig.encoder.samples == 3
    finally:
        rig.close()
        host.shutdown()


@pytest.mark.parametrize("profile_name", ["rig", "paper"])
def test_a_command_acts_from_t_k_plus_the_command_delay(profile_name: str) -> None:
    profile = load_profile(profile_name)
    delay = profile.nodes.command_delay
    assert delay == (5e-4 if profile_name == "rig" else 0.0)
    reference = CartPolePlant(profile)
    reference.reset(theta=0.1)
    current_mA = 1500 if profile_name == "rig" else 800
    with LockstepSession(profile, initial=(0.1, 0.0, 0.0, 0.0)) as s:
        s.cycle()  # cycle 0: shutdown
        reference.step(T, 0.0)
        s.cycle(switch_on=True)  # cycle 1: switched on
        reference.step(T, 0.0)
        s.cycle(enable=True)  # cycle 2: enabled, 0 A
        reference.step(T, 0.0)
        s.cycle(current_mA, enable=True)  # cycle 3: the command arrives after SYNC(3)
        s.cycle(command=False)  # SYNC(4) integrates period 3
        i = current_mA / 1000
        if delay:
            reference.step(delay, 0.0)  # the old command holds until t_3 + delay
            reference.step(T - delay, i)
        else:
            reference.step(T, i)
        got, want = s.rig.truth(), reference.state()
    for name in ("theta", "omega", "x", "v", "current"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=1e-12, abs=1e-15)
    assert got.t == pytest.approx(4 * T)


def test_the_sample_is_the_state_at_the_sync_instant() -> None:
    with LockstepSession("rig", initial=(0.7, 0.0, 0.0, 0.0)) as s:
        truth = s.rig.record_truth()
        cal = s.rig.encoder
        for _ in range(50):
            frame = s.cycle()
            assert frame is not None
            state = truth.states[-1]
            assert (frame.angle_counts, frame.cart_counts) == (
                cal.angle_cal.to_counts(state.theta),
                cal.cart_cal.to_counts(state.x),
            )


def test_after_service_the_answer_is_already_in_the_host_queue() -> None:
    channel = "test_rig_lockstep-seam"
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    rig = VirtualRig(
        can.Bus(interface="virtual", channel=channel, ignore_config=True), "paper", own_bus=True
    )
    tx = FrameTransmitter()
    try:
        for k in range(5):
            host.send(tx.sync(k))
            assert rig.service() == 1
            answers = []
            msg = host.recv(0)  # no timeout needed: the rig answered inline
            while msg is not None:
                answers.append(msg)
                msg = host.recv(0)
            encoders = [m for m in answers if m.arbitration_id == ENCODER_ID]
            assert len(encoders) == 1
            frame = decode_encoder(encoders[0].data)
            assert frame is not None and frame.cycle == k
        assert rig.service() == 0  # nothing waiting: returns at once
    finally:
        host.shutdown()
        rig.close()


def test_service_after_sync_only_gives_the_same_run() -> None:
    def run(each_send: bool) -> list[tuple[float, ...]]:
        with LockstepSession("rig", initial=(0.2, 0.0, 0.0, 0.0)) as s:
            truth = s.rig.record_truth()
            for k in range(200):
                current, enable, switch_on = _commands(k)
                s.probe.sync()
                s.rig.service()
                s.probe.drain()
                s.probe.command(current, enable=enable, switch_on=switch_on)
                if each_send:
                    s.rig.service()
            s.probe.sync()
            s.rig.service()
            return [tuple(st) for st in truth.states]

    assert run(True) == run(False)


def test_truth_subscription_and_unsubscribe() -> None:
    with LockstepSession("paper", initial=(0.05, 0.0, 0.0, 0.0)) as s:
        seen: list[int] = []
        unsubscribe = s.rig.subscribe(lambda k, st: seen.append(k))
        s.run(5)
        assert s.rig.truth() == s.rig.plant.state()
        unsubscribe()
        unsubscribe()  # twice is harmless
        s.run(5)
        assert seen == [0, 1, 2, 3, 4]


def test_truth_carries_the_true_disturbance() -> None:
    from virtual_rig.disturbance import PaperScenario

    scenario = PaperScenario.scenario_1()
    with LockstepSession("paper", initial=(0.05, 0.0, 0.0, 0.0), scenario=scenario) as s:
        truth = s.rig.record_truth()
        s.run(300)
    # Scenario 1: n1 = 0.0873 sin t + 0.1 sin θ (the paper's form), checked at t = 0.299.
    last = truth.states[-1]
    assert last.n1 == pytest.approx(0.0873 * math.sin(last.t) + 0.1 * math.sin(last.theta))


def test_a_command_delay_of_a_whole_period_is_refused() -> None:
    base = load_profile("rig")
    with pytest.raises(ValueError, match=r"command_delay = 0.002 s must be shorter"):
        VirtualRig(
            can.Bus(interface="virtual", channel="test_rig_lockstep-delay", ignore_config=True),
            replace(base, nodes=replace(base.nodes, command_delay=0.002)),
            own_bus=True,
            period=0.001,
        )

"""The drive node over a virtual bus in lockstep: the DBC's state machine, the watchdog,
e-stops, overcurrent, E2E and end-stop faults, and the DRIVE_STATUS schedule. The host
side is a HostProbe: frames are judged by the drivers' FrameReceiver, as the host does."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import pytest

from drivers.codec import EstopFrame
from drivers.protocol import DriveFault, DriveState, EstopReason
from virtual_rig.faults import FaultSchedule
from virtual_rig.probe import LockstepSession
from virtual_rig.profiles import load_profile

S = DriveState


@pytest.fixture
def session() -> Iterator[LockstepSession]:
    with LockstepSession("rig") as s:
        yield s


def _state(session: LockstepSession) -> DriveState:
    status = session.probe.status
    assert status is not None, "no DRIVE_STATUS received yet"
    assert DriveState(status.state) == session.rig.drive.state  # the report tells the truth
    return DriveState(status.state)


def _enable(session: LockstepSession) -> None:
    session.enable()  # shutdown, switch on, enable operation
    assert _state(session) == S.OPERATION_ENABLED


# the commands by their (SWITCH_ON, ENABLE) bits (HostProbe: switch_on follows enable)
SHUTDOWN: dict[str, bool] = {}
SWITCH_ON = {"switch_on": True}
ENABLE = {"enable": True}
REST: dict[str, bool] = {"quick_stop": True}  # quick stop for two rest times (a marker)


def test_state_machine_follows_the_dbc(session: LockstepSession) -> None:
    steps: list[tuple[dict[str, bool], DriveState]] = [
        (ENABLE, S.SWITCH_ON_DISABLED),  # never enable without the whole sequence
        (SWITCH_ON, S.SWITCH_ON_DISABLED),
        (SHUTDOWN, S.READY_TO_SWITCH_ON),
        (ENABLE, S.READY_TO_SWITCH_ON),  # enable operation is not a step from READY
        ({"quick_stop": True}, S.SWITCH_ON_DISABLED),  # CiA 402 transition 7
        (SHUTDOWN, S.READY_TO_SWITCH_ON),
        (SWITCH_ON, S.SWITCHED_ON),  # reported now
        (SWITCH_ON, S.SWITCHED_ON),  # a re-sent step changes nothing
        ({"quick_stop": True, "switch_on": True}, S.SWITCH_ON_DISABLED),  # transition 10
        (SHUTDOWN, S.READY_TO_SWITCH_ON),
        (SWITCH_ON, S.SWITCHED_ON),
        (SHUTDOWN, S.SWITCH_ON_DISABLED),  # a disable from SWITCHED_ON
        (SHUTDOWN, S.READY_TO_SWITCH_ON),
        (SWITCH_ON, S.SWITCHED_ON),
        (ENABLE, S.OPERATION_ENABLED),
        ({"enable": True, "quick_stop": True}, S.QUICK_STOP_ACTIVE),  # quick stop wins
        ({"enable": True, "quick_stop": True}, S.QUICK_STOP_ACTIVE),
        # the cart is at rest: within two rest times the drive ends its quick stop itself
        (REST, S.SWITCH_ON_DISABLED),
        (ENABLE, S.SWITCH_ON_DISABLED),
        (SHUTDOWN, S.READY_TO_SWITCH_ON),
        (SWITCH_ON, S.SWITCHED_ON),
        (ENABLE, S.OPERATION_ENABLED),
        (SHUTDOWN, S.SWITCH_ON_DISABLED),  # a disable ends switch-on disabled, not ready
        (SHUTDOWN, S.READY_TO_SWITCH_ON),
        (SWITCH_ON, S.SWITCHED_ON),
        (ENABLE, S.OPERATION_ENABLED),
        ({"switch_on": True, "enable": False}, S.SWITCH_ON_DISABLED),  # ENABLE=0 too
        ({"fault_reset": True, "enable": True}, S.SWITCH_ON_DISABLED),  # no reset outside FAULT
    ]
    session.cycle(command=False)
    assert _state(session) == S.SWITCH_ON_DISABLED
    rest_periods = round(2 * session.rig.profile.nodes.quick_stop_rest_time / 1e-3)
    for flags, expected in steps:
        for _ in range(rest_periods if flags is REST else 1):
            session.cycle(**({"enable": True, "quick_stop": True} if flags is REST else flags))
        assert _state(session) == expected, flags
    assert session.probe.health.rejected == 0


def test_current_reaches_the_plant_only_in_operation_enabled(session: LockstepSession) -> None:
    actuator = session.rig.plant.actuator
    session.cycle(500)  # disabled: the current is ignored
    session.cycle(500)
    session.cycle(500, switch_on=True)  # switched on: still ignored
    assert session.rig.drive.demand == 0.0 and actuator.command == 0.0
    session.cycle(500, enable=True)  # enabled with 0.5 A; it acts from t_k + delay
    session.cycle(500, enable=True)
    assert session.rig.drive.demand == 0.5 and actuator.command == 0.5
    assert 0.0 < session.rig.truth().current <= 0.5
    session.cycle(500, enable=True, quick_stop=True)  # dropped at once, then braking
    assert session.rig.drive.demand == 0.0
    session.cycle(500, enable=True, quick_stop=True)
    assert _state(session) == S.QUICK_STOP_ACTIVE
    # the drive's own braking current against the motion, not the 0.5 A asked for
    assert session.rig.truth().v > 0 and actuator.command < 0.0


def test_commands_beyond_the_peak_are_saturated_within_the_margin(
    session: LockstepSession,
) -> None:
    _enable(session)
    nodes = session.rig.profile.nodes
    i_peak = session.rig.profile.actuator.i_peak
    within = round((i_peak + 0.9 * nodes.overcurrent_margin) * 1000)
    for _ in range(20):
        session.cycle(within, enable=True)
    assert _state(session) == S.OPERATION_ENABLED
    assert session.rig.truth().current <= i_peak + 1e-9


def test_a_command_beyond_the_trip_level_is_an_overcurrent_fault(
    session: LockstepSession,
) -> None:
    _enable(session)
    trip = session.rig.drive.trip_level
    assert trip == pytest.approx(2.4 + 0.5)
    session.cycle(round(trip * 1000) + 1, enable=True)
    assert _state(session) == S.FAULT
    assert session.probe.status is not None
    assert session.probe.status.faults == DriveFault.OVERCURRENT
    assert session.rig.plant.actuator.command == 0.0
    # The drive told the bus at once, with a reason a supervisor can log.
    assert session.probe.drive_estops == 1
    assert session.probe.estops[-1].reason == EstopReason.CURRENT_LIMIT


def test_measured_overcurrent_trips_at_the_next_period(session: LockstepSession) -> None:
    _enable(session)
    session.rig.drive._measured = lambda: 3.5  # a broken current loop, seen by the sensor
    session.cycle(100, enable=True)
    assert session.rig.drive.faults == DriveFault.OVERCURRENT
    assert _state(session) == S.FAULT


@pytest.mark.parametrize("watchdog_periods", [10, 4])
def test_watchdog_trips_within_the_timeout_of_the_last_valid_command(
    watchdog_periods: int,
) -> None:
    base = load_profile("rig")
    profile = replace(base, nodes=replace(base.nodes, watchdog_periods=watchdog_periods))
    with LockstepSession(profile) as session:
        _enable(session)
        last_valid = 0
        for _ in range(20):
            session.cycle(200, enable=True)
            last_valid = session.probe.cycle
        tripped_at = None
        for _ in range(3 * watchdog_periods):
            session.cycle(command=False)  # the host is alive (SYNC) but sends no command
            status = session.probe.status
            assert status is not None
            if status.faults & DriveFault.WATCHDOG:
                tripped_at = session.probe.cycle
                break
        assert tripped_at is not None, "the watchdog never tripped"
        assert abs((tripped_at - last_valid) - watchdog_periods) <= 1
        assert _state(session) == S.FAULT
        assert session.rig.plant.actuator.command == 0.0
        assert session.probe.estops[-1].reason == EstopReason.WATCHDOG


def _run_until_watchdog(session: LockstepSession, send_bad: object, limit: int = 40) -> int:
    for _ in range(limit):
        session.probe.sync()
        session.rig.service()
        session.probe.drain()
        if callable(send_bad):
            send_bad()
        session.rig.service()
        session.probe.drain()
        status = session.probe.status
        if status is not None and status.faults & DriveFault.WATCHDOG:
            return session.probe.cycle
    raise AssertionError("the watchdog never tripped")


def test_bad_crc_frames_do_not_feed_the_watchdog() -> None:
    # From cycle 20 on, every CURRENT_CMD reaching the drive has a corrupted CRC.
    schedule = FaultSchedule.from_entries(
        [{"fault": "corrupt_crc", "message": "CURRENT_CMD", "start_cycle": 20}]
    )
    with LockstepSession("rig", faults=schedule) as session:
        _enable(session)
        while session.probe.cycle < 19:
            session.cycle(200, enable=True)
        last_valid = session.probe.cycle
        tripped = _run_until_watchdog(
            session, lambda: session.probe.command(200, enable=True)
        )
        assert abs(tripped - last_valid - 10) <= 1
        drive_health = session.rig.drive.health.stream("CURRENT_CMD")
        assert drive_health.bad_crc >= 9
        assert session.rig.stage is not None and session.rig.stage.affected[1] >= 9


def test_replayed_commands_do_not_feed_the_watchdog(session: LockstepSession) -> None:
    _enable(session)
    for _ in range(10):
        session.cycle(200, enable=True)
    last_valid = session.probe.cycle
    # Capture the next command as sent on the wire, then replay it byte for byte.
    sent: list[object] = []
    original = session.host_bus.send

    def capture(msg: object, timeout: float | None = None) -> None:
        sent.append(msg)
        original(msg, timeout)  # type: ignore[arg-type]

    session.host_bus.send = capture  # type: ignore[method-assign]
    session.cycle(200, enable=True)
    session.host_bus.send = original  # type: ignore[method-assign]
    last_valid = session.probe.cycle
    replay = sent[-1]
    tripped = _run_until_watchdog(session, lambda: session.host_bus.send(replay))  # type: ignore[arg-type]
    assert abs(tripped - last_valid - 10) <= 1
    assert session.rig.drive.health.stream("CURRENT_CMD").repeated_counter >= 9


def test_watchdog_fault_latches_until_an_explicit_reset(session: LockstepSession) -> None:
    _enable(session)
    session.cycle(200, enable=True)
    for _ in range(12):
        session.cycle(command=False)
    assert _state(session) == S.FAULT
    for _ in range(5):  # valid commands again: the host came back, but nothing resets
        session.cycle(200, enable=True)
    assert _state(session) == S.FAULT and session.rig.plant.actuator.command == 0.0
    session.cycle(fault_reset=True)  # rising edge, the cause (no commands) is gone
    assert _state(session) == S.SWITCH_ON_DISABLED
    assert session.rig.drive.faults == DriveFault(0)


def test_fault_reset_acts_on_the_rising_edge_only(session: LockstepSession) -> None:
    _enable(session)
    session.rig.drive.force_fault(DriveFault.INTERNAL)
    session.cycle(fault_reset=True)  # the cause is still present: refused
    assert _state(session) == S.FAULT
    session.rig.drive.clear_forced(DriveFault.INTERNAL)
    session.cycle(fault_reset=True)  # held high: no new edge, no reset
    assert _state(session) == S.FAULT
    session.cycle()
    session.cycle(fault_reset=True)
    assert _state(session) == S.SWITCH_ON_DISABLED
    assert session.probe.estops[-1].reason == EstopReason.DRIVE_FAULT


@pytest.mark.parametrize("source", ["button", "host"])
def test_estop_latches_zero_force_until_a_reset_after_the_stop_ends(
    session: LockstepSession, source: str
) -> None:
    _enable(session)
    for _ in range(5):
        session.cycle(800, enable=True)
    assert session.rig.plant.actuator.command == 0.8

    def stop() -> None:
        if source == "button":
            session.rig.button.press()
        else:
            session.probe.estop(EstopReason.THETA_LIMIT)

    stop()
    session.cycle(800, enable=True)
    assert _state(session) == S.FAULT
    assert session.rig.drive.faults == DriveFault.ESTOP
    assert session.rig.plant.actuator.command == 0.0
    hold_periods = round(session.rig.profile.nodes.estop_hold / session.rig.period)
    frames = session.probe.health.stream("ESTOP_BUTTON")  # the host hears the button
    # While the stop is still being sent, a reset is refused.
    for k in range(30):
        if source == "host":
            session.probe.estop(EstopReason.THETA_LIMIT)  # the host repeats every period
        session.cycle(fault_reset=k % 2 == 1)
        assert _state(session) == S.FAULT
    if source == "button":
        assert session.rig.button.sent >= 3  # repeated every 10 ms while pressed
        seen = frames.good
        while frames.good == seen:  # release right after a repetition went out
            session.cycle()
        session.rig.button.release()
    for _ in range(hold_periods - 5):
        session.cycle()
    session.cycle(fault_reset=True)  # the last stop frame is younger than estop_hold
    assert _state(session) == S.FAULT
    for _ in range(10):
        session.cycle()
    session.cycle(fault_reset=True)
    assert _state(session) == S.SWITCH_ON_DISABLED
    assert session.probe.drive_estops == 0  # the drive does not echo someone else's stop
    assert frames.good >= (3 if source == "button" else 0)
    stream = "ESTOP_BUTTON" if source == "button" else "ESTOP_HOST"
    assert session.rig.drive.health.stream(stream).good >= 3


def test_estop_button_frames_reach_the_host_too(session: LockstepSession) -> None:
    session.rig.button.press(reason=EstopReason.OPERATOR)
    for _ in range(25):
        session.cycle()
    button_frames = [f for f in session.probe.estops if isinstance(f, EstopFrame)]
    assert len(button_frames) == 3  # at once, then at +10 ms and +20 ms
    assert {f.reason for f in button_frames} == {EstopReason.OPERATOR}
    assert session.probe.health.stream("ESTOP_BUTTON").good == 3


def test_too_many_rejected_commands_are_an_e2e_fault() -> None:
    schedule = FaultSchedule.from_entries(
        [{"fault": "corrupt_crc", "message": "CURRENT_CMD", "start_cycle": 10, "duration": 12}]
    )
    with LockstepSession("rig", faults=schedule) as session:
        _enable(session)
        for _ in range(30):
            session.cycle(100, enable=True)
        assert session.rig.drive.faults & DriveFault.E2E
        assert session.probe.estops[-1].reason == EstopReason.E2E_ERRORS
        # The cause stays until the rejects leave the window (100 ms).
        session.cycle(fault_reset=True)
        assert _state(session) == S.FAULT
        for _ in range(100):
            session.cycle()
        session.cycle(fault_reset=True)
        assert _state(session) == S.SWITCH_ON_DISABLED


def test_hitting_an_end_stop_while_enabled_is_a_fault() -> None:
    with LockstepSession("rig", initial=(0.0, 0.0, 0.35, 0.0)) as session:
        _enable(session)
        for _ in range(400):
            session.cycle(2000, enable=True)
            if session.rig.drive.state == S.FAULT:
                break
        assert session.rig.drive.faults == DriveFault.END_STOP
        assert session.rig.truth().x >= 0.39


def test_a_cart_resting_on_a_stop_while_disabled_is_no_fault() -> None:
    with LockstepSession("rig", initial=(3.14159, 0.0, 0.4005, 0.0)) as session:
        for _ in range(50):
            session.cycle()
        assert session.rig.drive.state == S.READY_TO_SWITCH_ON


def test_drive_status_runs_at_100_hz_plus_one_per_change(session: LockstepSession) -> None:
    stream = session.probe.health.stream("DRIVE_STATUS")
    for _ in range(100):
        session.cycle(command=False)
    assert stream.good == 10  # cycles 0, 10, ..., 90
    session.cycle()  # -> READY_TO_SWITCH_ON: one more at once
    assert stream.good == 12  # plus the periodic one at cycle 100
    session.cycle(switch_on=True)  # -> SWITCHED_ON
    assert stream.good == 13
    session.cycle(enable=True)  # -> OPERATION_ENABLED
    assert stream.good == 14
    assert stream.rejected == 0 and stream.lost_frames == 0


def test_two_changes_in_one_period_send_one_status_now_and_one_next_period(
    session: LockstepSession,
) -> None:
    for _ in range(3):
        session.cycle(command=False)
    stream = session.probe.health.stream("DRIVE_STATUS")
    before = stream.good
    session.probe.sync()
    session.rig.service()
    session.probe.command()  # -> READY_TO_SWITCH_ON
    session.probe.command(switch_on=True)  # -> SWITCHED_ON, same period
    session.rig.service()
    session.probe.drain()
    assert stream.good == before + 1
    assert session.probe.status is not None and session.probe.status.state == S.READY_TO_SWITCH_ON
    session.cycle(switch_on=True)
    assert stream.good == before + 2
    assert session.probe.status.state == S.SWITCHED_ON


def test_drive_status_reports_the_measured_current(session: LockstepSession) -> None:
    _enable(session)
    for _ in range(40):
        session.cycle(1200, enable=True)
    status = session.probe.status
    assert status is not None
    assert status.current_mA == round(session.rig.plant.actuator.current * 1000)
    assert 1150 <= status.current_mA <= 1200


def test_a_disabled_drive_does_not_trip_its_watchdog_when_the_host_pauses(
    session: LockstepSession,
) -> None:
    # commands arm the watchdog, but the drive stays disabled: a pause of 30 periods (a
    # host starting up on a slow machine) must not latch a fault it cannot need
    for _ in range(5):
        session.cycle(0)
    for _ in range(30):
        session.cycle(command=False)
    assert session.rig.drive.faults == DriveFault(0)
    assert _state(session) != S.FAULT
    # once enabled, the same pause trips it
    _enable(session)
    session.cycle(200, enable=True)
    for _ in range(12):
        session.cycle(command=False)
    assert session.rig.drive.faults & DriveFault.WATCHDOG

"""The rig DriveAdapter over a python-can virtual bus, with a rig-side peer that decodes."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from typing import NamedTuple

import can
import pytest

from drivers.adapters import DRIVE_ADAPTERS, create_drive
from drivers.codec import CurrentCmdFrame
from drivers.drive import (
    DEACTIVATE_TRIES,
    SAFE_COMMAND,
    DriveAdapter,
    DriveCommand,
    DriveFeedback,
    Lifecycle,
    LifecycleError,
)
from drivers.e2e import data_id_seed, e2e_crc
from drivers.frames import FrameReceiver, FrameTransmitter, make_message
from drivers.protocol import (
    CURRENT_CMD_ID,
    DRIVE_STATUS_DATA_ID,
    DRIVE_STATUS_ID,
    ESTOP_BUTTON_ID,
    ESTOP_HOST_ID,
    DriveFault,
    DriveState,
    EncoderStatus,
    EstopReason,
)
from drivers.rig_drive import PROTOCOL_CURRENT_LIMIT_A, RigDriveAdapter

_channels = itertools.count()


class FakeClock:
    """A clock the test moves by hand (lockstep style): nothing here reads wall time."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Rig:
    """Both ends of one virtual bus: the host's adapter and a rig-side drive peer."""

    def __init__(self, request: pytest.FixtureRequest, **options: object) -> None:
        channel = f"drivers-drive-{request.node.name}-{next(_channels)}"
        self.host_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.rig_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.clock = FakeClock()
        self.drive = RigDriveAdapter(self.host_bus, clock=self.clock, **options)  # type: ignore[arg-type]
        self.rig_rx = FrameReceiver(["CURRENT_CMD"])
        self.rig_tx = FrameTransmitter()

    def command_seen_by_drive(self) -> CurrentCmdFrame:
        msg = self.rig_bus.recv(timeout=1.0)
        assert msg is not None, "the adapter sent nothing"
        assert msg.arbitration_id == CURRENT_CMD_ID and not msg.is_extended_id
        frame = self.rig_rx.receive(msg)
        assert isinstance(frame, CurrentCmdFrame), self.rig_rx.health.as_dict()
        return frame

    def report(self, state: int, faults: int = 0, current_mA: int = 0) -> bool:
        msg, clamped = self.rig_tx.drive_status(state, faults, current_mA)
        assert not clamped
        self.rig_bus.send(msg)
        return self.deliver()

    def deliver(self) -> bool:
        received = self.host_bus.recv(timeout=1.0)
        assert received is not None
        return self.drive.on_frame(received)

    def shutdown(self) -> None:
        self.host_bus.shutdown()
        self.rig_bus.shutdown()


@pytest.fixture
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    setup = Rig(request)
    yield setup
    setup.shutdown()


# (SWITCH_ON, ENABLE, QUICK_STOP, FAULT_RESET, CURRENT) of a frame, and the commands
SHUTDOWN = (False, False, False, False, 0)
SWITCH_ON = (True, False, False, False, 0)
ENABLE_OPERATION = (True, True, False, False, 0)
QUICK_STOP = (False, False, True, False, 0)


def bits(frame: CurrentCmdFrame) -> tuple[bool, bool, bool, bool, int]:
    return (frame.switch_on, frame.enable, frame.quick_stop, frame.fault_reset,
            frame.current_mA)


def test_enable_follows_the_cia402_sequence_by_the_reported_state(rig: Rig) -> None:
    drive = rig.drive
    assert drive.disable()
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    # no report yet, or SWITCH_ON_DISABLED: the step is shutdown
    assert drive.enable() and not drive.enabled
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    rig.report(DriveState.SWITCH_ON_DISABLED)
    drive.enable()
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    rig.report(DriveState.READY_TO_SWITCH_ON)
    drive.enable()
    assert bits(rig.command_seen_by_drive()) == SWITCH_ON
    drive.enable()  # no new report (the frame was lost, say): the same step again
    assert bits(rig.command_seen_by_drive()) == SWITCH_ON
    rig.report(DriveState.SWITCHED_ON)
    assert drive.enable() and drive.enabled
    assert bits(rig.command_seen_by_drive()) == ENABLE_OPERATION
    result = drive.command_current(1.5)
    assert result.sent and not result.clamped and result.current_mA == 1500
    assert bits(rig.command_seen_by_drive()) == (True, True, False, False, 1500)
    assert drive.command_current(-0.25).current_mA == -250
    assert bits(rig.command_seen_by_drive()) == (True, True, False, False, -250)
    assert drive.quick_stop()
    assert bits(rig.command_seen_by_drive()) == QUICK_STOP
    # Quick stop persists: later commands keep it and carry no current.
    assert drive.command_current(2.0).current_mA == 0
    assert bits(rig.command_seen_by_drive()) == QUICK_STOP
    assert drive.disable()
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    assert drive.last_command == SAFE_COMMAND
    # Every frame was accepted by the drive side: consecutive alive counters, good CRCs.
    health = rig.rig_rx.health.stream("CURRENT_CMD")
    assert (health.good, health.rejected) == (11, 0)


def test_fault_reset_is_a_single_edge(rig: Rig) -> None:
    assert rig.drive.fault_reset()
    assert bits(rig.command_seen_by_drive()) == (False, False, False, True, 0)
    rig.drive.command_current(0.0)
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN


def test_no_current_while_disabled(rig: Rig) -> None:
    result = rig.drive.command_current(3.0)
    assert result.sent and not result.clamped and result.current_mA == 0
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN


@pytest.mark.parametrize(
    ("amps", "expected_mA"),
    [
        (math.nan, 0),
        (math.inf, 5000),
        (-math.inf, -5000),
        (5.0004, 5000),
        (7.5, 5000),
        (-1e9, -5000),
    ],
)
def test_current_is_limited_and_flagged_never_raised(
    request: pytest.FixtureRequest, amps: float, expected_mA: int
) -> None:
    setup = Rig(request, current_limit_A=5.0)
    try:
        setup.report(DriveState.SWITCHED_ON)
        setup.drive.enable()
        setup.command_seen_by_drive()
        result = setup.drive.command_current(amps)
        assert result.current_mA == expected_mA
        assert result.clamped == (not (math.isfinite(amps) and abs(amps) <= 5.0005))
        assert setup.command_seen_by_drive().current_mA == expected_mA
    finally:
        setup.shutdown()


def test_status_follows_reports_with_age_and_freshness(rig: Rig) -> None:
    before = rig.drive.status()
    assert before.reports == 0 and not before.fresh and before.age_s == math.inf
    assert rig.report(DriveState.OPERATION_ENABLED, 0, 1480)
    status = rig.drive.status()
    assert status.state == DriveState.OPERATION_ENABLED
    assert status.faults == DriveFault(0)
    assert status.current_A == pytest.approx(1.48)
    assert status.fresh and status.age_s == 0.0 and status.operation_enabled
    assert not status.faulted
    rig.clock.now += 0.030
    assert rig.drive.status().fresh
    rig.clock.now += 0.010  # 40 ms since the report: more than 3.5 periods
    stale = rig.drive.status()
    assert not stale.fresh and stale.age_s == pytest.approx(0.040)
    assert not stale.operation_enabled
    assert rig.report(DriveState.FAULT, DriveFault.WATCHDOG | DriveFault.ESTOP, 0)
    faulted = rig.drive.status()
    assert faulted.faulted and faulted.faults == DriveFault.WATCHDOG | DriveFault.ESTOP
    assert faulted.reports == 2 and faulted.fresh


def test_bad_status_frames_are_counted_not_raised(rig: Rig) -> None:
    assert rig.report(DriveState.READY_TO_SWITCH_ON, 0, 10)
    good = rig.drive.status()
    health = rig.drive.health.stream("DRIVE_STATUS")

    # Bad CRC.
    msg, _ = rig.rig_tx.drive_status(DriveState.FAULT, 0xFF, 999)
    corrupted = bytearray(msg.data)
    corrupted[3] ^= 0x80
    rig.rig_bus.send(make_message(DRIVE_STATUS_ID, bytes(corrupted)))
    assert not rig.deliver()
    assert health.bad_crc == 1
    # Wrong DLC.
    rig.rig_bus.send(make_message(DRIVE_STATUS_ID, bytes(msg.data[:4])))
    assert not rig.deliver()
    assert health.wrong_dlc == 1
    # Repeated counter: replay the last good frame's counter with a valid CRC.
    replay = bytearray(5)
    replay[1] = (0 & 0x0F) | (DriveState.FAULT << 4)  # counter 0 was the accepted one
    replay[0] = e2e_crc(data_id_seed(DRIVE_STATUS_DATA_ID), replay)
    rig.rig_bus.send(make_message(DRIVE_STATUS_ID, bytes(replay)))
    assert not rig.deliver()
    assert health.repeated_counter == 1
    # Invalid state value with a valid CRC and the next counter.
    invalid = bytearray(5)
    invalid[1] = 1 | (12 << 4)
    invalid[0] = e2e_crc(data_id_seed(DRIVE_STATUS_DATA_ID), invalid)
    rig.rig_bus.send(make_message(DRIVE_STATUS_ID, bytes(invalid)))
    assert not rig.deliver()
    assert health.invalid_value == 1
    # Garbage on an unknown identifier and an extended frame.
    rig.rig_bus.send(make_message(0x6A5, b"\xde\xad\xbe\xef"))
    assert not rig.deliver()
    rig.rig_bus.send(can.Message(arbitration_id=DRIVE_STATUS_ID, data=msg.data))
    assert not rig.deliver()
    assert rig.drive.health.unknown_id == 1
    assert rig.drive.health.bad_frame_type == 1

    after = rig.drive.status()
    assert (after.state, after.current_A, after.reports) == (
        good.state,
        good.current_A,
        good.reports,
    )
    assert health.good == 1 and health.rejected == 4


def test_frames_on_the_hosts_own_identifiers_are_foreign(rig: Rig) -> None:
    # SYNC, CURRENT_CMD and ESTOP_HOST are the host's to send; it never receives its own
    # frames, so one it is offered was sent by another node: counted as foreign (valid
    # or not), never taken, never an error of the link
    sync = rig.rig_tx.sync(3)
    cmd, _ = rig.rig_tx.current_cmd(True, False, False, 100)
    estop, _ = rig.rig_tx.estop(ESTOP_HOST_ID, int(EstopReason.OPERATOR))
    garbage = make_message(CURRENT_CMD_ID, b"\x00\x01")  # wrong length, bad CRC: still
    for msg in (sync, cmd, estop, garbage):
        assert not rig.drive.on_frame(msg)
    assert rig.drive.foreign_frames == rig.drive.health.foreign == 4
    assert rig.drive.health.ignored == 0 and rig.drive.health.rejected == 0
    assert rig.drive.estop_frame is None  # the host's own e-stop is no stop request to it
    # an extended frame with the same number is another identifier: a bad frame type
    ext = can.Message(arbitration_id=CURRENT_CMD_ID, data=bytes(cmd.data), is_extended_id=True)
    assert not rig.drive.on_frame(ext)
    assert rig.drive.foreign_frames == 4 and rig.drive.health.bad_frame_type == 1
    assert rig.drive.health.as_dict()["foreign"] == 4


def test_a_status_report_gives_the_measured_current_and_a_count(rig: Rig) -> None:
    assert rig.drive.reports == 0 and rig.drive.reported_current_A == 0.0
    assert rig.report(int(DriveState.OPERATION_ENABLED), current_mA=-1234)
    assert rig.drive.reports == 1 and rig.drive.reported_current_A == pytest.approx(-1.234)
    assert rig.report(int(DriveState.OPERATION_ENABLED), current_mA=17)
    assert rig.drive.reports == 2 and rig.drive.reported_current_A == pytest.approx(0.017)
    assert rig.drive.status().reports == 2


def test_a_sample_the_host_refuses_is_counted_as_an_implausible_frame(rig: Rig) -> None:
    drive = rig.drive
    drive.configure()
    drive.activate()
    drive.sync(5)
    msg, _ = rig.rig_tx.encoder(0, 5, 100, 200)
    rig.rig_bus.send(msg)
    received = rig.host_bus.recv(timeout=1.0)
    assert received is not None and drive.on_frame(received)
    assert drive.sample is not None and drive.sample_valid
    assert drive.sample_time == received.timestamp  # the bus's receive stamp
    enc = drive.health.streams["ENCODER"]
    assert enc.good == 1 and enc.rejected == 0
    drive.reject_sample()
    assert not drive.sample_valid and drive.rejected_samples == 1
    assert (enc.good, enc.rejected, enc.implausible) == (0, 1, 1)
    assert drive.health.rejected == 1 and drive.health.as_dict()["ENCODER.implausible"] == 1


def test_the_sample_is_the_encoder_frame_that_answers_this_cycles_sync(rig: Rig) -> None:
    drive = rig.drive
    drive.configure()
    drive.activate()
    assert drive.sync(300)  # the wire carries the cycle modulo 256
    sync = rig.rig_bus.recv(timeout=1.0)
    assert sync is not None and bytes(sync.data) == bytes([300 & 0xFF])
    assert drive.sync_cycle == 44 and drive.sample is None
    late, _ = rig.rig_tx.encoder(0, 43, 1, 2)  # the answer to the last SYNC: late
    assert drive.on_frame(late) and drive.sample is None
    answer, _ = rig.rig_tx.encoder(0, 44, 123, -456)
    assert drive.on_frame(answer)
    assert drive.sample is not None and drive.sample_valid
    assert (drive.sample.angle_counts, drive.sample.cart_counts, drive.sample.cycle) == (
        123, -456, 44)
    # the next cycle forgets it; a sample whose status flags it arrives, but is not valid
    drive.sync(301)
    assert drive.sample is None
    flagged, _ = rig.rig_tx.encoder(int(EncoderStatus.STALE_SAMPLE), 45, 123, -456)
    assert drive.on_frame(flagged) and drive.sample is not None and not drive.sample_valid


def test_another_nodes_estop_frame_is_reported_for_the_cycle(rig: Rig) -> None:
    drive = rig.drive
    drive.configure()
    drive.activate()
    drive.sync(0)
    button, _ = rig.rig_tx.estop(ESTOP_BUTTON_ID, int(EstopReason.BUTTON))
    assert drive.on_frame(button) and drive.estop_frame == EstopReason.BUTTON
    drive.sync(1)
    assert drive.estop_frame is None


class _Request(NamedTuple):
    enable: bool = False
    fault_reset: bool = False
    estop: int | None = None
    quick_stop: bool = False


def test_write_executes_the_decision_and_owns_the_enable_sequence(rig: Rig) -> None:
    drive = rig.drive
    with pytest.raises(LifecycleError, match="activate"):
        drive.write(_Request(enable=True), 1.0)
    drive.configure()
    assert drive.lifecycle is Lifecycle.INACTIVE
    drive.activate()
    assert drive.lifecycle is Lifecycle.ACTIVE
    # disabled: 0 A whatever is asked (the shutdown command readies the drive)
    assert drive.write(_Request(), 1.0).current_mA == 0
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    rig.report(DriveState.READY_TO_SWITCH_ON)
    # enable: the step the last report calls for, at 0 A, every cycle until it is enabled
    for reported, step in ((DriveState.READY_TO_SWITCH_ON, SWITCH_ON),
                           (DriveState.SWITCHED_ON, ENABLE_OPERATION),
                           (DriveState.OPERATION_ENABLED, None)):
        if reported is not DriveState.READY_TO_SWITCH_ON:
            rig.report(reported)
        res = drive.write(_Request(enable=True), 1.0)
        if step is None:
            break
        assert res.sent and res.current_mA == 0
        assert bits(rig.command_seen_by_drive()) == step
    # enabled, and reported so: the current, quantised to the wire's mA (the result
    # says what was sent)
    assert res.current_mA == 1000 and drive.enabled
    assert bits(rig.command_seen_by_drive()) == (True, True, False, False, 1000)
    res = drive.write(_Request(enable=True), 0.12345)
    assert res.current_mA == 123 and res.current_A == 0.123
    assert bits(rig.command_seen_by_drive()) == (True, True, False, False, 123)
    # a quick stop, every cycle it is asked for, at 0 A
    for _ in range(2):
        assert drive.write(_Request(quick_stop=True), 1.0).current_mA == 0
        assert bits(rig.command_seen_by_drive()) == QUICK_STOP
    # the disable edge
    assert drive.write(_Request(enable=False), 1.0).current_mA == 0 and not drive.enabled
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    # a fault reset pulse
    drive.write(_Request(fault_reset=True), 1.0)
    assert bits(rig.command_seen_by_drive()) == (False, False, False, True, 0)
    # an e-stop: ESTOP_HOST with the reason, then the disabled command
    drive.write(_Request(enable=True), 0.0)
    rig.command_seen_by_drive()
    drive.write(_Request(enable=True, estop=int(EstopReason.CART_LIMIT)), 1.0)
    stop = rig.rig_bus.recv(timeout=1.0)
    assert stop is not None and stop.arbitration_id == ESTOP_HOST_ID
    assert stop.data[2] == EstopReason.CART_LIMIT
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    assert not drive.enabled


def test_deactivate_sends_the_safe_command_after_an_optional_estop(rig: Rig) -> None:
    drive = rig.drive
    drive.configure()
    drive.activate()
    drive.write(_Request(enable=True), 0.0)
    rig.command_seen_by_drive()
    assert drive.deactivate(estop=int(EstopReason.OPERATOR))
    stop = rig.rig_bus.recv(timeout=1.0)
    assert stop is not None and stop.arbitration_id == ESTOP_HOST_ID
    assert bits(rig.command_seen_by_drive()) == SHUTDOWN
    assert drive.lifecycle is Lifecycle.INACTIVE and not drive.enabled
    with pytest.raises(LifecycleError):
        drive.sync(1)
    # a dead bus: tried DEACTIVATE_TRIES times, reported, never raised
    rig.host_bus.shutdown()
    assert drive.deactivate() is False
    assert drive.health.tx_failed == DEACTIVATE_TRIES


def test_safe_command_survives_a_dead_bus(rig: Rig) -> None:
    rig.host_bus.shutdown()  # sending now raises CanOperationError inside python-can
    assert rig.drive.disable() is False
    result = rig.drive.command_current(1.0)
    assert result.sent is False
    assert rig.drive.health.tx_failed == 2


def test_counter_advances_even_when_a_send_fails(request: pytest.FixtureRequest) -> None:
    setup = Rig(request)
    try:
        setup.drive.disable()
        assert setup.command_seen_by_drive().counter == 0
        real_send = setup.host_bus.send

        def failing_send(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("tx queue full")

        setup.host_bus.send = failing_send  # type: ignore[method-assign]
        assert not setup.drive.disable()
        setup.host_bus.send = real_send  # type: ignore[method-assign]
        assert setup.drive.disable()
        msg = setup.rig_bus.recv(timeout=1.0)
        assert msg is not None and msg.data[1] & 0x0F == 2  # counter 1 was never sent
        # The drive side sees the gap: one frame lost, the jump rejected by default.
        assert setup.rig_rx.receive(msg) is None
        health = setup.rig_rx.health.stream("CURRENT_CMD")
        assert (health.counter_jumps, health.lost_frames) == (1, 1)
    finally:
        setup.shutdown()


def test_bad_adapter_options_raise_value_error(rig: Rig) -> None:
    for options in (
        {"current_limit_A": 0.0},
        {"current_limit_A": math.nan},
        {"current_limit_A": PROTOCOL_CURRENT_LIMIT_A + 1},
        {"stale_after_s": -1.0},
        {"max_delta": 0},
    ):
        with pytest.raises(ValueError):
            RigDriveAdapter(rig.host_bus, **options)


def test_create_drive_by_config_name(rig: Rig) -> None:
    assert "rig" in DRIVE_ADAPTERS
    drive = create_drive("rig", rig.host_bus, current_limit_A=2.0)
    assert isinstance(drive, RigDriveAdapter) and drive.current_limit_A == 2.0
    with pytest.raises(ValueError, match="unknown drive protocol 'canopen'"):
        create_drive("canopen", rig.host_bus)


def test_the_contract_is_small_enough_for_a_second_protocol() -> None:
    """A minimal in-memory implementation: four hooks are all a protocol has to write."""

    class Recording(DriveAdapter):
        def __init__(self) -> None:
            super().__init__(current_limit_A=1.0, stale_after_s=1.0, clock=lambda: 0.0)
            self.sent: list[DriveCommand | str] = []

        def _sync(self, k: int) -> bool:
            self.sent.append(f"sync {k}")
            return True

        def _write(self, command: DriveCommand) -> bool:
            self.sent.append(command)
            return True

        def _estop(self, reason: int) -> bool:
            self.sent.append(f"estop {reason}")
            return True

        def _parse(self, msg: can.Message) -> bool:
            return False

    drive = Recording()
    drive.enable()  # no report: the first step, shutdown
    drive.command_current(3.0)  # not enabled: 0 A
    drive._report_status(DriveFeedback(DriveState.SWITCHED_ON, DriveFault(0), 0))
    drive.enable()
    drive.command_current(3.0)
    drive.quick_stop()
    drive.configure()
    drive.activate()
    drive.sync(7)
    drive.write(_Request(enable=True, estop=2), 0.5)
    assert drive.sent == [
        SAFE_COMMAND,
        SAFE_COMMAND,
        DriveCommand(True, False, False, 0, True),
        DriveCommand(True, False, False, 1000, True),
        DriveCommand(False, True, False, 0, False),
        "sync 7",
        "estop 2",
        SAFE_COMMAND,
    ]
    assert sorted(DriveAdapter.__abstractmethods__) == ["_estop", "_parse", "_sync", "_write"]


# -- authentication (drivers.secoc) -----------------------------------------------------

AUTH_KEY = bytes(range(1, 33))


def _announce(rig: Rig, nonce: int) -> bool:
    msg, _ = rig.rig_tx.drive_session(nonce)
    rig.rig_bus.send(msg)
    return rig.deliver()


def test_with_auth_nothing_leaves_the_disabled_state_before_a_session_is_known(
        request: pytest.FixtureRequest) -> None:
    from drivers.secoc import CommandVerifier, HostAuth

    rig = Rig(request, auth=HostAuth(AUTH_KEY))
    try:
        drive = rig.drive
        drive.configure()
        drive.activate()
        rig.report(DriveState.READY_TO_SWITCH_ON)
        drive.write(_Request(enable=True), 1.0)  # no session: the safe command, untagged
        frame = rig.command_seen_by_drive()
        assert bits(frame) == SHUTDOWN and frame.tag == 0  # not the switch-on step
        drive.write(_Request(fault_reset=True), 0.0)
        assert bits(rig.command_seen_by_drive()) == SHUTDOWN
        assert drive.auth is not None and drive.auth.held == 2
        # a valid DRIVE_SESSION: from now on every command is tagged for it
        assert _announce(rig, 0xCAFEF00D)
        verifier = CommandVerifier(AUTH_KEY, 0xCAFEF00D)
        rig.report(DriveState.SWITCHED_ON)
        drive.write(_Request(enable=True), 0.0)  # the enable sequence's last step
        msg = rig.rig_bus.recv(1.0)
        assert msg is not None and verifier.verify_current_cmd(msg.data)
        assert bits(rig.rig_rx.receive(msg)) == ENABLE_OPERATION  # type: ignore[arg-type]
        rig.report(DriveState.OPERATION_ENABLED)
        drive.write(_Request(enable=True), 1.5)
        msg = rig.rig_bus.recv(1.0)
        assert msg is not None and verifier.verify_current_cmd(msg.data)
        assert rig.rig_rx.receive(msg).current_mA == 1500  # type: ignore[union-attr]
        # the e-stop is tagged too (its own freshness)
        drive.write(_Request(estop=int(EstopReason.THETA_LIMIT)), 0.0)
        stop = rig.rig_bus.recv(1.0)
        assert stop is not None and stop.arbitration_id == ESTOP_HOST_ID
        assert len(stop.data) == 7 and verifier.verify_estop(stop.data)
        # a new session (the drive stopped): the freshness starts again, and verifies
        assert _announce(rig, 0x01020304)
        verifier.begin(0x01020304)
        rig.rig_bus.recv(1.0)  # the disabled command after the e-stop (old session)
        drive.write(_Request(), 0.0)
        msg = rig.rig_bus.recv(1.0)
        assert msg is not None and verifier.verify_current_cmd(msg.data)
        assert drive.auth.sessions == 2
        assert _announce(rig, 0x01020304) and drive.auth.sessions == 2  # the same: kept
    finally:
        rig.shutdown()


def test_without_auth_the_tag_is_zero_and_drive_session_is_not_listened_to(rig: Rig) -> None:
    drive = rig.drive
    drive.configure()
    drive.activate()
    drive.write(_Request(enable=True), 0.0)
    assert rig.command_seen_by_drive().tag == 0
    assert not _announce(rig, 5) and rig.drive.health.ignored == 1

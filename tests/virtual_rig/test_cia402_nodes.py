"""The rig's CANopen nodes at the frame level: a CiA 402 drive and a CiA 406 encoder on
python-can's ``virtual`` bus, driven by raw python-can frames (lockstep, decoded here
with ``struct``, the statusword by ``canopen``'s own CiA 402 table) or by ``canopen``'s
``RemoteNode`` SDO client (with the rig on its thread), never by this project's code."""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import struct
import threading
import time
from pathlib import Path

import can
import canopen
import pytest
from canopen.profiles.p402 import State402

from drivers.cia402_map import EmcyCode
from drivers.protocol import EncoderStatus
from virtual_rig.faults.schedule import FaultSchedule
from virtual_rig.nodes.cia402_drive import Cia402DriveNode
from virtual_rig.nodes.cia406_encoder import Cia406EncoderNode
from virtual_rig.probe import LockstepSession
from virtual_rig.profiles import CanopenParams, ProfileError, load_profile
from virtual_rig.rig import VirtualRig
from virtual_rig.state import RigState

_channels = itertools.count()
DRIVE, ENCODER, HOST = 1, 2, 0x7F


def sw_state(statusword: int) -> str:
    """The state by canopen's CiA 402 table (``State402.SW_MASK``)."""
    found = [name for name, (mask, value) in State402.SW_MASK.items()
             if statusword & mask == value]
    assert len(found) == 1, f"statusword 0x{statusword:04X} matches {found}"
    return found[0]


class Host:
    """A minimal CANopen master in raw frames, in lockstep with the rig."""

    def __init__(self, profile: str = "rig", **rig_options: object) -> None:
        name = f"cia402-test-{os.getpid()}-{next(_channels)}"
        self.bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
        rig_bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
        self.rig = VirtualRig(rig_bus, profile, clock="lockstep", protocol="cia402",
                              own_bus=True, **rig_options)  # type: ignore[arg-type]
        self.frames: list[can.Message] = []  # everything the host received, in order
        self.k = 0
        self.rig.service()  # power-on: the boot-ups
        self.drain()

    @property
    def drive(self) -> Cia402DriveNode:
        node = self.rig.drive
        assert isinstance(node, Cia402DriveNode)
        return node

    def send(self, can_id: int, data: bytes) -> list[can.Message]:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        self.rig.service()
        return self.drain()

    def drain(self) -> list[can.Message]:
        got = []
        while (msg := self.bus.recv(0)) is not None:
            got.append(msg)
        self.frames += got
        return got

    def nmt(self, command: int, node: int = 0) -> list[can.Message]:
        return self.send(0x000, bytes((command, node)))

    def sync(self) -> list[can.Message]:
        self.k += 1
        return self.send(0x080, bytes((self.k % 240 + 1,)))  # CiA 301 counter 1..240

    def cycle(self, controlword: int, torque: int = 0, *, heartbeat: bool = True
              ) -> dict[int, bytes]:
        """SYNC, the TPDOs, RPDO1; the host's heartbeat every 10th cycle."""
        got = {m.arbitration_id: bytes(m.data) for m in self.sync()}
        self.send(0x200 + DRIVE, struct.pack("<Hh", controlword, torque))
        if heartbeat and self.k % 10 == 0:
            self.send(0x700 + HOST, b"\x05")
        return got

    def state(self, tpdos: dict[int, bytes]) -> str:
        return sw_state(struct.unpack_from("<H", tpdos[0x180 + DRIVE])[0])

    def enable(self) -> list[str]:
        """Shutdown, switch on, enable operation; the states the TPDOs showed."""
        seen = []
        for cw in (0x06, 0x07, 0x0F, 0x0F):
            seen.append(self.state(self.cycle(cw)))
        return seen

    def emcy(self, node: int = DRIVE) -> list[tuple[int, int]]:
        return [struct.unpack_from("<HB", m.data) for m in self.frames
                if m.arbitration_id == 0x80 + node]

    def close(self) -> None:
        self.rig.close()
        self.bus.shutdown()


@pytest.fixture
def host() -> Host:
    h = Host()
    yield h  # type: ignore[misc]
    h.close()


def started(h: Host) -> Host:
    h.nmt(0x01)
    return h


# -- NMT, boot-up, heartbeat ---------------------------------------------------------------


def test_both_nodes_boot_up_pre_operational_and_start_on_nmt_start(host: Host) -> None:
    boot = [(m.arbitration_id, bytes(m.data)) for m in host.frames]
    assert boot == [(0x702, b"\x00"), (0x701, b"\x00")]  # in the rig's node order
    assert host.sync() == []  # PRE-OPERATIONAL: no PDO
    host.nmt(0x01, DRIVE)
    ids = [m.arbitration_id for m in host.sync()]
    assert ids == [0x181, 0x281]  # the drive's TPDOs; the encoder is still pre-op
    host.nmt(0x01)
    ids = [m.arbitration_id for m in host.sync()]
    assert sorted(ids) == [0x181, 0x182, 0x281]
    # heartbeats every 20 ms of rig time, with the NMT state (0x05 operational)
    for _ in range(40):
        host.sync()
    beats = [bytes(m.data) for m in host.frames if m.arbitration_id == 0x701]
    assert beats[0] == b"\x00" and beats[-1] == b"\x05" and len(beats) >= 3


def test_reset_node_boots_again_and_stop_silences_pdo_and_sdo(host: Host) -> None:
    started(host)
    host.nmt(0x02, DRIVE)  # stop
    assert [m.arbitration_id for m in host.sync()] == [0x182]
    sdo = host.send(0x600 + DRIVE, bytes((0x40, 0x00, 0x10, 0, 0, 0, 0, 0)))
    assert sdo == []  # STOPPED: no SDO
    assert host.nmt(0x81, DRIVE) == [host.frames[-1]]
    assert (host.frames[-1].arbitration_id, bytes(host.frames[-1].data)) == (0x701, b"\x00")
    sdo = host.send(0x600 + DRIVE, bytes((0x40, 0x00, 0x10, 0, 0, 0, 0, 0)))
    assert [m.arbitration_id for m in sdo] == [0x581]  # PRE-OPERATIONAL again: SDO served


# -- SDO, with canopen's own client ------------------------------------------------------


def test_sdo_upload_of_device_type_and_identity_with_canopens_remote_node() -> None:
    name = f"cia402-sdo-{os.getpid()}-{next(_channels)}"
    host_bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
    rig_bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
    rig = VirtualRig(rig_bus, "rig", clock="lockstep", protocol="cia402", own_bus=True)
    network = canopen.Network(host_bus)
    notifier = can.Notifier(host_bus, network.listeners, 0.05)
    rig.start()
    try:
        drive = canopen.RemoteNode(DRIVE, canopen.ObjectDictionary())
        encoder = canopen.RemoteNode(ENCODER, canopen.ObjectDictionary())
        network.add_node(drive)
        network.add_node(encoder)
        up = drive.sdo.upload
        assert struct.unpack("<I", up(0x1000, 0))[0] == 0x00020192
        assert struct.unpack("<I", encoder.sdo.upload(0x1000, 0))[0] == 0x00010196
        assert struct.unpack("<I", up(0x1018, 2))[0] == 0x50440402
        assert struct.unpack("<I", encoder.sdo.upload(0x1018, 2))[0] == 0x50450406
        assert struct.unpack("<I", up(0x6076, 0))[0] == 28200  # rig.toml [canopen]
        assert struct.unpack("<I", encoder.sdo.upload(0x6001, 0))[0] == 10000
        assert sw_state(struct.unpack("<H", up(0x6041, 0))[0]) == "SWITCH ON DISABLED"
        with pytest.raises(canopen.SdoAbortedError) as refused:
            drive.sdo.download(0x6060, 0, struct.pack("<b", 1))  # profile position
        assert refused.value.code == 0x06090030
        threads = threading.active_count()
        drive.sdo.download(0x1017, 0, struct.pack("<H", 5))  # canopen would start a thread
        assert threading.active_count() == threads
        assert struct.unpack("<H", up(0x1017, 0))[0] == 5
    finally:
        rig.stop()
        notifier.stop()
        rig.close()
        host_bus.shutdown()


# -- the CiA 402 state machine -------------------------------------------------------------


def test_the_enable_sequence_reaches_operation_enabled(host: Host) -> None:
    started(host)
    seen = host.enable()
    assert seen == ["SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON",
                    "OPERATION ENABLED"]
    # a stream of enable operation never enables a SWITCH_ON_DISABLED drive
    host.cycle(0x00)
    assert [host.state(host.cycle(0x0F)) for _ in range(3)] == ["SWITCH ON DISABLED"] * 3


def test_pdos_only_in_operational(host: Host) -> None:
    host.send(0x200 + DRIVE, struct.pack("<Hh", 0x06, 0))  # pre-operational: ignored
    host.sync()
    assert host.drive.health.dropped_by_state == 2
    started(host)
    host.enable()
    assert host.drive.state.name == "OPERATION_ENABLED"
    host.nmt(0x80, DRIVE)  # pre-operational while enabled: no PDO, and a quick stop
    assert host.drive.state.name == "QUICK_STOP_ACTIVE"
    assert [m.arbitration_id for m in host.sync()] == [0x182]  # the encoder's alone
    host.send(0x200 + DRIVE, struct.pack("<Hh", 0x0F, 500))
    assert host.drive.health.dropped_by_state == 4 and host.drive.demand <= 0.0
    for _ in range(100):  # the quick stop ends at rest
        host.sync()
    assert host.drive.state.name == "SWITCH_ON_DISABLED"
    host.nmt(0x01, DRIVE)  # operational again: RPDO1 acts as before
    assert host.enable()[-1] == "OPERATION ENABLED"


def pushed(states: list[RigState]) -> list[float]:
    """The cart positions from the first SYNC that saw the current on."""
    first = next(k for k, st in enumerate(states) if st.current != 0.0)
    return [st.x for st in states[first:]]


def test_a_target_torque_moves_the_cart_as_the_rig_protocol_current_does() -> None:
    """The same plant: 500 per-mille of 10 N on the paper profile is 0.5 A, and from the
    period it acts in on the cart moves exactly as under the rig protocol's 500 mA
    CURRENT_CMD (the CiA 402 drive acts at the next SYNC, one period later)."""
    h = Host("paper")
    try:
        canopen_truth = h.rig.record_truth()
        started(h)
        h.enable()
        for _ in range(200):
            h.cycle(0x0F, 500)
        assert h.drive.demand == pytest.approx(0.5, rel=1e-12)
        assert h.rig.plant.actuator.command == h.drive.demand
    finally:
        h.close()
    with LockstepSession("paper") as s:
        rig_truth = s.rig.record_truth()
        s.enable()
        for _ in range(200):
            s.cycle(500, enable=True)
    a, b = pushed(canopen_truth.states), pushed(rig_truth.states)
    assert len(a) > 150 and a[-1] > 0.01  # it moved, towards +x
    for xa, xb in zip(a, b, strict=False):
        assert math.isclose(xa, xb, rel_tol=1e-12, abs_tol=1e-15)


def test_quick_stop_brakes_to_rest_then_disables(host: Host) -> None:
    started(host)
    host.enable()
    for _ in range(150):
        host.cycle(0x0F, 700)  # 0.42 A of 28.2 N rated: the cart speeds up
    v0 = host.rig.truth().v
    assert v0 > 0.2
    states = []
    for _ in range(400):
        states.append(host.state(host.cycle(0x0B)))  # bit 2 low: quick stop
        if states[-1] == "SWITCH ON DISABLED":
            break
    # the synchronous RPDO acts at the next SYNC: the first TPDO still shows the old state
    assert states[:2] == ["OPERATION ENABLED", "QUICK STOP ACTIVE"]
    assert states[-1] == "SWITCH ON DISABLED"
    assert host.drive.quick_stops == ["rest"]
    assert abs(host.rig.truth().v) < 0.02
    assert host.drive.demand == 0.0


def test_an_over_current_fault_sends_emcy_and_needs_a_reset(host: Host) -> None:
    started(host)
    host.enable()
    host.cycle(0x0F, 5000)  # 5000 per-mille = 3.0 A > 2.4 A peak + 0.5 A margin
    states = [host.state(host.cycle(0x0F, 5000)) for _ in range(3)]
    assert states[0] == "FAULT REACTION ACTIVE" and states[-1] == "FAULT"
    assert host.emcy() == [(0x2310, 0x03)]
    assert host.drive.demand == 0.0
    assert host.state(host.cycle(0x0F)) == "FAULT"  # enable does not leave FAULT
    host.cycle(0x80)  # bit 7 rising edge
    assert host.state(host.cycle(0x00)) == "SWITCH ON DISABLED"
    assert host.emcy() == [(0x2310, 0x03), (0x0000, 0x00)]
    assert host.enable()[-1] == "OPERATION ENABLED"


def test_an_end_stop_hit_is_a_reference_limit_fault(host: Host) -> None:
    started(host)
    host.enable()
    for _ in range(3000):
        host.cycle(0x0F, 1500)
        if host.emcy():
            break
    assert host.emcy() == [(EmcyCode.REFERENCE_LIMIT, 0x21)]
    assert host.drive.state.name in ("FAULT_REACTION_ACTIVE", "FAULT")


def test_heartbeat_loss_quick_stops_disables_and_sends_emcy_within_the_consumer_time(
        host: Host) -> None:
    started(host)
    host.enable()
    while host.k < 100 or host.k % 10:  # ends on a cycle that sent the heartbeat
        host.cycle(0x0F, 500)
    last_beat = max(i for i, m in enumerate(host.frames) if m.arbitration_id == 0x77F) \
        if any(m.arbitration_id == 0x77F for m in host.frames) else None
    assert last_beat is None  # the host's own frames are not received by it
    t_last = host.rig.time  # the last heartbeat went out in this cycle (k % 10 == 0)
    assert host.k % 10 == 0
    states = []
    while not host.emcy() and host.rig.time < t_last + 0.2:
        states.append(host.state(host.cycle(0x0F, 500, heartbeat=False)))
    assert host.emcy() == [(0x8130, 0x11)]
    assert host.rig.time - t_last <= 0.050 + 1e-9  # 0x1016: 50 ms
    assert host.drive.state.name == "QUICK_STOP_ACTIVE"
    for _ in range(600):
        if host.state(host.cycle(0x0F, 500, heartbeat=False)) == "SWITCH ON DISABLED":
            break
    assert host.drive.state.name == "SWITCH_ON_DISABLED" and host.drive.demand == 0.0
    # the heartbeat back: EMCY reset, and the host may enable again
    host.send(0x700 + HOST, b"\x05")
    assert host.emcy()[-1] == (0x0000, 0x00)
    assert host.enable()[-1] == "OPERATION ENABLED"


def test_the_encoder_sends_the_angle_counts_modulo_one_revolution(host: Host) -> None:
    started(host)
    host.rig.place(0.1)
    got = host.cycle(0x00)
    counts = struct.unpack("<I", got[0x182])[0]
    cal = host.rig.encoder.sensor.angle_cal  # type: ignore[union-attr]
    assert 0 <= counts < 10000
    assert cal.to_counts(0.1) % 10000 == counts


# -- determinism ---------------------------------------------------------------------------


def scripted_run() -> list[tuple[int, bytes]]:
    h = Host()
    try:
        started(h)
        h.enable()
        for k in range(300):
            h.cycle(0x0F if k < 200 else 0x0B, 600 if k < 100 else -400)
        h.cycle(0x0F, 5000)
        for _ in range(5):
            h.cycle(0x80)
        threads = threading.active_count()
        return [(m.arbitration_id, bytes(m.data)) for m in h.frames] + [(-1, bytes((threads,)))]
    finally:
        h.close()


def test_a_lockstep_run_twice_gives_identical_frames_and_no_thread() -> None:
    before = threading.active_count()
    first = scripted_run()
    assert first == scripted_run()
    assert first[-1] == (-1, bytes((before,)))
    assert len(first) > 900  # boot-ups, heartbeats, 3 TPDOs a cycle, EMCYs


# -- the fault schedule's control faults ---------------------------------------------------


def test_a_scheduled_drive_fault_trips_the_cia402_drive_with_its_emcy() -> None:
    schedule = FaultSchedule.from_entries([
        {"fault": "drive_fault", "cause": "UNDERVOLTAGE", "start_cycle": 20, "duration": 30}])
    h = Host(faults=schedule)
    try:
        started(h)
        h.enable()
        states = [h.state(h.cycle(0x0F, 100)) for _ in range(25)]  # to rig cycle 28
        assert "FAULT" in states and h.emcy() == [(0x3220, 0x05)]
        h.cycle(0x80)  # the cause is still present (to cycle 50): no reset
        assert h.state(h.cycle(0x00)) == "FAULT"
        while h.rig.cycle < 50:
            h.cycle(0x00)
        h.cycle(0x80)
        assert h.state(h.cycle(0x00)) == "SWITCH ON DISABLED"
        assert h.emcy()[-1] == (0x0000, 0x00)
    finally:
        h.close()


def test_silence_keeps_every_canopen_frame_off_the_bus() -> None:
    schedule = FaultSchedule.from_entries([
        {"fault": "silence", "start_cycle": 5, "duration": 10}])
    h = Host(faults=schedule)
    try:
        started(h)
        counts = [len(h.cycle(0x06)) for _ in range(20)]
        assert counts[1:4] == [3, 3, 3] and set(counts[6:14]) == {0}
    finally:
        h.close()


# -- real time ---------------------------------------------------------------------------


@pytest.mark.realtime
def test_in_real_time_the_heartbeat_follows_the_rig_clock_on_the_rig_thread() -> None:
    name = f"cia402-rt-{os.getpid()}-{next(_channels)}"
    host_bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
    rig_bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
    rig = VirtualRig(rig_bus, "rig", clock="realtime", protocol="cia402", own_bus=True)
    rig.start()
    try:
        beats = []
        deadline = time.monotonic() + 2.0
        while len(beats) < 6 and time.monotonic() < deadline:
            msg = host_bus.recv(0.1)
            if msg is not None and msg.arbitration_id == 0x701:
                beats.append(msg.timestamp)
    finally:
        rig.close()
        host_bus.shutdown()
    assert len(beats) == 6
    gaps = [b - a for a, b in itertools.pairwise(beats[1:])]  # after the boot-up
    assert all(0.010 < g < 0.060 for g in gaps), gaps  # 20 ms, loosely (two CPU hogs)


def test_a_sync_without_the_counter_byte_is_no_period(host: Host) -> None:
    """The rig's clock takes DLC-1 SYNCs only (CiA 301 allows DLC 0 too): a host must send
    the counter (this is what the host adapter has to know)."""
    started(host)
    assert host.send(0x080, b"") == []
    assert host.rig.cycle == -1 and host.rig.health.streams["SYNC"].wrong_dlc == 1
    assert len(host.sync()) == 3


def sdo_write(h: Host, index: int, sub: int, value: int, size: int) -> bytes:
    """An expedited SDO download in raw frames (CiA 301); the server's answer."""
    ccs = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    req = struct.pack("<BHB", ccs, index, sub) + value.to_bytes(size, "little") \
        + bytes(4 - size)
    answer = [m for m in h.send(0x600 + DRIVE, req) if m.arbitration_id == 0x580 + DRIVE]
    assert len(answer) == 1
    return bytes(answer[0].data)


def test_a_mapping_written_by_sdo_in_pre_operational_is_what_the_drive_sends(
        host: Host) -> None:
    """The 8-byte TPDO1 (statusword, position actual, torque actual) and TPDO2 off: one
    drive frame a cycle instead of two (the bus-load remedy the host may choose)."""
    assert sdo_write(host, 0x1801, 1, 0x8000_0281, 4)[0] == 0x60  # TPDO2 not valid
    assert sdo_write(host, 0x1A00, 0, 0, 1)[0] == 0x60
    for sub, value in ((1, 0x6041_0010), (2, 0x6064_0020), (3, 0x6077_0010)):
        assert sdo_write(host, 0x1A00, sub, value, 4)[0] == 0x60
    assert sdo_write(host, 0x1A00, 0, 3, 1)[0] == 0x60
    started(host)
    host.rig.place(0.0, x=0.1)
    got = {m.arbitration_id: bytes(m.data) for m in host.sync()}
    assert sorted(got) == [0x181, 0x182]
    statusword, position, torque = struct.unpack("<HiH", got[0x181])
    assert sw_state(statusword) == "SWITCH ON DISABLED" and torque == 0
    assert position == round(0.1 * 1e6)  # [nodes] motor_counts_per_m


def test_a_refused_quick_stop_option_is_an_sdo_abort(host: Host) -> None:
    answer = sdo_write(host, 0x605A, 0, 5, 2)  # option 5 (stay in quick stop): not built
    assert answer[0] == 0x80 and struct.unpack_from("<I", answer, 4)[0] == 0x06090030
    assert sdo_write(host, 0x605A, 0, 0, 2)[0] == 0x60  # 0: disable drive function
    started(host)
    host.enable()
    host.cycle(0x0B)
    assert host.state(host.cycle(0x0B)) == "SWITCH ON DISABLED"  # no braking: off at once


def test_the_cia402_rig_needs_a_rated_torque_and_a_known_protocol_name() -> None:
    base = load_profile("rig")
    profile = dataclasses.replace(base, canopen=CanopenParams())
    bus = can.Bus(interface="virtual", channel=f"cia402-bad-{os.getpid()}", ignore_config=True)
    try:
        with pytest.raises(ValueError, match=r"\[canopen\] rated_torque_mNm"):
            VirtualRig(bus, profile, protocol="cia402")
        with pytest.raises(ValueError, match="unknown rig protocol 'canopen'; known: cia402, rig"):
            VirtualRig(bus, base, protocol="canopen")
    finally:
        bus.shutdown()


def test_the_canopen_profile_section_is_validated(tmp_path: Path) -> None:
    text = (Path(load_profile("rig").source)).read_text(encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("rated_torque_mNm = 28200",
                                "rated_torque_mNm = 28200\nencoder_node_id = 1"), encoding="utf-8")
    with pytest.raises(ProfileError, match=r"\[canopen\] encoder_node_id = 1.*drive_node_id"):
        load_profile(str(bad))
    bad.write_text(text.replace("rated_torque_mNm = 28200", "rated_torque_mNm = -1"),
                   encoding="utf-8")
    with pytest.raises(ProfileError, match="rated_torque_mNm"):
        load_profile(str(bad))


def test_an_angle_error_is_a_position_sensor_emcy_from_the_encoder(host: Host) -> None:
    started(host)
    encoder = host.rig.encoder
    assert isinstance(encoder, Cia406EncoderNode)
    host.rig.place(0.2)
    encoder.sensor.status = int(EncoderStatus.ANGLE_ERROR)  # what a diverged plant gives
    got = host.cycle(0x00)
    assert struct.unpack("<I", got[0x182])[0] == 0
    assert host.emcy(ENCODER) == [(0x7305, 0x01)]
    encoder.sensor.status = 0
    host.cycle(0x00)
    assert host.emcy(ENCODER) == [(0x7305, 0x01), (0x0000, 0x00)]

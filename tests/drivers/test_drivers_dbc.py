"""The DBC is loadable by external tools and the Python constants mirror it exactly."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import cantools
import pytest

from drivers import protocol
from drivers.frames import FrameTransmitter
from drivers.protocol import (
    MESSAGES,
    DriveFault,
    DriveState,
    EncoderStatus,
    EstopReason,
    EstopSource,
    dbc_path,
    load_dbc,
)

DB = load_dbc()
E2E_MESSAGES = [m for m in DB.messages if m.name != "SYNC"]
ESTOPS = [m for m in DB.messages if m.name.startswith("ESTOP_")]


def attributes(message: Any) -> dict[str, Any]:
    assert message.dbc is not None, message.name
    return dict(message.dbc.attributes)


def signal(message_name: str, signal_name: str) -> Any:
    return DB.get_message_by_name(message_name).get_signal_by_name(signal_name)


def test_dbc_is_installed_package_data_and_loads_strictly() -> None:
    path = dbc_path()
    assert path.name == "pendulum_rig.dbc" and path.is_file()
    plain = cantools.database.load_file(str(path), strict=True)
    assert isinstance(plain, cantools.database.can.Database)
    assert [m.name for m in plain.messages] == [m.name for m in DB.messages]


def test_nodes_and_one_sender_per_message() -> None:
    assert {n.name for n in DB.nodes} == {"HOST", "SENSOR", "DRIVE", "ESTOP_BUTTON"}
    node_names = {n.name for n in DB.nodes}
    for message in DB.messages:
        assert len(message.senders) == 1, message.name
        assert message.senders[0] in node_names
        for sig in message.signals:
            assert sig.receivers and set(sig.receivers) <= node_names, (message.name, sig.name)
    # Two nodes must never transmit the same identifier.
    assert len({m.frame_id for m in DB.messages}) == len(DB.messages)


@pytest.mark.parametrize("message", DB.messages, ids=lambda m: m.name)
def test_classic_base_frames_at_most_8_bytes(message: Any) -> None:
    assert not message.is_extended_frame
    assert not message.is_fd
    assert 0 <= message.frame_id <= 0x7FF
    assert 1 <= message.length <= 8
    last_bit = max(s.start + s.length for s in message.signals)
    assert last_bit <= 8 * message.length


@pytest.mark.parametrize("message", E2E_MESSAGES, ids=lambda m: m.name)
def test_e2e_signals_follow_the_layout_convention(message: Any) -> None:
    crc = message.get_signal_by_name("CRC")
    counter = message.get_signal_by_name("ALIVE_COUNTER")
    assert (crc.start, crc.length, crc.byte_order, crc.is_signed) == (0, 8, "little_endian", False)
    assert (counter.start, counter.length, counter.byte_order, counter.is_signed) == (
        8,
        4,
        "little_endian",
        False,
    )
    data_id = attributes(message)["E2EDataID"].value
    assert 0 < data_id <= 0xFFFF


def test_e2e_data_ids_are_unique_and_sync_has_none() -> None:
    ids = [attributes(m)["E2EDataID"].value for m in E2E_MESSAGES]
    assert len(set(ids)) == len(ids)
    sync = DB.get_message_by_name("SYNC")
    assert "E2EDataID" not in attributes(sync)
    assert [s.name for s in sync.signals] == ["CYCLE"]


def test_every_message_and_signal_is_documented_with_range() -> None:
    assert DB.buses[0].comment and DB.buses[0].baudrate == protocol.BITRATE
    for message in DB.messages:
        assert message.comment, message.name
        for sig in message.signals:
            assert sig.comment, (message.name, sig.name)
            assert sig.minimum is not None and sig.maximum is not None
    units = {
        ("ENCODER", "ANGLE"): "count",
        ("ENCODER", "CART_POSITION"): "count",
        ("CURRENT_CMD", "CURRENT"): "mA",
        ("DRIVE_STATUS", "CURRENT_MEASURED"): "mA",
    }
    for (message_name, signal_name), unit in units.items():
        assert signal(message_name, signal_name).unit == unit


def test_estops_share_one_layout_and_win_arbitration() -> None:
    def choices(sig: Any) -> tuple[tuple[int, str], ...]:
        return tuple((int(k), str(v)) for k, v in (sig.choices or {}).items())

    # one layout; ESTOP_HOST has its authentication tag after it (the only one the host
    # sends, and the only e-stop that can come from a host with a key)
    layouts = {
        tuple((s.name, s.start, s.length, s.is_signed, choices(s)) for s in m.signals
              if s.name != "AUTH_TAG")
        for m in ESTOPS
    }
    assert len(layouts) == 1
    assert [m.name for m in ESTOPS if "AUTH_TAG" in [s.name for s in m.signals]] == [
        "ESTOP_HOST"]
    assert {m.name for m in ESTOPS} == {"ESTOP_HOST", "ESTOP_BUTTON", "ESTOP_DRIVE"}
    others = [m.frame_id for m in DB.messages if m not in ESTOPS]
    assert max(m.frame_id for m in ESTOPS) < min(others)
    assert all(m.send_type == "Event" and m.cycle_time is None for m in ESTOPS)


@pytest.mark.parametrize(("name", "offset"), [
    ("CURRENT_CMD", protocol.CURRENT_CMD_TAG_OFFSET),
    ("ESTOP_HOST", protocol.ESTOP_HOST_TAG_OFFSET),
])
def test_auth_tag_fills_the_last_four_bytes(name: str, offset: int) -> None:
    """One layout with authentication on or off: the tag is the frame's last 4 bytes,
    after every other signal (which it covers), and the CRC covers it too."""
    message = DB.get_message_by_name(name)
    tag = message.get_signal_by_name("AUTH_TAG")
    assert (tag.start, tag.length, tag.byte_order, tag.is_signed) == (
        8 * offset, 8 * protocol.AUTH_TAG_BYTES, "little_endian", False)
    assert offset + protocol.AUTH_TAG_BYTES == message.length
    assert max(s.start + s.length for s in message.signals if s.name != "AUTH_TAG") <= 8 * offset
    crc_comment = message.get_signal_by_name("CRC").comment
    assert f"bytes 1..{message.length - 1} (the tag included)" in crc_comment


def test_drive_session_carries_the_nonce_and_says_what_fault_e2e_means() -> None:
    session = DB.get_message_by_name("DRIVE_SESSION")
    nonce = session.get_signal_by_name("SESSION_NONCE")
    assert (nonce.start, nonce.length, nonce.is_signed) == (16, 32, False)
    assert session.senders == ["DRIVE"] and session.send_type == "Event"
    e2e = DB.get_message_by_name("DRIVE_STATUS").get_signal_by_name("FAULT_E2E").comment
    assert "CURRENT_CMD integrity" in e2e and "AUTHENTICATION" in e2e
    assert "AUTHENTICATION" in {r.name for r in EstopReason}


def test_protocol_constants_mirror_the_dbc() -> None:
    assert {m.name for m in MESSAGES} == {m.name for m in DB.messages}
    for spec in MESSAGES:
        message = DB.get_message_by_name(spec.name)
        assert spec.frame_id == message.frame_id
        assert spec.dlc == message.length
        assert spec.sender == message.senders[0]
        attribute = attributes(message).get("E2EDataID")
        assert spec.data_id == (None if attribute is None else attribute.value)
        expected_cycle = None if message.cycle_time is None else message.cycle_time / 1000
        assert spec.cycle_time_s == expected_cycle


def test_field_ranges_mirror_the_dbc() -> None:
    angle, cart = signal("ENCODER", "ANGLE"), signal("ENCODER", "CART_POSITION")
    assert (angle.minimum, angle.maximum) == (
        protocol.ANGLE_COUNTS_MIN,
        protocol.ANGLE_COUNTS_MAX,
    )
    assert (cart.minimum, cart.maximum) == (protocol.CART_COUNTS_MIN, protocol.CART_COUNTS_MAX)
    for name, sig_name in (("CURRENT_CMD", "CURRENT"), ("DRIVE_STATUS", "CURRENT_MEASURED")):
        current = signal(name, sig_name)
        assert (current.minimum, current.maximum) == (
            protocol.CURRENT_MA_MIN,
            protocol.CURRENT_MA_MAX,
        )
    # The ranges the issue asks for: a 10000 counts/rev encoder, ±0.5 m at 1 µm/count.
    assert angle.maximum - angle.minimum + 1 >= 10000
    assert cart.minimum <= -500_000 and cart.maximum >= 500_000


def test_enums_mirror_the_value_tables() -> None:
    def table(message_name: str, signal_name: str) -> dict[int, str]:
        return {int(k): str(v) for k, v in signal(message_name, signal_name).choices.items()}

    assert table("DRIVE_STATUS", "STATE") == {s.value: s.name for s in DriveState}
    for message in ESTOPS:
        assert table(message.name, "SOURCE") == {s.value: s.name for s in EstopSource}
        assert table(message.name, "REASON") == {r.value: r.name for r in EstopReason}
    required = {
        "OPERATOR",
        "THETA_LIMIT",
        "CART_LIMIT",
        "CART_SPEED",
        "STALE_ENCODER",
        "E2E_ERRORS",
        "OVERRUN",
        "NON_FINITE_OUTPUT",
        "DRIVE_FAULT",
        "BUTTON",
        "WATCHDOG",
        "OTHER",
    }
    assert required <= {r.name for r in EstopReason}
    required_states = {
        "SWITCH_ON_DISABLED",
        "READY_TO_SWITCH_ON",
        "OPERATION_ENABLED",
        "QUICK_STOP_ACTIVE",
        "FAULT",
    }
    assert required_states <= {s.name for s in DriveState}


def test_bit_flags_mirror_the_one_bit_signals() -> None:
    for flag in EncoderStatus:
        sig = signal("ENCODER", flag.name or "")
        assert (sig.start, sig.length) == (12 + flag.value.bit_length() - 1, 1)
    for fault in DriveFault:
        sig = signal("DRIVE_STATUS", f"FAULT_{fault.name}")
        assert (sig.start, sig.length) == (16 + fault.value.bit_length() - 1, 1)
    required = {"WATCHDOG", "ESTOP", "OVERCURRENT", "E2E", "INTERNAL"}
    assert required <= {f.name for f in DriveFault}


def test_cantools_decode_command_reads_our_frames() -> None:
    tx = FrameTransmitter()
    frames = [
        tx.encoder(0, 7, -2500, 123_456)[0],
        tx.drive_status(DriveState.OPERATION_ENABLED, DriveFault.WATCHDOG, -1500)[0],
        tx.current_cmd(True, False, False, 2000)[0],
    ]
    # candump's format, the one `cantools decode` (and most CAN tooling) reads.
    lines = [
        f"  vcan0  {m.arbitration_id:03X}   [{m.dlc}]  " + " ".join(f"{b:02X}" for b in m.data)
        for m in frames
    ]
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc_path())],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    out = result.stdout
    assert "ENCODER(" in out and "ANGLE: -2500 count" in out and "SYNC_CYCLE: 7" in out
    assert "STATE: OPERATION_ENABLED" in out and "FAULT_WATCHDOG: 1" in out
    assert "CURRENT: 2000 mA" in out and "ENABLE: 1" in out


def test_readme_message_table_matches_the_dbc() -> None:
    readme = (Path(__file__).parents[2] / "drivers" / "README.md").read_text()
    rows = re.findall(
        r"^\| ([A-Z_]+) \| 0x([0-9A-F]{3}) \| (\d) \| ([A-Z_]+) \| ([^|]+) \|", readme, re.M
    )
    assert {row[0] for row in rows} == {m.name for m in DB.messages}
    for name, frame_id, dlc, sender, rate in rows:
        message = DB.get_message_by_name(name)
        assert (int(frame_id, 16), int(dlc), sender) == (
            message.frame_id,
            message.length,
            message.senders[0],
        )
        if message.cycle_time is None:
            assert rate.strip() == "event"
        else:
            hz = 1000 // message.cycle_time
            assert rate.strip().startswith("1 kHz" if hz == 1000 else f"{hz} Hz")

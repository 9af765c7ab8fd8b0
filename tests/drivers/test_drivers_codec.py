"""Hand codecs against cantools reading the DBC, clamping, and the can.Message helpers."""

from __future__ import annotations

import math
from typing import Any

import can
import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.codec import (
    CurrentCmdFrame,
    DriveSessionFrame,
    DriveStatusFrame,
    EncoderFrame,
    EstopFrame,
    Frame,
    SyncFrame,
    decode_current_cmd,
    decode_drive_session,
    decode_drive_status,
    decode_encoder,
    decode_estop,
    decode_estop_host,
    decode_sync,
    encode_current_cmd,
    encode_drive_session,
    encode_drive_status,
    encode_encoder,
    encode_estop,
    encode_sync,
    saturating_round,
)
from drivers.e2e import crc8
from drivers.frames import FrameReceiver, FrameTransmitter, make_message
from drivers.protocol import (
    ANGLE_COUNTS_MAX,
    ANGLE_COUNTS_MIN,
    CART_COUNTS_MAX,
    CART_COUNTS_MIN,
    CURRENT_MA_MAX,
    CURRENT_MA_MIN,
    ESTOP_BUTTON_ID,
    ESTOP_DRIVE_ID,
    ESTOP_HOST_ID,
    DriveFault,
    DriveState,
    EncoderStatus,
    EstopReason,
    EstopSource,
    dbc_path,
)

# Loaded straight from the file with cantools, independent of drivers' own loader.
_LOADED = cantools.database.load_file(str(dbc_path()))
assert isinstance(_LOADED, cantools.database.can.Database)
DB = _LOADED
NAMES = [m.name for m in DB.messages]
ESTOP_NAMES = {"ESTOP_HOST": ESTOP_HOST_ID, "ESTOP_BUTTON": ESTOP_BUTTON_ID}
ESTOP_NAMES["ESTOP_DRIVE"] = ESTOP_DRIVE_ID


Flags = type[EncoderStatus] | type[DriveFault]


def _bits(signals: dict[str, int], flags: Flags, prefix: str) -> int:
    return sum(signals[prefix + (f.name or "")] * f.value for f in flags)


def _unbits(mask: int, flags: Flags, prefix: str) -> dict[str, int]:
    return {prefix + (f.name or ""): int(bool(mask & f.value)) for f in flags}


def ours_encode(name: str, s: dict[str, int]) -> tuple[bytes, bool]:
    """Encode signal values (raw, as cantools names them) with the hand codec."""
    if name == "SYNC":
        return encode_sync(s["CYCLE"]), False
    if name == "ENCODER":
        status = _bits(s, EncoderStatus, "")
        return encode_encoder(
            s["ALIVE_COUNTER"], status, s["SYNC_CYCLE"], s["ANGLE"], s["CART_POSITION"]
        )
    if name == "CURRENT_CMD":
        return encode_current_cmd(
            s["ALIVE_COUNTER"],
            bool(s["ENABLE"]),
            bool(s["QUICK_STOP"]),
            bool(s["FAULT_RESET"]),
            s["CURRENT"],
            s["AUTH_TAG"].to_bytes(4, "little"),
            switch_on=bool(s["SWITCH_ON"]),
        )
    if name == "DRIVE_STATUS":
        faults = _bits(s, DriveFault, "FAULT_")
        return encode_drive_status(s["ALIVE_COUNTER"], s["STATE"], faults, s["CURRENT_MEASURED"])
    if name == "DRIVE_SESSION":
        return encode_drive_session(s["ALIVE_COUNTER"], s["SESSION_NONCE"])
    if name == "ESTOP_HOST":
        return encode_estop(ESTOP_HOST_ID, s["ALIVE_COUNTER"], s["SOURCE"], s["REASON"],
                            s["AUTH_TAG"].to_bytes(4, "little"))
    return encode_estop(ESTOP_NAMES[name], s["ALIVE_COUNTER"], s["SOURCE"], s["REASON"])


def ours_decode(name: str, payload: bytes) -> Frame | None:
    decoders = {
        "SYNC": decode_sync,
        "ENCODER": decode_encoder,
        "CURRENT_CMD": decode_current_cmd,
        "DRIVE_STATUS": decode_drive_status,
        "DRIVE_SESSION": decode_drive_session,
        "ESTOP_HOST": decode_estop_host,
    }
    return decoders.get(name, decode_estop)(payload)


def signals_of(frame: Frame, name: str) -> dict[str, int]:
    """The cantools view of one of our decoded frames of message ``name``."""
    if isinstance(frame, SyncFrame):
        return {"CYCLE": frame.cycle}
    if isinstance(frame, EncoderFrame):
        return {
            "CRC": frame.crc,
            "ALIVE_COUNTER": frame.counter,
            **_unbits(frame.status, EncoderStatus, ""),
            "SYNC_CYCLE": frame.cycle,
            "ANGLE": frame.angle_counts,
            "CART_POSITION": frame.cart_counts,
        }
    if isinstance(frame, CurrentCmdFrame):
        return {
            "CRC": frame.crc,
            "ALIVE_COUNTER": frame.counter,
            "ENABLE": int(frame.enable),
            "QUICK_STOP": int(frame.quick_stop),
            "FAULT_RESET": int(frame.fault_reset),
            "SWITCH_ON": int(frame.switch_on),
            "CURRENT": frame.current_mA,
            "AUTH_TAG": frame.tag,
        }
    if isinstance(frame, DriveStatusFrame):
        return {
            "CRC": frame.crc,
            "ALIVE_COUNTER": frame.counter,
            "STATE": frame.state,
            **_unbits(frame.faults, DriveFault, "FAULT_"),
            "CURRENT_MEASURED": frame.current_mA,
        }
    if isinstance(frame, DriveSessionFrame):
        return {"CRC": frame.crc, "ALIVE_COUNTER": frame.counter, "SESSION_NONCE": frame.nonce}
    tag = {"AUTH_TAG": frame.tag} if name == "ESTOP_HOST" else {}
    return {
        "CRC": frame.crc,
        "ALIVE_COUNTER": frame.counter,
        "SOURCE": frame.source,
        "REASON": frame.reason,
        **tag,
    }


def signal_values(message: Any) -> st.SearchStrategy[dict[str, int]]:
    """Random raw values for every signal, within the DBC's min/max."""
    return st.fixed_dictionaries(
        {s.name: st.integers(int(s.minimum), int(s.maximum)) for s in message.signals}
    )


def reference_crc(message: Any, payload: bytes) -> int:
    """CRC as the DBC describes it, data ID taken from the DBC attribute."""
    data_id = message.dbc.attributes["E2EDataID"].value
    return crc8(bytes((data_id & 0xFF, data_id >> 8)) + payload[1:])


def test_every_dbc_message_is_covered() -> None:
    assert sorted(NAMES) == sorted(["SYNC", "ENCODER", "CURRENT_CMD", "DRIVE_STATUS",
                                    "DRIVE_SESSION", *ESTOP_NAMES])


@pytest.mark.parametrize("name", NAMES)
@given(data=st.data())
def test_ours_encode_then_cantools_decode_agree(name: str, data: st.DataObject) -> None:
    message = DB.get_message_by_name(name)
    values = data.draw(signal_values(message))
    payload, clamped = ours_encode(name, values)
    assert not clamped
    assert len(payload) == message.length
    decoded = DB.decode_message(message.frame_id, payload, decode_choices=False, scaling=False)
    expected = dict(values)
    if "CRC" in expected:
        expected["CRC"] = reference_crc(message, payload)
    assert decoded == expected


@pytest.mark.parametrize("name", NAMES)
@given(data=st.data())
def test_cantools_encode_then_ours_decode_agree(name: str, data: st.DataObject) -> None:
    message = DB.get_message_by_name(name)
    values = data.draw(signal_values(message))  # any CRC value, right or wrong
    payload = DB.encode_message(name, values, scaling=False)
    frame = ours_decode(name, payload)
    assert frame is not None
    assert signals_of(frame, name) == values


@pytest.mark.parametrize("name", NAMES)
@given(data=st.data())
def test_cantools_built_frames_with_dbc_crc_pass_our_receiver(
    name: str, data: st.DataObject
) -> None:
    message = DB.get_message_by_name(name)
    values = data.draw(signal_values(message))
    if "CRC" in values:
        unprotected = DB.encode_message(name, values, scaling=False)
        values["CRC"] = reference_crc(message, unprotected)
    payload = DB.encode_message(name, values, scaling=False)
    frame = FrameReceiver().receive(make_message(message.frame_id, payload))
    assert frame is not None
    assert signals_of(frame, name) == values


@given(
    counter=st.integers(0, 15),
    status=st.integers(0, 15),
    cycle=st.integers(0, 255),
    angle=st.integers(ANGLE_COUNTS_MIN, ANGLE_COUNTS_MAX),
    cart=st.integers(CART_COUNTS_MIN, CART_COUNTS_MAX),
)
def test_encoder_round_trip(counter: int, status: int, cycle: int, angle: int, cart: int) -> None:
    payload, clamped = encode_encoder(counter, status, cycle, angle, cart)
    frame = decode_encoder(payload)
    assert not clamped
    assert frame is not None and frame[1:] == (counter, status, cycle, angle, cart)


# -- clamping ---------------------------------------------------------------------------

HUGE = st.integers(-(2**70), 2**70)


@given(angle=HUGE, cart=HUGE, status=HUGE)
def test_encoder_clamps_and_flags_out_of_range(angle: int, cart: int, status: int) -> None:
    payload, clamped = encode_encoder(0, status, 0, angle, cart)
    frame = decode_encoder(payload)
    assert frame is not None
    expect_angle = min(max(angle, ANGLE_COUNTS_MIN), ANGLE_COUNTS_MAX)
    expect_cart = min(max(cart, CART_COUNTS_MIN), CART_COUNTS_MAX)
    assert frame.angle_counts == expect_angle
    assert frame.cart_counts == expect_cart
    assert frame.status == status & 0x0F
    out_of_range = expect_angle != angle or expect_cart != cart or not 0 <= status <= 15
    assert clamped == out_of_range


@given(current=HUGE)
def test_current_cmd_clamps_and_flags(current: int) -> None:
    payload, clamped = encode_current_cmd(0, True, False, False, current)
    frame = decode_current_cmd(payload)
    assert frame is not None
    expected = min(max(current, CURRENT_MA_MIN), CURRENT_MA_MAX)
    assert frame.current_mA == expected
    assert clamped == (expected != current)


@given(state=HUGE, faults=HUGE, current=HUGE)
def test_drive_status_clamps_and_flags(state: int, faults: int, current: int) -> None:
    payload, clamped = encode_drive_status(0, state, faults, current)
    frame = decode_drive_status(payload)
    assert frame is not None
    state_ok = 0 <= state <= 7
    assert frame.state == (state if state_ok else DriveState.FAULT)
    assert frame.faults == faults & 0xFF
    assert frame.current_mA == min(max(current, CURRENT_MA_MIN), CURRENT_MA_MAX)
    in_range = state_ok and 0 <= faults <= 0xFF and CURRENT_MA_MIN <= current <= CURRENT_MA_MAX
    assert clamped == (not in_range)


@given(source=HUGE, reason=HUGE)
def test_estop_clamps_and_flags(source: int, reason: int) -> None:
    payload, clamped = encode_estop(ESTOP_BUTTON_ID, 0, source, reason)
    frame = decode_estop(payload)
    assert frame is not None
    source_ok, reason_ok = 0 <= source <= 3, 0 <= reason <= 255
    assert frame.source == (source if source_ok else EstopSource.UNKNOWN)
    assert frame.reason == (reason if reason_ok else EstopReason.OTHER)
    assert clamped == (not (source_ok and reason_ok))


def test_counters_and_cycles_wrap_instead_of_clamping() -> None:
    payload, clamped = encode_encoder(17, 0, 257, 0, 0)
    frame = decode_encoder(payload)
    assert not clamped
    assert frame is not None and (frame.counter, frame.cycle) == (1, 1)
    assert decode_sync(encode_sync(-1)) == SyncFrame(255)


def test_only_estop_host_carries_a_tag() -> None:
    host, _ = encode_estop(ESTOP_HOST_ID, 2, 1, 4, b"\x01\x02\x03\x04")
    assert len(host) == 7 and host[3:] == b"\x01\x02\x03\x04"
    frame = decode_estop_host(host)
    assert frame is not None and frame.tag == 0x04030201 and frame.reason == 4
    assert decode_estop_host(encode_estop(ESTOP_BUTTON_ID, 0, 2, 10)[0]) is None
    with pytest.raises(ValueError, match="carries no authentication tag"):
        encode_estop(ESTOP_DRIVE_ID, 0, 3, 9, b"\x01\x02\x03\x04")
    cmd, _ = encode_current_cmd(1, True, False, False, 5, b"\xaa\xbb\xcc\xdd")
    cmd_frame = decode_current_cmd(cmd)
    assert cmd_frame is not None and cmd_frame.tag == 0xDDCCBBAA and cmd[4:] == b"\xaa\xbb\xcc\xdd"


def test_encode_estop_refuses_a_non_estop_identifier() -> None:
    with pytest.raises(ValueError, match="not an e-stop identifier"):
        encode_estop(0x190, 0, 1, 1)
    with pytest.raises(ValueError, match="not an e-stop identifier"):
        FrameTransmitter().estop(0x080, 1)


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (0.4, (0, False)),
        (0.5, (0, False)),  # ties to even
        (1.5, (2, False)),
        (-2.5, (-2, False)),
        (32767.4, (32767, False)),
        (32767.6, (32767, True)),
        (-32768.4, (-32768, False)),
        (-1e300, (-32768, True)),
        (math.inf, (32767, True)),
        (-math.inf, (-32768, True)),
        (math.nan, (0, True)),
    ],
)
def test_saturating_round(value: float, expected: tuple[int, bool]) -> None:
    assert saturating_round(value, -32768, 32767) == expected


def test_saturating_round_nan_goes_to_the_bound_nearest_zero() -> None:
    assert saturating_round(math.nan, 5, 10) == (5, True)
    assert saturating_round(math.nan, -10, -5) == (-5, True)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_saturating_round_never_raises_and_stays_in_range(value: float) -> None:
    result, clamped = saturating_round(value, -100, 100)
    assert -100 <= result <= 100
    if math.isfinite(value) and -100 <= value <= 100:
        assert not clamped and abs(result - value) <= 0.5


@pytest.mark.parametrize("length", [0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
def test_decoders_return_none_on_wrong_length(length: int) -> None:
    data = bytes(length)
    for decode, dlc in (
        (decode_sync, 1),
        (decode_encoder, 8),
        (decode_current_cmd, 8),
        (decode_drive_status, 5),
        (decode_estop, 3),
        (decode_estop_host, 7),
        (decode_drive_session, 6),
    ):
        result = decode(data)
        assert (result is None) == (length != dlc)


# -- can.Message helpers ----------------------------------------------------------------


def test_make_message_is_a_classic_base_frame() -> None:
    msg = make_message(0x210, b"\x01\x02\x03\x04", timestamp=1.5)
    assert msg.arbitration_id == 0x210
    assert not msg.is_extended_id and not msg.is_fd and not msg.is_remote_frame
    assert msg.dlc == 4 and bytes(msg.data) == b"\x01\x02\x03\x04"
    assert msg.timestamp == 1.5


def test_receiver_dispatches_each_identifier_to_its_decoder() -> None:
    tx = FrameTransmitter()
    rx = FrameReceiver()
    sent = [
        (tx.sync(3), SyncFrame),
        (tx.encoder(0, 3, 1, 2)[0], EncoderFrame),
        (tx.current_cmd(True, False, False, 5)[0], CurrentCmdFrame),
        (tx.drive_status(4, 0, 5)[0], DriveStatusFrame),
        (tx.estop(ESTOP_HOST_ID, 1)[0], EstopFrame),
        (tx.estop(ESTOP_BUTTON_ID, 10)[0], EstopFrame),
        (tx.estop(ESTOP_DRIVE_ID, 9)[0], EstopFrame),
    ]
    for msg, kind in sent:
        assert isinstance(rx.receive(msg), kind)
    assert rx.health.good == len(sent) and rx.health.rejected == 0


def test_estop_source_follows_the_identifier() -> None:
    tx = FrameTransmitter()
    rx = FrameReceiver()
    for frame_id, source in (
        (ESTOP_HOST_ID, EstopSource.HOST),
        (ESTOP_BUTTON_ID, EstopSource.BUTTON),
        (ESTOP_DRIVE_ID, EstopSource.DRIVE),
    ):
        frame = rx.receive(tx.estop(frame_id, EstopReason.OPERATOR)[0])
        assert isinstance(frame, EstopFrame) and frame.source == source


def test_transmitter_keeps_one_alive_counter_per_identifier() -> None:
    tx = FrameTransmitter()
    host = [tx.estop(ESTOP_HOST_ID, 1)[0] for _ in range(3)]
    button = tx.estop(ESTOP_BUTTON_ID, 1)[0]
    assert [m.data[1] & 0x0F for m in host] == [0, 1, 2]
    assert button.data[1] & 0x0F == 0
    assert tx.counter(ESTOP_HOST_ID).value == 3


def test_frame_payload_deep_copies_to_an_independent_plain_bytearray() -> None:
    import copy

    from drivers.frames import FramePayload

    msg = make_message(0x210, bytes(range(8)))
    assert isinstance(msg.data, bytearray) and bytes(msg.data) == bytes(range(8))
    dup = copy.deepcopy(msg)
    assert type(dup.data) is bytearray and dup.data == msg.data
    dup.data[0] = 0xFF  # a receiver's copy is its own
    assert msg.data[0] == 0
    assert isinstance(msg.data, FramePayload)


def test_frames_cross_the_virtual_bus_unchanged() -> None:
    a = can.Bus(interface="virtual", channel="payload-test", ignore_config=True)
    b = can.Bus(interface="virtual", channel="payload-test", ignore_config=True)
    try:
        sent = make_message(0x190, bytes([1, 2, 3, 4, 5, 6, 7, 8]))
        a.send(sent)
        got = b.recv(1.0)
        assert got is not None and got is not sent
        assert got.arbitration_id == 0x190 and not got.is_extended_id
        assert bytes(got.data) == bytes([1, 2, 3, 4, 5, 6, 7, 8]) and got.dlc == 8
        got.data[0] = 0
        assert sent.data[0] == 1
    finally:
        a.shutdown()
        b.shutdown()


def test_make_message_builds_what_the_constructor_builds() -> None:
    # make_message fills the Message's slots itself (a third of the constructor's cost):
    # the same frame, attribute by attribute, as python-can's constructor makes
    import can

    from drivers.frames import FramePayload, make_message, same_message

    for frame_id, payload, ts in ((0x080, b"\x07", 0.0), (0x210, b"\x01\x02\x03\x04", 12.5),
                                  (0x7FF, b"", 3.0)):
        built = make_message(frame_id, payload, ts)
        ref = can.Message(timestamp=ts, arbitration_id=frame_id, data=FramePayload(payload),
                          is_extended_id=False)
        assert same_message(built, ref) and built.equals(ref)
        assert isinstance(built.data, FramePayload) and built.dlc == len(payload)
    assert not same_message(make_message(0x080, b"\x07"), make_message(0x081, b"\x07"))

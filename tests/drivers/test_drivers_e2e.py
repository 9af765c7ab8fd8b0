"""E2E protection: the CRC itself, the alive counter, and every receive-side fault class."""

from __future__ import annotations

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.codec import DriveStatusFrame, EncoderFrame, EstopFrame, encode_drive_status
from drivers.e2e import (
    CRC8_TABLE,
    AliveCounter,
    E2EReceiverState,
    LinkHealth,
    StreamHealth,
    crc8,
    data_id_seed,
    e2e_crc,
)
from drivers.frames import FrameReceiver, FrameTransmitter, make_message
from drivers.protocol import (
    CURRENT_CMD_ID,
    DRIVE_STATUS_DATA_ID,
    DRIVE_STATUS_ID,
    ENCODER_DATA_ID,
    ENCODER_ID,
    ESTOP_BUTTON_ID,
    ESTOP_HOST_ID,
    MESSAGES,
    MESSAGES_BY_ID,
    SYNC_ID,
)


def crc8_bitwise(data: bytes) -> int:
    """Reference CRC-8 SAE J1850, one bit at a time, independent of the table."""
    crc = 0xFF
    for byte in data:
        for bit in range(7, -1, -1):
            top = ((crc >> 7) ^ (byte >> bit)) & 1
            crc = (crc << 1) & 0xFF
            if top:
                crc ^= 0x1D
    return crc ^ 0xFF


# Check values of AUTOSAR's Crc_CalculateCRC8 (SWS CRC Library, SAE J1850 examples).
AUTOSAR_VECTORS = [
    (bytes.fromhex("00000000"), 0x59),
    (bytes.fromhex("F20183"), 0x37),
    (bytes.fromhex("0FAA0055"), 0x79),
    (bytes.fromhex("00FF5511"), 0xB8),
    (bytes.fromhex("332255AABBCCDDEEFF"), 0xCB),
    (bytes.fromhex("926B55"), 0x8C),
    (bytes.fromhex("FFFFFFFF"), 0x74),
]


@pytest.mark.parametrize(("data", "expected"), AUTOSAR_VECTORS)
def test_crc8_matches_autosar_check_values(data: bytes, expected: int) -> None:
    assert crc8(data) == expected


def test_crc8_catalogue_check_value() -> None:
    # CRC-8/SAE-J1850 in the CRC catalogue: check("123456789") = 0x4B.
    assert crc8(b"123456789") == 0x4B


def test_table_has_256_distinct_entries_and_matches_bitwise() -> None:
    assert len(CRC8_TABLE) == 256
    assert len(set(CRC8_TABLE)) == 256  # a CRC table is a permutation
    for byte in range(256):
        # Table entry = CRC register after one byte from a zero register.
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        assert CRC8_TABLE[byte] == reg


@given(st.binary(max_size=16))
def test_crc8_table_agrees_with_bitwise_reference(data: bytes) -> None:
    assert crc8(data) == crc8_bitwise(data)


@given(st.integers(0, 0xFFFF), st.binary(min_size=1, max_size=8))
def test_data_id_seed_is_the_crc_of_the_id_bytes_first(data_id: int, payload: bytes) -> None:
    expected = crc8_bitwise(bytes((data_id & 0xFF, data_id >> 8)) + payload[1:])
    assert e2e_crc(data_id_seed(data_id), payload) == expected


def test_data_id_seed_rejects_out_of_range() -> None:
    with pytest.raises(ValueError, match=r"0\.\.65535"):
        data_id_seed(0x10000)


def test_alive_counter_counts_0_to_15_and_wraps() -> None:
    counter = AliveCounter()
    assert [counter.next() for _ in range(18)] == [*range(16), 0, 1]
    assert AliveCounter(start=17).value == 1


# -- receive-side fault classes ---------------------------------------------------------


def encoder_frames(count: int, tx: FrameTransmitter | None = None) -> list[can.Message]:
    tx = tx or FrameTransmitter()
    return [tx.encoder(0, k, 100 + k, -5000 - k)[0] for k in range(count)]


def test_good_stream_is_accepted_and_counted() -> None:
    rx = FrameReceiver(["ENCODER"])
    frames = encoder_frames(40)  # more than 16: crosses the counter wrap twice
    decoded = [rx.receive(m) for m in frames]
    assert all(isinstance(f, EncoderFrame) for f in decoded)
    assert [f.angle_counts for f in decoded if isinstance(f, EncoderFrame)] == [
        100 + k for k in range(40)
    ]
    health = rx.health.stream("ENCODER")
    assert health.good == 40
    assert health.rejected == 0


def test_bad_crc_is_rejected_counted_and_does_not_move_the_counter() -> None:
    rx = FrameReceiver(["ENCODER"])
    first, second, third = encoder_frames(3)
    assert rx.receive(first) is not None
    corrupted = bytearray(second.data)
    corrupted[4] ^= 0x01  # one flipped bit in ANGLE
    assert rx.receive(make_message(ENCODER_ID, bytes(corrupted))) is None
    health = rx.health.stream("ENCODER")
    assert (health.bad_crc, health.rejected, health.good) == (1, 1, 1)
    # The good copy of the corrupted frame is still the expected successor.
    assert rx.receive(second) is not None
    assert rx.receive(third) is not None
    assert health.counter_jumps == 0


def test_crc_of_another_message_id_is_rejected() -> None:
    # A DRIVE_STATUS payload protected with the ENCODER data ID fails on the right ID:
    # the data ID is what ties a CRC to one message.
    good, _ = encode_drive_status(0, 4, 0, 100)
    forged = bytearray(good)
    forged[0] = e2e_crc(data_id_seed(ENCODER_DATA_ID), forged)
    rx = FrameReceiver(["DRIVE_STATUS"])
    assert rx.receive(make_message(DRIVE_STATUS_ID, good)) is not None
    rx.reset()
    assert rx.receive(make_message(DRIVE_STATUS_ID, bytes(forged))) is None
    assert rx.health.stream("DRIVE_STATUS").bad_crc == 1
    assert e2e_crc(data_id_seed(DRIVE_STATUS_DATA_ID), good) == good[0]


@pytest.mark.parametrize("length", [0, 1, 7, 9, 64])
def test_wrong_dlc_is_rejected_and_counted(length: int) -> None:
    rx = FrameReceiver(["ENCODER"])
    data = bytes(range(length))
    msg = can.Message(arbitration_id=ENCODER_ID, data=data, is_extended_id=False, is_fd=length > 8)
    assert rx.receive(msg) is None
    if length > 8:
        assert rx.health.bad_frame_type == 1
    else:
        assert rx.health.stream("ENCODER").wrong_dlc == 1
        assert rx.health.stream("ENCODER").rejected == 1


@pytest.mark.parametrize("gap", [1, 2, 5, 14])
def test_counter_jump_is_rejected_with_lost_count_then_resynchronises(gap: int) -> None:
    rx = FrameReceiver(["ENCODER"])
    frames = encoder_frames(gap + 3)
    assert rx.receive(frames[0]) is not None
    # Frames 1..gap never arrive.
    assert rx.receive(frames[gap + 1]) is None
    health = rx.health.stream("ENCODER")
    assert health.counter_jumps == 1
    assert health.lost_frames == gap
    assert health.rejected == 1
    # Resynchronised on the jump: the next frame in sequence is good again.
    assert rx.receive(frames[gap + 2]) is not None
    assert health.good == 2


def test_counter_jump_within_max_delta_is_accepted_but_counted() -> None:
    rx = FrameReceiver(["ENCODER"], max_delta=3)
    frames = encoder_frames(8)
    assert rx.receive(frames[0]) is not None
    assert rx.receive(frames[3]) is not None  # two lost, delta 3: accepted
    assert rx.receive(frames[7]) is None  # three lost, delta 4: beyond max_delta
    health = rx.health.stream("ENCODER")
    assert (health.counter_jumps, health.lost_frames) == (2, 5)
    assert (health.good, health.rejected) == (2, 1)


def test_repeated_counter_is_rejected_as_stale_or_replayed() -> None:
    rx = FrameReceiver(["ENCODER"])
    first, second = encoder_frames(2)
    assert rx.receive(first) is not None
    assert rx.receive(first) is None  # replay of the very same frame
    # A different sample with the same counter is stale too.
    tx = FrameTransmitter()
    stale = tx.encoder(0, 9, 999, 999)[0]  # counter 0 again
    assert rx.receive(stale) is None
    health = rx.health.stream("ENCODER")
    assert health.repeated_counter == 2
    assert health.rejected == 2
    assert rx.receive(second) is not None


def test_reset_accepts_any_counter_next() -> None:
    rx = FrameReceiver(["ENCODER"])
    frames = encoder_frames(10)
    assert rx.receive(frames[0]) is not None
    rx.reset("ENCODER")
    assert rx.receive(frames[9]) is not None
    assert rx.health.stream("ENCODER").counter_jumps == 0
    with pytest.raises(ValueError, match="does not listen"):
        rx.reset("SYNC")


@pytest.mark.parametrize("frame_id", [0x000, 0x7FF, 0x191, 0x123])
def test_unknown_id_is_counted_not_raised(frame_id: int) -> None:
    assert frame_id not in MESSAGES_BY_ID
    rx = FrameReceiver()
    assert rx.receive(make_message(frame_id, b"\x01\x02")) is None
    assert rx.health.unknown_id == 1
    assert rx.health.rejected == 1


def test_known_message_not_listened_to_is_ignored_not_an_error() -> None:
    rx = FrameReceiver(["DRIVE_STATUS"])
    assert rx.receive(encoder_frames(1)[0]) is None
    assert rx.health.ignored == 1
    assert rx.health.rejected == 0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"is_extended_id": True},
        {"is_remote_frame": True, "dlc": 8, "data": None},
        {"is_error_frame": True},
        {"is_fd": True},
    ],
)
def test_non_classic_frames_are_refused(kwargs: dict[str, object]) -> None:
    fields: dict[str, object] = {
        "arbitration_id": ENCODER_ID,
        "is_extended_id": False,
        "data": encoder_frames(1)[0].data,
    }
    fields.update(kwargs)
    rx = FrameReceiver()
    assert rx.receive(can.Message(**fields)) is None  # type: ignore[arg-type]
    assert rx.health.bad_frame_type == 1


def test_invalid_drive_state_is_rejected_as_invalid_value() -> None:
    # STATE is a 4-bit field; 8..15 mean nothing. Build it by hand with a valid CRC.
    payload = bytearray(5)
    payload[1] = 0x00 | (9 << 4)
    payload[0] = e2e_crc(data_id_seed(DRIVE_STATUS_DATA_ID), payload)
    rx = FrameReceiver(["DRIVE_STATUS"])
    assert rx.receive(make_message(DRIVE_STATUS_ID, bytes(payload))) is None
    health = rx.health.stream("DRIVE_STATUS")
    assert (health.invalid_value, health.rejected, health.bad_crc) == (1, 1, 0)


def test_estop_with_unknown_reason_is_still_accepted() -> None:
    tx = FrameTransmitter()
    msg, clamped = tx.estop(ESTOP_BUTTON_ID, 200)
    assert not clamped
    frame = FrameReceiver().receive(msg)
    assert isinstance(frame, EstopFrame) and frame.reason == 200


def test_sync_has_no_e2e_but_a_dlc_check() -> None:
    rx = FrameReceiver(["SYNC"])
    tx = FrameTransmitter()
    for cycle in (5, 5, 200):  # repeats are fine: SYNC carries no alive counter
        assert rx.receive(tx.sync(cycle)) is not None
    assert rx.receive(make_message(SYNC_ID, b"\x01\x02")) is None
    health = rx.health.stream("SYNC")
    assert (health.good, health.wrong_dlc) == (3, 1)


@given(
    frame_id=st.sampled_from([m.frame_id for m in MESSAGES if m.data_id is not None]),
    garbage=st.binary(min_size=0, max_size=8),
)
def test_garbage_bytes_on_protected_ids_never_raise_and_are_counted(
    frame_id: int, garbage: bytes
) -> None:
    spec = MESSAGES_BY_ID[frame_id]
    rx = FrameReceiver()
    result = rx.receive(make_message(frame_id, garbage))
    health = rx.health.stream(spec.name)
    if len(garbage) != spec.dlc:
        assert result is None and health.wrong_dlc == 1
    elif e2e_crc(data_id_seed(spec.data_id or 0), garbage) != garbage[0]:
        assert result is None and health.bad_crc == 1
    else:
        # 1 in 256 garbage frames carry a matching CRC by chance: then they are
        # accepted (first frame, no counter history) unless a field is invalid.
        assert (result is not None) == (health.good == 1)
    assert health.good + health.rejected == 1


@given(
    arbitration_id=st.integers(0, 0x1FFFFFFF),
    extended=st.booleans(),
    remote=st.booleans(),
    error=st.booleans(),
    data=st.binary(max_size=64),
)
def test_receive_never_raises_on_any_frame(
    arbitration_id: int, extended: bool, remote: bool, error: bool, data: bytes
) -> None:
    if not extended:
        arbitration_id &= 0x7FF
    msg = can.Message(
        arbitration_id=arbitration_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=error,
        is_fd=len(data) > 8,
        data=data,
    )
    rx = FrameReceiver()
    rx.receive(msg)
    counts = rx.health.as_dict()
    # Exactly one verdict per frame.
    assert counts["good"] + counts["rejected"] + counts["ignored"] == 1


def test_link_health_as_dict_is_flat_and_consistent() -> None:
    health = LinkHealth(["ENCODER", "SYNC"])
    rx = FrameReceiver(["ENCODER", "SYNC"], health=health)
    frames = encoder_frames(3)
    rx.receive(frames[0])
    rx.receive(frames[0])  # repeated
    rx.receive(frames[2])  # jump, one lost
    rx.receive(make_message(0x555, b""))
    snapshot = health.as_dict()
    assert snapshot["ENCODER.good"] == 1
    assert snapshot["ENCODER.repeated_counter"] == 1
    assert snapshot["ENCODER.lost_frames"] == 1
    assert snapshot["unknown_id"] == 1
    assert snapshot["rejected"] == 3
    assert snapshot["good"] == 1
    assert snapshot["SYNC.good"] == 0
    assert all(isinstance(v, int) for v in snapshot.values())
    assert set(StreamHealth().as_dict()) <= set(snapshot)
    with pytest.raises(ValueError, match="unknown counter"):
        health.total("nonsense")


def test_link_health_refused_is_the_sum_the_rejected_count_stands_for() -> None:
    # `refused` (the loop's every-cycle read) is kept by the counts that make it up; it
    # must always equal unknown_id + bad_frame_type + every stream's rejected
    health = LinkHealth(["ENCODER"])

    def total() -> int:
        return (health.unknown_id + health.bad_frame_type
                + sum(s.rejected for s in health.streams.values()))

    assert health.refused == health.rejected == total() == 0
    health.unknown_id += 2
    health.bad_frame_type += 1
    health.stream("ENCODER").rejected += 3
    later = health.stream("DRIVE_STATUS")  # a stream made after the start counts too
    later.rejected += 4
    later.rejected -= 1  # (a count set back, e.g. by a test, moves the total back)
    health.stream("ENCODER").good += 5  # not a refusal
    health.foreign += 7  # not in rejected (the supervisor judges it on its own)
    assert health.refused == health.rejected == total() == 2 + 1 + 3 + 3
    assert health.as_dict()["rejected"] == health.refused
    alone = StreamHealth()  # a stream of no link counts for itself only
    alone.rejected += 1
    assert alone.rejected == 1 and health.refused == 9


def test_receiver_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown message name"):
        FrameReceiver(["ENCODERS"])
    with pytest.raises(ValueError, match="max_delta"):
        FrameReceiver(max_delta=16)
    with pytest.raises(ValueError, match="max_delta"):
        E2EReceiverState(ENCODER_DATA_ID, StreamHealth(), max_delta=0)


def test_two_receivers_judge_independently() -> None:
    a, b = FrameReceiver(["ENCODER"]), FrameReceiver(["ENCODER"])
    frames = encoder_frames(3)
    for msg in frames:
        assert a.receive(msg) is not None
    assert b.receive(frames[2]) is not None  # b never saw 0 and 1: first frame is fine
    assert b.health.stream("ENCODER").counter_jumps == 0


def test_drive_status_decode_keeps_raw_fields() -> None:
    tx = FrameTransmitter()
    msg, _ = tx.drive_status(7, 0b1010_0001, -1234)
    frame = FrameReceiver().receive(msg)
    assert isinstance(frame, DriveStatusFrame)
    assert (frame.state, frame.faults, frame.current_mA) == (7, 0b1010_0001, -1234)


def test_estop_after_a_gap_or_sender_restart_is_accepted_but_counted() -> None:
    rx = FrameReceiver()
    button = FrameTransmitter()
    first = button.estop(ESTOP_BUTTON_ID, 10)[0]
    for _ in range(4):  # four presses the host never saw
        button.estop(ESTOP_BUTTON_ID, 10)
    after_gap = button.estop(ESTOP_BUTTON_ID, 10)[0]
    assert rx.receive(first) is not None
    assert rx.receive(after_gap) is not None
    restarted = FrameTransmitter().estop(ESTOP_BUTTON_ID, 10)[0]  # counter back to 0
    assert rx.receive(restarted) is not None
    health = rx.health.stream("ESTOP_BUTTON")
    assert (health.good, health.rejected, health.counter_jumps) == (3, 0, 2)
    assert health.lost_frames == 4 + 10  # 0 → 5 lost 4; 5 → 0 looks like 10 lost
    # A repeated counter is acted on too (counted): a restarted sender's first stop may
    # carry the very counter heard last, and a stop acted on twice is still a stop. A bad
    # CRC is refused.
    assert rx.receive(restarted) is not None
    corrupted = bytearray(restarted.data)
    corrupted[2] ^= 0x01
    assert rx.receive(make_message(ESTOP_BUTTON_ID, bytes(corrupted))) is None
    assert (health.repeated_counter, health.bad_crc, health.rejected) == (1, 1, 1)


def test_a_restarted_senders_stop_with_the_last_heard_counter_is_acted_on() -> None:
    rx = FrameReceiver(["ESTOP_HOST"])
    before = FrameTransmitter()
    for _ in range(3):
        assert rx.receive(before.estop(ESTOP_HOST_ID, 1)[0]) is not None  # counters 0, 1, 2
    after = FrameTransmitter()  # the host restarted: 0, 1, 2 again
    got = [rx.receive(after.estop(ESTOP_HOST_ID, 1)[0]) for _ in range(3)]
    assert all(f is not None for f in got)  # counter 2 repeats the last one heard


def test_a_late_old_frame_does_not_knock_a_good_stream_out_of_step() -> None:
    rx = FrameReceiver(["ENCODER"])
    frames = encoder_frames(10)
    for f in frames[:6]:
        assert rx.receive(f) is not None
    assert rx.receive(frames[3]) is None  # an old frame arrives late (a jump back)
    for f in frames[6:]:  # the genuine stream goes on, every frame accepted
        assert rx.receive(f) is not None
    health = rx.health.stream("ENCODER")
    assert (health.good, health.rejected, health.lost_frames) == (10, 1, 0)


def test_every_frame_echoed_late_leaves_the_genuine_stream_accepted() -> None:
    rx = FrameReceiver(["ENCODER"])
    frames = encoder_frames(30)
    accepted = 0
    for k, f in enumerate(frames):
        accepted += rx.receive(f) is not None
        if k > 0:
            assert rx.receive(frames[k - 1]) is None  # the echo of the one before
    assert accepted == 30


def test_event_streams_can_be_made_strict() -> None:
    rx = FrameReceiver(["ESTOP_HOST"], event_max_delta=1)
    tx = FrameTransmitter()
    frames = [tx.estop(ESTOP_HOST_ID, 1)[0] for _ in range(3)]
    assert rx.receive(frames[0]) is not None
    assert rx.receive(frames[2]) is None
    assert rx.health.stream("ESTOP_HOST").counter_jumps == 1


# -- a second sender: one alive counter, two payloads ------------------------------------


def _command(counter: int, current_mA: int) -> can.Message:
    """A valid CURRENT_CMD with this counter (CRC computed), enabled, as anyone can build."""
    from drivers.codec import encode_current_cmd

    payload, _ = encode_current_cmd(counter, True, False, False, current_mA, switch_on=True)
    return make_message(CURRENT_CMD_ID, payload)


def test_the_counter_following_sender_collides_with_the_hosts_next_frame() -> None:
    # The host sends counters 0, 1, 2, ...; a foreign node sends the counter after each
    # host frame it hears (+150 mA). Its frame is intact and in sequence, so it is
    # accepted; the host's own next frame then repeats that counter with other bytes.
    watching = FrameReceiver(["CURRENT_CMD"], second_sender=["CURRENT_CMD"])
    plain = FrameReceiver(["CURRENT_CMD"])
    for rx in (watching, plain):
        assert rx.receive(_command(0, 100)) is not None  # the host's 0
        assert rx.receive(_command(1, 250)) is not None  # the foreign 1, accepted
        assert rx.receive(_command(1, 100)) is None  # the host's 1: refused
    seen = watching.health.stream("CURRENT_CMD")
    assert (seen.second_sender, seen.repeated_counter, seen.rejected) == (1, 0, 1)
    # a receiver that does not look (the host's) judges as it always did
    unseen = plain.health.stream("CURRENT_CMD")
    assert (unseen.second_sender, unseen.repeated_counter, unseen.rejected) == (0, 1, 1)


def test_a_duplicate_is_no_second_sender() -> None:
    rx = FrameReceiver(["CURRENT_CMD"], second_sender=["CURRENT_CMD"])
    frame = _command(4, 300)
    assert rx.receive(frame) is not None
    assert rx.receive(make_message(CURRENT_CMD_ID, bytes(frame.data))) is None  # same bytes
    health = rx.health.stream("CURRENT_CMD")
    assert (health.repeated_counter, health.second_sender, health.rejected) == (1, 0, 1)
    # after a jump is resolved the comparison is with the frame accepted last
    assert rx.receive(_command(7, 300)) is None  # a jump: rejected, a candidate
    assert rx.receive(_command(8, 300)) is not None  # it was real: accepted
    assert rx.receive(_command(8, 301)) is None
    assert health.second_sender == 1
    rx.reset("CURRENT_CMD")  # a deliberate restart forgets the payload too
    assert rx.receive(_command(8, 999)) is not None
    assert health.second_sender == 1


def test_an_estop_with_a_second_sender_is_still_a_stop_and_counted() -> None:
    rx = FrameReceiver(["ESTOP_HOST"], second_sender=["ESTOP_HOST"])
    tx, foreign = FrameTransmitter(), FrameTransmitter()
    assert rx.receive(tx.estop(ESTOP_HOST_ID, 3)[0]) is not None
    assert rx.receive(tx.estop(ESTOP_HOST_ID, 3)[0]) is not None  # counter 1
    # another node's ESTOP_HOST with counter 1 and another reason: acted on, and counted
    foreign.estop(ESTOP_HOST_ID, 3)
    assert rx.receive(foreign.estop(ESTOP_HOST_ID, 9)[0]) is not None
    health = rx.health.stream("ESTOP_HOST")
    assert (health.second_sender, health.good, health.rejected) == (1, 3, 0)


@pytest.mark.parametrize(("names", "watched"), [(["SYNC", "ENCODER"], ["SYNC"]),
                                               (["ENCODER"], ["CURRENT_CMD"])])
def test_second_sender_needs_a_protected_message_it_listens_to(
        names: list[str], watched: list[str]) -> None:
    with pytest.raises(ValueError, match=f"second_sender \\['{watched[0]}'\\]"):
        FrameReceiver(names, second_sender=watched)


def test_a_sender_two_frames_ahead_collides_within_the_horizon() -> None:
    # foreign n+1 and n+2 right after the host's n: the host's n+1 is refused as an old
    # frame, its n+2 would follow on from it; both repeat counters accepted 1-2 ms ago
    # with other bytes
    rx = FrameReceiver(["CURRENT_CMD"], second_sender=["CURRENT_CMD"],
                       second_sender_horizon=0.008)
    assert rx.receive(_command(0, 100), 0.000) is not None  # the host's 0
    assert rx.receive(_command(1, 250), 0.0001) is not None  # foreign 1 and 2
    assert rx.receive(_command(2, 250), 0.0002) is not None
    assert rx.receive(_command(1, 100), 0.001) is None  # the host's 1: collides
    assert rx.receive(_command(2, 100), 0.002) is None  # and its 2
    health = rx.health.stream("CURRENT_CMD")
    assert health.second_sender == 2


def test_a_lossy_sender_reusing_its_counters_is_no_second_sender() -> None:
    # one frame a period, every 7th lost: each counter comes back 16 periods later,
    # beyond the 8-period horizon, with other bytes (another current)
    rx = FrameReceiver(["CURRENT_CMD"], second_sender=["CURRENT_CMD"],
                       second_sender_horizon=0.008)
    for k in range(200):
        if k % 7 != 3:
            rx.receive(_command(k % 16, k), k * 1e-3)
    health = rx.health.stream("CURRENT_CMD")
    lost = [k for k in range(200) if k % 7 == 3]
    assert lost[-1] == 199  # the last one is never seen as lost: nothing follows it
    assert health.second_sender == 0 and health.lost_frames == len(lost) - 1

"""Hand-written hot-path codecs for every rig message (layouts of ``pendulum_rig.dbc``).

Each ``encode_*`` takes raw wire integers, **clamps** anything outside the DBC range of
its field and returns ``(payload, clamped)``; it never raises for a value. CURRENT_CMD
and ESTOP_HOST carry an authentication tag (``AUTH_TAG``, 4 bytes, zero unless given);
:func:`protect` seals a payload whose tag :mod:`drivers.secoc` computed after encoding.
Alive counter and SYNC cycle are modular and are wrapped (``& 0x0F``, ``& 0xFF``)
instead. Each ``decode_*`` returns a small NamedTuple of raw integers, or None when the
payload length is wrong; it never raises and does **not** judge CRC or counter: that is
:class:`drivers.frames.FrameReceiver`'s job (the raw decode exists so that tools and the
cantools agreement test can see the CRC and counter fields as sent).

All multi-byte fields are little-endian (DBC byte order ``@1``, Intel). Frames built here
are byte-identical to ``cantools`` encoding the same signal values.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from drivers.e2e import CRC8_TABLE, CRC8_XOR_OUT, data_id_seed
from drivers.protocol import (
    ANGLE_COUNTS_MAX,
    ANGLE_COUNTS_MIN,
    AUTH_TAG_BYTES,
    CART_COUNTS_MAX,
    CART_COUNTS_MIN,
    CURRENT_CMD_DATA_ID,
    CURRENT_CMD_DLC,
    CURRENT_MA_MAX,
    CURRENT_MA_MIN,
    DRIVE_SESSION_DATA_ID,
    DRIVE_SESSION_DLC,
    DRIVE_STATUS_DATA_ID,
    DRIVE_STATUS_DLC,
    ENCODER_DATA_ID,
    ENCODER_DLC,
    ESTOP_BUTTON_DATA_ID,
    ESTOP_BUTTON_ID,
    ESTOP_DLC,
    ESTOP_DRIVE_DATA_ID,
    ESTOP_DRIVE_ID,
    ESTOP_HOST_DATA_ID,
    ESTOP_HOST_DLC,
    ESTOP_HOST_ID,
    SYNC_DLC,
    DriveState,
    EstopReason,
    EstopSource,
)


class SyncFrame(NamedTuple):
    """SYNC (0x080): ``cycle`` 0..255."""

    cycle: int


class EncoderFrame(NamedTuple):
    """ENCODER (0x190): raw counts as sampled on SYNC ``cycle``.

    ``status`` is a :class:`drivers.protocol.EncoderStatus` bit mask (0..15),
    ``angle_counts`` is -32768..32767, ``cart_counts`` is -8388608..8388607.
    """

    crc: int
    counter: int
    status: int
    cycle: int
    angle_counts: int
    cart_counts: int


class CurrentCmdFrame(NamedTuple):
    """CURRENT_CMD (0x210): the host's command; ``current_mA`` in mA, -32768..32767;
    ``tag`` the AUTH_TAG signal (bytes 4..7 read little-endian; 0 without authentication).

    ``switch_on`` (bit 15) is last so that the fields before it keep their places."""

    crc: int
    counter: int
    enable: bool
    quick_stop: bool
    fault_reset: bool
    current_mA: int
    tag: int
    switch_on: bool


class DriveStatusFrame(NamedTuple):
    """DRIVE_STATUS (0x290): ``state`` (:class:`DriveState` value, 0..15 on the wire),
    ``faults`` (:class:`DriveFault` mask, 0..255), measured ``current_mA`` in mA."""

    crc: int
    counter: int
    state: int
    faults: int
    current_mA: int


class EstopFrame(NamedTuple):
    """ESTOP_HOST/BUTTON/DRIVE (0x010..0x012): ``source`` (:class:`EstopSource`, 0..15 on
    the wire) and ``reason`` (:class:`EstopReason`, 0..255); ``tag`` ESTOP_HOST's AUTH_TAG
    (bytes 3..6 read little-endian; 0 on the two frames that carry none)."""

    crc: int
    counter: int
    source: int
    reason: int
    tag: int


class DriveSessionFrame(NamedTuple):
    """DRIVE_SESSION (0x291): the drive's authentication session ``nonce``, 0..2³²-1."""

    crc: int
    counter: int
    nonce: int


Frame = (SyncFrame | EncoderFrame | CurrentCmdFrame | DriveStatusFrame | EstopFrame
         | DriveSessionFrame)

#: The AUTH_TAG of a frame sent without authentication.
NO_TAG = bytes(AUTH_TAG_BYTES)

#: The decoders build their frames with ``tuple.__new__`` in field order: a NamedTuple's
#: generated ``__new__`` costs ~1 µs a call on the CI machine, and every frame of both
#: sides of the bus is decoded once (tests check each decoder against cantools).
_new = tuple.__new__

# Tail structs hold bytes 1..DLC-1 (what the CRC covers); full structs hold the whole
# payload. The 24-bit cart position travels as a low uint16 plus a signed high byte,
# which gives the sign extension for free on decode.
_SYNC = struct.Struct("<B")
_ENCODER_TAIL = struct.Struct("<BBhHb")
_ENCODER_FULL = struct.Struct("<BBBhHb")
_CURRENT_CMD_TAIL = struct.Struct("<Bh")  # bytes 1..3: what the tag covers
_CURRENT_CMD_FULL = struct.Struct("<BBhI")
_DRIVE_STATUS_TAIL = struct.Struct("<BBh")
_DRIVE_STATUS_FULL = struct.Struct("<BBBh")
_ESTOP_TAIL = struct.Struct("<BB")  # bytes 1..2 (ESTOP_HOST: what the tag covers)
_ESTOP_FULL = struct.Struct("<BBB")
_ESTOP_HOST_FULL = struct.Struct("<BBBI")
_DRIVE_SESSION_TAIL = struct.Struct("<BI")
_DRIVE_SESSION_FULL = struct.Struct("<BBI")

_SYNC_PACK = _SYNC.pack
_SYNC_UNPACK = _SYNC.unpack
_ENCODER_PACK = _ENCODER_TAIL.pack
_ENCODER_UNPACK = _ENCODER_FULL.unpack
_CURRENT_CMD_PACK = _CURRENT_CMD_TAIL.pack
_CURRENT_CMD_UNPACK = _CURRENT_CMD_FULL.unpack
_DRIVE_STATUS_PACK = _DRIVE_STATUS_TAIL.pack
_DRIVE_STATUS_UNPACK = _DRIVE_STATUS_FULL.unpack
_ESTOP_PACK = _ESTOP_TAIL.pack
_ESTOP_UNPACK = _ESTOP_FULL.unpack
_ESTOP_HOST_UNPACK = _ESTOP_HOST_FULL.unpack
_DRIVE_SESSION_PACK = _DRIVE_SESSION_TAIL.pack
_DRIVE_SESSION_UNPACK = _DRIVE_SESSION_FULL.unpack

_ONE_BYTE: tuple[bytes, ...] = tuple(bytes((i,)) for i in range(256))
_T = CRC8_TABLE
_XO = CRC8_XOR_OUT

ENCODER_SEED = data_id_seed(ENCODER_DATA_ID)
CURRENT_CMD_SEED = data_id_seed(CURRENT_CMD_DATA_ID)
DRIVE_STATUS_SEED = data_id_seed(DRIVE_STATUS_DATA_ID)
DRIVE_SESSION_SEED = data_id_seed(DRIVE_SESSION_DATA_ID)
#: CRC seed of each e-stop identifier (each has its own data ID).
ESTOP_SEEDS: dict[int, int] = {
    ESTOP_HOST_ID: data_id_seed(ESTOP_HOST_DATA_ID),
    ESTOP_BUTTON_ID: data_id_seed(ESTOP_BUTTON_DATA_ID),
    ESTOP_DRIVE_ID: data_id_seed(ESTOP_DRIVE_DATA_ID),
}

_STATE_MAX = max(DriveState)
_SOURCE_MAX = max(EstopSource)
_REASON_MAX = 0xFF


def _protect(seed: int, tail: bytes) -> bytes:
    """Prepend the E2E CRC of ``tail`` (bytes 1..) under the data ID ``seed``."""
    crc = seed
    for byte in tail:
        crc = _T[crc ^ byte]
    return _ONE_BYTE[crc ^ _XO] + tail


def protect(seed: int, tail: bytes) -> bytes:
    """A whole payload: the E2E CRC of ``tail`` (bytes 1..DLC-1, a tag included) under the
    data ID ``seed`` (:func:`drivers.e2e.data_id_seed`, e.g. :data:`CURRENT_CMD_SEED`),
    then ``tail``. What :mod:`drivers.secoc` seals a tagged frame with."""
    return _protect(seed, tail)


def saturating_round(value: float, lo: int, hi: int) -> tuple[int, bool]:
    """Round a float to the nearest integer (ties to even) and clamp it to ``lo..hi``.

    The safe way to turn an SI-derived float into a wire integer: it never raises.

    Args:
        value: the value to convert; NaN gives 0 (or the bound nearest to 0), ±inf
            gives the bound.
        lo: smallest allowed result.
        hi: largest allowed result.

    Returns:
        ``(integer, clamped)``; ``clamped`` is True if the value was non-finite or out
        of range.
    """
    if value != value:  # NaN: no direction to saturate towards, so the neutral value
        return min(max(0, lo), hi), True
    if value <= lo - 0.5:
        return lo, True
    if value >= hi + 0.5:
        return hi, True
    # Strictly inside (lo - 0.5, hi + 0.5) the nearest integer is within lo..hi.
    return round(value), False


def encode_sync(cycle: int) -> bytes:
    """Encode SYNC.

    Args:
        cycle: host cycle counter; wrapped modulo 256.

    Returns:
        The 1-byte payload.
    """
    return _SYNC_PACK(cycle & 0xFF)


def decode_sync(data: bytes | bytearray) -> SyncFrame | None:
    """Decode SYNC; None if the payload is not 1 byte."""
    if len(data) != SYNC_DLC:
        return None
    return _new(SyncFrame, _SYNC_UNPACK(data))


def encode_encoder(
    counter: int, status: int, cycle: int, angle_counts: int, cart_counts: int
) -> tuple[bytes, bool]:
    """Encode ENCODER with its E2E CRC.

    Args:
        counter: alive counter, wrapped modulo 16.
        status: :class:`EncoderStatus` mask; bits above the low 4 are dropped (clamped).
        cycle: the SYNC cycle answered, wrapped modulo 256.
        angle_counts: pendulum angle, clamped to -32768..32767.
        cart_counts: cart position, clamped to -8388608..8388607.

    Returns:
        ``(8-byte payload, clamped)``.
    """
    clamped = False
    if status & ~0x0F:
        status &= 0x0F
        clamped = True
    if angle_counts < ANGLE_COUNTS_MIN:
        angle_counts, clamped = ANGLE_COUNTS_MIN, True
    elif angle_counts > ANGLE_COUNTS_MAX:
        angle_counts, clamped = ANGLE_COUNTS_MAX, True
    if cart_counts < CART_COUNTS_MIN:
        cart_counts, clamped = CART_COUNTS_MIN, True
    elif cart_counts > CART_COUNTS_MAX:
        cart_counts, clamped = CART_COUNTS_MAX, True
    tail = _ENCODER_PACK(
        (counter & 0x0F) | (status << 4),
        cycle & 0xFF,
        angle_counts,
        cart_counts & 0xFFFF,
        cart_counts >> 16,
    )
    return _protect(ENCODER_SEED, tail), clamped


def decode_encoder(data: bytes | bytearray) -> EncoderFrame | None:
    """Decode ENCODER without judging it; None if the payload is not 8 bytes."""
    if len(data) != ENCODER_DLC:
        return None
    crc, b1, cycle, angle, cart_lo, cart_hi = _ENCODER_UNPACK(data)
    return _new(EncoderFrame, (crc, b1 & 0x0F, b1 >> 4, cycle, angle, (cart_hi << 16) | cart_lo))


def encode_current_cmd(
    counter: int, enable: bool, quick_stop: bool, fault_reset: bool, current_mA: int,
    tag: bytes = NO_TAG, *, switch_on: bool = False,
) -> tuple[bytes, bool]:
    """Encode CURRENT_CMD with its E2E CRC.

    Args:
        counter: alive counter, wrapped modulo 16.
        enable: enable operation (acted on with ``switch_on`` only, in SWITCHED_ON or
            OPERATION_ENABLED; see the DBC's state machine).
        quick_stop: request a quick stop.
        fault_reset: fault reset request (the drive acts on its rising edge).
        current_mA: commanded current in mA, clamped to -32768..32767.
        tag: the 4 AUTH_TAG bytes (default zero: no authentication).
        switch_on: switch on (0: shutdown); a drive follows CURRENT only with both
            ``switch_on`` and ``enable`` set.

    Returns:
        ``(8-byte payload, clamped)``.
    """
    clamped = False
    if current_mA < CURRENT_MA_MIN:
        current_mA, clamped = CURRENT_MA_MIN, True
    elif current_mA > CURRENT_MA_MAX:
        current_mA, clamped = CURRENT_MA_MAX, True
    b1 = (counter & 0x0F) | (0x10 if enable else 0) | (0x20 if quick_stop else 0)
    if fault_reset:
        b1 |= 0x40
    if switch_on:
        b1 |= 0x80
    return _protect(CURRENT_CMD_SEED, _CURRENT_CMD_PACK(b1, current_mA) + tag), clamped


def decode_current_cmd(data: bytes | bytearray) -> CurrentCmdFrame | None:
    """Decode CURRENT_CMD without judging it; None if the payload is not 8 bytes."""
    if len(data) != CURRENT_CMD_DLC:
        return None
    crc, b1, current, tag = _CURRENT_CMD_UNPACK(data)
    return _new(CurrentCmdFrame, (
        crc, b1 & 0x0F, bool(b1 & 0x10), bool(b1 & 0x20), bool(b1 & 0x40), current, tag,
        bool(b1 & 0x80)
    ))


def encode_drive_status(
    counter: int, state: int, faults: int, current_mA: int
) -> tuple[bytes, bool]:
    """Encode DRIVE_STATUS with its E2E CRC.

    Args:
        counter: alive counter, wrapped modulo 16.
        state: :class:`DriveState` value; anything outside 0..7 becomes FAULT (clamped),
            the safe reading for a receiver.
        faults: :class:`DriveFault` mask; bits above the low 8 are dropped (clamped).
        current_mA: measured current in mA, clamped to -32768..32767.

    Returns:
        ``(5-byte payload, clamped)``.
    """
    clamped = False
    if not 0 <= state <= _STATE_MAX:
        state, clamped = DriveState.FAULT, True
    if faults & ~0xFF:
        faults &= 0xFF
        clamped = True
    if current_mA < CURRENT_MA_MIN:
        current_mA, clamped = CURRENT_MA_MIN, True
    elif current_mA > CURRENT_MA_MAX:
        current_mA, clamped = CURRENT_MA_MAX, True
    tail = _DRIVE_STATUS_PACK((counter & 0x0F) | (state << 4), faults, current_mA)
    return _protect(DRIVE_STATUS_SEED, tail), clamped


def decode_drive_status(data: bytes | bytearray) -> DriveStatusFrame | None:
    """Decode DRIVE_STATUS without judging it; None if the payload is not 5 bytes."""
    if len(data) != DRIVE_STATUS_DLC:
        return None
    crc, b1, faults, current = _DRIVE_STATUS_UNPACK(data)
    return _new(DriveStatusFrame, (crc, b1 & 0x0F, b1 >> 4, faults, current))


def encode_estop(frame_id: int, counter: int, source: int, reason: int,
                 tag: bytes = NO_TAG) -> tuple[bytes, bool]:
    """Encode one of the ESTOP_* frames with the CRC of that identifier's data ID.

    Args:
        frame_id: ``ESTOP_HOST_ID``, ``ESTOP_BUTTON_ID`` or ``ESTOP_DRIVE_ID``.
        counter: alive counter of that identifier, wrapped modulo 16.
        source: :class:`EstopSource` value; outside 0..3 becomes UNKNOWN (clamped).
        reason: :class:`EstopReason` value; outside 0..255 becomes OTHER (clamped).
        tag: ESTOP_HOST's 4 AUTH_TAG bytes (default zero: no authentication); the other
            two e-stops carry none.

    Returns:
        ``(payload, clamped)``: 7 bytes for ESTOP_HOST, 3 for the others.

    Raises:
        ValueError: if ``frame_id`` is not an e-stop identifier, or a tag is given for an
            e-stop that carries none (programming errors, not values to clamp).
    """
    seed = ESTOP_SEEDS.get(frame_id)
    if seed is None:
        raise ValueError(
            f"frame_id 0x{frame_id:03X} is not an e-stop identifier; expected one of "
            + ", ".join(f"0x{i:03X}" for i in ESTOP_SEEDS)
        )
    clamped = False
    if not 0 <= source <= _SOURCE_MAX:
        source, clamped = EstopSource.UNKNOWN, True
    if not 0 <= reason <= _REASON_MAX:
        reason, clamped = EstopReason.OTHER, True
    tail = _ESTOP_PACK((counter & 0x0F) | (source << 4), reason)
    if frame_id == ESTOP_HOST_ID:
        tail += tag
    elif tag != NO_TAG:
        raise ValueError(f"frame_id 0x{frame_id:03X} carries no authentication tag; only"
                         f" ESTOP_HOST (0x{ESTOP_HOST_ID:03X}) does")
    return _protect(seed, tail), clamped


def decode_estop(data: bytes | bytearray) -> EstopFrame | None:
    """Decode ESTOP_BUTTON or ESTOP_DRIVE without judging it (``tag`` 0); None if the
    payload is not 3 bytes."""
    if len(data) != ESTOP_DLC:
        return None
    crc, b1, reason = _ESTOP_UNPACK(data)
    return _new(EstopFrame, (crc, b1 & 0x0F, b1 >> 4, reason, 0))


def decode_estop_host(data: bytes | bytearray) -> EstopFrame | None:
    """Decode ESTOP_HOST without judging it; None if the payload is not 7 bytes."""
    if len(data) != ESTOP_HOST_DLC:
        return None
    crc, b1, reason, tag = _ESTOP_HOST_UNPACK(data)
    return _new(EstopFrame, (crc, b1 & 0x0F, b1 >> 4, reason, tag))


def encode_drive_session(counter: int, nonce: int) -> tuple[bytes, bool]:
    """Encode DRIVE_SESSION with its E2E CRC.

    Args:
        counter: alive counter, wrapped modulo 16.
        nonce: the session nonce; wrapped modulo 2³² (flagged as clamped if it was not
            in range).

    Returns:
        ``(6-byte payload, clamped)``.
    """
    clamped = not 0 <= nonce <= 0xFFFFFFFF
    return _protect(DRIVE_SESSION_SEED,
                    _DRIVE_SESSION_PACK(counter & 0x0F, nonce & 0xFFFFFFFF)), clamped


def decode_drive_session(data: bytes | bytearray) -> DriveSessionFrame | None:
    """Decode DRIVE_SESSION without judging it; None if the payload is not 6 bytes."""
    if len(data) != DRIVE_SESSION_DLC:
        return None
    crc, b1, nonce = _DRIVE_SESSION_UNPACK(data)
    return _new(DriveSessionFrame, (crc, b1 & 0x0F, nonce))

"""End-to-end protection: CRC-8 SAE J1850 with a data ID, a 4-bit alive counter, health counts.

Layout (every rig frame except SYNC), the convention ``pendulum_rig.dbc`` also declares
as signals so cantools decodes it:

* byte 0: ``CRC`` = CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF; AUTOSAR
  ``Crc_CalculateCRC8``) over ``[data_id & 0xFF, data_id >> 8, byte 1, ..., byte DLC-1]``.
  The 16-bit data ID is per message and never sent, so a frame that lands on the right
  identifier but was built for another message (or another system) fails the check.
* low nibble of byte 1: ``ALIVE_COUNTER``, 0..15, +1 per frame, 15 wraps to 0, one counter
  per transmitter and identifier (AUTOSAR E2E profile 2 counts the same way).

A receiver judges the counter by ``delta = (counter - last) mod 16``: 0 is a repeated
frame (stale or replayed), 1 is the expected successor, and ``d > 1`` means ``d - 1``
frames were lost, or that the frame is an old one from the past. With the default
``max_delta = 1`` a jump is rejected; if the next frame follows on from the one that
jumped, the jump was real (frames were lost) and the receiver goes on from there, so a
loss costs one rejected frame. If the next frame follows on from the last accepted one
instead, the jumping frame was a late or replayed one and the stream simply goes on: an
old frame cannot knock a good stream out of step. A larger ``max_delta`` accepts small
gaps while still counting them. The e-stop frames are events, so their receivers accept
any step and a repeat as well (``max_delta = 15``, ``accept_repeat``): a stop is never
ignored because an earlier stop was lost, or because a restarted sender's counter
happens to equal the last one heard. Sixteen frames lost in a row look like a repeat:
only a timeout on the receiving side can see that, which is the supervisor's job.

A receiver can also look for a **second sender** (``detect_second_sender``; the drive
does, for CURRENT_CMD and ESTOP_HOST): one transmitter never sends two different
payloads under one alive counter within half the counter's cycle, so a frame whose
counter was accepted recently with *different* bytes means two nodes transmit the
identifier, e.g. a foreign node that follows the host's counter (its frame n+1 arrives
first, then the host's own n+1; or its n+1 and n+2, then the host's n+1, refused as an
old frame, and n+2). "Recently" is within ``horizon`` seconds of the receiver's clock
(``check(data, now)``; the drive: 8 periods, while a sender of one frame a period reuses
a counter after 16), or, without a time, the last accepted counter only. It is counted
as ``second_sender`` (and refused, except on event streams, whose every stop is acted
on); the same counter with the same bytes stays a duplicate (``repeated_counter``). The
receiver keeps a copy of each accepted payload for it.
"""

from __future__ import annotations

from collections.abc import Iterable

from drivers.protocol import ALIVE_COUNTER_MODULO, MESSAGES

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF


def _make_crc8_table(poly: int) -> tuple[int, ...]:
    """Build the 256-entry table of an MSB-first (non-reflected) CRC-8 with ``poly``."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC-8 SAE J1850 lookup table: ``crc = CRC8_TABLE[crc ^ byte]`` per input byte.
CRC8_TABLE: tuple[int, ...] = _make_crc8_table(CRC8_POLY)


def crc8(data: bytes | bytearray | memoryview, state: int = CRC8_INIT) -> int:
    """Compute the CRC-8 SAE J1850 of ``data``.

    Args:
        data: the bytes to protect.
        state: running CRC register to start from (``CRC8_INIT`` for a fresh CRC, or the
            value of :func:`data_id_seed` to prepend a data ID).

    Returns:
        The final CRC, 0..255, after the xor-out.
    """
    table = CRC8_TABLE
    crc = state
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


def data_id_seed(data_id: int) -> int:
    """Return the CRC register after feeding a 16-bit data ID (low byte, then high byte).

    Precomputing it once per message saves two table steps per frame on the hot path.

    Args:
        data_id: the message's E2E data ID, 0..65535.

    Returns:
        The CRC register value (before xor-out) to pass as ``state`` to :func:`crc8`.

    Raises:
        ValueError: if ``data_id`` is outside 0..65535.
    """
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"E2E data_id must be in 0..65535, got {data_id!r}")
    crc = CRC8_TABLE[CRC8_INIT ^ (data_id & 0xFF)]
    return CRC8_TABLE[crc ^ (data_id >> 8)]


def e2e_crc(seed: int, data: bytes | bytearray | memoryview) -> int:
    """CRC of a whole protected payload: data ID seed, then bytes 1.. (byte 0 is the CRC).

    Args:
        seed: :func:`data_id_seed` of the message.
        data: the full payload, CRC byte included (it is skipped).

    Returns:
        The CRC that byte 0 must hold, 0..255.
    """
    table = CRC8_TABLE
    crc = seed
    for byte in data[1:]:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


class AliveCounter:
    """Transmit-side alive counter of one identifier: 0, 1, ..., 15, 0, ..."""

    __slots__ = ("_value",)

    def __init__(self, start: int = 0) -> None:
        """Start the counter at ``start`` (taken modulo 16)."""
        self._value = start % ALIVE_COUNTER_MODULO

    def next(self) -> int:
        """Return the counter for the frame about to be sent and advance it.

        Returns:
            0..15.
        """
        value = self._value
        self._value = (value + 1) % ALIVE_COUNTER_MODULO
        return value

    @property
    def value(self) -> int:
        """The counter the next frame will carry, 0..15."""
        return self._value


_STREAM_FIELDS = (
    "good",
    "rejected",
    "wrong_dlc",
    "bad_crc",
    "repeated_counter",
    "counter_jumps",
    "lost_frames",
    "invalid_value",
    "implausible",
    "second_sender",
)
_LINK_FIELDS = ("unknown_id", "bad_frame_type", "ignored", "foreign", "tx_failed")


class StreamHealth:
    """Receive counts for one message identifier.

    Attributes:
        good: frames accepted.
        rejected: frames refused for any of the reasons below (except an accepted jump).
        wrong_dlc: payload length differs from the DBC's DLC.
        bad_crc: E2E CRC mismatch (also what garbage bytes of the right length produce).
        repeated_counter: alive counter equal to the last accepted one (stale or replayed;
            rejected, except on event streams).
        counter_jumps: alive counter advanced by more than one (a gap, or an old frame
            from the past; rejected unless the gap is within the receiver's
            ``max_delta``).
        lost_frames: sum of the gaps, i.e. how many frames never arrived (a gap that
            an old frame seemed to open is taken back when the stream goes on without it).
        invalid_value: CRC and counter good but a field holds a value the DBC forbids.
        implausible: the frame passed every check here, but its receiver judged what it
            says impossible (a sensor sample that moved further than the plant can in
            the time since the last accepted one) and refused it afterwards; it is then
            counted here, and in ``rejected``, instead of in ``good``.
        second_sender: alive counter equal to the last accepted one with a different
            payload: two transmitters on one identifier (counted only by receivers that
            look for it; refused except on event streams).
    """

    __slots__ = (*(f for f in _STREAM_FIELDS if f != "rejected"), "_link", "_rejected")

    def __init__(self) -> None:
        """Start every count at zero."""
        self._link: LinkHealth | None = None  # whose total of refusals this count is in
        self._rejected = 0
        self.good = 0
        self.wrong_dlc = 0
        self.bad_crc = 0
        self.repeated_counter = 0
        self.counter_jumps = 0
        self.lost_frames = 0
        self.invalid_value = 0
        self.implausible = 0
        self.second_sender = 0

    @property
    def rejected(self) -> int:
        """Frames refused for any reason (see the class)."""
        return self._rejected

    @rejected.setter
    def rejected(self, n: int) -> None:
        # (a refusal is rare: the link's total follows here, so that reading it, once a
        # control cycle, is one attribute: LinkHealth.refused)
        link = self._link
        if link is not None:
            link.refused += n - self._rejected
        self._rejected = n

    def as_dict(self) -> dict[str, int]:
        """Return the counts by name."""
        return {name: getattr(self, name) for name in _STREAM_FIELDS}


class LinkHealth:
    """Receive (and transmit-failure) counts of one bus participant, per message name.

    ``streams`` is keyed by the DBC message name (``"ENCODER"``, ``"DRIVE_STATUS"``, ...);
    the counts that belong to no known message are on the record itself.

    Attributes:
        unknown_id: frames whose identifier is not in the DBC.
        bad_frame_type: extended-identifier, remote, error or CAN FD frames (the rig
            protocol is classic base frames only).
        ignored: frames of a known message this receiver does not listen to (not an error).
        foreign: frames on an identifier only this participant may send (it never
            receives its own frames, so each one is another node's): a second sender.
            Not in ``rejected``: the supervisor judges them on their own.
        tx_failed: frames the bus refused to send.
        streams: one :class:`StreamHealth` per message name.
        refused: :attr:`rejected` as a plain attribute, for the every-cycle read (the
            supervisor's link-error count): kept up to date by the counts that make it up
            whenever they change (a refusal is rare), so that reading it is one attribute
            instead of a sum over the streams. Read it; never assign it.
    """

    __slots__ = ("_bad_frame_type", "_unknown_id", "foreign", "ignored", "refused",
                 "streams", "tx_failed")

    def __init__(self, names: Iterable[str] | None = None) -> None:
        """Create zero counts for ``names`` (default: every message of the DBC)."""
        self.refused = 0
        self._unknown_id = 0
        self._bad_frame_type = 0
        self.ignored = 0
        self.foreign = 0
        self.tx_failed = 0
        chosen = [m.name for m in MESSAGES] if names is None else list(names)
        self.streams: dict[str, StreamHealth] = {}
        for name in chosen:
            self.stream(name)

    def stream(self, name: str) -> StreamHealth:
        """Return the counts of message ``name``, creating them on first use."""
        health = self.streams.get(name)
        if health is None:
            health = self.streams[name] = StreamHealth()
            health._link = self
        return health

    @property
    def unknown_id(self) -> int:
        """Frames whose identifier is not in the DBC."""
        return self._unknown_id

    @unknown_id.setter
    def unknown_id(self, n: int) -> None:
        self.refused += n - self._unknown_id
        self._unknown_id = n

    @property
    def bad_frame_type(self) -> int:
        """Extended-identifier, remote, error or CAN FD frames."""
        return self._bad_frame_type

    @bad_frame_type.setter
    def bad_frame_type(self, n: int) -> None:
        self.refused += n - self._bad_frame_type
        self._bad_frame_type = n

    def total(self, counter: str) -> int:
        """Sum one :class:`StreamHealth` counter over all messages.

        Raises:
            ValueError: if ``counter`` is not a StreamHealth field.
        """
        if counter not in _STREAM_FIELDS:
            raise ValueError(f"unknown counter {counter!r}; expected one of {_STREAM_FIELDS}")
        return sum(getattr(s, counter) for s in self.streams.values())

    @property
    def good(self) -> int:
        """Frames accepted, all messages."""
        return self.total("good")

    @property
    def rejected(self) -> int:
        """Frames refused, all messages plus unknown identifiers and bad frame types."""
        return self.refused

    def as_dict(self) -> dict[str, int]:
        """Return a flat snapshot for logs and reports.

        Returns:
            ``{"unknown_id": .., "bad_frame_type": .., "ignored": .., "tx_failed": ..,
            "good": total, "rejected": total, "<field>": total per StreamHealth field,
            "<MESSAGE>.<field>": per message}``.
        """
        out = {name: getattr(self, name) for name in _LINK_FIELDS}
        for field in _STREAM_FIELDS:
            out[field] = self.total(field)
        out["rejected"] = self.rejected
        for name, stream in self.streams.items():
            for field, value in stream.as_dict().items():
                out[f"{name}.{field}"] = value
        return out

    def __repr__(self) -> str:
        return f"LinkHealth(good={self.good}, rejected={self.rejected})"


class E2EReceiverState:
    """Receive-side E2E check of one protected identifier (CRC, then alive counter).

    It counts into a :class:`StreamHealth` and never raises.
    """

    __slots__ = ("_cand_lost", "_candidate", "_last", "_seen", "_seen_t", "accept_repeat",
                 "detect_second_sender", "health", "horizon", "max_delta", "seed")

    def __init__(self, data_id: int, health: StreamHealth, max_delta: int = 1,
                 accept_repeat: bool = False, detect_second_sender: bool = False,
                 horizon: float = 0.008) -> None:
        """Prepare the check.

        Args:
            data_id: the message's E2E data ID.
            health: where to count.
            max_delta: largest counter step still accepted (1..15); steps 2..max_delta are
                accepted but counted as jumps with their lost frames.
            accept_repeat: accept a frame whose counter repeats the last one (counted as
                ``repeated_counter``): for event frames whose every copy must be acted on.
            detect_second_sender: compare a frame's payload with the one last accepted
                under its counter, if that was within ``horizon`` s; different bytes count
                as ``second_sender`` (see the module docstring). Costs a copy of every
                accepted payload.
            horizon: s, how recent an accepted counter is compared (with a ``now``).

        Raises:
            ValueError: if ``max_delta`` is outside 1..15, ``data_id`` outside 0..65535
                or ``horizon`` not a finite number > 0.
        """
        if not 1 <= max_delta < ALIVE_COUNTER_MODULO:
            raise ValueError(f"max_delta must be in 1..15, got {max_delta!r}")
        self.seed = data_id_seed(data_id)
        self.health = health
        self.max_delta = max_delta
        self.accept_repeat = accept_repeat
        if not (0 < horizon < float("inf")):
            raise ValueError(f"horizon must be a finite number > 0 s, got {horizon!r}")
        self.detect_second_sender = detect_second_sender
        self.horizon = horizon
        self._last = -1
        # per counter value: the payload last accepted under it, and when (detection only)
        self._seen: list[bytes | None] = [None] * ALIVE_COUNTER_MODULO
        self._seen_t = [0.0] * ALIVE_COUNTER_MODULO
        self._candidate = -1  # the counter of the last frame rejected for a jump
        self._cand_lost = 0  # the frames its jump counted as lost

    def reset(self) -> None:
        """Forget the last counter: the next frame with a good CRC is accepted as is.

        Call after a deliberate pause (e.g. a node restart) so it is not counted as loss.
        """
        self._last = -1
        self._seen = [None] * ALIVE_COUNTER_MODULO
        self._candidate = -1

    def forget(self, counter: int) -> None:
        """The owner did not take the frame accepted under ``counter`` (e.g. its tag did
        not verify): it no longer counts for the second-sender rule."""
        self._seen[counter & 0x0F] = None

    def check(self, data: bytes | bytearray, now: float | None = None) -> bool:
        """Check CRC and alive counter of a payload of the right length.

        Args:
            data: the full payload (length already checked by the caller).
            now: the receiver's time, s, for the second-sender rule's horizon (None:
                compare with the last accepted counter only).

        Returns:
            True if the frame is accepted. Rejections are counted, never raised.
        """
        health = self.health
        if e2e_crc(self.seed, data) != data[0]:
            health.bad_crc += 1
            health.rejected += 1
            return False
        counter = data[1] & 0x0F
        if self.detect_second_sender:
            if self._collides(data, counter, now):
                # one counter, two payloads: no single transmitter does that
                health.second_sender += 1
                if self.accept_repeat:
                    return True
                health.rejected += 1
                return False
            ok = self._sequence(data, counter)
            if ok:
                self._seen[counter] = bytes(data)
                self._seen_t[counter] = 0.0 if now is None else now
            return ok
        return self._sequence(data, counter)

    def _collides(self, data: bytes | bytearray, counter: int, now: float | None) -> bool:
        """Other bytes than those accepted under ``counter`` recently (see the module)."""
        seen = self._seen[counter]
        if seen is None or seen == data:
            return False
        if now is None:
            return counter == self._last
        return now - self._seen_t[counter] <= self.horizon

    def _sequence(self, data: bytes | bytearray, counter: int) -> bool:
        """The alive counter's sequence (the CRC is good)."""
        health = self.health
        last = self._last
        if last < 0:
            self._last = counter
            return True
        mod = ALIVE_COUNTER_MODULO
        max_delta = self.max_delta
        delta = (counter - last) % mod
        cand = self._candidate
        if 1 <= delta <= max_delta:  # the successor, or a small gap (accepted, counted)
            if delta > 1:
                health.counter_jumps += 1
                health.lost_frames += delta - 1
            if cand >= 0:  # the frame that jumped was an old one: nothing was lost
                health.lost_frames -= self._cand_lost
                self._candidate = -1
            self._last = counter
            return True
        if cand >= 0 and 1 <= (counter - cand) % mod <= max_delta:
            # It follows on from the frame that jumped: the jump was real (frames were
            # lost, counted then); go on from here, so a loss costs one rejection.
            step = (counter - cand) % mod
            if step > 1:
                health.counter_jumps += 1
                health.lost_frames += step - 1
            self._last = counter
            self._candidate = -1
            return True
        if delta == 0:
            # Keep _last: the replayed frame says nothing new about the sequence.
            health.repeated_counter += 1
            if self.accept_repeat:
                return True
            health.rejected += 1
            return False
        if cand >= 0:  # a second jump in a row: the first one's frame is the reference
            last = self._last = cand
            delta = (counter - last) % mod
            if delta == 0:
                health.repeated_counter += 1
                health.rejected += 1
                return False
        # A jump: frames lost, or an old frame; the next one tells which.
        health.counter_jumps += 1
        health.lost_frames += delta - 1
        health.rejected += 1
        self._candidate = counter
        self._cand_lost = delta - 1
        return False

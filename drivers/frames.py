"""``can.Message`` glue: build frames with alive counters, receive and judge frames by ID.

:class:`FrameReceiver` is the single receive path of the rig protocol. For each frame it
checks, in this order, and counts the first failure in its :class:`LinkHealth`:

1. frame type (classic base data frame; extended, remote, error and FD frames are refused),
2. identifier (in the DBC, and one this receiver listens to),
3. payload length (the DBC's DLC),
4. E2E CRC, then the alive counter (not for SYNC; on the ESTOP_* event frames a gap is
   counted but does not refuse the stop; where asked, a repeated counter with another
   payload is counted as a second sender),
5. field values the DBC forbids (DRIVE_STATUS.STATE above 7).

A refused frame gives None; nothing on this path raises, whatever the bytes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import can

from drivers.codec import (
    NO_TAG,
    DriveStatusFrame,
    Frame,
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
)
from drivers.e2e import AliveCounter, E2EReceiverState, LinkHealth, StreamHealth
from drivers.protocol import (
    ALIVE_COUNTER_MODULO,
    CURRENT_CMD_ID,
    DRIVE_SESSION_ID,
    DRIVE_STATUS_ID,
    ENCODER_ID,
    ESTOP_BUTTON_ID,
    ESTOP_DRIVE_ID,
    ESTOP_HOST_ID,
    ESTOP_SOURCE_BY_ID,
    MESSAGES,
    MESSAGES_BY_ID,
    MESSAGES_BY_NAME,
    SYNC_ID,
    DriveState,
)

_Decoder = Callable[[bytearray], Frame | None]
_Validator = Callable[[Frame], bool]

_DECODERS: dict[int, _Decoder] = {
    SYNC_ID: decode_sync,
    ENCODER_ID: decode_encoder,
    CURRENT_CMD_ID: decode_current_cmd,
    DRIVE_STATUS_ID: decode_drive_status,
    DRIVE_SESSION_ID: decode_drive_session,
    ESTOP_HOST_ID: decode_estop_host,
    ESTOP_BUTTON_ID: decode_estop,
    ESTOP_DRIVE_ID: decode_estop,
}

_STATE_MAX = max(DriveState)


def _drive_status_valid(frame: Frame) -> bool:
    # The 4-bit STATE field can carry 8..15, which no CiA 402 state means.
    return isinstance(frame, DriveStatusFrame) and frame.state <= _STATE_MAX


# E-stop frames have no validator on purpose: an unknown REASON or SOURCE must still stop.
_VALIDATORS: dict[int, _Validator] = {DRIVE_STATUS_ID: _drive_status_valid}


class FramePayload(bytearray):
    """A frame's payload: a ``bytearray`` (what ``can.Message.data`` holds) that deep-copies
    itself with one constructor call.

    python-can's virtual bus deep-copies every frame once per receiver. The generic
    ``copy.deepcopy`` of a bytearray goes through ``__reduce_ex__`` and
    ``copyreg._reconstruct`` (~3 µs on the CI machine); this is ~0.2 µs. The copy is the
    same: a new, plain bytearray with the same bytes. Every other use (SocketCAN's
    ``bytes(msg.data)``, cantools, comparisons) sees an ordinary bytearray.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, object]) -> bytearray:
        return bytearray(self)


def _constructed(frame_id: int, payload: bytes, timestamp: float = 0.0) -> can.Message:
    return can.Message(timestamp=timestamp, arbitration_id=frame_id,
                       data=FramePayload(payload), is_extended_id=False)


_new_object = object.__new__
_Message = can.Message


def make_message(frame_id: int, payload: bytes, timestamp: float = 0.0) -> can.Message:
    """Wrap a payload in a classic base ``can.Message``.

    Args:
        frame_id: 11-bit identifier.
        payload: 0..8 bytes.
        timestamp: seconds, for logs and replays (python-can's receive stamps its own).

    Returns:
        A message equal, attribute by attribute, to ``can.Message(timestamp=timestamp,
        arbitration_id=frame_id, data=payload, is_extended_id=False)``, its data a
        :class:`FramePayload`.
    """
    # the constructor's work for this one kind of frame, slot by slot: under half its
    # cost (~1 µs a frame saved on the CI machine; every frame of both sides is built
    # here). Checked against the constructor below, once.
    m = _new_object(_Message)
    m.timestamp = timestamp
    m.arbitration_id = frame_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    m.data = data = FramePayload(payload)
    m.dlc = len(data)
    return m


def same_message(a: can.Message, b: can.Message) -> bool:
    """Every attribute of ``a`` and ``b`` equal (and their data of one type)."""
    slots = [s for s in type(a).__slots__ if s != "__weakref__"]
    missing = object()
    return all(getattr(a, s, missing) == getattr(b, s, missing) for s in slots) \
        and type(a.data) is type(b.data)


if not same_message(make_message(0x123, b"\x01\x02", 1.5),
                    _constructed(0x123, b"\x01\x02", 1.5)):
    # a python-can whose Message has other attributes: its constructor, then
    make_message = _constructed


class _Stream:
    """What the receiver knows about one identifier it listens to."""

    __slots__ = ("decode", "dlc", "e2e", "health", "name", "validate")

    def __init__(
        self,
        name: str,
        dlc: int,
        decode: _Decoder,
        e2e: E2EReceiverState | None,
        validate: _Validator | None,
        health: StreamHealth,
    ) -> None:
        self.name = name
        self.dlc = dlc
        self.decode = decode
        self.e2e = e2e
        self.validate = validate
        self.health = health


class FrameReceiver:
    """Decode and judge received rig frames, dispatching by identifier (a dict lookup).

    One instance per receiving participant: each keeps its own alive-counter state per
    identifier, so two receivers of the same bus judge independently.
    """

    def __init__(
        self,
        names: Iterable[str] | None = None,
        *,
        health: LinkHealth | None = None,
        max_delta: int = 1,
        event_max_delta: int = ALIVE_COUNTER_MODULO - 1,
        second_sender: Iterable[str] = (),
        second_sender_horizon: float = 0.008,
    ) -> None:
        """Listen to some or all messages.

        Args:
            names: DBC message names to accept (default: all). Frames of other known
                messages are counted as ``ignored``, not as errors.
            health: where to count (default: a new :class:`LinkHealth` for ``names``).
            max_delta: largest alive-counter step accepted on cyclic messages; see
                :class:`drivers.e2e.E2EReceiverState`.
            event_max_delta: the same for event messages (ESTOP_*). The default, 15,
                accepts any step (gaps are still counted), and event messages accept a
                repeated counter too: a stop must not be ignored because an earlier one
                was lost or its sender restarted.
            second_sender: messages (among ``names``, E2E-protected) whose frames are
                compared with the payload accepted under the same alive counter within
                ``second_sender_horizon`` s (the ``now`` given to :meth:`receive`; the
                last accepted counter without one): different bytes are a second
                sender, counted as ``second_sender`` (see :mod:`drivers.e2e`).
            second_sender_horizon: s; less than 16 of the sender's periods.

        Raises:
            ValueError: if a name is not a message of the DBC (or, for
                ``second_sender``, not one listened to with E2E), or ``max_delta`` or
                ``event_max_delta`` is outside 1..15.
        """
        chosen = [m.name for m in MESSAGES] if names is None else list(names)
        unknown = [n for n in chosen if n not in MESSAGES_BY_NAME]
        if unknown:
            raise ValueError(
                f"unknown message name(s) {unknown}; expected some of {sorted(MESSAGES_BY_NAME)}"
            )
        watched = set(second_sender)
        bad = sorted(n for n in watched
                     if n not in chosen or MESSAGES_BY_NAME[n].data_id is None)
        if bad:
            raise ValueError(
                f"second_sender {bad}: must be E2E-protected messages this receiver listens to"
                f" (some of {sorted(n for n in chosen if MESSAGES_BY_NAME[n].data_id)})")
        self.health = health if health is not None else LinkHealth(chosen)
        self._streams: dict[int, _Stream] = {}
        for name in chosen:
            spec = MESSAGES_BY_NAME[name]
            stream_health = self.health.stream(name)
            event = spec.cycle_time_s is None
            e2e = (
                None
                if spec.data_id is None
                else E2EReceiverState(spec.data_id, stream_health,
                                      event_max_delta if event else max_delta,
                                      accept_repeat=event,
                                      detect_second_sender=name in watched,
                                      horizon=second_sender_horizon)
            )
            self._streams[spec.frame_id] = _Stream(
                name,
                spec.dlc,
                _DECODERS[spec.frame_id],
                e2e,
                _VALIDATORS.get(spec.frame_id),
                stream_health,
            )

    def receive(self, msg: can.Message, now: float | None = None) -> Frame | None:
        """Judge and decode one received frame.

        Args:
            msg: the frame as python-can delivered it.
            now: the receiver's time, s, for the second-sender rule (see the class).

        Returns:
            The decoded frame (a :mod:`drivers.codec` NamedTuple), or None if it was
            refused or ignored; the reason is counted in :attr:`health`. Never raises.
        """
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            self.health.bad_frame_type += 1
            return None
        stream = self._streams.get(msg.arbitration_id)
        if stream is None:
            if msg.arbitration_id in MESSAGES_BY_ID:
                self.health.ignored += 1
            else:
                self.health.unknown_id += 1
            return None
        data = msg.data
        health = stream.health
        if len(data) != stream.dlc:
            health.wrong_dlc += 1
            health.rejected += 1
            return None
        e2e = stream.e2e
        if e2e is not None and not e2e.check(data, now):
            return None
        frame = stream.decode(data)
        if frame is None:  # unreachable after the length check; kept so decode stays total
            health.wrong_dlc += 1
            health.rejected += 1
            return None
        validate = stream.validate
        if validate is not None and not validate(frame):
            health.invalid_value += 1
            health.rejected += 1
            return None
        health.good += 1
        return frame

    def forget(self, msg: can.Message) -> None:
        """The frame ``msg``, accepted here, was not taken by the receiver's owner (e.g.
        its authentication tag did not verify): it no longer counts for the
        second-sender rule (its counter's sequence stays as accepted)."""
        stream = self._streams.get(msg.arbitration_id)
        if stream is not None and stream.e2e is not None and len(msg.data) > 1:
            stream.e2e.forget(msg.data[1])

    def reset(self, name: str | None = None) -> None:
        """Forget the alive-counter history of one message (or all), e.g. after a restart.

        Raises:
            ValueError: if ``name`` is not a message this receiver listens to.
        """
        if name is None:
            for stream in self._streams.values():
                if stream.e2e is not None:
                    stream.e2e.reset()
            return
        for stream in self._streams.values():
            if stream.name == name:
                if stream.e2e is not None:
                    stream.e2e.reset()
                return
        raise ValueError(f"this receiver does not listen to {name!r}")


class FrameTransmitter:
    """Build rig frames for one transmitting node, keeping its alive counter per identifier."""

    def __init__(self) -> None:
        """Start every alive counter at 0."""
        self._counters: dict[int, AliveCounter] = {
            m.frame_id: AliveCounter() for m in MESSAGES if m.data_id is not None
        }

    def counter(self, frame_id: int) -> AliveCounter:
        """Return the alive counter used for ``frame_id``.

        Raises:
            KeyError: if ``frame_id`` is not an E2E-protected rig message.
        """
        return self._counters[frame_id]

    def sync(self, cycle: int) -> can.Message:
        """SYNC for cycle ``cycle`` (wrapped modulo 256)."""
        return make_message(SYNC_ID, encode_sync(cycle))

    def encoder(
        self, status: int, cycle: int, angle_counts: int, cart_counts: int
    ) -> tuple[can.Message, bool]:
        """ENCODER answering SYNC ``cycle``; see :func:`drivers.codec.encode_encoder`.

        Returns:
            ``(message, clamped)``.
        """
        payload, clamped = encode_encoder(
            self._counters[ENCODER_ID].next(), status, cycle, angle_counts, cart_counts
        )
        return make_message(ENCODER_ID, payload), clamped

    def current_cmd(
        self, enable: bool, quick_stop: bool, fault_reset: bool, current_mA: int,
        tag: bytes = NO_TAG, *, switch_on: bool = False,
    ) -> tuple[can.Message, bool]:
        """CURRENT_CMD; see :func:`drivers.codec.encode_current_cmd`.

        Returns:
            ``(message, clamped)``.
        """
        payload, clamped = encode_current_cmd(
            self._counters[CURRENT_CMD_ID].next(), enable, quick_stop, fault_reset, current_mA,
            tag, switch_on=switch_on,
        )
        return make_message(CURRENT_CMD_ID, payload), clamped

    def drive_status(self, state: int, faults: int, current_mA: int) -> tuple[can.Message, bool]:
        """DRIVE_STATUS; see :func:`drivers.codec.encode_drive_status`.

        Returns:
            ``(message, clamped)``.
        """
        payload, clamped = encode_drive_status(
            self._counters[DRIVE_STATUS_ID].next(), state, faults, current_mA
        )
        return make_message(DRIVE_STATUS_ID, payload), clamped

    def estop(self, frame_id: int, reason: int) -> tuple[can.Message, bool]:
        """An e-stop on ``frame_id``; SOURCE follows from the identifier.

        Args:
            frame_id: ``ESTOP_HOST_ID``, ``ESTOP_BUTTON_ID`` or ``ESTOP_DRIVE_ID``.
            reason: :class:`drivers.protocol.EstopReason` value.

        Returns:
            ``(message, clamped)``.

        Raises:
            ValueError: if ``frame_id`` is not an e-stop identifier.
        """
        source = ESTOP_SOURCE_BY_ID.get(frame_id)
        if source is None:
            raise ValueError(
                f"frame_id 0x{frame_id:03X} is not an e-stop identifier; expected one of "
                f"0x{ESTOP_HOST_ID:03X}, 0x{ESTOP_BUTTON_ID:03X}, 0x{ESTOP_DRIVE_ID:03X}"
            )
        payload, clamped = encode_estop(frame_id, self._counters[frame_id].next(), source, reason)
        return make_message(frame_id, payload), clamped

    def drive_session(self, nonce: int) -> tuple[can.Message, bool]:
        """DRIVE_SESSION announcing ``nonce``; see :func:`drivers.codec.encode_drive_session`.

        Returns:
            ``(message, clamped)``.
        """
        payload, clamped = encode_drive_session(self._counters[DRIVE_SESSION_ID].next(), nonce)
        return make_message(DRIVE_SESSION_ID, payload), clamped

"""``inproc``: an in-process python-can interface, python-can's ``virtual`` without its
per-receiver ``copy.deepcopy``.

Registered under python-can's ``can.interface`` entry points (``pyproject.toml``), so
once the project is installed ``can.Bus(interface="inproc", channel="x")`` opens one,
and a run profile selects it with ``[bus] interface = "inproc"``. The name says what
the bus is (in this process, like ``virtual``; unlike ``socketcan``) and is none of
python-can's built-in names: a plugin registered under a built-in name would silently
replace that interface for every user of the process.

Semantics are those of :class:`can.interfaces.virtual.VirtualBus` (python-can 4.x):

* buses opened on the same ``channel`` (any hashable) see each other's frames, in the
  order each sender sent them; buses on other channels see nothing of them;
* a bus does not receive its own frames unless ``receive_own_messages=True`` (its own
  copy then has ``is_rx`` False; everyone else's True);
* each delivered frame has ``timestamp`` set to ``time.time()`` at the send (the
  sender's own, with ``preserve_timestamps=True``) and ``channel`` set to the channel;
* :meth:`~can.BusABC.recv` (filters, timeouts: python-can's own) blocks up to its
  timeout in a lock wait, which releases the GIL; ``recv(0)`` polls; ``recv(None)``
  waits for ever;
* ``rx_queue_size=0`` (default) is an unbounded receive queue; ``n > 0`` bounds it to
  ``n`` frames, and a send to a full queue waits up to its ``timeout`` for room (for
  ever with None, as ``virtual`` does) and then raises :class:`can.CanOperationError`
  after delivering to everyone else;
* :meth:`~InprocBus.shutdown` leaves the channel (idempotent); any later ``send`` or
  ``recv`` raises :class:`can.CanOperationError`;
* ``send`` may be called from several threads at once (no frame is lost; as with
  ``virtual``, two receivers may see two senders' frames interleaved differently);
  ``protocol`` is what was passed (``CAN_20`` by default), ``state`` is ``ACTIVE``.

The differences, all on paths the project does not use:

* a payload that is a ``bytearray`` subclass arrives as a plain ``bytearray`` (what real
  interfaces deliver; ``virtual`` deep-copies it into the subclass unless the subclass
  copies itself differently);
* a sender waiting for room in a receiver's full queue is released, delivering nothing
  to it, when that receiver shuts down (``virtual`` keeps it waiting, for ever without a
  timeout); a receiver blocked in ``recv`` on a bus that another thread shuts down still
  waits out its timeout, as with ``virtual``.

**The copy.** A receiver must never see a later change to the sender's
:class:`can.Message` or its ``data``: python-can's periodic tasks (``modifier_callback``)
and some users modify and resend one message. ``virtual`` guarantees it with
``copy.deepcopy`` per receiver. Here each receiver gets one new :class:`can.Message`
whose slots are assigned one by one from the sender's, ``data`` copied by one
``bytearray(...)`` call. Measured in one minute on the CI machine (2026-12-17, medians):
this copy 0.9 µs; ``Message(...)`` with positional arguments 1.3 µs, with keywords
2.6 µs; ``copy.deepcopy`` of the message 7.8 µs with a
:class:`drivers.frames.FramePayload` payload (which this module does not need), 18.6 µs
with a plain ``bytearray``. A whole send to one receiver: 1.6 µs, ``virtual``'s 13 µs.

One snapshot shared by all receivers would save the copy of every receiver after the
first (a send to three receivers costs 3.3 µs, to one 1.6 µs): nothing where it matters,
since the bridge's channel has two buses, so every frame has one receiver. It would also
let one receiver's change to its frame (python-can hands out mutable messages) reach
the others, which ``virtual`` rules out. So the copy is per receiver, and the bus keeps
``virtual``'s isolation exactly.

**The queue** is a :class:`collections.deque`: ``append`` and ``popleft`` are atomic in
CPython, so neither ``send`` nor a polling ``recv`` takes a lock (``queue.Queue`` takes
its condition's lock on each ``put`` and ``get``: 5.3 µs the pair against 0.15 in one
loaded minute).
Only a receiver about to block takes the bus's lock; it counts itself a waiter first and
looks at the queue again, and a sender that sees a waiter after its ``append`` notifies
under that lock, so no wake-up is lost (see :meth:`InprocBus._wait_for_frame`).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from copy import deepcopy
from random import randint
from typing import Any, Final

import can
from can import CanOperationError
from can.bus import BusABC, CanProtocol
from can.typechecking import AutoDetectedConfig, Channel

#: The ``can.interface`` entry point's name (``pyproject.toml``).
INTERFACE: Final = "inproc"

#: The :class:`can.Message` slots the send snapshot assigns (every one but ``__weakref__``).
_COPIED_SLOTS: Final = frozenset({
    "timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
    "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator",
})
# The snapshot bypasses Message.__init__; a python-can that adds a slot would otherwise
# deliver messages missing it.
assert set(can.Message.__slots__) - {"__weakref__"} == _COPIED_SLOTS, (
    "can.Message gained or lost a slot; update InprocBus.send's snapshot"
)


class _Channel:
    """The buses open on one channel. ``members`` is replaced, never changed in place,
    under :data:`_registry_lock`, so a send iterates a consistent tuple without a lock."""

    __slots__ = ("members",)

    def __init__(self) -> None:
        self.members: tuple[InprocBus, ...] = ()


# The process-wide channel registry: what "the same channel" means across buses opened
# independently (python-can's virtual bus keeps the same kind of module-level table).
_registry: dict[Channel, _Channel] = {}
_registry_lock: Final = threading.Lock()

_new_message = object.__new__
_Message = can.Message
_now = time.time
_monotonic = time.monotonic


class InprocBus(BusABC):
    """An in-process CAN bus: every bus on the same channel receives every frame sent on
    it by the others (module docstring: the semantics, the copy, the queue).

    Create it with ``can.Bus(interface="inproc", channel=...)`` or directly.
    """

    def __init__(
        self,
        channel: Channel = "channel-0",
        receive_own_messages: bool = False,
        rx_queue_size: int = 0,
        preserve_timestamps: bool = False,
        protocol: CanProtocol = CanProtocol.CAN_20,
        **kwargs: Any,
    ) -> None:
        """Open a bus on ``channel``.

        Args:
            channel: the channel's identifier, any hashable value; buses opened on an
                equal value share the channel.
            receive_own_messages: deliver this bus's own sends to itself too.
            rx_queue_size: frames the receive queue holds; 0 for no bound.
            preserve_timestamps: keep the sent message's ``timestamp`` instead of
                stamping ``time.time()`` at the send.
            protocol: the protocol :attr:`protocol` reports; it changes nothing else.
            kwargs: passed to :class:`can.BusABC` (``can_filters``; the rest, e.g. a
                ``bitrate`` from python-can's configuration, is ignored).

        Raises:
            ValueError: if ``rx_queue_size`` is negative.
            TypeError: if ``channel`` is not hashable.
        """
        if rx_queue_size < 0:
            raise ValueError(f"rx_queue_size = {rx_queue_size!r}: must be >= 0 (0: no bound)")
        hash(channel)  # refuse an unusable channel before anything is registered
        super().__init__(channel=channel, receive_own_messages=receive_own_messages,
                         **kwargs)
        self.channel_id = channel
        self.channel_info = f"In-process bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._can_protocol = protocol
        self._maxsize = rx_queue_size
        self._queue: deque[can.Message] = deque()
        lock = threading.Lock()
        self._not_empty = threading.Condition(lock)
        self._not_full = threading.Condition(lock)
        #: threads blocked in recv on this bus (changed under ``lock``, read without it)
        self._waiters = 0
        #: threads blocked in a send for room in this bus's bounded queue (likewise)
        self._room_waiters = 0
        self._open = True
        with _registry_lock:
            chan = _registry.get(channel)
            if chan is None:
                chan = _registry[channel] = _Channel()
            chan.members = (*chan.members, self)
        self._channel = chan

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver a snapshot of ``msg`` to every other bus on the channel (and to this
        one with ``receive_own_messages``).

        Args:
            msg: the frame; it may be changed or resent as soon as this returns.
            timeout: for a receiver whose bounded queue is full, how long to wait for
                room, s (each such receiver in turn); None waits for ever.

        Raises:
            can.CanOperationError: if this bus is shut down, or a receiver's queue stayed
                full (every other receiver got the frame).
            ValueError: if ``timeout`` is negative and a receiver's queue is bounded.
        """
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        timestamp = msg.timestamp if self.preserve_timestamps else _now()
        data = msg.data
        channel = self.channel_id
        all_sent = True
        for bus in self._channel.members:
            if bus is self:
                if not self.receive_own_messages:
                    continue
                is_rx = False
            else:
                is_rx = True
            # the snapshot: Message's slots assigned directly (see the module docstring)
            copy = _new_message(_Message)
            copy.timestamp = timestamp
            copy.arbitration_id = msg.arbitration_id
            copy.is_extended_id = msg.is_extended_id
            copy.is_remote_frame = msg.is_remote_frame
            copy.is_error_frame = msg.is_error_frame
            copy.channel = channel
            copy.dlc = msg.dlc
            copy.data = bytearray(data) if isinstance(data, bytearray) else deepcopy(data)
            copy.is_fd = msg.is_fd
            copy.is_rx = is_rx
            copy.bitrate_switch = msg.bitrate_switch
            copy.error_state_indicator = msg.error_state_indicator
            if bus._maxsize:
                if not bus._put_bounded(copy, timeout):
                    all_sent = False
                continue
            bus._queue.append(copy)
            # read after the append: a receiver that registered later finds the frame
            if bus._waiters:
                with bus._not_empty:
                    bus._not_empty.notify()
        if not all_sent:
            raise CanOperationError("Could not send message to one or more recipients")

    def _put_bounded(self, msg: can.Message, timeout: float | None) -> bool:
        """Queue ``msg`` once the bounded queue has room, waiting up to ``timeout`` s
        (None: for ever). Returns False if it stayed full; True once queued, or if this
        bus shut down meanwhile (it left the channel: nothing to deliver to).

        Raises:
            ValueError: if ``timeout`` is negative (as ``queue.Queue.put``).
        """
        if timeout is not None and timeout < 0:
            raise ValueError("'timeout' must be a non-negative number")
        queue = self._queue
        with self._not_full:
            if len(queue) >= self._maxsize:
                deadline = None if timeout is None else _monotonic() + timeout
                self._room_waiters += 1
                try:
                    while len(queue) >= self._maxsize and self._open:
                        if deadline is None:
                            self._not_full.wait()
                            continue
                        remaining = deadline - _monotonic()
                        if remaining <= 0.0:
                            return False
                        self._not_full.wait(remaining)
                finally:
                    self._room_waiters -= 1
                if not self._open:
                    return True
            queue.append(msg)
            if self._waiters:
                self._not_empty.notify()
        return True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The next queued frame, waiting up to ``timeout`` s for one (None: for ever).

        Returns:
            ``(frame or None, False)``: python-can's :meth:`~can.BusABC.recv` applies the
            filters.

        Raises:
            can.CanOperationError: if the bus is shut down.
            ValueError: if ``timeout`` is negative (as ``queue.Queue.get``).
        """
        if not self._open:
            raise CanOperationError("Cannot operate on a closed bus")
        if timeout is not None and timeout < 0:
            raise ValueError("'timeout' must be a non-negative number")
        queue = self._queue
        if queue:
            try:
                msg = queue.popleft()
            except IndexError:  # another thread took it since the look
                pass
            else:
                if self._room_waiters:
                    with self._not_full:
                        self._not_full.notify()
                return msg, False
        # an empty poll is the common case of a polling loop: no exception raised for it
        if timeout == 0:
            return None, False
        return self._wait_for_frame(timeout), False

    def _wait_for_frame(self, timeout: float | None) -> can.Message | None:
        """Block (releasing the GIL) until a frame is queued or ``timeout`` s passed.

        The waiter count goes up under the lock before the queue is looked at again; a
        sender reads it after its ``append``. Either the sender saw the count (and its
        notify, under the same lock, comes after this thread waits) or its ``append``
        came before the count went up, and so before the look below.
        """
        queue = self._queue
        cond = self._not_empty
        deadline = None if timeout is None else _monotonic() + timeout
        with cond:
            self._waiters += 1
            try:
                while True:
                    if queue:
                        msg = queue.popleft()
                        if self._room_waiters:
                            self._not_full.notify()
                        return msg
                    if deadline is None:
                        cond.wait()
                        continue
                    remaining = deadline - _monotonic()
                    if remaining <= 0.0:
                        return None
                    cond.wait(remaining)
            finally:
                self._waiters -= 1

    def shutdown(self) -> None:
        """Leave the channel and stop this bus's periodic tasks; safe to call again.

        A sender waiting for room in this bus's full queue is released (nothing is
        delivered). Later calls of :meth:`send` and ``recv`` raise
        :class:`can.CanOperationError`.
        """
        super().shutdown()
        if not self._open:
            return
        self._open = False
        with _registry_lock:
            chan = self._channel
            chan.members = tuple(b for b in chan.members if b is not self)
            if not chan.members and _registry.get(self.channel_id) is chan:
                del _registry[self.channel_id]
        with self._not_full:
            self._not_full.notify_all()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        """The channels in use, and one unused one (as ``virtual`` reports its own).

        Returns:
            ``{"interface": "inproc", "channel": ...}`` for each.
        """
        with _registry_lock:
            channels = list(_registry)
        extra = f"channel-{randint(0, 9999)}"
        while extra in channels:
            extra = f"channel-{randint(0, 9999)}"
        return [{"interface": INTERFACE, "channel": c} for c in [*channels, extra]]

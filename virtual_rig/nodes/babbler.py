"""A babbling node, for fault injection: floods one identifier.

A babbling idiot is a node that transmits without end, typically on a low (winning)
identifier. python-can's virtual bus and vcan have no arbitration, so this node cannot
starve the others of bus time as on a real bus; what it does reproduce is the flood a
receiver must survive: frames it has to read, judge and discard (counted as
``unknown_id`` for an identifier outside the DBC, or as ``bad_crc`` / ``wrong_dlc`` on
one of the rig's identifiers), and full receive queues.

It sends ``burst`` frames every ``interval`` s while active (in lockstep: at every
period boundary at or after each due time; an interval shorter than the period sends
the missed bursts together at the boundary).
"""

from __future__ import annotations

import math

from drivers.frames import make_message
from virtual_rig.nodes.base import TIME_EPS, Node

#: Default babbling identifier: 0x001 beats every rig frame, e-stops included.
DEFAULT_BABBLE_ID = 0x001
_MAX_CATCH_UP = 16  # bursts


class BabblingNode(Node):
    """Floods ``frame_id`` with ``burst`` frames every ``interval`` s while active.

    Args:
        frame_id: 11-bit identifier, 0..0x7FF.
        burst: frames per burst, >= 1.
        interval: time between bursts, s (> 0).
        dlc: payload length, 0..8.
        fill: payload byte value, 0..255.
        name: node name (the rig's ``nodes`` key).

    Attributes:
        active: True while babbling.
        sent: frames sent so far.

    Raises:
        ValueError: for a value out of range.
    """

    def __init__(
        self,
        frame_id: int = DEFAULT_BABBLE_ID,
        *,
        burst: int = 4,
        interval: float = 0.001,
        dlc: int = 8,
        fill: int = 0xAA,
        name: str = "babbler",
    ) -> None:
        super().__init__()
        self.name = name
        self.configure(frame_id, burst=burst, interval=interval, dlc=dlc, fill=fill)
        self.active = False
        self._start = 0.0
        self._n = 0
        self.sent = 0

    def configure(
        self, frame_id: int, *, burst: int, interval: float, dlc: int, fill: int
    ) -> None:
        """Set what to flood (takes effect with the next burst).

        Raises:
            ValueError: for a value out of range.
        """
        if not 0 <= frame_id <= 0x7FF:
            raise ValueError(f"babble frame_id = {frame_id!r}: must be an 11-bit id 0..0x7FF")
        if burst < 1:
            raise ValueError(f"babble burst = {burst!r}: must be >= 1")
        if not (math.isfinite(interval) and interval > 0):
            raise ValueError(f"babble interval = {interval!r} s: must be finite and > 0")
        if not 0 <= dlc <= 8:
            raise ValueError(f"babble dlc = {dlc!r}: must be 0..8")
        if not 0 <= fill <= 0xFF:
            raise ValueError(f"babble fill = {fill!r}: must be a byte 0..255")
        self.frame_id = frame_id
        self.burst = burst
        self.interval = interval
        self.dlc = dlc
        self.fill = fill
        self._payload = bytes([fill]) * dlc

    def start(self) -> None:
        """Begin babbling now (first burst at once)."""
        self.link.post(self._begin)

    def stop(self) -> None:
        """Stop babbling."""
        self.link.post(self._end)

    def _begin(self) -> None:
        if not self.active:
            self.active = True
            self._start = self.link.now
            self._n = 0
        self.poll(self.link.now)

    def _end(self) -> None:
        self.active = False

    def poll(self, t: float) -> None:
        """Send every burst that is due."""
        if not self.active:
            return
        send = self.link.send
        late = math.floor((t + TIME_EPS - self._start) / self.interval) - self._n
        if late > _MAX_CATCH_UP:  # after a stall, resume instead of sending a backlog
            self._n += late - _MAX_CATCH_UP
        while t >= self.next_due() - TIME_EPS:
            for _ in range(self.burst):
                send(make_message(self.frame_id, self._payload))
            self.sent += self.burst
            self._n += 1

    def next_due(self) -> float:
        """The next burst, or ``inf`` when idle."""
        if not self.active:
            return math.inf
        return self._start + self._n * self.interval

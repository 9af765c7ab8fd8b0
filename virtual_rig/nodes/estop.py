"""The operator's e-stop button node: ESTOP_BUTTON while pressed.

:meth:`EstopButtonNode.press` sends one ESTOP_BUTTON at once and repeats it every
``repeat`` s while the button stays pressed (as the DBC asks the host to do with
ESTOP_HOST), so a drive that missed the first frame, or was reset while the button is
still down, stops again. :meth:`EstopButtonNode.release` ends the repetition; the
drive's latch stays until a deliberate fault reset. Both are safe to call from any
thread: the rig runs them on its own thread.
"""

from __future__ import annotations

import math

from drivers.frames import FrameTransmitter
from drivers.protocol import ESTOP_BUTTON_ID, EstopReason
from virtual_rig.nodes.base import TIME_EPS, Node


class EstopButtonNode(Node):
    """A mushroom button on the bus.

    Args:
        repeat: repeat period while pressed, s (the profile's ``button_repeat``).

    Attributes:
        pressed: True while the button is held down.
        reason: REASON carried by the frames (``EstopReason.BUTTON`` unless given).
        sent: ESTOP_BUTTON frames sent.
    """

    name = "estop_button"

    def __init__(self, repeat: float) -> None:
        super().__init__()
        if not (math.isfinite(repeat) and repeat > 0):
            raise ValueError(f"e-stop button repeat = {repeat!r} s must be finite and > 0")
        self.repeat = repeat
        self.pressed = False
        self.reason = int(EstopReason.BUTTON)
        self._tx = FrameTransmitter()
        self._press_t = 0.0
        self._n = 0  # frames sent in this press
        self.sent = 0

    def press(self, reason: int = EstopReason.BUTTON) -> None:
        """Press the button: send ESTOP_BUTTON now and every ``repeat`` s until released.

        Args:
            reason: :class:`~drivers.protocol.EstopReason` value (any 0..255 is sent).
        """
        self.link.post(lambda: self._press(int(reason)))

    def release(self) -> None:
        """Let the button go: no more frames (the drive's latch is not touched)."""
        self.link.post(self._release)

    def _press(self, reason: int) -> None:
        self.reason = reason
        if not self.pressed:
            self.pressed = True
            self._press_t = self.link.now
            self._n = 0
        self._send()

    def _release(self) -> None:
        self.pressed = False

    def _send(self) -> None:
        msg, _ = self._tx.estop(ESTOP_BUTTON_ID, self.reason)
        self._n += 1
        self.sent += 1
        self.link.send(msg)

    def poll(self, t: float) -> None:
        """Repeat the frame while pressed."""
        if self.pressed and t >= self.next_due() - TIME_EPS:
            self._send()
            # Fixed rate from the press; after a long gap, resume instead of bursting.
            while self.next_due() <= t - TIME_EPS:
                self._n += 1

    def next_due(self) -> float:
        """The next repetition, or ``inf`` when released."""
        if not self.pressed:
            return math.inf
        return self._press_t + self._n * self.repeat

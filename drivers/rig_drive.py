"""The rig's own drive protocol (CURRENT_CMD / DRIVE_STATUS of ``pendulum_rig.dbc``)."""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from drivers.codec import DriveStatusFrame, encode_current_cmd
from drivers.drive import DriveAdapter, DriveCommand, DriveFeedback
from drivers.e2e import AliveCounter, LinkHealth
from drivers.frames import FrameReceiver, make_message
from drivers.protocol import (
    CURRENT_CMD_ID,
    CURRENT_MA_MAX,
    MESSAGES_BY_NAME,
    DriveFault,
    DriveState,
)

#: Largest current the CURRENT_CMD field carries, in A.
PROTOCOL_CURRENT_LIMIT_A = CURRENT_MA_MAX / 1000.0
_STATUS_PERIOD_S = MESSAGES_BY_NAME["DRIVE_STATUS"].cycle_time_s or 0.01


class RigDriveAdapter(DriveAdapter):
    """Drive adapter for the rig protocol over any python-can bus.

    Sends CURRENT_CMD with its own alive counter and E2E CRC; judges DRIVE_STATUS frames
    offered to :meth:`on_frame` (CRC, counter, DLC, state value) and keeps the latest.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        current_limit_A: float = PROTOCOL_CURRENT_LIMIT_A,
        stale_after_s: float = 3.5 * _STATUS_PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
        health: LinkHealth | None = None,
        max_delta: int = 2,
        send_timeout_s: float | None = None,
    ) -> None:
        """Attach to a bus.

        Args:
            bus: the bus to send commands on (not owned: the caller shuts it down).
            current_limit_A: symmetric command limit in A, finite, 0 < limit <= 32.767.
            stale_after_s: status older than this (s) is not fresh; default 3.5 status
                periods, so one lost DRIVE_STATUS does not count as stale.
            clock: monotonic time source in s.
            health: link counts to share (default: a new one with a DRIVE_STATUS entry).
            max_delta: largest DRIVE_STATUS alive-counter step accepted (default 2: a
                lost report is counted and the next one accepted, so one loss leaves a
                20 ms gap, well inside ``stale_after_s``, not 30 ms).
            send_timeout_s: passed to ``bus.send``; None uses the backend's default.

        Raises:
            ValueError: if a limit or ``max_delta`` is out of range.
        """
        if not current_limit_A <= PROTOCOL_CURRENT_LIMIT_A:
            raise ValueError(
                f"RigDriveAdapter: current_limit_A must be <= {PROTOCOL_CURRENT_LIMIT_A} A "
                f"(the CURRENT_CMD field), got {current_limit_A!r}"
            )
        super().__init__(
            current_limit_A=current_limit_A,
            stale_after_s=stale_after_s,
            clock=clock,
            health=health if health is not None else LinkHealth(["DRIVE_STATUS"]),
        )
        self._bus = bus
        self._send_timeout_s = send_timeout_s
        self._tx_counter = AliveCounter()
        self._rx = FrameReceiver(["DRIVE_STATUS"], health=self.health, max_delta=max_delta)

    def _write(self, command: DriveCommand) -> bool:
        # The counter advances even if the send fails: the drive then sees a gap, which
        # is the truth about the link.
        payload, _ = encode_current_cmd(
            self._tx_counter.next(),
            command.enable,
            command.quick_stop,
            command.fault_reset,
            command.current_mA,
        )
        try:
            self._bus.send(make_message(CURRENT_CMD_ID, payload), timeout=self._send_timeout_s)
        except can.CanError:
            self.health.tx_failed += 1
            return False
        return True

    def _parse(self, msg: can.Message) -> DriveFeedback | None:
        frame = self._rx.receive(msg)
        if not isinstance(frame, DriveStatusFrame):
            return None
        # The receiver has already refused states outside the table.
        return DriveFeedback(DriveState(frame.state), DriveFault(frame.faults), frame.current_mA)

"""The rig's own protocol (``pendulum_rig.dbc``), host side: SYNC out, ENCODER and
DRIVE_STATUS in, CURRENT_CMD and ESTOP_HOST out, ESTOP_BUTTON and ESTOP_DRIVE in; with
authentication on (:mod:`drivers.secoc`), DRIVE_SESSION in and every CURRENT_CMD and
ESTOP_HOST tagged."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import ClassVar

import can

from drivers.codec import (
    DriveSessionFrame,
    DriveStatusFrame,
    EncoderFrame,
    EstopFrame,
    encode_current_cmd,
)
from drivers.drive import SAFE_COMMAND, DriveAdapter, DriveCommand, DriveFeedback
from drivers.e2e import AliveCounter, LinkHealth
from drivers.frames import FrameReceiver, FrameTransmitter, make_message
from drivers.protocol import (
    CURRENT_CMD_ID,
    CURRENT_MA_MAX,
    DRIVE_STATUS_ID,
    ESTOP_HOST_ID,
    MESSAGES,
    MESSAGES_BY_NAME,
    DriveFault,
    DriveState,
    EncoderStatus,
)
from drivers.secoc import HostAuth

#: Largest current the CURRENT_CMD field carries, in A.
PROTOCOL_CURRENT_LIMIT_A = CURRENT_MA_MAX / 1000.0
_STATUS_PERIOD_S = MESSAGES_BY_NAME["DRIVE_STATUS"].cycle_time_s or 0.01
#: the states by value (``DriveState(v)`` runs the Enum's lookup in Python, per report)
_STATES = {s.value: s for s in DriveState}

#: Encoder status bits that make a sample unusable (its value is not a valid reading).
INVALID_SAMPLE = int(EncoderStatus.ANGLE_ERROR | EncoderStatus.CART_ERROR
                     | EncoderStatus.CART_NOT_REFERENCED | EncoderStatus.STALE_SAMPLE)

#: What the host listens to besides DRIVE_STATUS (which has a receiver of its own).
HOST_RX = ("ENCODER", "ESTOP_BUTTON", "ESTOP_DRIVE")
#: The identifiers only the host sends (the DBC's HOST messages). The host never receives
#: its own frames, so a frame on one of them is another node's: counted as foreign.
HOST_TX_IDS = frozenset(m.frame_id for m in MESSAGES if m.sender == "HOST")


class RigDriveAdapter(DriveAdapter):
    """Drive adapter for the rig protocol over any python-can bus.

    Sends SYNC (its cycle counter is k mod 256), CURRENT_CMD with its own alive counter
    and E2E CRC, and ESTOP_HOST; judges every frame offered to :meth:`on_frame` (CRC,
    counter, DLC, field values): DRIVE_STATUS becomes the latest status, the ENCODER frame
    that answers this cycle's SYNC the cycle's :attr:`sample` (an answer to an older SYNC
    is late and dropped; one whose status flags :data:`INVALID_SAMPLE` bits is a sample
    that is not valid), ESTOP_BUTTON and ESTOP_DRIVE set :attr:`estop_frame`. A frame on
    one of the host's own identifiers (:data:`HOST_TX_IDS`: SYNC, CURRENT_CMD, ESTOP_HOST),
    whatever its payload, is another node's and is counted in ``health.foreign``
    (:attr:`foreign_frames`).

    With ``auth`` every CURRENT_CMD and ESTOP_HOST is tagged for the session the last valid
    DRIVE_SESSION announced (a new nonce starts the freshness again). Until one has been
    learnt it sends nothing that could leave the disabled state: a command to enable, to
    reset a fault or with a current goes out as the safe command (counted in
    ``auth.held``), untagged, which the drive tolerates while disabled.
    """

    max_current_A: ClassVar[float] = PROTOCOL_CURRENT_LIMIT_A
    sample_stream: ClassVar[str] = "ENCODER"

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
        auth: HostAuth | None = None,
    ) -> None:
        """Attach to a bus.

        Args:
            bus: the bus to send on (not owned: the caller shuts it down).
            current_limit_A: symmetric command limit in A, finite, 0 < limit <= 32.767.
            stale_after_s: status older than this (s) is not fresh; default 3.5 status
                periods, so one lost DRIVE_STATUS does not count as stale.
            clock: monotonic time source in s.
            health: link counts to share (default: a new one for every rig message).
            max_delta: largest DRIVE_STATUS alive-counter step accepted (default 2: a
                lost report is counted and the next one accepted, so one loss leaves a
                20 ms gap, well inside ``stale_after_s``, not 30 ms). ENCODER accepts
                steps of 1 only: every cycle has its own answer.
            send_timeout_s: passed to ``bus.send``; None uses the backend's default.
            auth: authenticate commands (:class:`drivers.secoc.HostAuth` with the key),
                or None: tags are 0.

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
            health=health if health is not None else LinkHealth(),
        )
        self._bus = bus
        self._send_timeout_s = send_timeout_s
        self._tx_counter = AliveCounter()
        self._tx = FrameTransmitter()
        self._rx_status = FrameReceiver(["DRIVE_STATUS"], health=self.health,
                                        max_delta=max_delta)
        self.auth = auth
        self._rx = FrameReceiver(HOST_RX if auth is None else (*HOST_RX, "DRIVE_SESSION"),
                                 health=self.health)

    def _put(self, msg: can.Message) -> bool:
        try:
            self._bus.send(msg, timeout=self._send_timeout_s)
        except can.CanError:
            self.health.tx_failed += 1
            return False
        return True

    def _sync(self, k: int) -> bool:
        self.sync_cycle = cyc = k & 0xFF  # the cycle the sample must answer
        return self._put(self._tx.sync(cyc))

    def _estop(self, reason: int) -> bool:
        msg = self._tx.estop(ESTOP_HOST_ID, reason)[0]
        if self.auth is not None:
            msg = make_message(ESTOP_HOST_ID, self.auth.sign_estop(bytes(msg.data)))
        return self._put(msg)

    def _write(self, command: DriveCommand) -> bool:
        auth = self.auth
        if (auth is not None and auth.nonce is None
                and (command.enable or command.switch_on or command.fault_reset
                     or command.current_mA)):
            auth.held += 1  # no session known: nothing that leaves the disabled state
            command = SAFE_COMMAND
        # The counter advances even if the send fails: the drive then sees a gap, which
        # is the truth about the link.
        payload, _ = encode_current_cmd(
            self._tx_counter.next(),
            command.enable,
            command.quick_stop,
            command.fault_reset,
            command.current_mA,
            switch_on=command.switch_on,
        )
        if auth is not None:
            payload = auth.sign_current_cmd(payload)
        return self._put(make_message(CURRENT_CMD_ID, payload))

    def _parse(self, msg: can.Message) -> bool:
        frame_id = msg.arbitration_id
        if frame_id in HOST_TX_IDS and not (msg.is_extended_id or msg.is_error_frame):
            # the host's own identifier, from someone else: valid or not, it is a
            # second sender (the supervisor trips on it); not the host's to take
            self.health.foreign += 1
            return False
        if frame_id == DRIVE_STATUS_ID:
            status = self._rx_status.receive(msg)
            if not isinstance(status, DriveStatusFrame):
                return False
            # The receiver has already refused states outside the table.
            self._report_status(DriveFeedback(_STATES[status.state],
                                              DriveFault(status.faults), status.current_mA))
            return True
        frame = self._rx.receive(msg)
        if frame is None:
            return False
        if type(frame) is EncoderFrame:
            if frame.cycle == self.sync_cycle:
                self.sample = frame
                self.sample_valid = not frame.status & INVALID_SAMPLE
                self.sample_time = msg.timestamp
            # else: an answer to an older SYNC is late (what follows a cycle's answer is
            # read in the next cycle, at most a period later): dropped
            return True
        if type(frame) is DriveSessionFrame:  # listened to only with authentication
            assert self.auth is not None
            self.auth.learn(frame.nonce)
            return True
        assert isinstance(frame, EstopFrame), frame
        self.estop_frame = frame.reason
        return True

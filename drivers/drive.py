"""The drive adapter contract: one small abstract class, one subclass per drive protocol.

Shaped like python-can's ``BusABC``: the public methods live in :class:`DriveAdapter`
and hold the shared behaviour (command state, current limiting, non-finite guarding,
status freshness); a protocol implements two hooks, :meth:`DriveAdapter._write` (put one
command on the bus) and :meth:`DriveAdapter._parse` (turn one received frame into drive
feedback, or None). The rig protocol is :class:`drivers.rig_drive.RigDriveAdapter`; a
CiA 402 (CANopen) drive would map the same :class:`DriveCommand` onto a controlword and a
target-current PDO and its statusword back onto :class:`DriveState`.

No method here raises for a value or a frame: out-of-range currents are clamped and
flagged, bad frames are counted in :attr:`DriveAdapter.health`, bus send failures are
counted and reported as ``False``. Sending the zero-current disabled command
(:meth:`DriveAdapter.disable`) is possible in every state.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import NamedTuple

import can

from drivers.calibration import amps_to_mA, mA_to_amps
from drivers.e2e import LinkHealth
from drivers.protocol import DriveFault, DriveState


class DriveCommand(NamedTuple):
    """One command as the protocol hook receives it.

    Attributes:
        enable: request operation enabled.
        quick_stop: request a quick stop (takes precedence over ``enable``).
        fault_reset: fault reset request, True for exactly one command.
        current_mA: target current in mA, already limited (0 unless enabled).
    """

    enable: bool
    quick_stop: bool
    fault_reset: bool
    current_mA: int


#: The safety command: zero current, disabled, no quick stop, no reset.
SAFE_COMMAND = DriveCommand(enable=False, quick_stop=False, fault_reset=False, current_mA=0)


class DriveFeedback(NamedTuple):
    """What a protocol hook extracts from one valid status frame."""

    state: DriveState
    faults: DriveFault
    current_mA: int


class CommandResult(NamedTuple):
    """Outcome of :meth:`DriveAdapter.command_current`.

    Attributes:
        sent: the frame was handed to the bus.
        clamped: the request was non-finite or beyond the current limit and was replaced
            by 0 or the limit.
        current_mA: what was actually commanded, in mA (0 while not enabled).
    """

    sent: bool
    clamped: bool
    current_mA: int


_FAULT_STATES = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
_NO_FAULTS = DriveFault(0)


class DriveStatus(NamedTuple):
    """The drive as last reported.

    Attributes:
        state: CiA 402 state (NOT_READY_TO_SWITCH_ON until a first report arrives).
        faults: latched fault bits.
        current_A: measured current in A.
        age_s: seconds since the last valid report, by the adapter's clock; ``inf``
            if none arrived yet.
        fresh: ``age_s`` is within the adapter's ``stale_after_s``.
        reports: number of valid reports received so far.
    """

    state: DriveState
    faults: DriveFault
    current_A: float
    age_s: float
    fresh: bool
    reports: int

    @property
    def operation_enabled(self) -> bool:
        """True if the drive follows current commands (and the report is fresh)."""
        return self.fresh and self.state == DriveState.OPERATION_ENABLED

    @property
    def faulted(self) -> bool:
        """True if the drive is in a fault state or reports any latched fault."""
        # read every control cycle: compared with constants, not a DriveFault(0) built
        return self.state in _FAULT_STATES or self.faults != _NO_FAULTS


class DriveAdapter(ABC):
    """A current-controlled drive behind some CAN protocol.

    Subclasses implement :meth:`_write` and :meth:`_parse`; everything else is shared.
    """

    def __init__(
        self,
        *,
        current_limit_A: float,
        stale_after_s: float,
        clock: Callable[[], float] = time.monotonic,
        health: LinkHealth | None = None,
    ) -> None:
        """Set up the shared state.

        Args:
            current_limit_A: symmetric limit applied to every command, in A (finite > 0).
            stale_after_s: a status older than this, in s, is not ``fresh`` (finite > 0).
            clock: monotonic time source in s (``time.monotonic``, or a lockstep clock).
            health: link counts to share (default: a new, empty :class:`LinkHealth`).

        Raises:
            ValueError: if ``current_limit_A`` or ``stale_after_s`` is not finite > 0.
        """
        for name, value in (("current_limit_A", current_limit_A), ("stale_after_s", stale_after_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(
                    f"{type(self).__name__}: {name} must be finite and > 0, got {value!r}"
                )
        self.current_limit_A = current_limit_A
        self.stale_after_s = stale_after_s
        self.health = health if health is not None else LinkHealth(names=())
        self._clock = clock
        self._limit_mA, _ = amps_to_mA(current_limit_A)
        self._enable = False
        self._quick_stop = False
        self._last_command = SAFE_COMMAND
        # (feedback, receive time, reports) in one tuple: replacing it is a single atomic
        # store, so status() read from another thread never mixes two reports.
        self._latest: tuple[DriveFeedback, float, int] = (
            DriveFeedback(DriveState.NOT_READY_TO_SWITCH_ON, DriveFault(0), 0),
            -math.inf,
            0,
        )

    # -- protocol hooks -------------------------------------------------------------

    @abstractmethod
    def _write(self, command: DriveCommand) -> bool:
        """Put one command on the bus.

        Args:
            command: what to send; already limited.

        Returns:
            True if the frame was handed to the bus. Must not raise on a bus error:
            count it in ``self.health.tx_failed`` and return False.
        """

    @abstractmethod
    def _parse(self, msg: can.Message) -> DriveFeedback | None:
        """Turn one received frame into feedback.

        Args:
            msg: any received frame.

        Returns:
            The feedback if ``msg`` is a valid status report of this drive, else None
            (frames for others are ignored; bad ones counted in ``self.health``). Must
            never raise.
        """

    # -- commands -------------------------------------------------------------------

    def _send(self, command: DriveCommand) -> bool:
        self._last_command = command
        return self._write(command)

    def enable(self) -> bool:
        """Request operation enabled, with zero current until :meth:`command_current`.

        The drive follows only from READY_TO_SWITCH_ON (reached after disabled commands);
        check :meth:`status` for the result.

        Returns:
            True if the command frame was handed to the bus.
        """
        self._enable = True
        self._quick_stop = False
        return self._send(DriveCommand(True, False, False, 0))

    def disable(self) -> bool:
        """Send the safe command: zero current, disabled. Possible in every state.

        Returns:
            True if the command frame was handed to the bus.
        """
        self._enable = False
        self._quick_stop = False
        return self._send(SAFE_COMMAND)

    def quick_stop(self) -> bool:
        """Request a quick stop (zero current); it persists until :meth:`disable` or
        :meth:`enable`.

        Returns:
            True if the command frame was handed to the bus.
        """
        self._enable = False
        self._quick_stop = True
        return self._send(DriveCommand(False, True, False, 0))

    def fault_reset(self) -> bool:
        """Send one disabled, zero-current command with the fault-reset request set.

        The next command carries no reset again, so the drive sees one rising edge.

        Returns:
            True if the command frame was handed to the bus.
        """
        self._enable = False
        self._quick_stop = False
        return self._send(DriveCommand(False, False, True, 0))

    def command_current(self, current_A: float) -> CommandResult:
        """Command a motor current; call every control period (it feeds the drive's
        watchdog) in every state, not only when enabled.

        Args:
            current_A: target current in A. Beyond ±``current_limit_A`` it is clamped;
                NaN becomes 0; ±inf the limit. While not enabled (or quick-stopping) the
                frame carries 0 mA whatever is asked.

        Returns:
            :class:`CommandResult` with what was sent and whether it was clamped.
        """
        current_mA, clamped = amps_to_mA(current_A)
        limit = self._limit_mA
        if current_mA > limit:
            current_mA, clamped = limit, True
        elif current_mA < -limit:
            current_mA, clamped = -limit, True
        if not self._enable or self._quick_stop:
            current_mA = 0
        sent = self._send(DriveCommand(self._enable, self._quick_stop, False, current_mA))
        return CommandResult(sent, clamped, current_mA)

    @property
    def last_command(self) -> DriveCommand:
        """The command most recently handed to :meth:`_write` (for logs)."""
        return self._last_command

    # -- feedback -------------------------------------------------------------------

    def on_frame(self, msg: can.Message) -> bool:
        """Offer a received frame; any frame may be offered, others are ignored.

        Args:
            msg: a frame as received from the bus.

        Returns:
            True if it was a valid status report of this drive and is now the latest.
            Never raises; bad frames are counted in :attr:`health`.
        """
        feedback = self._parse(msg)
        if feedback is None:
            return False
        self._latest = (feedback, self._clock(), self._latest[2] + 1)
        return True

    def status(self) -> DriveStatus:
        """Return the latest report with its age by the adapter's clock."""
        feedback, received_at, reports = self._latest
        age = self._clock() - received_at
        return DriveStatus(
            state=feedback.state,
            faults=feedback.faults,
            current_A=mA_to_amps(feedback.current_mA),
            age_s=age,
            fresh=age <= self.stale_after_s,
            reports=reports,
        )

"""The drive adapter contract: one small abstract class, one subclass per drive protocol.

A drive adapter is the host's side of one rig protocol, shaped like a ros2_control
*system* hardware component: it has a **lifecycle** (:class:`Lifecycle`: ``configure``
brings the drive to a known state, ``activate`` makes it take part in the control
cycle, ``deactivate`` ends that with the safe command) and, while active, the
three-phase cycle's hardware side:

* ``sync(k)`` starts cycle k (the host is the protocol's SYNC producer);
* ``on_frame(msg)`` is offered **every** received frame; the adapter takes what belongs
  to its protocol: the drive's status, this cycle's sensor :class:`Sample` (the answer to
  the SYNC), an e-stop frame of another node; it counts what is bad and ignores the rest;
* ``write(request, current_A)`` executes the supervisor's decision: it owns the enable
  sequence and the disable edge, the quick stop, the fault-reset pulse, the e-stop frame
  and the quantisation of the current (what was really sent is in the
  :class:`CommandResult`).

The enable sequence is CiA 402's, as the drive's state machine wants it (the rig's DBC,
CURRENT_CMD): shutdown (SWITCH_ON_DISABLED → READY_TO_SWITCH_ON), switch on (→
SWITCHED_ON), enable operation (→ OPERATION_ENABLED), one step per command. While the
decision asks for the drive enabled, :meth:`DriveAdapter.write` sends, each cycle, the
step that the drive's last report calls for, so a lost frame is simply sent again (the
drive reports each change at once, at most once per period) and a step repeated on a
report that lags is harmless. A disable ends in SWITCH_ON_DISABLED: enabling again runs
the whole sequence again.

So the bridge's loop knows no frame identifier, no layout and no status bit of any
protocol. Shaped like python-can's ``BusABC``: the public methods live in
:class:`DriveAdapter` and hold the shared behaviour (lifecycle, command state, current
limiting, non-finite guarding, status freshness, the cycle's sample); a protocol
implements four hooks: :meth:`DriveAdapter._sync` (send SYNC), :meth:`DriveAdapter._parse`
(judge one received frame and report what it says: a status report through
:meth:`DriveAdapter._report_status`, this cycle's :class:`Sample` and another node's
e-stop into :attr:`DriveAdapter.sample` and :attr:`DriveAdapter.estop_frame`, as a
ros2_control ``read()`` fills its state interfaces), :meth:`DriveAdapter._write` (put one
command on the bus) and :meth:`DriveAdapter._estop` (put the host's e-stop on the bus),
and may override :meth:`DriveAdapter._configure` and :meth:`DriveAdapter._activate` (a
CANopen drive's NMT and SDO set-up). The rig protocol is :class:`drivers.rig_drive.RigDriveAdapter`;
protocols are picked by configuration name in :mod:`drivers.adapters`.

No method here raises for a value or a frame: out-of-range currents are clamped and
flagged, bad frames are counted in :attr:`DriveAdapter.health`, bus send failures are
counted and reported as ``False``. Sending the zero-current disabled command
(:meth:`DriveAdapter.disable`, :meth:`DriveAdapter.deactivate`) is possible in every
state. Only a lifecycle call out of order raises (:class:`LifecycleError`): that is a
programming error, not something the bus can cause.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from enum import Enum
from typing import ClassVar, NamedTuple, Protocol

import can

from drivers.calibration import amps_to_mA, mA_to_amps
from drivers.e2e import LinkHealth
from drivers.protocol import DriveFault, DriveState


class Lifecycle(Enum):
    """A drive adapter's lifecycle state (ros2_control's, without its finalized and error
    states: an adapter is dropped with the bus it was built on)."""

    UNCONFIGURED = "UNCONFIGURED"
    INACTIVE = "INACTIVE"
    ACTIVE = "ACTIVE"


#: ACTIVE, read once for the every-cycle tests: a member read off its class is a Python-level
#: lookup in 3.11 (``EnumType.__getattr__``'s hook)
_ACTIVE = Lifecycle.ACTIVE


class LifecycleError(RuntimeError):
    """A lifecycle call out of order (e.g. ``write`` before ``activate``)."""


class DriveCommand(NamedTuple):
    """One command as the protocol hook receives it.

    Attributes:
        enable: enable operation (with ``switch_on``: the drive follows the current).
        quick_stop: request a quick stop (takes precedence over ``enable``).
        fault_reset: fault reset request, True for exactly one command.
        current_mA: target current in mA, already limited (0 unless enabled).
        switch_on: switch on (CiA 402's controlword bit 0); False with ``enable`` False is
            the shutdown command.
    """

    enable: bool
    quick_stop: bool
    fault_reset: bool
    current_mA: int
    switch_on: bool = False


#: The safety command: zero current, disabled (shutdown), no quick stop, no reset.
SAFE_COMMAND = DriveCommand(enable=False, quick_stop=False, fault_reset=False, current_mA=0,
                            switch_on=False)


class DriveFeedback(NamedTuple):
    """What a protocol hook extracts from one valid status frame."""

    state: DriveState
    faults: DriveFault
    current_mA: int


class Sample(Protocol):
    """This cycle's sensor sample as the protocol decoded it (raw counts): any object with
    these attributes (the rig protocol's is its decoded ENCODER frame, so that the hot path
    builds nothing twice).

    Attributes:
        angle_counts: pendulum angle encoder counts.
        cart_counts: cart position encoder counts.
        status: the protocol's sensor status bits (0 = clean).
        counter: the frame's E2E alive counter.
        cycle: the SYNC cycle it answers (as the protocol wraps it).
    """

    @property
    def angle_counts(self) -> int: ...

    @property
    def cart_counts(self) -> int: ...

    @property
    def status(self) -> int: ...

    @property
    def counter(self) -> int: ...

    @property
    def cycle(self) -> int: ...


class CommandResult(NamedTuple):
    """Outcome of :meth:`DriveAdapter.command_current` and :meth:`DriveAdapter.write`.

    Attributes:
        sent: the frame was handed to the bus.
        clamped: the request was non-finite or beyond the current limit and was replaced
            by 0 or the limit.
        current_mA: what was actually commanded, in mA (0 while not enabled).
    """

    sent: bool
    clamped: bool
    current_mA: int

    @property
    def current_A(self) -> float:
        """What was actually commanded, A (the wire's whole mA)."""
        return self.current_mA / 1000.0


_new = tuple.__new__
_SWITCH_ON_COMMAND = DriveCommand(enable=False, quick_stop=False, fault_reset=False,
                                  current_mA=0, switch_on=True)
_ENABLE_COMMAND = DriveCommand(enable=True, quick_stop=False, fault_reset=False, current_mA=0,
                               switch_on=True)
_QUICK_STOP_COMMAND = DriveCommand(enable=False, quick_stop=True, fault_reset=False,
                                   current_mA=0, switch_on=False)
_FAULT_RESET_COMMAND = DriveCommand(enable=False, quick_stop=False, fault_reset=True,
                                    current_mA=0, switch_on=False)
#: The step of the enable sequence each reported state calls for (any other state:
#: shutdown, SAFE_COMMAND, which readies a SWITCH_ON_DISABLED drive).
_ENABLE_STEP: dict[DriveState, DriveCommand] = {
    DriveState.READY_TO_SWITCH_ON: _SWITCH_ON_COMMAND,
    DriveState.SWITCHED_ON: _ENABLE_COMMAND,
    DriveState.OPERATION_ENABLED: _ENABLE_COMMAND,
}
#: what ``write`` returns for the cycles whose command carries no current
_ZERO_SENT = CommandResult(sent=True, clamped=False, current_mA=0)
_ZERO_UNSENT = CommandResult(sent=False, clamped=False, current_mA=0)


class DriveRequest(Protocol):
    """What :meth:`DriveAdapter.write` executes (``hil.supervisor.Decision`` has it)."""

    @property
    def enable(self) -> bool:
        """The drive is to be enabled (operation enabled)."""
        ...

    @property
    def quick_stop(self) -> bool:
        """The drive is to brake the cart to rest on its own (quick stop, SS1) this cycle."""
        ...

    @property
    def fault_reset(self) -> bool:
        """Pulse the drive's fault reset this cycle."""
        ...

    @property
    def estop(self) -> int | None:
        """Send the host's e-stop with this reason value this cycle, or None."""
        ...


_FAULT_STATES = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
_NO_FAULTS = DriveFault(0)


def _faulted(state: DriveState, faults: DriveFault) -> bool:
    """A fault state, or any latched fault bit (compared with constants: no DriveFault
    built per call)."""
    return state in _FAULT_STATES or faults != _NO_FAULTS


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
        return _faulted(self.state, self.faults)


#: How often :meth:`DriveAdapter.deactivate` tries to send the safe command.
DEACTIVATE_TRIES = 3


class DriveAdapter(ABC):
    """A current-controlled drive (and the sensors its protocol carries) behind some CAN
    protocol.

    Subclasses implement :meth:`_sync`, :meth:`_parse`, :meth:`_write` and
    :meth:`_estop`; everything else is shared.

    Attributes:
        max_current_A: the largest current limit the protocol can carry, A (the
            composition root limits the configured one to it).
        lifecycle: the lifecycle state.
        sample: this cycle's sensor sample, None until it arrived (reset by ``sync``).
        sample_time: the receive timestamp of the sample's frame (python-can's
            ``msg.timestamp``, s on the bus's time base), once :attr:`sample` is in.
        sample_valid: the sample's status flags no invalid reading, so its values may be
            used. A sample that is not valid arrived intact, but its sensor says it is no
            reading (an angle or cart error, an unreferenced cart, a stale sample).
        estop_frame: the reason value of an e-stop frame another node sent this cycle,
            or None (reset by ``sync``).
        sync_cycle: the cycle number the last SYNC carried, as the protocol wraps it (the
            hook sets it).
        reported_enabled: the last status report says operation enabled (fresh or not).
        reported_braking: the last status report says quick stop active: the drive is
            braking the cart to rest on its own (fresh or not).
        reported_fault: the last status report says fault (a fault state or fault bits).
        reported_current_A: the measured current of the last status report, A.
        reports: valid status reports received so far (a new one when it changes).
        rejected_samples: samples the host refused after they arrived
            (:meth:`reject_sample`).
    """

    max_current_A: ClassVar[float] = math.inf
    #: the name under which :attr:`health` counts the protocol's sensor-sample frames
    sample_stream: ClassVar[str] = "SAMPLE"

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
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.sample: Sample | None = None
        self.sample_valid = False
        self.sample_time = 0.0
        self.sync_cycle = -1  # no SYNC yet: no frame answers it
        self.estop_frame: int | None = None
        self.reported_enabled = False
        self.reported_braking = False
        self.reported_fault = False
        self.reported_current_A = 0.0
        self.reports = 0
        self.rejected_samples = 0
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
    def _sync(self, k: int) -> bool:
        """Put SYNC for cycle ``k`` on the bus (the protocol wraps k as it must).

        Returns:
            True if the frame was handed to the bus. Must not raise on a bus error:
            count it in ``self.health.tx_failed`` and return False.
        """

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
    def _estop(self, reason: int) -> bool:
        """Put the host's e-stop frame with ``reason`` on the bus.

        Returns:
            True if the frame was handed to the bus. Must not raise on a bus error:
            count it in ``self.health.tx_failed`` and return False.
        """

    @abstractmethod
    def _parse(self, msg: can.Message) -> bool:
        """Judge one received frame and report what it says.

        A valid status report of this drive goes to :meth:`_report_status`; the sensor
        reading that answers the current cycle's SYNC goes to :attr:`sample` (with
        :attr:`sample_valid` and :attr:`sample_time`; an answer to an older SYNC is late
        and is dropped); a valid e-stop frame of another node sets :attr:`estop_frame`. A
        frame on an identifier only the host sends is another node's: counted in
        ``self.health.foreign`` (:attr:`foreign_frames`), never taken.

        Args:
            msg: any received frame.

        Returns:
            True if the frame was taken (valid, and the host's to take). Frames for
            others are ignored, bad ones counted in ``self.health``. Must never raise.
        """

    def _report_status(self, feedback: DriveFeedback) -> None:
        """A protocol hook's valid status report: the latest, received now."""
        reports = self.reports = self._latest[2] + 1
        self._latest = (feedback, self._clock(), reports)
        self.reported_enabled = feedback.state == DriveState.OPERATION_ENABLED
        self.reported_braking = feedback.state == DriveState.QUICK_STOP_ACTIVE
        self.reported_fault = _faulted(feedback.state, feedback.faults)
        self.reported_current_A = feedback.current_mA * 0.001

    def _configure(self) -> None:
        """Bring the drive to a known state (default: nothing to do)."""
        return None

    def _activate(self) -> None:
        """Start the drive's part in the cycle (default: nothing to do)."""
        return None

    # -- lifecycle ------------------------------------------------------------------

    def configure(self) -> None:
        """UNCONFIGURED or INACTIVE → INACTIVE: bring the drive to a known state.

        Forgets the last cycle's sample and e-stop, then runs the protocol's set-up (a
        status report already received stays the latest: configuring the adapter does not
        change the drive's state).

        Raises:
            LifecycleError: if the adapter is ACTIVE (deactivate() first).
        """
        if self.lifecycle not in (Lifecycle.UNCONFIGURED, Lifecycle.INACTIVE):
            raise LifecycleError(f"{type(self).__name__}.configure() while"
                                 f" {self.lifecycle.value}: deactivate() first")
        self.sample = None
        self.sample_valid = False
        self.estop_frame = None
        self._configure()
        self.lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        """INACTIVE → ACTIVE: from now on :meth:`sync` and :meth:`write` run every cycle.

        The drive stays disabled until a :meth:`write` enables it.

        Raises:
            LifecycleError: if the adapter is not INACTIVE (configure() first).
        """
        if self.lifecycle is not Lifecycle.INACTIVE:
            raise LifecycleError(f"{type(self).__name__}.activate() while"
                                 f" {self.lifecycle.value}: configure() first")
        self._activate()
        self.lifecycle = Lifecycle.ACTIVE

    def deactivate(self, estop: int | None = None) -> bool:
        """→ INACTIVE: the safe command (zero current, disabled), in any state.

        Args:
            estop: first send the host's e-stop with this reason value, or None.

        Returns:
            True if the safe command was handed to the bus (tried
            :data:`DEACTIVATE_TRIES` times). Never raises for a bus error.
        """
        if estop is not None:
            self._estop(estop)
        sent = False
        for _ in range(DEACTIVATE_TRIES):
            sent = self.disable()
            if sent:
                break
        self.lifecycle = Lifecycle.INACTIVE
        return sent

    def _require_active(self, what: str) -> None:
        if self.lifecycle is not Lifecycle.ACTIVE:
            raise LifecycleError(f"{type(self).__name__}.{what}() while"
                                 f" {self.lifecycle.value}: activate() first")

    # -- the cycle ------------------------------------------------------------------

    def sync(self, k: int) -> bool:
        """Start cycle ``k``: forget the last cycle's sample and e-stop, send SYNC.

        Returns:
            True if the SYNC was handed to the bus.

        Raises:
            LifecycleError: if the adapter is not ACTIVE.
        """
        if self.lifecycle is not _ACTIVE:
            self._require_active("sync")
        self.sample = None
        self.estop_frame = None
        return self._sync(k)

    def write(self, request: DriveRequest, current_A: float) -> CommandResult:
        """Execute one cycle's decision: the one command frame of the cycle.

        In this order: an e-stop (the e-stop frame, then the disabled command); a quick
        stop (every cycle it is asked for); a fault reset pulse; while the drive is to be
        enabled and does not report operation enabled yet, the step of the enable
        sequence its last report calls for (at zero current); a disable edge; otherwise
        the current, limited and quantised.

        Args:
            request: the decision (``enable``, ``quick_stop``, ``fault_reset``, ``estop``).
            current_A: the current to command when nothing else is to be done, A.

        Returns:
            What was sent; ``current_A`` of the result is what the drive was told.

        Raises:
            LifecycleError: if the adapter is not ACTIVE.
        """
        if self.lifecycle is not _ACTIVE:
            self._require_active("write")
        estop = request.estop
        if estop is not None:
            self._estop(int(estop))
            return _ZERO_SENT if self.disable() else _ZERO_UNSENT
        if request.quick_stop:
            return _ZERO_SENT if self.quick_stop() else _ZERO_UNSENT
        if request.fault_reset:
            return _ZERO_SENT if self.fault_reset() else _ZERO_UNSENT
        if request.enable:
            if self._enable and self.reported_enabled:  # running: the usual cycle
                return self.command_current(current_A)
            return _ZERO_SENT if self.enable() else _ZERO_UNSENT
        if self._enable or self._quick_stop:
            return _ZERO_SENT if self.disable() else _ZERO_UNSENT
        return self.command_current(current_A)

    # -- commands -------------------------------------------------------------------

    def _send(self, command: DriveCommand) -> bool:
        self._last_command = command
        return self._write(command)

    @property
    def enabled(self) -> bool:
        """The drive was last told to be operation enabled (the one place this is kept)."""
        return self._enable

    def enable(self) -> bool:
        """Send the step of the enable sequence that the drive's last report calls for,
        at zero current: shutdown (a SWITCH_ON_DISABLED drive, or any state but the
        two below), switch on (READY_TO_SWITCH_ON), enable operation (SWITCHED_ON, or
        OPERATION_ENABLED already).

        Call it every cycle until the drive reports operation enabled (``write`` does);
        from a disabled drive it takes three commands, each acted on once the drive has
        reported the step before. Check :meth:`status` for the result.

        Returns:
            True if the command frame was handed to the bus.
        """
        step = _ENABLE_STEP.get(self._latest[0].state, SAFE_COMMAND)
        self._enable = step.enable
        self._quick_stop = False
        return self._send(step)

    def disable(self) -> bool:
        """Send the safe command: zero current, disabled. Possible in every state.

        Returns:
            True if the command frame was handed to the bus.
        """
        self._enable = False
        self._quick_stop = False
        return self._send(SAFE_COMMAND)

    def quick_stop(self) -> bool:
        """Request a quick stop: an enabled drive brakes the cart to rest on its own (SS1)
        and ignores the current meanwhile; the frames carry 0 mA until :meth:`disable`
        or :meth:`enable`. Send it every period while the drive brakes (it feeds the
        drive's watchdog).

        Returns:
            True if the command frame was handed to the bus.
        """
        self._enable = False
        self._quick_stop = True
        return self._send(_QUICK_STOP_COMMAND)

    def fault_reset(self) -> bool:
        """Send one disabled, zero-current command with the fault-reset request set.

        The next command carries no reset again, so the drive sees one rising edge.

        Returns:
            True if the command frame was handed to the bus.
        """
        self._enable = False
        self._quick_stop = False
        return self._send(_FAULT_RESET_COMMAND)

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
        # amps_to_mA and the limit in one step (every cycle): the limit is within the
        # wire's range, so saturating to it is saturating to both
        limit = self._limit_mA
        milli = current_A * 1000.0
        if milli != milli:  # NaN: no direction to saturate towards
            current_mA, clamped = 0, True
        elif milli >= limit + 1.0:  # (inf too)
            current_mA, clamped = limit, True
        elif milli <= -limit - 1.0:
            current_mA, clamped = -limit, True
        else:  # the nearest mA (ties to even), then the limit
            current_mA = round(milli)
            clamped = False
            if current_mA > limit:
                current_mA, clamped = limit, True
            elif current_mA < -limit:
                current_mA, clamped = -limit, True
        if not self._enable or self._quick_stop:
            current_mA = 0
        # built in field order (enable, quick_stop, fault_reset, current_mA, switch_on)
        # and (sent, clamped, current_mA): the NamedTuples' own __new__ costs ~1 µs each,
        # every cycle; enable operation is sent with switch on, anything else without
        enable = self._enable
        sent = self._send(_new(DriveCommand, (enable, self._quick_stop, False, current_mA,
                                              enable)))
        return _new(CommandResult, (sent, clamped, current_mA))

    @property
    def last_command(self) -> DriveCommand:
        """The command most recently handed to :meth:`_write` (for logs)."""
        return self._last_command

    # -- feedback -------------------------------------------------------------------

    def on_frame(self, msg: can.Message) -> bool:
        """Offer a received frame; any frame may be offered, others are ignored.

        A valid status report becomes the latest :meth:`status`; this cycle's sensor
        reading becomes :attr:`sample`; another node's e-stop sets :attr:`estop_frame`.

        Args:
            msg: a frame as received from the bus.

        Returns:
            True if the frame was taken (a valid frame of this protocol for the host);
            :attr:`sample` is not None once this cycle's reading is in. Never raises;
            bad frames are counted in :attr:`health`.
        """
        return self._parse(msg)

    @property
    def foreign_frames(self) -> int:
        """Frames received on an identifier only the host sends (its commands, its e-stop,
        its SYNC), since the start. The host never receives its own frames (python-can
        buses do not echo them), so every one of them is another node's: a second
        commander on the bus. The protocol hook counts them in ``health.foreign``."""
        return self.health.foreign

    def reject_sample(self) -> None:
        """The host refuses this cycle's sample after all (its values are impossible, e.g.
        a step beyond what the plant can do): it is no longer valid, and it is counted as
        a refused frame of :attr:`sample_stream` (``implausible``, in ``rejected``
        instead of ``good``), so that the link's counts and the supervisor's link-error
        trip see it like any other bad frame."""
        if self.sample is None:
            return
        self.sample_valid = False
        self.rejected_samples += 1
        stream = self.health.stream(self.sample_stream)
        stream.implausible += 1
        stream.rejected += 1
        if stream.good > 0:
            stream.good -= 1

    def fresh(self) -> bool:
        """A status report arrived and is within ``stale_after_s`` by the adapter's clock
        (what :meth:`status` says as ``fresh and reports > 0``, without building it)."""
        _, received_at, reports = self._latest
        return reports > 0 and self._clock() - received_at <= self.stale_after_s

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

"""The drive node: CiA 402 subset state machine, quick stop (SS1), command watchdog,
second-sender detection, faults, DRIVE_STATUS.

State machine, exactly as ``pendulum_rig.dbc`` (CURRENT_CMD comment) says; every
transition is taken on a *valid* CURRENT_CMD (CRC, DLC and alive counter good), at most
one per command (SO: SWITCH_ON, EN: ENABLE, QS: QUICK_STOP):

====================  ===========================================  ====================
state                 command (SO, EN, QS)                         next state
====================  ===========================================  ====================
SWITCH_ON_DISABLED    shutdown (0, 0, 0)                           READY_TO_SWITCH_ON
SWITCH_ON_DISABLED    anything else (ENABLE=1 too: ignored)        SWITCH_ON_DISABLED
READY_TO_SWITCH_ON    QS=1 (CiA 402 transition 7)                  SWITCH_ON_DISABLED
READY_TO_SWITCH_ON    switch on (1, 0, 0)                          SWITCHED_ON
READY_TO_SWITCH_ON    anything else (ENABLE=1 too: ignored)        READY_TO_SWITCH_ON
SWITCHED_ON           QS=1 (transition 10), or SO=0 (a disable)    SWITCH_ON_DISABLED
SWITCHED_ON           enable operation (1, 1, 0)                   OPERATION_ENABLED
SWITCHED_ON           switch on again (1, 0, 0: a re-sent step)    SWITCHED_ON
OPERATION_ENABLED     QS=1 (precedence over everything)            QUICK_STOP_ACTIVE
OPERATION_ENABLED     SO=0 or EN=0 (a disable)                     SWITCH_ON_DISABLED
OPERATION_ENABLED     (1, 1, 0): follow CURRENT                    OPERATION_ENABLED
QUICK_STOP_ACTIVE     QS=1: keep braking, CURRENT ignored          QUICK_STOP_ACTIVE
QUICK_STOP_ACTIVE     QS=0: braking cut short, zero current        SWITCH_ON_DISABLED
QUICK_STOP_ACTIVE     (by itself: at rest, or quick_stop_timeout)  SWITCH_ON_DISABLED
FAULT                 FAULT_RESET rising edge, no cause remains    SWITCH_ON_DISABLED
====================  ===========================================  ====================

So enabling always takes the whole shutdown → switch on → enable operation sequence,
each step acted on only from the state before it: a stream of ENABLE=1 frames (a
replayed segment of a run, say) never enables a SWITCH_ON_DISABLED or READY_TO_SWITCH_ON
drive, and every disable ends in SWITCH_ON_DISABLED, so enabling again needs the whole
sequence again. The plant gets the commanded current only in OPERATION_ENABLED (and the
actuator saturates it at its own limit); in QUICK_STOP_ACTIVE the drive makes its own
braking current; in every other state it demands zero.

**Quick stop (SS1; CiA 402 quick-stop option code 2, "slow down on the quick-stop ramp,
then switch on disabled").** On QUICK_STOP=1 in OPERATION_ENABLED the commanded current
is dropped at once (0 A), and from the next period on the drive brakes the cart from its
*own* measurements: its motor encoder (:meth:`PlantPort.motor_position`, the cart
position quantised to ``motor_counts_per_m``) read at every period boundary, and the
speed differenced from it over the last period. The braking current asks for
``-quick_stop_gain · v`` within ``±quick_stop_current`` (≤ the actuator's peak), and
moves towards it by at most ``quick_stop_ramp`` (A/s) per period. When the mean speed
over the last one to two ``quick_stop_rest_time`` is at or below
``quick_stop_rest_speed`` (a mean, so that a coarse encoder's one-period speed, a whole
number of counts, cannot look like rest; a cart at rest is confirmed after one to two
rest times), or after ``quick_stop_timeout``, the current goes to 0 and the drive to
SWITCH_ON_DISABLED by itself (the braking is ``quick_stop.py``'s ``QuickStopBrake``,
which the CiA 402 drive shares). Faults while braking (watchdog, end stop, e-stop,
second sender, ...) are STO as ever: current off at once, FAULT.

Faults (latched bits of ``DRIVE_STATUS``; each trip also enters FAULT with zero current,
STO):

* WATCHDOG: armed by the first valid CURRENT_CMD; while the drive can make force
  (OPERATION_ENABLED or QUICK_STOP_ACTIVE) it trips when ``watchdog_periods`` control
  periods passed since the last valid, fresh one. Rejected frames (bad CRC, wrong DLC,
  repeated or jumping counter) do not feed it. A disabled drive makes no force, so a
  host that pauses before arming (start-up, a slow machine) leaves it as it is.
* ESTOP: any valid ESTOP_HOST / ESTOP_BUTTON frame (an unknown REASON still stops).
  Its cause stays present until no e-stop frame arrived for ``estop_hold`` s.
* OVERCURRENT: a valid command in OPERATION_ENABLED asking for more than
  ``i_peak + overcurrent_margin`` (A) - a host that far beyond the drive's limit has a
  scale or sign error, so the drive refuses instead of saturating - or the measured
  current beyond the same level (checked at every period boundary / poll; the current
  loop clamps at i_peak, so in practice only fault injection makes this happen). Commands
  up to the trip level are saturated at i_peak by the actuator.
* E2E ("CURRENT_CMD integrity"): ``e2e_error_limit`` CURRENT_CMD frames rejected within
  ``e2e_window`` s; or a **second sender**: a CURRENT_CMD or ESTOP_HOST whose alive
  counter was accepted within the last 8 periods with a different payload (one
  transmitter of a frame a period reuses a counter only after 16; two nodes on one
  identifier do it at once, e.g. a foreign node that sends the counters after the
  host's, whose frames the host's own next ones then collide with). The same counter
  with the same bytes is a duplicate: rejected and counted, no fault. With
  authentication on only verified frames count (one that does not verify is the
  session's to judge, below). A second sender's
  cause stays present for ``e2e_window`` after the last collision.
* END_STOP: the cart hit an end stop while OPERATION_ENABLED or QUICK_STOP_ACTIVE
  (a cart resting on a stop while disabled, e.g. after homing, is not a fault).
* INTERNAL, UNDERVOLTAGE, OVERTEMPERATURE (and any other bit): only when forced by
  :meth:`DriveNode.force_fault` (fault injection); the cause lasts until
  :meth:`DriveNode.clear_forced`.

A FAULT_RESET rising edge clears the latched bits whose cause is gone; the drive leaves
FAULT only when none remains. On a WATCHDOG, OVERCURRENT, E2E, END_STOP or forced trip
the drive sends one ESTOP_DRIVE (REASON: WATCHDOG, CURRENT_LIMIT, E2E_ERRORS or
SECOND_SENDER, DRIVE_FAULT), as the DBC allows, so a supervisor hears about it at once.

DRIVE_STATUS goes out every ``status_period`` (rig time multiples of it) and, on a state
or fault change, once more - at most once per control period (a second change within
the period is reported at the period's end).

Authentication (a :class:`~virtual_rig.nodes.session.DriveSession`, optional): every
E2E-valid CURRENT_CMD is judged by the session before it is acted on; one that does not
verify is never acted on, and unless it is harmless (in FAULT, or a command asking for
nothing in SWITCH_ON_DISABLED) it latches FAULT_E2E with one ESTOP_DRIVE, REASON
AUTHENTICATION. An ESTOP_HOST that does not verify still stops the drive (counted). Every
state change reaches the session through :meth:`DriveNode._changed` (a new session on
entering SWITCH_ON_DISABLED or FAULT), and DRIVE_SESSION goes out before each
DRIVE_STATUS while the drive makes no force.
"""

from __future__ import annotations

import math
from collections import deque

import can

from drivers.calibration import amps_to_mA
from drivers.codec import CurrentCmdFrame, EstopFrame
from drivers.frames import FrameReceiver, FrameTransmitter
from drivers.protocol import (
    CURRENT_CMD_ID,
    ESTOP_DRIVE_ID,
    ESTOP_HOST_ID,
    DriveFault,
    DriveState,
    EstopReason,
)
from virtual_rig.nodes.base import TIME_EPS, ForcedFaults, PlantPort
from virtual_rig.nodes.quick_stop import QuickStopBrake
from virtual_rig.nodes.session import DriveSession, Verdict
from virtual_rig.profiles.schema import NodeParams

# The states as module constants: ``DriveState.FAULT`` is a class attribute lookup
# through the enum's metaclass, ~0.25 µs each, and the command path compares several.
_DISABLED = DriveState.SWITCH_ON_DISABLED
_READY = DriveState.READY_TO_SWITCH_ON
_SWITCHED_ON = DriveState.SWITCHED_ON
_ENABLED = DriveState.OPERATION_ENABLED
_FAULT = DriveState.FAULT
_QUICK_STOP = DriveState.QUICK_STOP_ACTIVE
_POWERED = frozenset({_ENABLED, _QUICK_STOP})  # states that can make force
# Fault bits as plain ints: IntFlag arithmetic costs a microsecond per operation.
_WATCHDOG = int(DriveFault.WATCHDOG)
_ESTOP = int(DriveFault.ESTOP)
_OVERCURRENT = int(DriveFault.OVERCURRENT)
_E2E = int(DriveFault.E2E)
_END_STOP = int(DriveFault.END_STOP)
_ESTOP_REASON = {
    _WATCHDOG: int(EstopReason.WATCHDOG),
    _OVERCURRENT: int(EstopReason.CURRENT_LIMIT),
    _E2E: int(EstopReason.E2E_ERRORS),
}
_SECOND_SENDER = int(EstopReason.SECOND_SENDER)
_AUTHENTICATION = int(EstopReason.AUTHENTICATION)
_ACCEPT = Verdict.ACCEPT
_AUTH_FAULT = Verdict.FAULT


class DriveNode(ForcedFaults):
    """The linear-motor drive on the bus (see the module docstring for the rules).

    Args:
        params: the profile's ``[nodes]`` parameters.
        plant: the drive's access to the physics.
        i_peak: the actuator's peak current, A (``inf`` for an ideal actuator).
        estop_on_fault: send one ESTOP_DRIVE when the drive trips on its own.
        session: the authentication session, or None (authentication off: tags are not
            checked).

    Attributes:
        state: the CiA 402 state.
        health: receive counts of CURRENT_CMD and ESTOP_* frames this drive judged.
        trip_level: overcurrent trip level, A.
        watchdog_timeout: s.
        commands: valid CURRENT_CMD frames received (and, with authentication on,
            verified).
        speed: the drive's own cart speed estimate, m/s (from its motor encoder).
        quick_stops: how each quick stop ended, in order: ``"rest"`` (speed at or
            below the rest speed), ``"timeout"``, ``"cut"`` (QUICK_STOP=0) or
            ``"fault"``.
        session: the authentication session, or None.
    """

    name = "drive"
    listens = ("CURRENT_CMD", "ESTOP_HOST", "ESTOP_BUTTON")

    def __init__(
        self,
        params: NodeParams,
        plant: PlantPort,
        *,
        i_peak: float,
        period: float,
        estop_on_fault: bool = True,
        session: DriveSession | None = None,
    ) -> None:
        super().__init__()
        self.session = session
        self.params = params
        self._plant = plant
        self._measured = plant.measured_current
        self._in_contact = plant.in_contact
        self._period = period
        self.trip_level = i_peak + params.overcurrent_margin
        self.watchdog_timeout = params.watchdog_periods * period
        self.estop_on_fault = estop_on_fault
        # one alive counter with two payloads on these within 8 periods (half the
        # counter's cycle at the host's one frame a period) is a second sender
        self._rx = FrameReceiver(list(self.listens), second_sender=("CURRENT_CMD", "ESTOP_HOST"),
                                 second_sender_horizon=8 * period)
        self.health = self._rx.health
        self._cmd_health = self.health.stream("CURRENT_CMD")
        self._estop_host_health = self.health.stream("ESTOP_HOST")
        self._collisions = 0  # second-sender collisions already acted on
        self._last_collision = -math.inf
        self._tx = FrameTransmitter()
        self.state = _DISABLED
        self._faults = 0  # latched DriveFault bits
        self._forced = 0
        self._last_valid = -math.inf  # rig time of the last valid command
        self._armed = False
        self._last_reset_bit = False
        self._last_estop = -math.inf
        self._rejects: deque[float] = deque()
        self._demand = 0.0  # current the power stage is told to follow, A
        self._status_k = 0  # next periodic DRIVE_STATUS is at _status_k · status_period
        self._event_sent = -math.inf  # rig time of the last change-triggered status
        self._event_pending = False
        self.commands = 0
        # the motor encoder, read at every poll while the drive can make force, and the
        # quick stop's braking from it (shared with the CiA 402 drive)
        self.brake = QuickStopBrake(params, plant.motor_position)
        self.quick_stops: list[str] = []

    # -- public controls (fault injection, tests) -----------------------------------------

    def _force(self, fault: DriveFault) -> None:
        self._forced |= int(fault)
        self._trip(int(fault), self.link.now)

    @property
    def faults(self) -> DriveFault:
        """The latched fault bits."""
        return DriveFault(self._faults)

    @property
    def speed(self) -> float:
        """The drive's own cart speed estimate, m/s (from its motor encoder)."""
        return self.brake.speed

    @property
    def demand(self) -> float:
        """The current the drive demands from its power stage, A (0 unless enabled or
        braking)."""
        return self._demand

    # -- frames ----------------------------------------------------------------------------

    def on_frame(self, msg: can.Message, t: float) -> None:
        """Judge a CURRENT_CMD or ESTOP_* frame and act on it."""
        frame = self._rx.receive(msg, t)
        if frame is None:
            if msg.arbitration_id == CURRENT_CMD_ID:
                if self._heard_collisions() != self._collisions:
                    self._second_sender(t)
                self._rejected(t)
            return
        session = self.session
        if isinstance(frame, CurrentCmdFrame):
            if session is not None:  # authentication: judged before it is acted on
                verdict = session.judge_command(msg.data, self.state)
                if verdict is not _ACCEPT:
                    # not taken: its bytes do not count for the second-sender rule
                    self._rx.forget(msg)
                    if verdict is _AUTH_FAULT:
                        self._trip(_E2E, t, from_frame=True, reason=_AUTHENTICATION)
                    return
            self._command(frame, t)
        elif isinstance(frame, EstopFrame):
            if session is not None and msg.arbitration_id == ESTOP_HOST_ID:
                session.check_estop(msg.data)  # counted; a stop is honoured either way
            self._estop(t)
            if msg.arbitration_id == ESTOP_HOST_ID \
                    and self._heard_collisions() != self._collisions:
                self._second_sender(t)  # a stop is acted on, and the collision too

    def _heard_collisions(self) -> int:
        return self._cmd_health.second_sender + self._estop_host_health.second_sender

    def _command(self, cmd: CurrentCmdFrame, t: float) -> None:
        self.commands += 1
        self._last_valid = t
        self._armed = True
        rising = cmd.fault_reset and not self._last_reset_bit
        self._last_reset_bit = cmd.fault_reset
        state = self.state
        if state == _FAULT:
            if rising:
                self._reset(t)
            return
        enable, quick, switch_on = cmd.enable, cmd.quick_stop, cmd.switch_on
        new = state
        if state == _ENABLED:  # the running drive's case first
            if quick:
                new = _QUICK_STOP
            elif not (enable and switch_on):
                new = _DISABLED
        elif state == _QUICK_STOP:
            if quick:  # braking goes on; its current is the drive's own (poll)
                return
            new = _DISABLED
            self.quick_stops.append("cut")
        elif state == _DISABLED:
            if not (enable or quick or switch_on):
                new = _READY
        elif state == _READY:
            if quick:
                new = _DISABLED
            elif switch_on and not enable:
                new = _SWITCHED_ON
        elif state == _SWITCHED_ON:
            if quick or not switch_on:
                new = _DISABLED
            elif enable:
                new = _ENABLED
        if new == _ENABLED:
            if state != _ENABLED:
                self.brake.forget()
            current = cmd.current_mA * 0.001
            if abs(current) > self.trip_level:
                self._trip(_OVERCURRENT, t, from_frame=True)
                return
            self._set_demand(current, from_frame=True)
        else:
            # a quick stop drops the commanded current at once; braking starts at the
            # next period boundary, from the drive's own speed
            self._set_demand(0.0, from_frame=True)
            if new == _QUICK_STOP:
                self.brake.begin(t)
        if new != state:
            self.state = new
            self._changed(t)

    def _estop(self, t: float) -> None:
        self._last_estop = t
        if not self._faults & _ESTOP or self.state != _FAULT:
            self._trip(_ESTOP, t, from_frame=True)

    def _second_sender(self, t: float) -> None:
        """A frame repeated the last accepted counter with other bytes: two senders."""
        self._collisions = self._heard_collisions()
        self._last_collision = t
        if not self._faults & _E2E:
            self._trip(_E2E, t, from_frame=True, reason=_SECOND_SENDER)

    def _rejected(self, t: float) -> None:
        limit = self.params.e2e_error_limit
        if not limit:
            return
        rejects = self._rejects
        rejects.append(t)
        window_start = t - self.params.e2e_window
        while rejects and rejects[0] < window_start - TIME_EPS:
            rejects.popleft()
        if len(rejects) >= limit and not self._faults & _E2E:
            self._trip(_E2E, t, from_frame=True)

    # -- faults ----------------------------------------------------------------------------

    def _trip(self, fault: int, t: float, *, from_frame: bool = False,
              reason: int | None = None) -> None:
        new_bit = not self._faults & fault
        self._faults |= fault
        self._set_demand(0.0, from_frame=from_frame)
        if self.state == _QUICK_STOP:
            self.quick_stops.append("fault")
        changed = new_bit or self.state != _FAULT
        self.state = _FAULT
        if changed:
            self._changed(t)
            if new_bit and self.estop_on_fault and fault != _ESTOP:
                if reason is None:
                    reason = _ESTOP_REASON.get(fault, int(EstopReason.DRIVE_FAULT))
                msg, _ = self._tx.estop(ESTOP_DRIVE_ID, reason)
                self.link.send(msg)

    def causes(self, t: float) -> DriveFault:
        """The fault causes present at rig time ``t`` (what a reset cannot clear)."""
        present = self._forced
        if (self._armed and self.state in _POWERED
                and t - self._last_valid >= self.watchdog_timeout - TIME_EPS):
            present |= _WATCHDOG
        if t - self._last_estop < self.params.estop_hold - TIME_EPS:
            present |= _ESTOP
        if abs(self._plant.measured_current()) > self.trip_level:
            present |= _OVERCURRENT
        limit = self.params.e2e_error_limit
        window = self.params.e2e_window
        if limit:
            window_start = t - window
            recent = sum(1 for r in self._rejects if r >= window_start - TIME_EPS)
            if recent >= limit:
                present |= _E2E
        if t - self._last_collision < window - TIME_EPS:
            present |= _E2E  # a second sender was heard within the window
        if self._faults & _END_STOP and self._plant.in_contact():
            present |= _END_STOP
        return DriveFault(present)

    def _reset(self, t: float) -> None:
        remaining = self._faults & int(self.causes(t))
        if remaining == self._faults and remaining:
            return
        self._faults = remaining
        if not remaining:
            self.state = _DISABLED
        self._changed(t)

    def _set_demand(self, current: float, *, from_frame: bool) -> None:
        if current != self._demand:
            self._demand = current
            self._plant.apply_current(current, from_frame=from_frame)

    # -- the quick stop --------------------------------------------------------------------

    def _brake(self, t: float) -> None:
        """One braking step of the quick stop, from the drive's own speed estimate."""
        demand, done = self.brake.step(t, self._demand)
        if done is not None:
            self._quick_stop_done(t, done)
        else:
            self._set_demand(demand, from_frame=False)

    def _quick_stop_done(self, t: float, how: str) -> None:
        self.quick_stops.append(how)
        self._set_demand(0.0, from_frame=False)
        self.state = _DISABLED
        self._changed(t)

    # -- time ------------------------------------------------------------------------------

    def poll(self, t: float) -> None:
        """Motor encoder and braking, watchdog, measured overcurrent, end stop, and the
        DRIVE_STATUS schedule."""
        if self.state in _POWERED:
            self.brake.read(t)
        if (
            self._armed
            and self.state in _POWERED
            and not self._faults & _WATCHDOG
            and t - self._last_valid >= self.watchdog_timeout - TIME_EPS
        ):
            self._trip(_WATCHDOG, t)
        if abs(self._measured()) > self.trip_level:
            self._trip(_OVERCURRENT, t)
        if self.state in _POWERED and self._in_contact():
            self._trip(_END_STOP, t)
        if self.state == _QUICK_STOP and t > self.brake.last_step + TIME_EPS:
            self._brake(t)
        status_period = self.params.status_period
        if t >= self._status_k * status_period - TIME_EPS:
            self._send_status()
            self._event_pending = False
            self._status_k = math.floor((t + TIME_EPS) / status_period) + 1
        elif self._event_pending and t >= self._event_sent + self._period - TIME_EPS:
            self._event_pending = False
            self._event_sent = t
            self._send_status()

    def next_due(self) -> float:
        """The next periodic status, pending event status, braking step or watchdog
        expiry."""
        due = self._status_k * self.params.status_period
        if self._event_pending:
            due = min(due, self._event_sent + self._period)
        if self.state == _QUICK_STOP:
            due = min(due, self.brake.last_step + self._period)
        if self._armed and self.state in _POWERED and not self._faults & _WATCHDOG:
            due = min(due, self._last_valid + self.watchdog_timeout)
        return due

    def _changed(self, t: float) -> None:
        """A state or fault change: the session follows the state (a new one on entering
        SWITCH_ON_DISABLED or FAULT), and the status goes out (at most once a period)."""
        if self.session is not None:
            self.session.follow(self.state)
        if t >= self._event_sent + self._period - TIME_EPS:
            self._event_sent = t
            self._event_pending = False
            self._send_status()
        else:
            self._event_pending = True

    def _send_status(self) -> None:
        session = self.session
        if session is not None and session.announces(self.state):
            self.link.send(self._tx.drive_session(session.nonce)[0])
        measured, _ = amps_to_mA(self._plant.measured_current())
        msg, _ = self._tx.drive_status(int(self.state), self._faults, measured)
        self.link.send(msg)

"""The CiA 402 drive node: the rig's linear-motor drive as a CANopen slave, in cyclic
synchronous torque mode, on the same plant port (current loop, motor encoder, end stops)
the rig protocol's ``DriveNode`` drives.

Its dictionary is ``virtual_rig/eds/pendulum-drive.eds`` (``drivers/cia402_map.py``
holds the same facts); NMT, SDO, heartbeat and PDO plumbing are ``canopen_node.py``'s.

State machine (CiA 402, ``drivers.cia402_map.next_state``), driven by the controlword
from RPDO1 or an SDO write of 0x6040; its state is in the statusword (0x6041, TPDO1):

=======================  ===================================  ===========================
state                    controlword command                  next state
=======================  ===================================  ===========================
SWITCH_ON_DISABLED       shutdown (0x06)                      READY_TO_SWITCH_ON
READY_TO_SWITCH_ON       switch on (0x07)                     SWITCHED_ON
READY_TO_SWITCH_ON       switch on + enable (0x0F)            OPERATION_ENABLED (3 + 4)
SWITCHED_ON              enable operation (0x0F)              OPERATION_ENABLED
SWITCHED_ON / ENABLED    shutdown (0x06)                      READY_TO_SWITCH_ON
OPERATION_ENABLED        disable operation (0x07)             SWITCHED_ON
any powered state        disable voltage (bit 1 low)          SWITCH_ON_DISABLED
OPERATION_ENABLED        quick stop (bit 2 low)               QUICK_STOP_ACTIVE
READY / SWITCHED_ON      quick stop                           SWITCH_ON_DISABLED
QUICK_STOP_ACTIVE        disable voltage (braking cut short)  SWITCH_ON_DISABLED
QUICK_STOP_ACTIVE        (by itself: at rest, or timeout)     SWITCH_ON_DISABLED
FAULT_REACTION_ACTIVE    (by itself, one period later)        FAULT
FAULT                    bit 7 rising edge, no cause left     SWITCH_ON_DISABLED
=======================  ===================================  ===========================

Only in OPERATION_ENABLED does the target torque (0x6071, per-mille of the rated torque
0x6076, which the rig profile's ``[canopen] rated_torque_mNm`` sets) reach the plant, as
the current ``i = permille · rated_torque_mNm · 1e-6 / K_f`` A; the actuator saturates
it at its own limit. Modes of operation: cyclic synchronous torque only (0x6060 = 10;
an SDO write of any other value is refused with abort 0x06090030).

**When a command acts.** RPDO1 is synchronous (transmission type 1, CiA 301): what
arrives in the period after SYNC(k) acts at SYNC(k+1), where the drive also samples its
TPDOs - so a torque reaches the plant one period after the sample it answers, as on a
real drive in CST. An RPDO of type 254/255 acts on arrival (in lockstep at t_k +
``[nodes] command_delay``, as the rig protocol's CURRENT_CMD). An SDO write of 0x6040
acts at once.

**Quick stop (0x605A).** Option 2 (the default): slow down on the quick-stop ramp, then
SWITCH_ON_DISABLED - the brake is the rig protocol drive's own (``quick_stop.py``: from
the motor encoder, ``[nodes] quick_stop_*``). Option 0: disable drive function (current
off at once, SWITCH_ON_DISABLED). Other values are refused (abort 0x06090030).

**Faults** (each: current off at once (STO), FAULT_REACTION_ACTIVE for one period, then
FAULT; one EMCY with the code and the error register 0x1001; the table is
``drivers.cia402_map.EmcyCode``): a target torque whose current exceeds ``i_peak +
[nodes] overcurrent_margin``, or the measured current beyond it (0x2310); the cart on an
end stop while the drive makes force (0x8612); a cause forced by fault injection
(:meth:`Cia402DriveNode.force_fault`; ``DriveFault`` → EMCY by ``FORCED_EMCY``). A fault
reset (controlword bit 7 rising edge) in FAULT clears the faults whose cause is gone and,
when none remains, sends EMCY 0x0000 and enters SWITCH_ON_DISABLED.

**Heartbeat consumer (0x1016).** Monitoring of the host (``HOST_HEARTBEAT_ID``) starts
with its first heartbeat. When none arrived for the consumer time, the drive sends EMCY
0x8130 and reacts as 0x6007 = 3 says: quick stop (braking, then SWITCH_ON_DISABLED) from
OPERATION_ENABLED, SWITCH_ON_DISABLED from the other powered states. It is no FAULT: the
host can enable again once its heartbeat is back (EMCY 0x0000 then). Leaving NMT
OPERATIONAL while the drive makes force (stop, pre-operational) is the same loss of
the cyclic connection and gets the same quick stop; an NMT reset disables at once.

On SYNC: TPDO1 (statusword, torque actual = measured current · K_f in per-mille) and
TPDO2 (position actual: the motor encoder, ``[nodes] motor_counts_per_m``), sampled at
the SYNC's rig time.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

from canopen import SdoAbortedError
from canopen.pdo.base import PdoMap

from drivers.cia402_map import (
    ABORT_CONNECTION_QUICK_STOP,
    CONTROLWORD,
    CW_FAULT_RESET,
    DRIVE_NODE_ID,
    ERROR_REGISTER_BITS,
    HOST_HEARTBEAT_ID,
    MODE_CST,
    QUICK_STOP_DISABLE,
    QUICK_STOP_OPTIONS,
    QUICK_STOP_RAMP,
    SW_REMOTE,
    Cia402State,
    EmcyCode,
    NmtState,
    command_of,
    force_to_permille,
    next_state,
    statusword_for,
)
from drivers.protocol import DriveFault
from virtual_rig.nodes.base import TIME_EPS, ForcedFaults, PlantPort
from virtual_rig.nodes.canopen_node import CanopenNode, bundled_eds, pdo_maps, transmit_sync
from virtual_rig.nodes.quick_stop import QuickStopBrake
from virtual_rig.profiles.schema import NodeParams

_S = Cia402State
_POWERED = frozenset({_S.OPERATION_ENABLED, _S.QUICK_STOP_ACTIVE})
_ABORT_VALUE_RANGE = 0x06090030

#: EMCY codes of the causes fault injection can force (``DriveFault`` bits)
FORCED_EMCY: dict[DriveFault, EmcyCode] = {
    DriveFault.OVERCURRENT: EmcyCode.OVER_CURRENT,
    DriveFault.END_STOP: EmcyCode.REFERENCE_LIMIT,
    DriveFault.UNDERVOLTAGE: EmcyCode.UNDER_VOLTAGE,
    DriveFault.OVERTEMPERATURE: EmcyCode.DRIVE_TEMPERATURE,
    DriveFault.INTERNAL: EmcyCode.INTERNAL_SOFTWARE,
    DriveFault.WATCHDOG: EmcyCode.HEARTBEAT,
    DriveFault.ESTOP: EmcyCode.INTERNAL_SOFTWARE,
    DriveFault.E2E: EmcyCode.INTERNAL_SOFTWARE,
}


class Cia402DriveNode(CanopenNode, ForcedFaults):
    """The CiA 402 drive (module docstring).

    Args:
        params: the profile's ``[nodes]`` (overcurrent margin, quick stop, motor
            encoder, command delay).
        plant: the drive's access to the physics (the rig's ``PlantPort``).
        i_peak: the actuator's peak current, A.
        K_f: the actuator's force constant, N/A.
        rated_torque_mNm: 0x6076, the motor's rated force in mN.
        period: control period, s.
        node_id: CANopen node ID.
        eds: the dictionary (default: the shipped ``pendulum-drive.eds``).

    Attributes:
        state: the CiA 402 state.
        faults: the EMCY codes latched (FAULT) and present (heartbeat).
        quick_stops: how each quick stop ended: ``"rest"``, ``"timeout"``, ``"cut"``
            (disable voltage), ``"fault"``.
        emcy_sent: every EMCY code sent, in order.
    """

    name = "drive"

    def __init__(self, params: NodeParams, plant: PlantPort, *, i_peak: float, K_f: float,
                 rated_torque_mNm: int, period: float, node_id: int = DRIVE_NODE_ID,
                 eds: str | Path | None = None) -> None:
        super().__init__(node_id, eds or bundled_eds("pendulum-drive.eds"),
                         heartbeat_of=(HOST_HEARTBEAT_ID,))
        if not (isinstance(rated_torque_mNm, int) and 0 < rated_torque_mNm <= 0xFFFFFFFF):
            raise ValueError(f"rated torque {rated_torque_mNm!r} mN·m must be a positive"
                             " UNSIGNED32 (set [canopen] rated_torque_mNm in the rig profile)")
        self.params = params
        self._plant = plant
        self._period = period
        self._K_f = K_f
        self._rated = rated_torque_mNm
        self._amps_per_permille = rated_torque_mNm * 1e-6 / K_f
        self.trip_level = i_peak + params.overcurrent_margin
        self.commission(0x6076, 0, rated_torque_mNm)
        self.brake = QuickStopBrake(params, plant.motor_position)
        self.state = _S.SWITCH_ON_DISABLED
        self.faults: set[EmcyCode] = set()
        self._forced = 0
        self._reaction_since = math.inf  # FAULT_REACTION_ACTIVE began (rig time)
        self._demand = 0.0
        self._last_cw = 0
        self._pending_cw: tuple[int, int] | None = None  # synchronous RPDO, next SYNC
        self._host_seen = -math.inf  # the host's last heartbeat (rig time)
        self._host_armed = False
        self._host_lost = False
        self.quick_stops: list[str] = []
        self.emcy_sent: list[int] = []
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self.node.add_write_callback(self._on_drive_write)  # type: ignore[no-untyped-call]
        self._rpdo1: PdoMap | None = None

    # -- public controls (fault injection, tests) -----------------------------------------

    def _force(self, fault: DriveFault) -> None:
        self._forced |= int(fault)
        for bit, code in FORCED_EMCY.items():
            if fault & bit:
                self._trip(code, self.link.now)

    @property
    def demand(self) -> float:
        """The current the drive demands from its power stage, A."""
        return self._demand

    @property
    def speed(self) -> float:
        """The drive's own cart speed estimate, m/s (from its motor encoder)."""
        return self.brake.speed

    @property
    def statusword(self) -> int:
        """The statusword now."""
        return statusword_for(self.state, extra=SW_REMOTE)

    @property
    def error_register(self) -> int:
        """0x1001 now: the OR of the bits of every present error."""
        register = 0
        for code in self.faults:
            register |= ERROR_REGISTER_BITS[code]
        return register

    # -- the dictionary --------------------------------------------------------------------

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        """Live values of the objects the drive computes (SDO reads)."""
        return self._value_now(index, subindex)

    def _value_now(self, index: int, subindex: int) -> int | None:
        """Live values of the objects the drive computes, None for the others."""
        if index == 0x6041:
            return self.statusword
        if index == 0x1001:
            return self.error_register
        if index == 0x6064:
            return self._position_counts()
        if index == 0x6077:
            return self._torque_permille()
        if index == 0x6061:
            return MODE_CST
        return None

    def _on_drive_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        """SDO writes the drive acts on, or refuses (an abort)."""
        if index == 0x6060 and struct.unpack("<b", data)[0] != MODE_CST:
            raise SdoAbortedError(_ABORT_VALUE_RANGE)  # only CST is implemented
        if index == 0x605A and struct.unpack("<h", data)[0] not in QUICK_STOP_OPTIONS:
            raise SdoAbortedError(_ABORT_VALUE_RANGE)
        if index == 0x6040:
            self._controlword(int.from_bytes(data, "little"), self.link.now, from_frame=True)

    # -- NMT and PDO -----------------------------------------------------------------------

    def on_nmt_change(self, old: NmtState, new: NmtState, t: float) -> None:
        """Entering OPERATIONAL: watch RPDO1. Leaving it while making force: quick stop."""
        if new is NmtState.OPERATIONAL:
            rpdo1 = pdo_maps(self.node.rpdo)[1]
            if rpdo1 is not self._rpdo1:
                rpdo1.add_callback(self._on_rpdo)
                self._rpdo1 = rpdo1
        elif old is NmtState.OPERATIONAL:
            self._pending_cw = None
            self._connection_lost(t)

    def on_reset(self, t: float, *, application: bool) -> None:
        """An NMT reset: the power stage off, SWITCH_ON_DISABLED (faults stay)."""
        self._pending_cw = None
        self._set_demand(0.0, from_frame=True)
        if self.state not in (_S.FAULT, _S.FAULT_REACTION_ACTIVE):
            self._go(_S.SWITCH_ON_DISABLED, t)

    def _on_rpdo(self, pdo_map: PdoMap) -> None:
        if len(pdo_map.data) * 8 < pdo_map.length:
            self.health.bad_length += 1
            return
        try:
            cw = int(pdo_map[CONTROLWORD.index].raw)
        except KeyError:
            cw = self._last_cw  # remapped without the controlword
        try:
            torque = int(pdo_map[0x6071].raw)
        except KeyError:
            torque = 0
        trans_type = pdo_map.trans_type if pdo_map.trans_type is not None else 1
        if trans_type <= 240:
            self._pending_cw = (cw, torque)  # acts at the next SYNC (CiA 301)
        else:
            self._controlword(cw, self.link.now, from_frame=True, torque=torque)

    def on_sync(self, t: float) -> None:
        """Act on the synchronous RPDO, then send TPDO1 and TPDO2 sampled now."""
        pending = self._pending_cw
        if pending is not None:
            self._pending_cw = None
            self._controlword(pending[0], t, from_frame=False, torque=pending[1])
        tpdo = pdo_maps(self.node.tpdo)
        for number in (1, 2):
            transmit_sync(tpdo.get(number), self._value_now)

    def on_consumed_heartbeat(self, node_id: int, state: int, t: float) -> None:
        """The host's heartbeat: arms (or re-arms) the consumer."""
        self._host_seen = t
        self._host_armed = True
        if self._host_lost:
            self._host_lost = False
            self.faults.discard(EmcyCode.HEARTBEAT)
            if not self.faults:
                self._emcy(EmcyCode.NO_ERROR)

    def _consumer_time(self) -> float:
        """0x1016 sub 1's time, s (0: off)."""
        return (self.value(0x1016, 1) & 0xFFFF) * 1e-3

    # -- the state machine -----------------------------------------------------------------

    def _controlword(self, cw: int, t: float, *, from_frame: bool, torque: int | None = None
                     ) -> None:
        rising = bool(cw & CW_FAULT_RESET) and not self._last_cw & CW_FAULT_RESET
        self._last_cw = cw
        state = self.state
        if state is _S.FAULT:
            if rising:
                self._reset(t)
            return
        if state is _S.FAULT_REACTION_ACTIVE:
            return
        new = next_state(state, command_of(cw))
        if new is _S.QUICK_STOP_ACTIVE and self.value(0x605A) == QUICK_STOP_DISABLE:
            new = _S.SWITCH_ON_DISABLED
        if state is _S.QUICK_STOP_ACTIVE and new is not state:
            self.quick_stops.append("cut")
        if new is _S.OPERATION_ENABLED:
            if state is not new:
                self.brake.forget()
            if torque is None:
                torque = int(self.value(0x6071))
            current = torque * self._amps_per_permille
            if abs(current) > self.trip_level:
                self._trip(EmcyCode.OVER_CURRENT, t, from_frame=from_frame)
                return
            self._set_demand(current, from_frame=from_frame)
        elif new is not _S.QUICK_STOP_ACTIVE or state is not _S.QUICK_STOP_ACTIVE:
            self._set_demand(0.0, from_frame=from_frame)
            if new is _S.QUICK_STOP_ACTIVE:
                self.brake.begin(t)
        self._go(new, t)

    def _go(self, new: Cia402State, t: float) -> None:
        self.state = new

    def _connection_lost(self, t: float) -> None:
        """0x6007 = 3: quick stop from OPERATION_ENABLED, disable from the rest."""
        assert self.value(0x6007) == ABORT_CONNECTION_QUICK_STOP
        if self.state is _S.OPERATION_ENABLED and self.value(0x605A) == QUICK_STOP_RAMP:
            self._set_demand(0.0, from_frame=False)
            self.brake.begin(t)
            self._go(_S.QUICK_STOP_ACTIVE, t)
        elif self.state in (_S.OPERATION_ENABLED, _S.SWITCHED_ON, _S.READY_TO_SWITCH_ON):
            self._set_demand(0.0, from_frame=False)
            self._go(_S.SWITCH_ON_DISABLED, t)

    def _trip(self, code: EmcyCode, t: float, *, from_frame: bool = False) -> None:
        new_code = code not in self.faults
        self.faults.add(code)
        self._set_demand(0.0, from_frame=from_frame)
        if self.state is _S.QUICK_STOP_ACTIVE:
            self.quick_stops.append("fault")
        if self.state is not _S.FAULT:
            self._reaction_since = t
            self._go(_S.FAULT_REACTION_ACTIVE, t)
        if new_code:
            self._emcy(code)

    def _emcy(self, code: EmcyCode) -> None:
        self.emcy_sent.append(int(code))
        if self.nmt_state in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            self.node.emcy.send(int(code), self.error_register)

    def causes(self) -> set[EmcyCode]:
        """The fault causes present now (what a reset cannot clear)."""
        present = {code for bit, code in FORCED_EMCY.items() if self._forced & bit}
        if abs(self._plant.measured_current()) > self.trip_level:
            present.add(EmcyCode.OVER_CURRENT)
        if EmcyCode.REFERENCE_LIMIT in self.faults and self._plant.in_contact():
            present.add(EmcyCode.REFERENCE_LIMIT)
        if self._host_lost:
            present.add(EmcyCode.HEARTBEAT)
        return present

    def _reset(self, t: float) -> None:
        remaining = self.faults & self.causes()
        if remaining == self.faults and remaining:
            return
        self.faults = remaining
        if not remaining or remaining == {EmcyCode.HEARTBEAT}:
            self._go(_S.SWITCH_ON_DISABLED, t)
            if not remaining:
                self._emcy(EmcyCode.NO_ERROR)

    def _set_demand(self, current: float, *, from_frame: bool) -> None:
        if current != self._demand:
            self._demand = current
            self._plant.apply_current(current, from_frame=from_frame)

    # -- time ------------------------------------------------------------------------------

    def poll(self, t: float) -> None:
        """Heartbeats (produced and consumed), motor encoder and braking, the fault
        reaction's end, measured overcurrent, end stop."""
        super().poll(t)
        state = self.state
        if state in _POWERED:
            self.brake.read(t)
        if self._host_armed and not self._host_lost:
            timeout = self._consumer_time()
            if timeout and t - self._host_seen >= timeout - TIME_EPS:
                self._host_lost = True
                self.faults.add(EmcyCode.HEARTBEAT)
                self._emcy(EmcyCode.HEARTBEAT)
                self._connection_lost(t)
        if state is _S.FAULT_REACTION_ACTIVE and t >= self._reaction_since + self._period \
                - TIME_EPS:
            self._go(_S.FAULT, t)
        if abs(self._plant.measured_current()) > self.trip_level:
            self._trip(EmcyCode.OVER_CURRENT, t)
        if self.state in _POWERED and self._plant.in_contact():
            self._trip(EmcyCode.REFERENCE_LIMIT, t)
        if self.state is _S.QUICK_STOP_ACTIVE and t > self.brake.last_step + TIME_EPS:
            demand, done = self.brake.step(t, self._demand)
            if done is None:
                self._set_demand(demand, from_frame=False)
            else:
                self.quick_stops.append(done)
                self._set_demand(0.0, from_frame=False)
                self._go(_S.SWITCH_ON_DISABLED, t)

    def next_due(self) -> float:
        """The next heartbeat, braking step, consumer expiry or end of a fault reaction."""
        due = super().next_due()
        if self.state is _S.QUICK_STOP_ACTIVE:
            due = min(due, self.brake.last_step + self._period)
        if self.state is _S.FAULT_REACTION_ACTIVE:
            due = min(due, self._reaction_since + self._period)
        if self._host_armed and not self._host_lost:
            timeout = self._consumer_time()
            if timeout:
                due = min(due, self._host_seen + timeout)
        return due

    # -- measurements ----------------------------------------------------------------------

    def _position_counts(self) -> int:
        """0x6064: the motor encoder, counts (saturated to INTEGER32)."""
        x = self._plant.motor_position()
        if not math.isfinite(x):
            return 0
        counts = round(x * self.params.motor_counts_per_m)
        return max(-(2**31), min(2**31 - 1, counts))

    def _torque_permille(self) -> int:
        """0x6077: the measured current's force in per-mille of the rated torque."""
        force = self._plant.measured_current() * self._K_f
        if not math.isfinite(force):
            return 0
        return force_to_permille(force, self._rated)

"""This project's CANopen facts, in one place: node IDs, objects, PDO mapping, EMCY codes
and the CiA 402 state machine as pure functions.

The virtual rig's CANopen nodes (``virtual_rig/nodes/cia402_drive.py``,
``cia406_encoder.py``) and the host's ``cia402`` drive adapter both take their numbers
from here, and ``tests/virtual_rig/test_cia402_eds.py`` checks the shipped EDS files
(``virtual_rig/eds/``) against this module object by object, so the dictionary a node
serves, the mapping the host expects and this table cannot disagree.

Node IDs (CiA 301: 1..127). The drive is 1 and the pendulum encoder 2: the defaults a
drive's or an encoder's rotary switches come with are low numbers, and a bench with one
axis needs no more. The host's heartbeat is produced with node ID 0x7F (COB-ID 0x77F):
the top of the range, as far from the slaves as the range allows, so that adding axes
(3, 4, ...) never collides with it; it is not a reserved ID (CiA 301 reserves only 0 for
NMT broadcast), and the host runs no SDO server there, so nothing else uses 0x5FF/0x67F.

Units: target torque (0x6071) and torque actual (0x6077) are in per-mille of the motor
rated torque 0x6076 (mN·m; for this linear motor its rated *force* in mN, as CiA 402
reads "torque" for linear axes). Position actual 0x6064 is the drive's motor encoder in
counts (the cart), 0x6004 the CiA 406 position value in counts (the pendulum angle).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

# -- node IDs and the CiA 301 predefined connection set -------------------------------------

DRIVE_NODE_ID = 1
ENCODER_NODE_ID = 2
#: the host's heartbeat producer ID (module docstring): COB-ID 0x700 + 0x7F = 0x77F
HOST_HEARTBEAT_ID = 0x7F

NMT_COB_ID = 0x000
SYNC_COB_ID = 0x080
EMCY_BASE = 0x080  # + node ID
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)  # TPDO1..4, + node ID
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)  # RPDO1..4, + node ID
SDO_TX_BASE = 0x580  # server → client, + node ID
SDO_RX_BASE = 0x600  # client → server, + node ID
HEARTBEAT_BASE = 0x700  # + node ID (also the boot-up message)


def emcy_cob_id(node_id: int) -> int:
    """COB-ID of ``node_id``'s EMCY object (CiA 301 predefined set)."""
    return EMCY_BASE + _node(node_id)


def tpdo_cob_id(number: int, node_id: int) -> int:
    """COB-ID of TPDO ``number`` (1..4) of ``node_id``."""
    return TPDO_BASE[_pdo_number(number)] + _node(node_id)


def rpdo_cob_id(number: int, node_id: int) -> int:
    """COB-ID of RPDO ``number`` (1..4) of ``node_id``."""
    return RPDO_BASE[_pdo_number(number)] + _node(node_id)


def heartbeat_cob_id(node_id: int) -> int:
    """COB-ID of ``node_id``'s heartbeat and boot-up message."""
    return HEARTBEAT_BASE + _node(node_id)


def _node(node_id: int) -> int:
    if not 1 <= node_id <= 127:
        raise ValueError(f"CANopen node ID {node_id!r} must be 1..127")
    return node_id


def _pdo_number(number: int) -> int:
    if not 1 <= number <= 4:
        raise ValueError(f"PDO number {number!r} must be 1..4 (the predefined connection set)")
    return number - 1


# -- NMT (CiA 301) --------------------------------------------------------------------------


class NmtCommand(enum.IntEnum):
    """NMT command specifiers (byte 0 of the NMT frame, COB-ID 0)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """NMT states as the heartbeat byte carries them (0 is the boot-up message)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


# -- objects --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class OdEntry:
    """One object (or sub-object) this project uses.

    Attributes:
        index, subindex: where it is.
        name: the CiA name (as the EDS writes ``ParameterName``).
        data_type: the CiA 301 data type code (0x0006 UNSIGNED16, ...).
        access: ``ro``, ``rw``, ``wo`` or ``const``.
        pdo: True if the object may be PDO-mapped.
    """

    index: int
    subindex: int
    name: str
    data_type: int
    access: str
    pdo: bool = False

    @property
    def bits(self) -> int:
        """Size on the wire, bits."""
        return DATA_TYPE_BITS[self.data_type]

    @property
    def signed(self) -> bool:
        """True for the INTEGER types."""
        return self.data_type in (INTEGER8, INTEGER16, INTEGER32)


INTEGER8, INTEGER16, INTEGER32 = 0x0002, 0x0003, 0x0004
UNSIGNED8, UNSIGNED16, UNSIGNED32 = 0x0005, 0x0006, 0x0007
DATA_TYPE_BITS = {INTEGER8: 8, INTEGER16: 16, INTEGER32: 32,
                  UNSIGNED8: 8, UNSIGNED16: 16, UNSIGNED32: 32}

DEVICE_TYPE = OdEntry(0x1000, 0, "Device type", UNSIGNED32, "ro")
ERROR_REGISTER = OdEntry(0x1001, 0, "Error register", UNSIGNED8, "ro")
CONSUMER_HEARTBEAT = OdEntry(0x1016, 1, "Consumer heartbeat time 1", UNSIGNED32, "rw")
PRODUCER_HEARTBEAT = OdEntry(0x1017, 0, "Producer heartbeat time", UNSIGNED16, "rw")
IDENTITY_VENDOR = OdEntry(0x1018, 1, "Vendor-ID", UNSIGNED32, "ro")
IDENTITY_PRODUCT = OdEntry(0x1018, 2, "Product code", UNSIGNED32, "ro")
IDENTITY_REVISION = OdEntry(0x1018, 3, "Revision number", UNSIGNED32, "ro")
IDENTITY_SERIAL = OdEntry(0x1018, 4, "Serial number", UNSIGNED32, "ro")
ABORT_CONNECTION = OdEntry(0x6007, 0, "Abort connection option code", INTEGER16, "ro")
CONTROLWORD = OdEntry(0x6040, 0, "Controlword", UNSIGNED16, "rw", pdo=True)
STATUSWORD = OdEntry(0x6041, 0, "Statusword", UNSIGNED16, "ro", pdo=True)
QUICK_STOP_OPTION = OdEntry(0x605A, 0, "Quick stop option code", INTEGER16, "rw")
MODES_OF_OPERATION = OdEntry(0x6060, 0, "Modes of operation", INTEGER8, "rw", pdo=True)
MODES_DISPLAY = OdEntry(0x6061, 0, "Modes of operation display", INTEGER8, "ro", pdo=True)
POSITION_ACTUAL = OdEntry(0x6064, 0, "Position actual value", INTEGER32, "ro", pdo=True)
TARGET_TORQUE = OdEntry(0x6071, 0, "Target torque", INTEGER16, "rw", pdo=True)
RATED_TORQUE = OdEntry(0x6076, 0, "Motor rated torque", UNSIGNED32, "ro")
TORQUE_ACTUAL = OdEntry(0x6077, 0, "Torque actual value", INTEGER16, "ro", pdo=True)
# CiA 406: measuring units per revolution, and the position value 0..(0x6001 - 1)
MEASURING_UNITS_PER_REV = OdEntry(0x6001, 0, "Measuring units per revolution", UNSIGNED32, "ro")
POSITION_VALUE = OdEntry(0x6004, 0, "Position value", UNSIGNED32, "ro", pdo=True)

#: CiA 301 0x1000: low word the device profile number, high word its additional info.
#: CiA 402 drive: profile 402 (0x0192), additional info 0x0002 = servo drive.
DRIVE_DEVICE_TYPE = 0x0002_0192
#: CiA 406 encoder: profile 406 (0x0196), additional info 0x0001 = single-turn absolute
#: rotary (the pendulum's angle is reported modulo one revolution).
ENCODER_DEVICE_TYPE = 0x0001_0196
#: 0x1018: no registered vendor ID is ours; 0 is "unassigned", which a host must accept
#: only for the virtual rig (it checks product codes too).
VENDOR_ID = 0x0000_0000
DRIVE_PRODUCT_CODE = 0x5044_0402  # "PD", 402: the pendulum-hil virtual drive
ENCODER_PRODUCT_CODE = 0x5045_0406  # "PE", 406: the pendulum-hil virtual encoder
REVISION = 0x0001_0000
SERIAL = 0x0000_0001

#: 0x6060 value of cyclic synchronous torque mode (CiA 402)
MODE_CST = 10
#: 0x605A values the virtual drive implements: 0 disable drive function (current off at
#: once), 2 slow down on the quick stop ramp then SWITCH_ON_DISABLED (the default)
QUICK_STOP_DISABLE = 0
QUICK_STOP_RAMP = 2
QUICK_STOP_OPTIONS = (QUICK_STOP_DISABLE, QUICK_STOP_RAMP)
#: 0x6007 = 3: on a lost connection (heartbeat) the drive quick-stops
ABORT_CONNECTION_QUICK_STOP = 3

#: the host produces its heartbeat every 10 ms; the drive's consumer allows 50 ms (five
#: of them) before it reacts, and the nodes' own heartbeats go out every 20 ms
HOST_HEARTBEAT_MS = 10
DRIVE_CONSUMER_HEARTBEAT_MS = 50
NODE_HEARTBEAT_MS = 20


def consumer_heartbeat_value(node_id: int, time_ms: int) -> int:
    """The 0x1016 sub-entry for watching ``node_id`` with ``time_ms`` (CiA 301)."""
    if not 0 <= time_ms <= 0xFFFF:
        raise ValueError(f"consumer heartbeat time {time_ms!r} ms must be 0..65535")
    return (_node(node_id) << 16) | time_ms


# -- PDO mapping ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PdoSpec:
    """One PDO of the default mapping.

    Attributes:
        direction: ``"rx"`` (into the node) or ``"tx"`` (out of it).
        number: 1..4.
        node_id: the node it belongs to.
        entries: the mapped objects, in order.
        transmission_type: CiA 301: 1 = synchronous, on every SYNC.
    """

    direction: str
    number: int
    node_id: int
    entries: tuple[OdEntry, ...]
    transmission_type: int = 1

    @property
    def cob_id(self) -> int:
        """Its COB-ID in the predefined connection set."""
        base = rpdo_cob_id if self.direction == "rx" else tpdo_cob_id
        return base(self.number, self.node_id)

    @property
    def comm_index(self) -> int:
        """Its communication parameter object (0x1400+ or 0x1800+)."""
        return (0x1400 if self.direction == "rx" else 0x1800) + self.number - 1

    @property
    def map_index(self) -> int:
        """Its mapping parameter object (0x1600+ or 0x1A00+)."""
        return (0x1600 if self.direction == "rx" else 0x1A00) + self.number - 1

    @property
    def mapping_values(self) -> tuple[int, ...]:
        """The mapping sub-entries as CiA 301 writes them: index << 16 | sub << 8 | bits."""
        return tuple(e.index << 16 | e.subindex << 8 | e.bits for e in self.entries)

    @property
    def dlc(self) -> int:
        """Its length, bytes."""
        return sum(e.bits for e in self.entries) // 8


def drive_pdos(node_id: int = DRIVE_NODE_ID) -> tuple[PdoSpec, ...]:
    """The drive's default PDOs: RPDO1 controlword + target torque; TPDO1 statusword +
    torque actual; TPDO2 position actual; all synchronous (type 1)."""
    return (
        PdoSpec("rx", 1, node_id, (CONTROLWORD, TARGET_TORQUE)),
        PdoSpec("tx", 1, node_id, (STATUSWORD, TORQUE_ACTUAL)),
        PdoSpec("tx", 2, node_id, (POSITION_ACTUAL,)),
    )


def encoder_pdos(node_id: int = ENCODER_NODE_ID) -> tuple[PdoSpec, ...]:
    """The encoder's default PDO: TPDO1 position value, synchronous (type 1)."""
    return (PdoSpec("tx", 1, node_id, (POSITION_VALUE,)),)


# -- EMCY (CiA 301 frame, CiA 402 error codes) ----------------------------------------------


class EmcyCode(enum.IntEnum):
    """The EMCY error codes the virtual nodes send (CiA 301 / CiA 402 tables).

    ========  ==========================================  ==============  ===============
    code      meaning                                     error register  sent by
    ========  ==========================================  ==============  ===============
    0x0000    error reset / no error                      0               drive, encoder
    0x2310    continuous over-current                     bit 1 current   drive
    0x3220    DC link under-voltage                       bit 2 voltage   drive (forced)
    0x4310    drive temperature too high                  bit 3 temp.     drive (forced)
    0x6100    internal software                           bit 0 generic   drive (forced)
    0x7305    incremental sensor 1 fault (position)       bit 0 generic   encoder
    0x8130    life guard / heartbeat error                bit 4 comm.     drive
    0x8612    reference limit (end stop hit)              bit 5 profile   drive
    ========  ==========================================  ==============  ===============
    """

    NO_ERROR = 0x0000
    OVER_CURRENT = 0x2310
    UNDER_VOLTAGE = 0x3220
    DRIVE_TEMPERATURE = 0x4310
    INTERNAL_SOFTWARE = 0x6100
    POSITION_SENSOR = 0x7305
    HEARTBEAT = 0x8130
    REFERENCE_LIMIT = 0x8612


#: 0x1001 bits per EMCY code (CiA 301: bit 0 generic is set with any error)
ERROR_REGISTER_BITS = {
    EmcyCode.NO_ERROR: 0x00,
    EmcyCode.OVER_CURRENT: 0x03,
    EmcyCode.UNDER_VOLTAGE: 0x05,
    EmcyCode.DRIVE_TEMPERATURE: 0x09,
    EmcyCode.INTERNAL_SOFTWARE: 0x01,
    EmcyCode.POSITION_SENSOR: 0x01,
    EmcyCode.HEARTBEAT: 0x11,
    EmcyCode.REFERENCE_LIMIT: 0x21,
}


# -- the CiA 402 state machine --------------------------------------------------------------


class Cia402State(enum.Enum):
    """The CiA 402 power drive system states."""

    NOT_READY = "NOT_READY_TO_SWITCH_ON"
    SWITCH_ON_DISABLED = "SWITCH_ON_DISABLED"
    READY_TO_SWITCH_ON = "READY_TO_SWITCH_ON"
    SWITCHED_ON = "SWITCHED_ON"
    OPERATION_ENABLED = "OPERATION_ENABLED"
    QUICK_STOP_ACTIVE = "QUICK_STOP_ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT_REACTION_ACTIVE"
    FAULT = "FAULT"


#: CiA 402 statusword table: (mask, value) of bits 0-3, 5, 6 per state
STATUSWORD_PATTERNS: dict[Cia402State, tuple[int, int]] = {
    Cia402State.NOT_READY: (0x4F, 0x00),
    Cia402State.SWITCH_ON_DISABLED: (0x4F, 0x40),
    Cia402State.READY_TO_SWITCH_ON: (0x6F, 0x21),
    Cia402State.SWITCHED_ON: (0x6F, 0x23),
    Cia402State.OPERATION_ENABLED: (0x6F, 0x27),
    Cia402State.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    Cia402State.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    Cia402State.FAULT: (0x4F, 0x08),
}

SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # 0 = a quick stop is active
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11


def decode_statusword(statusword: int) -> Cia402State | None:
    """The state a statusword shows, by the CiA 402 table; None for a pattern the table
    does not define (a drive that sends one is broken, not in some state).

    Raises:
        ValueError: if ``statusword`` is not a 16-bit value.
    """
    if not 0 <= statusword <= 0xFFFF:
        raise ValueError(f"statusword {statusword!r} is not a 16-bit value")
    for state, (mask, value) in STATUSWORD_PATTERNS.items():
        if statusword & mask == value:
            return state
    return None


def statusword_for(state: Cia402State, *, extra: int = SW_REMOTE) -> int:
    """The statusword a drive in ``state`` sends: the table's bits, ``extra`` (remote,
    internal limit, ...) outside them, and bit 4 (voltage enabled) where power is on."""
    mask, value = STATUSWORD_PATTERNS[state]
    word = value | (extra & ~mask & 0xFFFF)
    if state in (Cia402State.READY_TO_SWITCH_ON, Cia402State.SWITCHED_ON,
                 Cia402State.OPERATION_ENABLED, Cia402State.QUICK_STOP_ACTIVE,
                 Cia402State.FAULT_REACTION_ACTIVE):
        word |= SW_VOLTAGE_ENABLED
    if mask & SW_QUICK_STOP == 0 and state != Cia402State.QUICK_STOP_ACTIVE:
        word |= SW_QUICK_STOP  # bit 5 is "don't care" there: report "no quick stop"
    return word


class Command(enum.IntEnum):
    """Controlwords of the CiA 402 device control commands (bits 0-3, 7)."""

    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    SHUTDOWN = 0x06
    SWITCH_ON = 0x07  # also "disable operation" from OPERATION_ENABLED
    ENABLE_OPERATION = 0x0F  # "switch on + enable operation"
    FAULT_RESET = 0x80  # acts on the rising edge of bit 7


CW_FAULT_RESET = 0x80


def command_of(controlword: int) -> Command:
    """The device control command a controlword carries, as the drive reads it
    (CiA 402 table; bit 7 aside, which acts on its edge):

    bit 1 (enable voltage) low → DISABLE_VOLTAGE, whatever the rest says; else bit 2
    (quick stop) low → QUICK_STOP; else bit 0 (switch on) low → SHUTDOWN; else bit 3
    (enable operation) low → SWITCH_ON; else ENABLE_OPERATION.
    """
    if not controlword & 0x02:
        return Command.DISABLE_VOLTAGE
    if not controlword & 0x04:
        return Command.QUICK_STOP
    if not controlword & 0x01:
        return Command.SHUTDOWN
    if not controlword & 0x08:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


def next_state(state: Cia402State, command: Command) -> Cia402State:
    """The state a drive in ``state`` goes to on ``command`` (the transitions a
    controlword takes; the fault reset edge and the drive's own transitions - fault,
    end of a quick stop - are the drive's). QUICK_STOP_ACTIVE leaves only on
    DISABLE_VOLTAGE here (options 1-3, which end in SWITCH_ON_DISABLED by themselves)."""
    s = Cia402State
    if state in (s.FAULT, s.FAULT_REACTION_ACTIVE, s.NOT_READY):
        return state
    if command == Command.DISABLE_VOLTAGE:
        return s.SWITCH_ON_DISABLED  # transitions 7, 9, 10, 12
    if state == s.QUICK_STOP_ACTIVE:
        return state
    if command == Command.QUICK_STOP:
        return s.QUICK_STOP_ACTIVE if state == s.OPERATION_ENABLED else s.SWITCH_ON_DISABLED
    if command == Command.SHUTDOWN:
        return s.READY_TO_SWITCH_ON  # transitions 2, 6, 8
    if state == s.SWITCH_ON_DISABLED:
        return state  # only shutdown leaves it
    if command == Command.SWITCH_ON:
        return s.SWITCHED_ON  # transitions 3, 5
    if command == Command.ENABLE_OPERATION:
        return s.OPERATION_ENABLED  # transition 4 (3 + 4 from READY_TO_SWITCH_ON)
    return state


def next_controlword(state: Cia402State | None) -> int:
    """The controlword that moves a drive in ``state`` one step towards
    OPERATION_ENABLED (the host's enable sequence).

    FAULT: the fault reset (bit 7 high: send a controlword without it first, so the
    drive sees the edge); FAULT_REACTION_ACTIVE and NOT_READY: nothing to do but wait
    (disable voltage); QUICK_STOP_ACTIVE: quick stop again (the braking goes on and ends
    in SWITCH_ON_DISABLED by itself, where enabling starts over; disable voltage would
    cut it short); an undefined statusword: disable voltage.
    """
    s = Cia402State
    if state == s.FAULT:
        return Command.FAULT_RESET
    if state == s.QUICK_STOP_ACTIVE:
        return Command.QUICK_STOP
    if state == s.SWITCH_ON_DISABLED:
        return Command.SHUTDOWN
    if state == s.READY_TO_SWITCH_ON:
        return Command.SWITCH_ON
    if state in (s.SWITCHED_ON, s.OPERATION_ENABLED):
        return Command.ENABLE_OPERATION
    return Command.DISABLE_VOLTAGE


# -- units ----------------------------------------------------------------------------------


def permille_to_force(permille: int, rated_torque_mNm: int) -> float:
    """Target/actual torque in per-mille of rated torque → force, N (linear motor: the
    rated torque is the rated force in mN)."""
    return permille * rated_torque_mNm * 1e-6


def force_to_permille(force_N: float, rated_torque_mNm: int) -> int:
    """Force, N → per-mille of rated torque, rounded (ties to even) and saturated to
    INTEGER16.

    Raises:
        ValueError: if ``force_N`` is not finite or the rated torque is not positive.
    """
    if rated_torque_mNm <= 0:
        raise ValueError(f"rated torque {rated_torque_mNm!r} mN·m must be > 0")
    if force_N != force_N or force_N in (float("inf"), float("-inf")):
        raise ValueError(f"force {force_N!r} N must be finite")
    value = round(force_N * 1e6 / rated_torque_mNm)
    return max(-32768, min(32767, value))

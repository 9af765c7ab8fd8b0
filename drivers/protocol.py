"""Constants of the rig protocol, mirrored from ``pendulum_rig.dbc``.

The DBC file is the source of truth; this module repeats the few numbers the hot path
needs (identifiers, DLCs, E2E data IDs, value tables, field ranges) so that encoding a
frame never touches cantools. ``tests/drivers/test_drivers_dbc.py`` checks every constant here
against the DBC, so the two cannot drift apart silently.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    from cantools.database.can import Database

#: Control period of the protocol in seconds (SYNC rate 1 kHz).
CONTROL_PERIOD_S = 0.001
#: Nominal bit rate in bit/s (classic CAN).
BITRATE = 1_000_000

# Frame identifiers (11-bit). Lowest identifier wins arbitration, so the e-stops come first.
ESTOP_HOST_ID = 0x010
ESTOP_BUTTON_ID = 0x011
ESTOP_DRIVE_ID = 0x012
SYNC_ID = 0x080
ENCODER_ID = 0x190
CURRENT_CMD_ID = 0x210
DRIVE_STATUS_ID = 0x290
DRIVE_SESSION_ID = 0x291

# Payload lengths in bytes.
SYNC_DLC = 1
ENCODER_DLC = 8
CURRENT_CMD_DLC = 8
DRIVE_STATUS_DLC = 5
DRIVE_SESSION_DLC = 6
#: ESTOP_BUTTON and ESTOP_DRIVE; ESTOP_HOST carries an authentication tag besides
ESTOP_DLC = 3
ESTOP_HOST_DLC = 7

# E2E data IDs (16 bit, never transmitted, folded into the CRC). The 0xA000 prefix is
# this system's: a frame from another system that reuses one of our identifiers fails
# the CRC instead of being taken for ours.
ENCODER_DATA_ID = 0xA190
CURRENT_CMD_DATA_ID = 0xA210
DRIVE_STATUS_DATA_ID = 0xA290
DRIVE_SESSION_DATA_ID = 0xA291
ESTOP_HOST_DATA_ID = 0xA010
ESTOP_BUTTON_DATA_ID = 0xA011
ESTOP_DRIVE_DATA_ID = 0xA012

# Field ranges (raw integers on the wire).
ALIVE_COUNTER_MODULO = 16
SYNC_CYCLE_MODULO = 256
ANGLE_COUNTS_MIN = -(1 << 15)
ANGLE_COUNTS_MAX = (1 << 15) - 1
CART_COUNTS_MIN = -(1 << 23)
CART_COUNTS_MAX = (1 << 23) - 1
CURRENT_MA_MIN = -(1 << 15)
CURRENT_MA_MAX = (1 << 15) - 1
#: Authentication (optional, see the DBC's bus comment): the tag's length in bytes and
#: where it starts in the frames that carry one (CURRENT_CMD, ESTOP_HOST).
AUTH_TAG_BYTES = 4
CURRENT_CMD_TAG_OFFSET = 4
ESTOP_HOST_TAG_OFFSET = 3
#: Largest encoder resolution the 16-bit ANGLE field can carry after the sensor node's
#: modulo reduction.
ANGLE_COUNTS_PER_REV_MAX = 1 << 16


class DriveState(IntEnum):
    """CiA 402 device state, the ``DRIVE_STATUS.STATE`` value table."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class DriveFault(IntFlag):
    """Latched drive faults, byte 2 of ``DRIVE_STATUS`` (bit n = signal at start bit 16+n)."""

    WATCHDOG = 1 << 0
    ESTOP = 1 << 1
    OVERCURRENT = 1 << 2
    E2E = 1 << 3
    INTERNAL = 1 << 4
    UNDERVOLTAGE = 1 << 5
    OVERTEMPERATURE = 1 << 6
    END_STOP = 1 << 7


class EncoderStatus(IntFlag):
    """Sensor status bits, high nibble of byte 1 of ``ENCODER`` (bit n = start bit 12+n)."""

    ANGLE_ERROR = 1 << 0
    CART_ERROR = 1 << 1
    CART_NOT_REFERENCED = 1 << 2
    STALE_SAMPLE = 1 << 3


def encoder_status_names(bits: int) -> str:
    """The :class:`EncoderStatus` bits set in ``bits`` by name (``ANGLE_ERROR|STALE_SAMPLE``),
    unknown ones in hex; for messages that say what a sensor reported."""
    names = [f.name for f in EncoderStatus if bits & f and f.name]
    rest = bits & ~sum(int(f) for f in EncoderStatus)
    if rest:
        names.append(f"{rest:#x}")
    return "|".join(str(n) for n in names)


class EstopSource(IntEnum):
    """``ESTOP_*.SOURCE`` value table."""

    UNKNOWN = 0
    HOST = 1
    BUTTON = 2
    DRIVE = 3


class EstopReason(IntEnum):
    """``ESTOP_*.REASON`` value table. Receivers act on any value, known or not."""

    OTHER = 0
    OPERATOR = 1
    THETA_LIMIT = 2
    CART_LIMIT = 3
    CART_SPEED = 4
    STALE_ENCODER = 5
    E2E_ERRORS = 6
    OVERRUN = 7
    NON_FINITE_OUTPUT = 8
    DRIVE_FAULT = 9
    BUTTON = 10
    WATCHDOG = 11
    CURRENT_LIMIT = 12
    #: a CURRENT_CMD or ESTOP_HOST frame the host did not send (it never hears its own)
    FOREIGN_SENDER = 13
    #: the drive's measured current does not follow the commanded one
    ACTUATOR_TRACKING = 14
    #: encoder samples that move faster than the plant can
    IMPLAUSIBLE_SENSOR = 15
    #: the measured motion disagrees with what the applied force must cause
    MODEL_MISMATCH = 16
    #: the cart could no longer brake to rest inside its soft limit
    STOPPING_DISTANCE = 17
    #: the drive saw one alive counter with two payloads: a second sender
    SECOND_SENDER = 18
    #: a command's authentication tag did not verify
    AUTHENTICATION = 19


class MessageSpec(NamedTuple):
    """One message of the DBC as the hot path sees it.

    ``data_id`` is None for a frame without E2E protection (SYNC); ``cycle_time_s`` is
    None for an event frame.
    """

    name: str
    frame_id: int
    dlc: int
    sender: str
    data_id: int | None
    cycle_time_s: float | None


MESSAGES: tuple[MessageSpec, ...] = (
    MessageSpec("ESTOP_HOST", ESTOP_HOST_ID, ESTOP_HOST_DLC, "HOST", ESTOP_HOST_DATA_ID, None),
    MessageSpec(
        "ESTOP_BUTTON", ESTOP_BUTTON_ID, ESTOP_DLC, "ESTOP_BUTTON", ESTOP_BUTTON_DATA_ID, None
    ),
    MessageSpec("ESTOP_DRIVE", ESTOP_DRIVE_ID, ESTOP_DLC, "DRIVE", ESTOP_DRIVE_DATA_ID, None),
    MessageSpec("SYNC", SYNC_ID, SYNC_DLC, "HOST", None, 0.001),
    MessageSpec("ENCODER", ENCODER_ID, ENCODER_DLC, "SENSOR", ENCODER_DATA_ID, 0.001),
    MessageSpec("CURRENT_CMD", CURRENT_CMD_ID, CURRENT_CMD_DLC, "HOST", CURRENT_CMD_DATA_ID, 0.001),
    MessageSpec(
        "DRIVE_STATUS", DRIVE_STATUS_ID, DRIVE_STATUS_DLC, "DRIVE", DRIVE_STATUS_DATA_ID, 0.010
    ),
    MessageSpec(
        "DRIVE_SESSION", DRIVE_SESSION_ID, DRIVE_SESSION_DLC, "DRIVE", DRIVE_SESSION_DATA_ID, None
    ),
)

#: Message spec by frame identifier.
MESSAGES_BY_ID: dict[int, MessageSpec] = {m.frame_id: m for m in MESSAGES}
#: Message spec by DBC message name.
MESSAGES_BY_NAME: dict[str, MessageSpec] = {m.name: m for m in MESSAGES}

#: The e-stop identifiers and the source each one stands for.
ESTOP_SOURCE_BY_ID: dict[int, EstopSource] = {
    ESTOP_HOST_ID: EstopSource.HOST,
    ESTOP_BUTTON_ID: EstopSource.BUTTON,
    ESTOP_DRIVE_ID: EstopSource.DRIVE,
}


def dbc_path() -> Path:
    """Return the path of the installed ``pendulum_rig.dbc``.

    Returns:
        The file system path, for cantools, SavvyCAN or attaching to a log.
    """
    return Path(str(resources.files("drivers").joinpath("pendulum_rig.dbc")))


def load_dbc() -> Database:
    """Load ``pendulum_rig.dbc`` with cantools (strict), for tools, logs and tests.

    cantools is imported here, not at module level, so the hot path never pays for it.

    Returns:
        The cantools CAN database.
    """
    import cantools

    database = cantools.database.load_file(str(dbc_path()), strict=True)
    assert isinstance(database, cantools.database.can.Database)
    return database

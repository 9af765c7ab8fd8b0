"""How each trip stops the rig: STO (current off at once) or SS1 (the drive brakes).

DESIGN.md, "Safety": a trip's reaction is one of

* **STO**, safe torque off: the host sends ESTOP_HOST and the disabled, zero-current
  command at once; the drive cuts the current and latches FAULT_ESTOP. The cart coasts.
  For drive faults, the e-stop button, and anything where the actuator itself is
  suspect: braking would need the very drive that cannot be trusted.
* **SS1**, safe stop 1: the host commands a quick stop (CURRENT_CMD with QUICK_STOP=1,
  every period); the drive brakes the cart to rest from its own motor encoder with a
  bounded current ramp, then disables itself (CiA 402 quick stop, option code 2). Once
  the drive reports that it left QUICK_STOP_ACTIVE, or after ``ss1_timeout``, the host
  sends ESTOP_HOST as for STO. For trips while the cart may move fast and the drive is
  sound: motion limits, sensor and link trips, overruns, the operator. It keeps the cart
  inside the track where STO lets it run into the end stop.

The table is a config table (``[supervisor.reactions]`` of a run profile, e.g.
``CART_LIMIT = "STO"``), over the defaults below. The defaults are keyed by the trip's
ESTOP reason (:class:`drivers.protocol.EstopReason`), so a :class:`hil.monitors.Trip`
added later whose reason is listed here gets its reaction without a new row, and one
whose reason is not gets :data:`FALLBACK`, STO: a stop nobody has thought about yet is
the one that is well understood. ``tests/hil/test_reactions.py`` checks that every
Trip has a reaction.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import Enum

from drivers.protocol import EstopReason
from hil.monitors import Trip


class Reaction(Enum):
    """What a trip does to the drive (see the module docstring)."""

    STO = "STO"
    SS1 = "SS1"


#: The reaction of a trip whose ESTOP reason has no row in :data:`DEFAULTS`.
FALLBACK = Reaction.STO

_R = EstopReason
#: The default reaction by ESTOP reason (what each trip maps onto).
DEFAULTS: Mapping[EstopReason, Reaction] = {
    _R.OTHER: Reaction.STO,  # unknown: the well-understood stop
    _R.OPERATOR: Reaction.SS1,  # the operator's stop key, a signal
    _R.THETA_LIMIT: Reaction.SS1,  # motion limits: the cart moves, the drive is sound
    _R.CART_LIMIT: Reaction.SS1,
    _R.CART_SPEED: Reaction.SS1,
    _R.STOPPING_DISTANCE: Reaction.SS1,
    _R.STALE_ENCODER: Reaction.SS1,  # the host's sensors: the drive brakes on its own
    _R.IMPLAUSIBLE_SENSOR: Reaction.SS1,
    _R.MODEL_MISMATCH: Reaction.SS1,
    _R.E2E_ERRORS: Reaction.SS1,  # the link: the quick stop needs no current to arrive
    _R.OVERRUN: Reaction.SS1,  # the host's timing
    _R.NON_FINITE_OUTPUT: Reaction.SS1,  # the controller, not the actuator
    _R.FOREIGN_SENDER: Reaction.SS1,  # a braking drive ignores every commanded current
    _R.DRIVE_FAULT: Reaction.STO,  # the drive itself is suspect
    _R.BUTTON: Reaction.STO,  # the e-stop button (Trip.ESTOP_FRAME): always STO
    _R.WATCHDOG: Reaction.STO,  # the drive's own trips
    _R.CURRENT_LIMIT: Reaction.STO,
    _R.ACTUATOR_TRACKING: Reaction.STO,  # the current does not follow: actuator suspect
    _R.SECOND_SENDER: Reaction.STO,
    _R.AUTHENTICATION: Reaction.STO,
}

#: Trips whose reaction cannot be configured to SS1: braking needs the drive they
#: distrust, or the operator pressed the button that must cut the power.
STO_ONLY = frozenset({Trip.DRIVE_FAULT, Trip.ESTOP_FRAME})


def default_reaction(trip: Trip) -> Reaction:
    """The documented default of ``trip``: its ESTOP reason's row, else :data:`FALLBACK`."""
    try:
        reason = EstopReason(trip.value)
    except ValueError:
        return FALLBACK
    return DEFAULTS.get(reason, FALLBACK)


def check_reactions(table: Mapping[str, str]) -> None:
    """Validate a ``[supervisor.reactions]`` table (trip name → ``"STO"`` or ``"SS1"``).

    Raises:
        ValueError: naming the key or value and listing what is allowed (the trips, the
            reactions, or why a trip must stay STO).
    """
    trips = [t.name for t in Trip]
    reactions = [r.value for r in Reaction]
    for name, value in table.items():
        if name not in trips:
            raise ValueError(f"supervisor.reactions.{name} = {value!r}: unknown trip"
                             f" {name!r}; the trips are {', '.join(trips)}")
        if value not in reactions:
            raise ValueError(f"supervisor.reactions.{name} = {value!r}: choose one of"
                             f" {', '.join(reactions)}")
        if value == Reaction.SS1.value and Trip[name] in STO_ONLY:
            raise ValueError(f"supervisor.reactions.{name} = {value!r}: {name} is always STO"
                             " (a drive fault cannot be trusted to brake; the e-stop button"
                             " cuts the current)")


def reaction_table(table: Mapping[str, str]) -> dict[Trip, Reaction]:
    """Every :class:`Trip`'s reaction: the defaults, with ``table``'s rows over them.

    Raises:
        ValueError: if ``table`` is not valid (see :func:`check_reactions`).
    """
    check_reactions(table)
    out = {t: default_reaction(t) for t in Trip}
    for name, value in table.items():
        out[Trip[name]] = Reaction(value)
    return out

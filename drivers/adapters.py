"""Pick a drive adapter by its configuration name (``[drive] protocol``), never by ``if``
chains in the loop. Adding a protocol is one module (a :class:`~drivers.drive.DriveAdapter`
subclass) and one line in :data:`DRIVE_ADAPTERS`."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import can

from drivers.drive import DriveAdapter
from drivers.rig_drive import RigDriveAdapter

#: Drive protocol name (as written in a config file) → adapter class.
DRIVE_ADAPTERS: Mapping[str, type[DriveAdapter]] = {
    "rig": RigDriveAdapter,
}


def drive_protocol(name: str) -> type[DriveAdapter]:
    """The adapter class of the protocol called ``name``.

    Raises:
        ValueError: if ``name`` is unknown (the message lists the known names).
    """
    cls = DRIVE_ADAPTERS.get(name)
    if cls is None:
        raise ValueError(
            f"unknown drive protocol {name!r}; expected one of {sorted(DRIVE_ADAPTERS)}"
        )
    return cls


def create_drive(name: str, bus: can.BusABC, **options: Any) -> DriveAdapter:
    """Create the drive adapter configured as ``name``.

    Args:
        name: a key of :data:`DRIVE_ADAPTERS`, e.g. ``"rig"``.
        bus: the bus the drive is on.
        **options: keyword arguments of that adapter's constructor.

    Returns:
        The adapter, UNCONFIGURED (its lifecycle starts with ``configure()``).

    Raises:
        ValueError: if ``name`` is unknown (the message lists the known names), or the
            adapter refuses an option value.
        TypeError: if an option is not a parameter of that adapter.
    """
    # every protocol's adapter takes the bus first (the base class does not know one)
    factory: Callable[..., DriveAdapter] = drive_protocol(name)
    return factory(bus, **options)

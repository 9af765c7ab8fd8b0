"""Pick a drive adapter by its configuration name, never by ``if`` chains in the loop."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import can

from drivers.drive import DriveAdapter
from drivers.rig_drive import RigDriveAdapter

#: Drive protocol name (as written in a config file) → adapter class.
DRIVE_ADAPTERS: Mapping[str, Callable[..., DriveAdapter]] = {
    "rig": RigDriveAdapter,
}


def create_drive(name: str, bus: can.BusABC, **options: Any) -> DriveAdapter:
    """Create the drive adapter configured as ``name``.

    Args:
        name: a key of :data:`DRIVE_ADAPTERS`, e.g. ``"rig"``.
        bus: the bus the drive is on.
        **options: keyword arguments of that adapter's constructor.

    Returns:
        The adapter.

    Raises:
        ValueError: if ``name`` is unknown (the message lists the known names), or the
            adapter refuses an option value.
        TypeError: if an option is not a parameter of that adapter.
    """
    factory = DRIVE_ADAPTERS.get(name)
    if factory is None:
        raise ValueError(
            f"unknown drive protocol {name!r}; expected one of {sorted(DRIVE_ADAPTERS)}"
        )
    return factory(bus, **options)

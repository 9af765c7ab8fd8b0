"""Rig profiles: bundled TOML descriptions of a virtual rig, loaded into frozen dataclasses.

``load_profile("paper")`` is the paper's idealised plant, ``load_profile("rig")`` a
representative real rig; ``load_profile("path/to/file.toml")`` loads your own.
"""

from virtual_rig.profiles.loader import (
    ProfileError,
    bundled_profiles,
    load_profile,
    profile_from_mapping,
)
from virtual_rig.profiles.schema import (
    ActuatorParams,
    AuthParams,
    CanopenParams,
    FrictionParams,
    IntegratorParams,
    MechanicsParams,
    NodeParams,
    RigProfile,
    SensorParams,
    TrackParams,
)

__all__ = [
    "ActuatorParams",
    "AuthParams",
    "CanopenParams",
    "FrictionParams",
    "IntegratorParams",
    "MechanicsParams",
    "NodeParams",
    "ProfileError",
    "RigProfile",
    "SensorParams",
    "TrackParams",
    "bundled_profiles",
    "load_profile",
    "profile_from_mapping",
]

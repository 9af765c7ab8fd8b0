"""The rig's bus nodes: encoder, drive, e-stop button, babbling node (fault injection)."""

from virtual_rig.nodes.babbler import DEFAULT_BABBLE_ID, BabblingNode
from virtual_rig.nodes.base import TIME_EPS, Node, NodeLink, PlantPort
from virtual_rig.nodes.drive import DriveNode
from virtual_rig.nodes.encoder import (
    EncoderNode,
    angle_calibration,
    cart_calibration,
    profile_calibration,
)
from virtual_rig.nodes.estop import EstopButtonNode

__all__ = [
    "DEFAULT_BABBLE_ID",
    "TIME_EPS",
    "BabblingNode",
    "DriveNode",
    "EncoderNode",
    "EstopButtonNode",
    "Node",
    "NodeLink",
    "PlantPort",
    "angle_calibration",
    "cart_calibration",
    "profile_calibration",
]

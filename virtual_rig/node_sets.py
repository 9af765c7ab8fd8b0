"""The rig's protocols by name: which encoder and drive nodes stand on the bus around
the plant (``VirtualRig(protocol=...)``).

``rig`` is this project's own protocol (``drivers/pendulum_rig.dbc``: ENCODER,
CURRENT_CMD, DRIVE_STATUS, ...); ``cia402`` is CANopen: a CiA 402 drive
(``nodes/cia402_drive.py``) and a CiA 406 encoder (``nodes/cia406_encoder.py``) with the
dictionaries of ``eds/``. Both drive the same plant port, so one plant, one current loop
and one quick stop serve either protocol. The e-stop button and the babbling node stand
on the bus either way (the CiA 402 drive does not listen to ESTOP_BUTTON).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from virtual_rig.nodes.base import PlantPort
from virtual_rig.nodes.cia402_drive import Cia402DriveNode
from virtual_rig.nodes.cia406_encoder import Cia406EncoderNode
from virtual_rig.nodes.drive import DriveNode
from virtual_rig.nodes.encoder import EncoderNode, Sampler
from virtual_rig.nodes.session import DriveSession
from virtual_rig.profiles.schema import RigProfile


class NodeSet(NamedTuple):
    """The two nodes a protocol puts on the bus."""

    encoder: EncoderNode | Cia406EncoderNode
    drive: DriveNode | Cia402DriveNode


class NodeContext(NamedTuple):
    """What a protocol's nodes are built from.

    Attributes:
        profile: the rig profile.
        plant: the drive's plant port (the rig's link).
        pose: the plant's true (θ, x_c) now.
        period: control period, s.
        seed: the sensor noise's seed.
        session: the rig protocol drive's authentication, or None.
    """

    profile: RigProfile
    plant: PlantPort
    pose: Sampler
    period: float
    seed: int
    session: DriveSession | None


def rig_protocol_nodes(ctx: NodeContext) -> NodeSet:
    """ENCODER on SYNC; the DBC's drive (CURRENT_CMD, DRIVE_STATUS, ESTOP_*)."""
    p = ctx.profile
    return NodeSet(
        EncoderNode(p.sensors, ctx.pose, seed=ctx.seed),
        DriveNode(p.nodes, ctx.plant, i_peak=p.actuator.i_peak, period=ctx.period,
                  session=ctx.session),
    )


def cia402_nodes(ctx: NodeContext) -> NodeSet:
    """The CiA 406 encoder and the CiA 402 drive, at the profile's ``[canopen]`` IDs.

    Raises:
        ValueError: if the profile has no ``[canopen] rated_torque_mNm``, or
            authentication is asked for (it is the rig protocol's).
    """
    p = ctx.profile
    if ctx.session is not None:
        raise ValueError(f"{p.source}: [auth] is the rig protocol's (CURRENT_CMD tags);"
                         " the cia402 rig has no authenticated commands: disable [auth]")
    if not p.canopen.rated_torque_mNm:
        raise ValueError(f"{p.source}: the cia402 rig needs [canopen] rated_torque_mNm ="
                         " the motor's rated force in mN (0x6076), e.g. K_f · i_cont")
    return NodeSet(
        Cia406EncoderNode(p.sensors, ctx.pose, seed=ctx.seed,
                          node_id=p.canopen.encoder_node_id),
        Cia402DriveNode(p.nodes, ctx.plant, i_peak=p.actuator.i_peak, K_f=p.actuator.K_f,
                        rated_torque_mNm=p.canopen.rated_torque_mNm, period=ctx.period,
                        node_id=p.canopen.drive_node_id),
    )


#: the protocols by name (``VirtualRig(protocol=...)``)
RIG_PROTOCOLS: dict[str, Callable[[NodeContext], NodeSet]] = {
    "rig": rig_protocol_nodes,
    "cia402": cia402_nodes,
}


def build_nodes(protocol: str, ctx: NodeContext) -> NodeSet:
    """The nodes of ``protocol``.

    Raises:
        ValueError: for an unknown protocol name (the message lists the known ones).
    """
    builder = RIG_PROTOCOLS.get(protocol)
    if builder is None:
        raise ValueError(f"unknown rig protocol {protocol!r}; known: "
                         f"{', '.join(sorted(RIG_PROTOCOLS))}")
    return builder(ctx)

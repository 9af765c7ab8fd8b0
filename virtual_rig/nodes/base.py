"""The contract of a rig node, and the two narrow links through which it reaches the rig.

A node is a small object with its own state that reacts to frames and, if it has timed
work, to the passing of time. It never reads a clock, never touches the bus and never
integrates physics: the rig (``virtual_rig.rig.VirtualRig``) hands it each frame with
the rig time ``t`` at which the frame arrived, calls :meth:`Node.poll` when the node's
:meth:`Node.next_due` time has come (in lockstep: at every period boundary), and gives
it a :class:`NodeLink` to transmit through. Frames a node sends pass the rig's fault
stage on their way to the bus, so a node's code holds no fault logic.

Times are rig time in s: plant time since the rig's start (lockstep: ``k·period`` at
SYNC k; real time: monotonic wall time since :meth:`VirtualRig.start`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import can

from drivers.protocol import DriveFault

#: Tolerance of time comparisons, s. Lockstep times are sums of float periods, so a
#: timer due at 0.01 s must fire at SYNC 10 whose time may be 0.01 - 1 ulp.
TIME_EPS = 1e-9


class NodeLink(Protocol):
    """What a node may ask of the rig around it."""

    @property
    def now(self) -> float:
        """Rig time, s."""
        ...

    @property
    def period(self) -> float:
        """Control period, s (the SYNC period)."""
        ...

    def send(self, msg: can.Message, at: float | None = None) -> None:
        """Transmit ``msg`` (through the fault stage) at rig time ``at``.

        ``at`` None or in the past sends now. In lockstep every send is immediate (no
        wall time passes inside a period); in real time a later ``at`` is kept and sent
        when due (the encoder's reply latency).
        """
        ...

    def post(self, action: Callable[[], None]) -> None:
        """Run ``action`` on the rig's thread: at once in lockstep or when no rig thread
        runs, else at the thread's next wake-up (at most a couple of ms away)."""
        ...


class PlantPort(Protocol):
    """The drive's side of the plant: the only node that acts on the physics."""

    def apply_current(self, current_A: float, *, from_frame: bool) -> None:
        """Set the motor current command, A.

        Args:
            current_A: the current the drive's power stage now demands.
            from_frame: True if a received frame caused it: in lockstep it then takes
                effect at t_k + command_delay (the modelled I/O delay); False for the
                drive's own decisions (watchdog, faults), which act at once.
        """
        ...

    def measured_current(self) -> float:
        """Instantaneous motor current, A (what the drive's current sensor reads)."""
        ...

    def in_contact(self) -> bool:
        """True if the cart is at (or hit during the last advance) an end stop."""
        ...

    def motor_position(self) -> float:
        """The drive's own motor encoder: the cart position now, m, quantised to whole
        counts of that encoder (``[nodes] motor_counts_per_m``), as a real drive reads
        its motor; the drive estimates the speed from it (never the plant's true one)."""
        ...


class Node:
    """One participant of the rig on the bus.

    Subclasses set :attr:`name` and :attr:`listens` and override what they need of
    :meth:`on_frame`, :meth:`poll` and :meth:`next_due`.

    Attributes:
        name: short name, for logs and the rig's ``nodes`` mapping.
        listens: DBC message names this node's acceptance filter passes; the rig
            dispatches only those identifiers to :meth:`on_frame`.
        listen_ids: more identifiers it passes, by number (a CANopen node's COB-IDs,
            which the DBC does not name).
    """

    name: str = "node"
    listens: tuple[str, ...] = ()
    listen_ids: tuple[int, ...] = ()

    def __init__(self) -> None:
        self._link: NodeLink | None = None

    def attach(self, link: NodeLink) -> None:
        """Connect the node to its rig (called once by the rig)."""
        self._link = link

    @property
    def link(self) -> NodeLink:
        """The rig link.

        Raises:
            RuntimeError: if the node is not attached to a rig yet.
        """
        if self._link is None:
            raise RuntimeError(f"{self.name} node is not attached to a rig")
        return self._link

    def begin(self, t: float) -> None:
        """The rig starts at rig time ``t`` (s): power-on (e.g. a CANopen boot-up)."""

    def on_frame(self, msg: can.Message, t: float) -> None:
        """React to one received frame of an identifier in :attr:`listens`.

        Args:
            msg: the frame (classic base data frame; other kinds never reach a node).
            t: rig time of its arrival, s.
        """

    def poll(self, t: float) -> None:
        """Do the timed work due at or before rig time ``t`` (s)."""

    def next_due(self) -> float:
        """Rig time of the next timed work, s; ``inf`` if none is scheduled."""
        return math.inf


class ForcedFaults(Node):
    """Fault injection shared by the drives (the rig protocol's and the CiA 402 one): a
    forced cause is present from the rig's next step until it is cleared; the fault it
    trips stays latched until the drive's own fault reset. A drive keeps the present
    causes in ``_forced`` (bits of :class:`drivers.protocol.DriveFault`) and trips in its
    own way in :meth:`_force`."""

    _forced: int

    def force_fault(self, fault: DriveFault) -> None:
        """Make ``fault``'s cause present (and trip on it) until :meth:`clear_forced`."""
        self.link.post(lambda: self._force(fault))

    def clear_forced(self, fault: DriveFault) -> None:
        """Remove a forced cause; the latched fault stays until a fault reset."""
        self.link.post(lambda: self._unforce(fault))

    def _force(self, fault: DriveFault) -> None:
        raise NotImplementedError

    def _unforce(self, fault: DriveFault) -> None:
        self._forced &= ~int(fault)

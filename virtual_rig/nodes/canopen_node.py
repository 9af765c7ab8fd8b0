"""A CANopen slave as a rig node: a ``canopen`` ``LocalNode`` served from the rig's
service step, never from a thread.

Why not ``canopen`` as it comes: ``Network.connect()`` starts a python-can ``Notifier``
thread that calls the node's callbacks whenever a frame arrives, and the ``LocalNode``'s
NMT slave produces its heartbeat with ``bus.send_periodic`` (another thread, on wall
time) as soon as 0x1017 is written or the node enters PRE-OPERATIONAL. Either would break
the rig's rule that in lockstep every frame is handled inline, in the order the rig reads
it, with rig time standing still between SYNCs. So here:

* **In**: the rig dispatches each frame of an identifier in :attr:`CanopenNode.listen_ids`
  to :meth:`CanopenNode.on_frame`, which filters it by the NMT state and feeds it to
  ``network.notify(can_id, data, t)`` - the documented entry for "a custom interface" -
  so ``canopen``'s SDO server and PDO maps run synchronously inside the rig's
  ``service()``. No ``Notifier``, no bus on the ``Network``.
* **Out**: :class:`RigNetwork` overrides ``send_message`` to hand each frame to the
  rig's link, through the fault stage like every node's frame; its ``send_periodic``
  refuses (nothing periodic may run off the rig's clock).
* **NMT** is this module's (``canopen``'s ``NmtSlave`` neither sends the boot-up on a
  reset command nor leaves INITIALISING by itself): boot-up and PRE-OPERATIONAL at the
  rig's start (:meth:`begin`) and on reset node / reset communication, OPERATIONAL on
  start, STOPPED on stop. PDOs only in OPERATIONAL, SDO in PRE-OPERATIONAL and
  OPERATIONAL, only NMT in STOPPED. The ``NmtSlave``'s 0x1017 write hook (which would
  start a heartbeat thread) is removed.
* **Heartbeat** producer (0x1017, ms) on the rig clock: :meth:`poll` sends it when due;
  :meth:`next_due` says when. In lockstep rig time moves only with SYNC, so it goes out
  at the first SYNC at or after its time.
* **PDO mapping** is read from the node's own dictionary on every entry to OPERATIONAL,
  so a host that remaps by SDO in PRE-OPERATIONAL (or a DCF) is honoured; COB-IDs must
  stay in the predefined connection set (the rig's dispatch table is fixed when the
  node is added).

**Why EDS files** (``virtual_rig/eds/``) rather than a dictionary built in code: an EDS
is what a real drive ships and what a user's tools read (and a commissioned DCF
replaces it, ``eds=``), so the host adapter can be pointed at the virtual drive's file
exactly as at a vendor's, and what the rig serves is readable without reading Python.
The risk of an EDS - a typo that no one sees - is closed by
``tests/virtual_rig/test_cia402_eds.py``, which checks each file object by object
against ``drivers/cia402_map.py``. Values a profile decides (the rated torque, the
encoder's resolution) are commissioned into the loaded dictionary
(:meth:`CanopenNode.commission`), as a DCF's ``ParameterValue`` would be.

Times are rig time, s (see ``base.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.pdo.base import PdoBase, PdoMap, PdoMaps

from drivers.cia402_map import (
    HEARTBEAT_BASE,
    NMT_COB_ID,
    RPDO_BASE,
    SDO_RX_BASE,
    SYNC_COB_ID,
    NmtCommand,
    NmtState,
)
from virtual_rig.nodes.base import TIME_EPS, Node

SendFn = Callable[[can.Message], None]


def bundled_eds(name: str) -> Path:
    """The path of an EDS file shipped in ``virtual_rig/eds/`` (``pendulum-drive.eds``,
    ``pendulum-encoder.eds``)."""
    return Path(str(resources.files("virtual_rig") / "eds" / name))


def pdo_maps(pdo: PdoBase) -> PdoMaps:
    """A node's RPDO or TPDO maps (always there on a ``LocalNode``)."""
    maps = pdo.map
    assert maps is not None
    return maps


def transmit_sync(pdo_map: PdoMap | None, values: Callable[[int, int], int | None]) -> bool:
    """Fill a synchronous TPDO from ``values(index, subindex)`` and send it; False if it
    is missing, disabled or not synchronous (type above 240)."""
    if pdo_map is None or not pdo_map.enabled or (pdo_map.trans_type or 0) > 240:
        return False
    for var in pdo_map.map:
        value = values(var.index, var.subindex)
        if value is not None:
            var.raw = value
    pdo_map.transmit()
    return True


class RigNetwork(canopen.Network):
    """A ``canopen.Network`` without bus or notifier: frames leave through ``send``
    (the rig's link) and arrive through :meth:`notify`, called by the node."""

    def __init__(self, send: SendFn) -> None:
        super().__init__(bus=None)
        self._send = send

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Send one frame now, through the rig (and its fault stage)."""
        self._send(can.Message(arbitration_id=can_id, data=bytes(data),
                               is_extended_id=can_id > 0x7FF, is_remote_frame=remote))

    def send_periodic(self, can_id: int, data: bytes, period: float,
                      remote: bool = False) -> canopen.network.PeriodicMessageTask:
        """Refused: periodic work runs on the rig's clock (:meth:`CanopenNode.poll`)."""
        raise RuntimeError(
            f"a periodic frame 0x{can_id:03X} every {period} s was asked of a rig node's"
            " network: the rig's nodes send periodic frames from poll(), on the rig clock")


@dataclass(slots=True)
class CanopenHealth:
    """Receive counts of one CANopen node.

    Attributes:
        nmt, sdo, pdo, sync, heartbeat: frames handled of each kind.
        dropped_by_state: frames the NMT state does not allow (SDO while STOPPED, PDO
            and SYNC outside OPERATIONAL).
        bad_length: frames of a wrong length (NMT not 2 bytes, an RPDO shorter than its
            mapping, a heartbeat not 1 byte).
    """

    nmt: int = 0
    sdo: int = 0
    pdo: int = 0
    sync: int = 0
    heartbeat: int = 0
    dropped_by_state: int = 0
    bad_length: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counts by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class CanopenNode(Node):
    """A CANopen slave on the rig (module docstring): NMT, SDO, heartbeat, PDO maps.

    Subclasses implement :meth:`on_sync` (the synchronous PDOs), and may override
    :meth:`on_nmt_change` and :meth:`on_consumed_heartbeat`.

    Args:
        node_id: the CANopen node ID (1..127).
        eds: the EDS (or DCF) file of its object dictionary.
        heartbeat_of: node IDs whose heartbeat this node consumes (the rig delivers
            their 0x700 + ID frames).

    Attributes:
        node: the ``canopen.LocalNode`` (its ``sdo``, ``tpdo``, ``rpdo``, ``emcy``).
        network: its :class:`RigNetwork`.
        nmt_state: the NMT state.
        health: receive counts.
        listen_ids: the identifiers the rig dispatches to this node.
    """

    def __init__(self, node_id: int, eds: str | Path, *,
                 heartbeat_of: tuple[int, ...] = ()) -> None:
        super().__init__()
        try:
            od = canopen.import_od(str(eds), node_id)
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"cannot load the object dictionary {eds}: {exc}") from None
        self.node_id = node_id
        self.node = canopen.LocalNode(node_id, od)
        self.network = RigNetwork(self._out)
        self.network.add_node(self.node)
        # our NMT slave instead of canopen's (module docstring)
        self.network.unsubscribe(NMT_COB_ID, self.node.nmt.on_command)
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        self.nmt_state = NmtState.BOOT_UP
        self.health = CanopenHealth()
        self._heartbeat_ids = {HEARTBEAT_BASE + i for i in heartbeat_of}
        self._sdo_rx = SDO_RX_BASE + node_id
        self._rpdo_ids = {base + node_id for base in RPDO_BASE}
        self.listen_ids = (NMT_COB_ID, SYNC_COB_ID, self._sdo_rx, *sorted(self._rpdo_ids),
                           *sorted(self._heartbeat_ids))
        self._heartbeat_due = math.inf
        self._subscribed: list[tuple[int, PdoMap]] = []

    # -- the dictionary --------------------------------------------------------------------

    def value(self, index: int, subindex: int = 0) -> int:
        """The present value of an object in this node's dictionary (as SDO reads it:
        the live value, the stored one, the DCF's, the EDS default)."""
        raw = self._od_variable(index, subindex).decode_raw(self.node.get_data(index, subindex))
        assert isinstance(raw, int), f"0x{index:04X}:{subindex} is not a number"
        return raw

    def commission(self, index: int, subindex: int, value: int) -> None:
        """Set an object's value as a DCF's ``ParameterValue`` would: it replaces the EDS
        default and survives NMT resets (which restore the dictionary to these)."""
        self._od_variable(index, subindex).value = value

    def _od_variable(self, index: int, subindex: int) -> ODVariable:
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, ODVariable):
            obj = obj[subindex]
        return obj

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        """A write to the dictionary (SDO or local): 0x1017 reschedules the heartbeat."""
        if index == 0x1017:
            period_ms = int.from_bytes(data[:2], "little")
            self._heartbeat_due = self.link.now + period_ms * 1e-3 if period_ms else math.inf

    # -- frames ----------------------------------------------------------------------------

    def begin(self, t: float) -> None:
        """Power-on at rig time ``t``: boot-up, PRE-OPERATIONAL."""
        self._boot(t)

    def on_frame(self, msg: can.Message, t: float) -> None:
        """Filter a frame by the NMT state and hand it to ``canopen`` (or to NMT, SYNC,
        the heartbeat consumer)."""
        can_id = msg.arbitration_id
        state = self.nmt_state
        if can_id == NMT_COB_ID:
            self._on_nmt(msg, t)
        elif can_id == SYNC_COB_ID:
            if state is NmtState.OPERATIONAL:
                self.health.sync += 1
                self.on_sync(t)
            else:
                self.health.dropped_by_state += 1
        elif can_id in self._heartbeat_ids:
            if msg.dlc != 1:
                self.health.bad_length += 1
                return
            self.health.heartbeat += 1
            self.on_consumed_heartbeat(can_id - HEARTBEAT_BASE, msg.data[0], t)
        elif can_id == self._sdo_rx:
            if state is NmtState.STOPPED or state is NmtState.BOOT_UP:
                self.health.dropped_by_state += 1
                return
            self.health.sdo += 1
            self.network.notify(can_id, msg.data, t)
        elif can_id in self._rpdo_ids:
            if state is not NmtState.OPERATIONAL:
                self.health.dropped_by_state += 1
                return
            self.health.pdo += 1
            self.network.notify(can_id, msg.data, t)

    def _on_nmt(self, msg: can.Message, t: float) -> None:
        if msg.dlc != 2:
            self.health.bad_length += 1
            return
        command, target = msg.data[0], msg.data[1]
        if target not in (0, self.node_id):
            return
        self.health.nmt += 1
        old = self.nmt_state
        if command == NmtCommand.START:
            new = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            new = NmtState.STOPPED
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            new = NmtState.PRE_OPERATIONAL
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.on_reset(t, application=command == NmtCommand.RESET_NODE)
            self._boot(t, application=command == NmtCommand.RESET_NODE)
            return
        else:
            return  # an unknown specifier: CiA 301 says ignore
        if new is not old:
            self._enter(new, t)

    def _boot(self, t: float, *, application: bool = True) -> None:
        """Reset (all values, or the communication area 0x1000-0x1FFF) and boot up."""
        store = self.node.data_store
        for index in list(store):
            if application or index < 0x2000:
                del store[index]
        self.nmt_state = NmtState.BOOT_UP
        self.network.send_message(HEARTBEAT_BASE + self.node_id, b"\x00")
        period_ms = self.value(0x1017)
        self._heartbeat_due = t + period_ms * 1e-3 if period_ms else math.inf
        self._enter(NmtState.PRE_OPERATIONAL, t)

    def _enter(self, new: NmtState, t: float) -> None:
        old = self.nmt_state
        self.nmt_state = new
        if new is NmtState.OPERATIONAL:
            self._read_pdo_maps()
        self.on_nmt_change(old, new, t)

    def _read_pdo_maps(self) -> None:
        """The PDO mapping as this node's dictionary holds it now (EDS, DCF or SDO)."""
        for cob_id, pdo_map in self._subscribed:
            self.network.unsubscribe(cob_id, pdo_map.on_message)
        self.node.rpdo.read(from_od=False)  # type: ignore[no-untyped-call]
        self.node.tpdo.read(from_od=False)  # type: ignore[no-untyped-call]
        self._subscribed = [(m.cob_id, m) for m in pdo_maps(self.node.rpdo).values()
                            if m.enabled and m.cob_id is not None]

    # -- time ------------------------------------------------------------------------------

    def poll(self, t: float) -> None:
        """The heartbeat, when due (the producer time from 0x1017)."""
        if t >= self._heartbeat_due - TIME_EPS:
            self.network.send_message(HEARTBEAT_BASE + self.node_id,
                                      bytes((int(self.nmt_state),)))
            period = self.value(0x1017) * 1e-3
            # the next multiple after t: a late poll does not send a burst
            due = self._heartbeat_due
            while due <= t + TIME_EPS:
                due += period
            self._heartbeat_due = due

    def next_due(self) -> float:
        """The next heartbeat."""
        return self._heartbeat_due

    # -- hooks -----------------------------------------------------------------------------

    def on_sync(self, t: float) -> None:
        """A SYNC in OPERATIONAL at rig time ``t``: act on the synchronous RPDOs received
        since the last one, then sample and send the synchronous TPDOs."""

    def on_nmt_change(self, old: NmtState, new: NmtState, t: float) -> None:
        """The NMT state changed from ``old`` to ``new`` at rig time ``t``."""

    def on_reset(self, t: float, *, application: bool) -> None:
        """An NMT reset is about to restore the dictionary (reset node: ``application``)."""

    def on_consumed_heartbeat(self, node_id: int, state: int, t: float) -> None:
        """A heartbeat of ``node_id`` (NMT ``state`` byte) arrived at rig time ``t``."""

    def _out(self, msg: can.Message) -> None:
        self.link.send(msg)

"""The fault stage: a filter between the rig's nodes and the bus, driven by a schedule.

Frames the rig's nodes transmit pass :meth:`FaultStage.tx` on their way to the bus;
frames from the bus pass :meth:`FaultStage.rx` on their way to the nodes. Each returns
the frames that go on now (none, one, or several). A delayed frame is held and comes
back from :meth:`FaultStage.tick`, which the rig calls at every period boundary
(lockstep) or wake-up (real time); ``tick`` also switches the control faults (a babbling
node, a forced drive fault) on and off through :class:`FaultControls`. The nodes hold no
fault logic, and the stage holds no node logic.

Every random choice comes from one ``random.Random`` per entry, seeded from the
schedule's seed and the entry's index: the same schedule and seed give the same faults,
frame for frame, and entries do not disturb each other's draws.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Sequence
from typing import Protocol

import can

from drivers.codec import decode_encoder, encode_encoder
from drivers.frames import make_message
from drivers.protocol import ENCODER_DLC, MESSAGES_BY_NAME, DriveFault, EncoderStatus
from virtual_rig.faults.schedule import FaultEntry, FaultSchedule

_EPS = 1e-9
_STALE = int(EncoderStatus.STALE_SAMPLE)


class FaultControls(Protocol):
    """What the control faults switch (the rig implements it)."""

    def set_babble(self, entry: FaultEntry, on: bool) -> None:
        """Start or stop the babbling node of ``entry``."""
        ...

    def set_drive_fault(self, cause: DriveFault, on: bool) -> None:
        """Force a drive fault cause present (``on``) or remove it."""
        ...


class _Held:
    """A delayed frame waiting for its cycle or time."""

    __slots__ = ("due_cycle", "due_t", "msg", "rx")

    def __init__(self, msg: can.Message, rx: bool, due_cycle: int | None, due_t: float) -> None:
        self.msg = msg
        self.rx = rx
        self.due_cycle = due_cycle
        self.due_t = due_t


def _copy(msg: can.Message, data: bytes | bytearray) -> can.Message:
    return make_message(msg.arbitration_id, bytes(data))


class _FrameFault:
    """Base of the frame faults: the probability draw and the affected-frame count."""

    observes = False
    #: frames this fault still owes after its entry's window closed (a drop burst started
    #: inside the window runs to its end): while > 0 it is applied outside the window too
    remaining = 0

    def __init__(self, entry: FaultEntry, rng: random.Random) -> None:
        self.entry = entry
        self.rng = rng
        self.p = float(entry.params.get("probability", 1.0))
        self.affected = 0

    def hit(self) -> bool:
        """Draw whether this frame is affected."""
        return self.p >= 1.0 or self.rng.random() < self.p

    def apply(self, msg: can.Message, k: int, t: float, stage: FaultStage) -> list[can.Message]:
        """Frames to pass on instead of ``msg`` (the entry is active)."""
        if not self.hit():
            return [msg]
        self.affected += 1
        return self.transform(msg, k, t, stage)

    def transform(
        self, msg: can.Message, k: int, t: float, stage: FaultStage
    ) -> list[can.Message]:
        raise NotImplementedError

    def observe(self, msg: can.Message) -> None:
        """See a frame passing while the entry is inactive (for faults that need history)."""


class _Drop(_FrameFault):
    """A burst of ``burst`` frames dropped, started by a hit inside the entry's window;
    the frames after the first are dropped whether the window is still open or not."""

    def __init__(self, entry: FaultEntry, rng: random.Random) -> None:
        super().__init__(entry, rng)
        self.burst = int(entry.params["burst"])

    def apply(self, msg: can.Message, k: int, t: float, stage: FaultStage) -> list[can.Message]:
        if self.remaining > 0:
            self.remaining -= 1
        elif self.hit():
            self.remaining = self.burst - 1
        else:
            return [msg]
        self.affected += 1
        return []


class _Delay(_FrameFault):
    def transform(
        self, msg: can.Message, k: int, t: float, stage: FaultStage
    ) -> list[can.Message]:
        params = self.entry.params
        if "seconds" in params:
            stage.hold(msg, self.entry.direction == "rx", None, t + float(params["seconds"]))
        else:
            stage.hold(msg, self.entry.direction == "rx", k + int(params["periods"]), math.inf)
        return []


class _Duplicate(_FrameFault):
    def transform(
        self, msg: can.Message, k: int, t: float, stage: FaultStage
    ) -> list[can.Message]:
        return [msg] + [_copy(msg, msg.data) for _ in range(int(self.entry.params["copies"]))]


class _CorruptCrc(_FrameFault):
    def transform(
        self, msg: can.Message, k: int, t: float, stage: FaultStage
    ) -> list[can.Message]:
        data = bytearray(msg.data)
        if data:
            data[0] ^= int(self.entry.params["xor"])
        return [_copy(msg, data)]


class _WrongDlc(_FrameFault):
    def transform(
        self, msg: can.Message, k: int, t: float, stage: FaultStage
    ) -> list[can.Message]:
        dlc = int(self.entry.params["dlc"])
        data = bytes(msg.data[:dlc]).ljust(dlc, b"\x00")
        return [_copy(msg, data)]


class _BitFlip(_FrameFault):
    def transform(
        self, msg: can.Message, k: int, t: float, stage: FaultStage
    ) -> list[can.Message]:
        data = bytearray(msg.data)
        n_bits = len(data) * 8
        if not n_bits:
            return [msg]
        for bit in self.rng.sample(range(n_bits), min(int(self.entry.params["bits"]), n_bits)):
            data[bit >> 3] ^= 1 << (bit & 7)
        return [_copy(msg, data)]


class _Frozen(_FrameFault):
    observes = True

    def __init__(self, entry: FaultEntry, rng: random.Random) -> None:
        super().__init__(entry, rng)
        self.counts: tuple[int, int] | None = None
        self._seen: can.Message | None = None  # the last sample seen, not decoded yet
        self.stale = bool(entry.params["stale_flag"])
        freeze = entry.params["freeze"]
        self.angle_live = freeze == "cart"  # the count that stays live, if one does
        self.cart_live = freeze == "angle"

    def observe(self, msg: can.Message) -> None:
        # Only the last sample before the fault matters: keep it, decode it when the
        # fault needs it (decoding every sample of a run cost ~2 µs each).
        if len(msg.data) == ENCODER_DLC:  # what decode_encoder accepts
            self._seen = msg

    def transform(
        self, msg: can.Message, k: int, t: float, stage: FaultStage
    ) -> list[can.Message]:
        frame = decode_encoder(msg.data)
        if frame is None:
            return [msg]
        seen = self._seen
        if seen is not None:
            self._seen = None
            last = decode_encoder(seen.data)
            assert last is not None
            self.counts = (last.angle_counts, last.cart_counts)
        if self.counts is None:  # frozen from the very first sample: freeze that one
            self.counts = (frame.angle_counts, frame.cart_counts)
        status = frame.status | _STALE if self.stale else frame.status
        angle, cart = self.counts
        if self.angle_live:
            angle = frame.angle_counts
        elif self.cart_live:
            cart = frame.cart_counts
        # The node's fresh alive counter and cycle stay; the CRC is recomputed, so only
        # plausibility (or STALE_SAMPLE, if the sensor is honest) can tell.
        payload, _ = encode_encoder(frame.counter, status, frame.cycle, angle, cart)
        return [_copy(msg, payload)]


_FRAME_FAULT_CLASSES: dict[str, type[_FrameFault]] = {
    "drop": _Drop,
    "delay": _Delay,
    "duplicate": _Duplicate,
    "corrupt_crc": _CorruptCrc,
    "wrong_dlc": _WrongDlc,
    "bit_flip": _BitFlip,
    "frozen_encoder": _Frozen,
}


class _Envelope:
    """Where in (cycle, rig time) any of some entries can be active: a frame outside it
    passes untouched without asking each entry (in a run with a schedule most frames
    fall outside every window, and an entry's ``active`` costs ~0.3 µs)."""

    __slots__ = ("k_hi", "k_lo", "t_hi", "t_lo")

    def __init__(self, entries: Iterable[FaultEntry]) -> None:
        windows = [entry.window() for entry in entries]
        self.k_lo = min((w[0] for w in windows), default=math.inf)
        self.k_hi = max((w[1] for w in windows), default=-math.inf)
        self.t_lo = min((w[2] for w in windows), default=math.inf)
        self.t_hi = max((w[3] for w in windows), default=-math.inf)

    def covers(self, k: int, t: float) -> bool:
        """False only if no entry is active at cycle k, rig time t."""
        return self.k_lo <= k < self.k_hi or self.t_lo <= t < self.t_hi


class _Chain:
    """The frame faults on one identifier and direction, in schedule order; ``owing``
    counts those that still owe frames after their window (:attr:`_FrameFault.remaining`),
    so that the envelope's short cut is not taken while one does."""

    __slots__ = ("envelope", "faults", "observers", "owing")

    def __init__(self) -> None:
        self.faults: list[_FrameFault] = []
        self.observers: list[_FrameFault] = []
        self.envelope = _Envelope(())
        self.owing = 0

    def add(self, fault: _FrameFault) -> None:
        self.faults.append(fault)
        if fault.observes:
            self.observers.append(fault)
        self.envelope = _Envelope(f.entry for f in self.faults)


def entry_rng(seed: int, index: int) -> random.Random:
    """The generator of entry ``index`` under schedule seed ``seed``."""
    return random.Random(seed * 1_000_003 + index)


class FaultStage:
    """Applies a :class:`FaultSchedule` to the rig's traffic.

    Args:
        schedule: the validated schedule.
        controls: what the control faults switch.

    Attributes:
        affected: per entry index, the frames it changed, dropped, delayed or
            duplicated (frame faults) or the times it was switched on (control faults).
    """

    def __init__(self, schedule: FaultSchedule, controls: FaultControls) -> None:
        self.schedule = schedule
        self._controls = controls
        self._tx: dict[int, _Chain] = {}
        self._rx: dict[int, _Chain] = {}
        self._frame_faults: list[_FrameFault] = []
        self._controls_entries: list[FaultEntry] = []
        self._control_on: dict[int, bool] = {}
        self._control_count: dict[int, int] = {}
        self._silence: list[FaultEntry] = []
        self._silence_rx: list[FaultEntry] = []
        self._held: list[_Held] = []
        for entry in schedule.entries:
            if entry.fault == "silence":
                self._silence.append(entry)
                if entry.params["rx"]:
                    self._silence_rx.append(entry)
            elif entry.fault in _FRAME_FAULT_CLASSES:
                assert entry.message is not None
                fault = _FRAME_FAULT_CLASSES[entry.fault](
                    entry, entry_rng(schedule.seed, entry.index)
                )
                frame_id = MESSAGES_BY_NAME[entry.message].frame_id
                table = self._rx if entry.direction == "rx" else self._tx
                table.setdefault(frame_id, _Chain()).add(fault)
                self._frame_faults.append(fault)
            else:
                self._controls_entries.append(entry)
                self._control_on[entry.index] = False
                self._control_count[entry.index] = 0
        self._silence_count = {e.index: 0 for e in self._silence}
        self._silence_window = _Envelope(self._silence)
        self._silence_rx_window = _Envelope(self._silence_rx)
        self._controls_window = _Envelope(self._controls_entries)
        self._controls_on = 0  # control entries switched on now

    @property
    def affected(self) -> dict[int, int]:
        """Frames affected (frame faults) or activations (control faults) per entry."""
        out = {f.entry.index: f.affected for f in self._frame_faults}
        out.update(self._control_count)
        out.update(self._silence_count)
        return dict(sorted(out.items()))

    def hold(self, msg: can.Message, rx: bool, due_cycle: int | None, due_t: float) -> None:
        """Keep ``msg`` until cycle ``due_cycle`` or rig time ``due_t`` (delay fault)."""
        self._held.append(_Held(msg, rx, due_cycle, due_t))

    def _silenced(self, entries: list[FaultEntry], k: int, t: float) -> bool:
        for entry in entries:
            if entry.active(k, t):
                self._silence_count[entry.index] += 1
                return True
        return False

    def _run(self, chain: _Chain, msg: can.Message, k: int, t: float) -> Sequence[can.Message]:
        if not chain.owing and not chain.envelope.covers(k, t):
            for fault in chain.observers:  # every fault inactive: only observers see it
                fault.observe(msg)
            return (msg,)
        frames: list[can.Message] = [msg]
        for fault in chain.faults:
            owed = fault.remaining
            if owed or fault.entry.active(k, t):
                out: list[can.Message] = []
                for frame in frames:
                    out.extend(fault.apply(frame, k, t, self))
                frames = out
                chain.owing += (fault.remaining > 0) - (owed > 0)
                if not frames:
                    break
            elif fault.observes:
                for frame in frames:
                    fault.observe(frame)
        return frames

    def tx(self, msg: can.Message, k: int, t: float) -> Sequence[can.Message]:
        """Frames to put on the bus for one frame a node sends at cycle k, time t."""
        if self._silence_window.covers(k, t) and self._silenced(self._silence, k, t):
            return ()
        chain = self._tx.get(msg.arbitration_id)
        if chain is None:
            return (msg,)
        return self._run(chain, msg, k, t)

    def rx(self, msg: can.Message, k: int, t: float) -> Sequence[can.Message]:
        """Frames to hand to the nodes for one frame received from the bus."""
        if self._silence_rx_window.covers(k, t) and self._silenced(self._silence_rx, k, t):
            return ()
        chain = self._rx.get(msg.arbitration_id)
        if chain is None:
            return (msg,)
        return self._run(chain, msg, k, t)

    def tick(self, k: int, t: float) -> tuple[list[can.Message], list[can.Message]]:
        """Switch control faults and release delayed frames due at cycle k / time t.

        Returns:
            ``(to_bus, to_nodes)``: released frames in the order they were held; they
            do not pass the stage again.
        """
        if self._controls_on or self._controls_window.covers(k, t):
            self._switch_controls(k, t)
        to_bus: list[can.Message] = []
        to_nodes: list[can.Message] = []
        if self._held:
            keep: list[_Held] = []
            for held in self._held:
                due = (held.due_cycle is not None and k >= held.due_cycle) or (
                    t >= held.due_t - _EPS
                )
                if due:
                    (to_nodes if held.rx else to_bus).append(held.msg)
                else:
                    keep.append(held)
            self._held = keep
        return to_bus, to_nodes

    def _switch_controls(self, k: int, t: float) -> None:
        for entry in self._controls_entries:
            on = entry.active(k, t)
            if on != self._control_on[entry.index]:
                self._control_on[entry.index] = on
                self._controls_on += 1 if on else -1
                if on:
                    self._control_count[entry.index] += 1
                if entry.fault == "babble":
                    self._controls.set_babble(entry, on)
                else:
                    self._controls.set_drive_fault(DriveFault[str(entry.params["cause"])], on)

    def next_due(self, t: float) -> float:
        """The next rig time after ``t`` at which :meth:`tick` has work (real time);
        cycle-timed work waits for the next SYNC."""
        due = math.inf
        for held in self._held:
            due = min(due, held.due_t)
        for entry in self._controls_entries:
            bounds = entry.bounds_s()
            if bounds is not None:
                start, end = bounds
                if start > t:
                    due = min(due, start)
                elif end > t:
                    due = min(due, end)
        return due

    @property
    def babble_entries(self) -> list[FaultEntry]:
        """The schedule's babble entries (the rig gives each a babbling node)."""
        return [e for e in self._controls_entries if e.fault == "babble"]

"""``hil replay RUN.mcap``: feed a run's received frames through a fresh bridge.

The recorded ``/can/rx`` frames (ENCODER, DRIVE_STATUS, ESTOP_*: what the host received,
cycle by cycle) go into the very :class:`hil.loop.Bridge` code path, built from the run's
effective configuration (the ``effective-config.json`` attachment), on a replay bus and
a replay clock that repeats the recorded cycles. Operator commands logged during the run
are repeated at the same cycles. The commands that come out are compared with the
recorded ones:

* a lockstep run must replay **bit-identically** (every CURRENT_CMD and ESTOP_HOST byte,
  every logged force, and the supervisor's state changes in order, each at its cycle);
* a real-time run usually does too, but its cycle times come from the wall clock and the
  log keeps them to the ns, and the drive status's age was judged against wall time;
  any deviation is reported (the largest, where, and the recorded timing around it).
"""

from __future__ import annotations

import json
import math
import os
import queue
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from drivers.codec import decode_current_cmd
from drivers.protocol import CURRENT_CMD_ID, ESTOP_HOST_ID
from hil.app import EFFECTIVE_CONFIG, HilError, make_bridge
from hil.clock import CLOCKS, Clock, Tick
from hil.config import Config, from_mapping
from hil.loop import OPERATOR_PREFIX, Bridge, Recorder
from hil.runlog import RunData, read_run

_new_tuple = tuple.__new__


class ReplayError(HilError):
    """The run cannot be replayed (the message says why)."""


class _Cycle:
    __slots__ = ("deadline", "k", "late", "missed", "overrun", "rx", "t_ns")

    def __init__(self, t_ns: int, k: int, missed: int, overrun: bool,
                 late: float = 0.0) -> None:
        self.t_ns = t_ns
        self.k = k
        self.missed = missed
        self.overrun = overrun
        self.late = late  # the recorded wake past the deadline, s
        self.rx: list[can.Message] = []
        self.deadline = 0.0


class ReplayClock(Clock):
    """Repeats the recorded cycles: their indices, deadlines, wake times, skipped periods
    and overrun flags, without waiting."""

    name = "replay"
    realtime = False

    def __init__(self, period: float, cycles: list[_Cycle],
                 operator: dict[int, list[str]], commands: queue.SimpleQueue[str],
                 t0: float | None = None) -> None:
        super().__init__(period)
        self._t0_recorded = t0
        self._cycles = cycles
        self._i = -1
        self._operator = operator
        self._commands = commands
        self._now = cycles[0].deadline if cycles else 0.0
        self.current: _Cycle | None = None

    def start(self) -> None:
        """Begin at the first recorded cycle. With the run's exact time origin t0 every
        deadline is recomputed as the live clock computed it, ``t0 + k·period``; without
        it, from the ns the log kept."""
        self._i = -1
        first = self._cycles[0]
        if self._t0_recorded is not None:
            self._t0 = self._t0_recorded
            for c in self._cycles:
                c.deadline = self._t0 + c.k * self.period
        else:
            self._t0 = first.deadline - first.k * self.period
        self._now = first.deadline

    def now(self) -> float:
        """The recorded deadline of the current cycle, s."""
        return self._now

    def wait(self) -> Tick:
        """The next recorded cycle, with the operator commands logged at it."""
        self._i += 1
        if self._i >= len(self._cycles):
            raise ReplayError("replay ran past the recorded cycles")
        c = self._cycles[self._i]
        self.current = c
        self._now = c.deadline
        for what in self._operator.get(c.t_ns, ()):
            self._commands.put(what)
        # (built as the clocks build theirs: a NamedTuple's own __new__ costs ~1 µs)
        return _new_tuple(Tick, (c.k, c.deadline, c.deadline + c.late, c.missed))

    def time_of(self, k: int) -> float:
        """Recorded time origin plus k periods, s."""
        return self._t0 + k * self.period

    def overran(self, tick: Tick) -> bool:
        """The recorded overrun flag of this cycle."""
        return self.current.overrun if self.current is not None else False


class ReplayBus:
    """Hands the loop the frames recorded for each cycle (from the start of the clock's
    current cycle on); collects what it sends, by cycle."""

    def __init__(self, clock: ReplayClock) -> None:
        self._clock = clock
        self._cycle: _Cycle | None = None
        self._pending: Iterator[can.Message] = iter(())
        self.sent: dict[int, list[can.Message]] = defaultdict(list)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Record a frame the bridge sent, under its cycle."""
        c = self._clock.current
        self.sent[c.t_ns if c is not None else -1].append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame recorded in this cycle, or None."""
        c = self._clock.current
        if c is not self._cycle:  # a new cycle: its recorded frames, in order
            self._cycle = c
            self._pending = iter(c.rx) if c is not None else iter(())
        return next(self._pending, None)


@dataclass
class ReplayResult:
    """What a replay found.

    Attributes:
        cycles: cycles replayed.
        commands: CURRENT_CMD frames compared.
        identical: every compared frame and value was equal.
        frame_mismatches: cycles whose CURRENT_CMD bytes differ.
        max_current_dev_mA: largest |replayed − recorded| current on the wire, mA.
        max_force_dev_N: largest |replayed − recorded| logged force after limiting, N.
        first_mismatch: (cycle, recorded, replayed) frames of the first cycle whose
            commands or e-stops differ, or None.
        first_force_mismatch: (cycle, recorded, replayed) logged force of the first cycle
            where they differ, N, or None.
        state_changes: supervisor state changes compared.
        first_state_mismatch: (index, recorded, replayed) of the first state change that
            differs (``"STATE@cycle"``, ``"-"`` if one side has no more), or None.
        clock: the recorded run's clock (``lockstep``/``realtime``).
        notes: explanations.
    """

    cycles: int = 0
    commands: int = 0
    identical: bool = True
    frame_mismatches: int = 0
    max_current_dev_mA: float = 0.0
    max_force_dev_N: float = 0.0
    first_mismatch: tuple[int, str, str] | None = None
    first_force_mismatch: tuple[int, float, float] | None = None
    state_changes: int = 0
    first_state_mismatch: tuple[int, str, str] | None = None
    clock: str = ""
    notes: list[str] = field(default_factory=list)


class _CommandTap:
    """Collects the replayed /command and /supervisor/state records (the loop's own
    logging hook)."""

    def __init__(self) -> None:
        self.commands: list[tuple[Any, ...]] = []
        self.states: list[tuple[Any, ...]] = []

    def put(self, topic: str, t_ns: int, record: object) -> None:
        if topic == "/command":  # one a cycle, in cycle order
            assert isinstance(record, tuple)
            self.commands.append(record)
        elif topic == "/supervisor/state":  # (state, previous, reason, cycle)
            assert isinstance(record, tuple)
            self.states.append(record)


#: The host's frames a replay compares: its commands and its e-stops.
_COMPARED_IDS = frozenset({CURRENT_CMD_ID, ESTOP_HOST_ID})


def _frames_text(frames: list[tuple[int, bytes]]) -> str:
    return " ".join(("estop:" if i == ESTOP_HOST_ID else "") + b.hex() for i, b in frames)


def _frame(m: dict[str, Any]) -> can.Message:
    return can.Message(timestamp=m["timestamp"] or 0.0, arbitration_id=m["arbitration_id"],
                       is_extended_id=bool(m["is_extended_id"]),
                       is_error_frame=bool(m["is_error_frame"]),
                       is_remote_frame=bool(m["is_remote_frame"]),
                       data=bytes.fromhex(m["data"] or ""))


def _cycles(data: RunData, epoch_offset: int) -> list[_Cycle]:
    timing = data.channels.get("/timing", [])
    if not timing:
        raise ReplayError(f"{data.path}: no /timing records: not a bridge run log")
    cycles: dict[int, _Cycle] = {}
    for log_time, m in timing:
        c = _Cycle(log_time, int(m["cycle"]), int(m["missed"] or 0), bool(m["overrun"]),
                   (m["jitter_us"] or 0.0) * 1e-6)
        c.deadline = (log_time - epoch_offset) / 1e9
        cycles[log_time] = c
    for log_time, m in data.channels.get("/can/rx", []):
        c2 = cycles.get(log_time)
        if c2 is not None:
            c2.rx.append(_frame(m))
    return [cycles[t] for t in sorted(cycles)]


@dataclass
class ReplaySetup:
    """What a replay runs on: the run's data and config, its cycles, the replay clock
    and bus, and the queue its operator commands come back through."""

    data: RunData
    cfg: Config
    cycles: list[_Cycle]
    clock: ReplayClock
    bus: ReplayBus
    commands: queue.SimpleQueue[str]

    def bridge(self, log: Recorder | None) -> Bridge:
        """A bridge built from the run's effective configuration on the replay bus and
        clock, logging to ``log``."""
        # a sample's plausibility is judged at the time the run judged it: its frame's
        # receive timestamp (kept in the log) if it ran in real time
        bridge = make_bridge(self.cfg, self.bus, self.clock, log=log,
                             received_times=CLOCKS[self.cfg.run.clock].realtime)
        bridge.commands = self.commands
        return bridge

    @property
    def duration(self) -> float:
        """The replayed time, s (every recorded cycle)."""
        return len(self.cycles) * self.cfg.run.period


def setup(path: str | os.PathLike[str]) -> ReplaySetup:
    """Read a run and prepare its replay (the clock, the bus, the operator commands).

    Raises:
        RunFileError: the file is not a readable run log.
        ReplayError: it lacks what a replay needs (its effective configuration, timing).
    """
    data = read_run(path)
    att = data.attachments.get(EFFECTIVE_CONFIG)
    bridge_channels = ("/timing", "/measurement", "/command")
    if att is None and not any(data.channels.get(c) for c in bridge_channels):
        found = ", ".join(sorted(data.channels)) or "no channels"
        raise ReplayError(f"{path}: not a pendulum-hil run log (no {', '.join(bridge_channels)}"
                          f" messages; found {found}); `hil replay` reads the .mcap files"
                          " that hil sim/run write")
    if att is None:
        raise ReplayError(f"{path}: no {EFFECTIVE_CONFIG} attachment; it was written by an "
                          "older bridge, which a replay cannot rebuild exactly")
    cfg = from_mapping(json.loads(att.data), f"{path}:{EFFECTIVE_CONFIG}")
    epoch_offset = int(data.metadata.get("clock", {}).get("epoch_offset_ns", "0"))
    cycles = _cycles(data, epoch_offset)
    operator: dict[int, list[str]] = defaultdict(list)
    for t, m in data.channels.get("/supervisor/log", []):
        msg = m.get("message") or ""
        if m.get("name") == "operator" and msg.startswith(OPERATOR_PREFIX):
            operator[t].append(msg[len(OPERATOR_PREFIX):])
    commands: queue.SimpleQueue[str] = queue.SimpleQueue()
    t0_text = data.metadata.get("loop_clock", {}).get("t0_s")
    clock = ReplayClock(cfg.run.period, cycles, operator, commands,
                        float(t0_text) if t0_text is not None else None)
    return ReplaySetup(data, cfg, cycles, clock, ReplayBus(clock), commands)


def replay(path: str | Path) -> ReplayResult:
    """Replay one run and compare its commands (see the module docstring).

    Raises:
        RunFileError: the file is not a readable run log.
        ReplayError: it lacks what a replay needs (its effective configuration, timing).
    """
    rs = setup(path)
    data, cfg, cycles, bus = rs.data, rs.cfg, rs.cycles, rs.bus
    tap = _CommandTap()
    rs.bridge(tap).run(duration=rs.duration)

    res = ReplayResult(cycles=len(cycles), clock=cfg.run.clock)
    # the host's commands and e-stops, in send order per cycle
    recorded_tx: dict[int, list[tuple[int, bytes]]] = defaultdict(list)
    for t, m in data.channels.get("/can/tx", []):
        if m["arbitration_id"] in _COMPARED_IDS:
            recorded_tx[t].append((m["arbitration_id"], bytes.fromhex(m["data"])))
    replayed_tx = {t: [(x.arbitration_id, bytes(x.data)) for x in msgs
                       if x.arbitration_id in _COMPARED_IDS]
                   for t, msgs in bus.sent.items()}
    # A run that did not close (cut short, or its process killed) lacks the end of its last
    # logged cycle (that cycle's /timing goes out with the next one) and its safe stop;
    # the replay ends with one of its own there. Its last cycle is not compared.
    closed = not data.truncated and "stats" in data.metadata
    compared = cycles if closed else cycles[:-1]
    for c in compared:
        rec, rep = recorded_tx.get(c.t_ns, []), replayed_tx.get(c.t_ns, [])
        res.commands += sum(i == CURRENT_CMD_ID for i, _ in rec)
        if rec != rep:
            res.identical = False
            res.frame_mismatches += 1
            if res.first_mismatch is None:
                res.first_mismatch = (c.k, _frames_text(rec), _frames_text(rep))
        for (ia, a), (ib, b) in zip(rec, rep, strict=False):
            fa = decode_current_cmd(a) if ia == CURRENT_CMD_ID else None
            fb = decode_current_cmd(b) if ib == CURRENT_CMD_ID else None
            if fa is not None and fb is not None:
                res.max_current_dev_mA = max(res.max_current_dev_mA,
                                             abs(fa.current_mA - fb.current_mA))
    recorded_cmd = [m for _, m in data.channels.get("/command", [])]
    replayed_cmd = tap.commands
    if not closed:  # one /command a cycle, in cycle order: those of the compared cycles
        recorded_cmd, replayed_cmd = recorded_cmd[:len(compared)], replayed_cmd[:len(compared)]
    if len(recorded_cmd) != len(replayed_cmd):
        res.identical = False
        res.notes.append(f"{len(recorded_cmd)} /command records recorded, "
                         f"{len(replayed_cmd)} replayed")
    for c, m, r in zip(compared, recorded_cmd, replayed_cmd, strict=False):
        f_rec = m["force"] if m["force"] is not None else math.nan
        f_rep = float(r[1])
        dev = abs(f_rep - f_rec)
        if dev > 0 or (math.isnan(f_rec) != math.isnan(f_rep)):
            res.identical = False
            if res.first_force_mismatch is None:
                res.first_force_mismatch = (c.k, f_rec, f_rep)
        if math.isfinite(dev):
            res.max_force_dev_N = max(res.max_force_dev_N, dev)
    _compare_states(res, data, tap.states, compared[-1].k if compared else -1, closed)
    if not closed:
        how = "the file was cut short" if data.truncated else "the run did not close its log"
        res.notes.append(f"{how}: compared the {len(compared)} cycles before its last logged"
                         " one (whose end and safe stop are not in the file)")
    if cfg.run.clock == "realtime" and not res.identical:
        jit = [m["jitter_us"] for _, m in data.channels["/timing"] if m["jitter_us"]]
        res.notes.append(
            "a real-time run: the loop read the wall clock (the drive status's age, the "
            "cycle times to the ns); its recorded wake jitter reached "
            f"{max(jit) if jit else 0:.0f} µs and {sum(c.missed for c in cycles)} periods "
            "were skipped")
    return res


def _compare_states(res: ReplayResult, data: RunData, replayed: list[tuple[Any, ...]],
                    last_k: int, closed: bool) -> None:
    """The supervisor's state changes, in order, each with its cycle: those of the
    compared cycles (all of them for a run that closed; the safe stop after the last cycle
    is logged at cycle -1)."""
    rec = [f"{m['state']}@{m['cycle']}" for _, m in data.channels.get("/supervisor/state", [])
           if closed or 0 <= int(m["cycle"]) <= last_k]
    rep = [f"{r[0]}@{r[3]}" for r in replayed if closed or 0 <= int(r[3]) <= last_k]
    res.state_changes = len(rec)
    for i in range(max(len(rec), len(rep))):
        a = rec[i] if i < len(rec) else "-"
        b = rep[i] if i < len(rep) else "-"
        if a != b:
            res.identical = False
            res.first_state_mismatch = (i, a, b)
            return


def main(path: str, as_json: bool = False) -> int:
    """Run a replay and print its verdict; exit 0 when identical (lockstep) or reported."""
    res = replay(path)
    if as_json:
        print(json.dumps(res.__dict__, indent=2))
    else:
        print(f"replay of {path}: {res.cycles} cycles ({res.clock}), {res.commands} commands")
        if res.identical:
            print("  bit-identical: every CURRENT_CMD and ESTOP_HOST frame, every logged"
                  f" force and the {res.state_changes} supervisor state changes match")
        else:
            print(f"  NOT identical: {res.frame_mismatches} cycles differ; largest deviation "
                  f"{res.max_current_dev_mA:.0f} mA on the wire, {res.max_force_dev_N:.3g} N "
                  "in the logged force")
            if res.first_mismatch is not None:
                k, a, b = res.first_mismatch
                print(f"  first at cycle {k}: recorded {a or '-'}, replayed {b or '-'}")
            if res.first_force_mismatch is not None:
                k, fa, fb = res.first_force_mismatch
                print(f"  logged force first differs at cycle {k}: recorded {fa:.6g} N, "
                      f"replayed {fb:.6g} N")
            if res.first_state_mismatch is not None:
                i, a, b = res.first_state_mismatch
                print(f"  supervisor state change #{i + 1} differs: recorded {a}, "
                      f"replayed {b}")
        for n in res.notes:
            print(f"  note: {n}")
    if res.clock == "lockstep" and not res.identical:
        return 1
    return 0

"""``hil report``: the figures and the summary of a run log, or the comparison of two.

One run (``hil report RUN.mcap``) gives PNG figures (see :mod:`hil.report_figures`), a
summary table on stdout and ``summary.json``. Two runs (``hil report A.mcap B.mcap``)
give each run's report in ``a/`` and ``b/``, overlay figures of both, and a table of the
differences B − A and ratios B / A of the summary numbers (``comparison.json``).

Time. Every time in the report is loop time in s: 0 is the deadline of cycle 0. It is
found from the first ``/timing`` message (its log time minus ``cycle × period``); every
per-cycle channel of one cycle carries the same log time.

Windows. The control metrics (ISE, ITAE, current, saturation, chattering) are taken over
the first RUNNING segment: the cycles from the one in which the supervisor entered
RUNNING up to, not including, the cycle of the next state change (a trip to ESTOP is
the cycle that saw the violation and sent zero current). A change logged after the
loop ended (``cycle = -1``: the controlled stop at the end of the run) closes the window
after the last cycle; a file that ends while RUNNING closes it at its last sample. The
timing metrics (jitter, phase times, overruns) are over every logged cycle, as the
loop's own statistics are.

Errors. A file that is not a readable MCAP file, or an MCAP file that is not a
pendulum-hil run log, raises :class:`~hil.runlog.RunFileError` naming the file;
:func:`main` prints it and returns 2. A file cut short (no footer) is reported up to its
last complete chunk and says so (``"truncated": true``).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from controller import metrics
from drivers.codec import ESTOP_SEEDS, decode_estop, decode_estop_host
from drivers.e2e import e2e_crc
from drivers.protocol import (
    CONTROL_PERIOD_S,
    ESTOP_BUTTON_ID,
    ESTOP_DRIVE_ID,
    ESTOP_HOST_ID,
    EstopReason,
    EstopSource,
)
from hil.app import EFFECTIVE_CONFIG
from hil.dob_accuracy import dob_accuracy
from hil.dob_accuracy import format_lines as dob_lines
from hil.runlog import LogLevel, RunData, RunFileError, read_run

FloatArray = NDArray[np.float64]

#: Channels every cycle of a run logs; a file without them is not a run log we can report.
REQUIRED = ("/timing", "/measurement", "/command")
#: The supervisor's states, in the order the timeline draws them.
STATES = ("DISCONNECTED", "CHECKING", "WAIT_CAPTURE", "ARMING", "RUNNING", "STOPPED", "ESTOP")
#: The ``[supervisor]`` keys drawn into the θ and x figure, rad / m.
LIMIT_KEYS = ("theta_balance", "cart_soft_limit", "capture_window")
ESTOP_NAMES = {ESTOP_HOST_ID: "ESTOP_HOST", ESTOP_BUTTON_ID: "ESTOP_BUTTON",
               ESTOP_DRIVE_ID: "ESTOP_DRIVE"}
#: |current| within this of the limit counts as at the limit: the wire carries whole mA.
SATURATION_TOLERANCE_A = 0.0005
_TRIP = re.compile(r"^ESTOP: trip (?P<trip>[A-Z][A-Z0-9_]*): ?(?P<detail>.*)$", re.DOTALL)

SATURATION_DEFINITION = (
    "share of the RUNNING window's cycles in which /command.limited is true (the limiter"
    " changed the request: saturation or slew limit) or |current| >= current_limit - 0.5 mA"
    " (the current sent is at the limit)"
)

#: What each ``metrics`` key of the summary is (also written into summary.json).
DEFINITIONS: dict[str, str] = {
    "running_s": "length of the RUNNING window: last minus first sample time, s",
    "ise_theta": "ISE of x1 = θ (/measurement.theta) over the RUNNING window,"
                 " ∫θ² dt (paper (37)), rad²·s",
    "itae_theta": "ITAE of x1 = θ over the RUNNING window, ∫τ·|θ| dτ with τ from the start"
                  " of RUNNING (paper (38)), rad·s²",
    "ise_x": "ISE of x3 = x_c (/measurement.x) over the RUNNING window, m²·s",
    "itae_x": "ITAE of x3 = x_c over the RUNNING window, τ from the start of RUNNING, m·s²",
    "peak_current_A": "max |/command.current| (sent to the drive) over the RUNNING window, A",
    "rms_current_A": "time-weighted RMS of /command.current over the RUNNING window, A",
    "peak_force_N": "max |/command.force| (after limiting) over the RUNNING window, N",
    "saturation_share": SATURATION_DEFINITION + "; 0..1",
    "saturation_cycles": "number of such cycles",
    "chattering_total_N": "total variation Σ|Δforce| of /command.force (after limiting) over"
                          " the RUNNING window, N",
    "chattering_N_per_s": "chattering_total_N divided by running_s, N/s",
    "jitter_p50_us": "median wake lateness /timing.jitter_us over every logged cycle"
                     " (nearest rank, as the loop's statistics), µs",
    "jitter_p99_us": "99th percentile (nearest rank) of /timing.jitter_us, µs",
    "jitter_max_us": "max of /timing.jitter_us, µs",
    "period_mean_us": "mean of /timing.period_us over every logged cycle, µs",
    "period_max_us": "max of /timing.period_us, µs",
    "read_p50_us": "median read phase /timing.read_us, µs",
    "compute_p50_us": "median compute phase /timing.compute_us, µs",
    "write_p50_us": "median write phase /timing.write_us, µs",
    "overruns": "deadline overruns: the loop's count (stats record) when the run closed,"
                " else the logged cycles with /timing.overrun true",
    "missed_cycles": "whole periods skipped: stats record, else Σ /timing.missed",
    "stale_cycles": "cycles without a fresh encoder frame (/measurement.stale)",
    "estops": "supervisor trips (/supervisor/log ERROR 'ESTOP: trip ...')",
}


class _Columns:
    """One channel as arrays: log times (ns), loop times (s), and numeric fields."""

    def __init__(self, rows: list[tuple[int, dict[str, Any]]], t0_ns: int) -> None:
        self.rows = rows
        self.t_ns = np.array([t for t, _ in rows], dtype=np.int64)
        self.t: FloatArray = (self.t_ns - t0_ns).astype(np.float64) * 1e-9
        self._cache: dict[str, FloatArray] = {}

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, key: str) -> FloatArray:
        """A field as float64 (``None``, i.e. a logged NaN, is NaN; booleans are 0/1)."""
        got = self._cache.get(key)
        if got is None:
            got = np.array([m.get(key) for _, m in self.rows], dtype=np.float64)
            self._cache[key] = got
        return got


@dataclass(frozen=True)
class Window:
    """The RUNNING window (see the module docstring).

    Attributes:
        start_ns: log time of the cycle that entered RUNNING.
        end_ns: log time that closes the window, or None: to the end of the data.
        end_inclusive: whether a cycle at ``end_ns`` is inside (a change after the loop).
        ended_by: the state that followed RUNNING, or ``"end of data"``.
        segments: how many times the run entered RUNNING (only the first is used).
    """

    start_ns: int
    end_ns: int | None
    end_inclusive: bool
    ended_by: str
    segments: int

    def mask(self, t_ns: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Which of these log times are inside the window."""
        m = t_ns >= self.start_ns
        if self.end_ns is not None:
            m &= (t_ns <= self.end_ns) if self.end_inclusive else (t_ns < self.end_ns)
        return m


class Run:
    """A run log read back for the report: channels as arrays on loop time.

    Args:
        data: what :func:`hil.runlog.read_run` returned.

    Raises:
        RunFileError: if the file lacks the channels every run logs (``REQUIRED``).
    """

    def __init__(self, data: RunData) -> None:
        self.data = data
        self.path = data.path
        missing = [c for c in REQUIRED if not data.channels.get(c)]
        if missing:
            if data.truncated and not data.channels:
                raise RunFileError(
                    f"{data.path}: no footer and no complete chunk of data (cut before its"
                    " first chunk was written, or damaged); there is nothing to report")
            found = ", ".join(sorted(data.channels)) or "no channels"
            raise RunFileError(
                f"{data.path}: not a pendulum-hil run log: no {', '.join(missing)} messages"
                f" (found {found}); `hil report` reads the .mcap files that hil sim/run write")
        params = data.metadata.get("parameters", {})
        self.period_s = _float(params.get("period_s")) or CONTROL_PERIOD_S
        first_t, first = data.channels["/timing"][0]
        cycle = first.get("cycle")
        k = cycle if isinstance(cycle, int) and cycle >= 0 else 0
        self.t0_ns = first_t - round(k * self.period_s * 1e9)
        self._cols: dict[str, _Columns] = {}
        self.window = _running_window(data.channels.get("/supervisor/state", []))

    @property
    def controller(self) -> str:
        """The controller's name (``parameters`` metadata), or ``"?"``."""
        return self.data.metadata.get("parameters", {}).get("controller", "?")

    @property
    def observer(self) -> str:
        """How the controller estimated its disturbance (``[controller] observer`` of the
        effective configuration: ``tanh``, ``off``, ``eso``); ``tanh`` for a log from
        before the key existed, or without the configuration."""
        att = self.data.attachments.get(EFFECTIVE_CONFIG)
        if att is None:
            return "tanh"
        try:
            cfg = json.loads(att.text)
        except json.JSONDecodeError:
            return "tanh"
        ctrl = cfg.get("controller") if isinstance(cfg, dict) else None
        value = ctrl.get("observer") if isinstance(ctrl, dict) else None
        return value if isinstance(value, str) else "tanh"

    @property
    def lockstep(self) -> bool:
        """Whether the run used the lockstep clock (no wall-clock deadlines)."""
        return self.data.metadata.get("parameters", {}).get("clock") == "lockstep"

    @property
    def label(self) -> str:
        """Short name for legends: controller and file name."""
        return f"{self.controller} ({self.path.name})"

    def has(self, topic: str) -> bool:
        """Whether the topic has at least one message."""
        return bool(self.data.channels.get(topic))

    def col(self, topic: str) -> _Columns:
        """The topic as arrays (empty if absent)."""
        c = self._cols.get(topic)
        if c is None:
            c = _Columns(self.data.channels.get(topic, []), self.t0_ns)
            self._cols[topic] = c
        return c

    def t_of(self, t_ns: int) -> float:
        """A log time as loop time, s."""
        return (t_ns - self.t0_ns) * 1e-9

    def in_window(self, topic: str) -> tuple[_Columns, NDArray[np.bool_]]:
        """The topic and the mask of its messages in the RUNNING window (all False if the
        run never ran)."""
        c = self.col(topic)
        if self.window is None:
            return c, np.zeros(len(c), dtype=np.bool_)
        return c, self.window.mask(c.t_ns)

    def states(self) -> list[tuple[float, str, str]]:
        """The state changes: (loop time s, new state, reason)."""
        return [(self.t_of(t), str(m.get("state")), str(m.get("reason", "")))
                for t, m in self.data.channels.get("/supervisor/state", [])]

    def t_end(self) -> float:
        """The loop time of the last logged message, s."""
        last = max(rows[-1][0] for rows in self.data.channels.values() if rows)
        return self.t_of(last)

    def limits(self) -> tuple[dict[str, float | None], list[str], str | None]:
        """The supervisor's limits drawn into the θ and x figure.

        Taken from the ``effective-config.json`` attachment (the configuration that ran,
        overrides and defaults included) when the run has one, else from the ``[supervisor]``
        section of the attached TOML config file (``application/toml``).

        Returns:
            ``(limits, notes, attachment name)``: each of :data:`LIMIT_KEYS` as a float, or
            None when absent; the notes say what was missing.
        """
        out: dict[str, float | None] = dict.fromkeys(LIMIT_KEYS)
        notes: list[str] = []
        sources: list[tuple[str, str]] = [
            (a.name, "json") for a in self.data.attachments.values()
            if a.name == EFFECTIVE_CONFIG and a.media_type == "application/json"]
        sources += [(a.name, "toml") for a in self.data.attachments.values()
                    if a.media_type == "application/toml"]
        if not sources:
            return out, ["no config attached: soft limits and windows not drawn"], None
        for name, kind in sources:
            text = self.data.attachments[name].text
            try:
                cfg = json.loads(text) if kind == "json" else tomllib.loads(text)
            except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
                notes.append(f"attached config {name} cannot be parsed ({e})")
                continue
            sup = cfg.get("supervisor") if isinstance(cfg, dict) else None
            if not isinstance(sup, dict):
                notes.append(f"attached config {name} has no [supervisor] section")
                continue
            for k in LIMIT_KEYS:
                v = sup.get(k)
                if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                    out[k] = float(v)
                else:
                    out[k] = None
            absent = [k for k in LIMIT_KEYS if out[k] is None]
            if absent:
                notes.append(f"[supervisor] of {name} lacks {', '.join(absent)}: not drawn"
                             " (the run used the default)")
            return out, notes, name
        return out, [*notes, "soft limits and windows not drawn"], None


def _float(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _running_window(changes: list[tuple[int, dict[str, Any]]]) -> Window | None:
    starts = [i for i, (_, m) in enumerate(changes) if m.get("state") == "RUNNING"]
    if not starts:
        return None
    i = starts[0]
    start = changes[i][0]
    if i + 1 < len(changes):
        t_next, nxt = changes[i + 1]
        after_loop = nxt.get("cycle") == -1
        return Window(start, t_next, after_loop, str(nxt.get("state")), len(starts))
    return Window(start, None, True, "end of data", len(starts))


def load(path: str | Path) -> Run:
    """Read a run log for the report.

    Raises:
        FileNotFoundError: the file does not exist.
        RunFileError: not a readable MCAP file, or not a pendulum-hil run log (the
            message names the file).
    """
    return Run(read_run(path))


# --- the summary ---------------------------------------------------------------------


def _pct(values: FloatArray, q: float) -> float | None:
    """Nearest-rank percentile (the loop's ``hil.loop.nearest_rank``); None for no values."""
    v = np.sort(values[np.isfinite(values)])
    if v.size == 0:
        return None
    return float(v[min(v.size - 1, max(0, math.ceil(q * v.size) - 1))])


def _num(x: float | None) -> float | None:
    """A JSON-safe number: NaN and ±inf become None."""
    return x if x is not None and math.isfinite(x) else None


def _parse_stat(text: str) -> int | float | str:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _estop_trips(run: Run) -> list[dict[str, Any]]:
    out = []
    for t_ns, m in run.data.channels.get("/supervisor/log", []):
        msg = str(m.get("message", ""))
        if m.get("level") != LogLevel.ERROR or not msg.startswith("ESTOP: trip"):
            continue
        hit = _TRIP.match(msg)
        out.append({"t_s": run.t_of(t_ns), "trip": hit["trip"] if hit else "?",
                    "detail": hit["detail"] if hit else msg, "message": msg})
    return out


def _name(enum: type[EstopReason] | type[EstopSource], value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return f"UNKNOWN({value})"


def _estop_frames(run: Run) -> list[dict[str, Any]]:
    """ESTOP_* frames of /can/rx and /can/tx, grouped by (direction, frame, reason)."""
    groups: dict[tuple[str, int, int], dict[str, Any]] = {}
    for topic, direction in (("/can/rx", "rx"), ("/can/tx", "tx")):
        for t_ns, m in run.data.channels.get(topic, []):
            fid = m.get("arbitration_id")
            if fid not in ESTOP_NAMES or m.get("is_extended_id"):
                continue
            try:
                data = bytes.fromhex(str(m.get("data", "")))
            except ValueError:
                continue
            # ESTOP_HOST carries an authentication tag (7 bytes), the other two do not
            f = (decode_estop_host if fid == ESTOP_HOST_ID else decode_estop)(data)
            if f is None:
                continue
            key = (direction, int(fid), f.reason)
            g = groups.get(key)
            t = run.t_of(t_ns)
            if g is None:
                g = groups[key] = {
                    "direction": direction, "frame": ESTOP_NAMES[fid], "id": f"0x{fid:03X}",
                    "reason": _name(EstopReason, f.reason), "reason_code": f.reason,
                    "source": _name(EstopSource, f.source), "count": 0, "bad_crc": 0,
                    "first_s": t, "last_s": t}
            g["count"] += 1
            g["bad_crc"] += int(e2e_crc(ESTOP_SEEDS[fid], data) != data[0])
            g["last_s"] = t
    return sorted(groups.values(), key=lambda g: (g["first_s"], g["frame"]))


def summarize(run: Run) -> dict[str, Any]:
    """The summary of one run (what ``summary.json`` holds; see :data:`DEFINITIONS`).

    Returns:
        A JSON-ready dict: ``file``, ``truncated``, ``end``, ``controller``, ``clock``,
        ``rig``, ``profile``, ``cycles``, ``t_end_s``, ``final_state``, ``window``,
        ``metrics``, ``link``, ``loop_stats``, ``estops``, ``estop_frames``, ``limits``,
        ``dob_accuracy`` (:func:`hil.dob_accuracy.dob_accuracy`), ``notes``,
        ``definitions``. Metrics that cannot be computed are None.
    """
    d = run.data
    notes: list[str] = []
    if d.truncated:
        notes.append("TRUNCATED: the file has no footer (its writer died); reported up to"
                     " the last complete chunk")
    elif d.end == "parent-eof":
        notes.append("the run's process died; its writer finished the file (no end-of-run"
                     " statistics)")
    params = d.metadata.get("parameters", {})
    states = run.states()
    m: dict[str, Any] = dict.fromkeys(DEFINITIONS)
    win: dict[str, Any] = {"state": "RUNNING", "start_s": None, "end_s": None,
                           "samples": 0, "segments": 0, "ended_by": None,
                           "definition": "first RUNNING segment: from the cycle that entered"
                           " RUNNING to the cycle before the next state change (or the last"
                           " sample); ITAE's τ counts from its start"}
    w = run.window
    if w is None:
        notes.append("the run never reached RUNNING: no control metrics")
    else:
        meas, mm = run.in_window("/measurement")
        cmd, cm = run.in_window("/command")
        t = meas.t[mm]
        win.update(segments=w.segments, ended_by=w.ended_by, samples=int(mm.sum()))
        if w.segments > 1:
            notes.append(f"RUNNING was entered {w.segments} times; the metrics use the first")
        if t.size:
            win.update(start_s=float(t[0]), end_s=float(t[-1]))
        if t.size >= 2:
            th, x = meas["theta"][mm], meas["x"][mm]
            m["running_s"] = float(t[-1] - t[0])
            m["ise_theta"] = metrics.ise(t, th)
            m["itae_theta"] = metrics.itae(t, th)
            m["ise_x"] = metrics.ise(t, x)
            m["itae_x"] = metrics.itae(t, x)
        tc = cmd.t[cm]
        if tc.size:
            cur, force = cmd["current"][cm], cmd["force"][cm]
            lim, limited = cmd["current_limit"][cm], cmd["limited"][cm] > 0
            m["peak_current_A"] = metrics.peak_abs(cur)
            m["peak_force_N"] = metrics.peak_abs(force)
            at_limit = (lim > 0) & (np.abs(cur) >= lim - SATURATION_TOLERANCE_A)
            sat = limited | at_limit
            m["saturation_cycles"] = int(sat.sum())
            m["saturation_share"] = float(sat.mean())
            m["chattering_total_N"] = metrics.total_variation(force)
            if tc.size >= 2:
                m["rms_current_A"] = metrics.rms(tc, cur)
                span = float(tc[-1] - tc[0])
                m["chattering_N_per_s"] = m["chattering_total_N"] / span if span > 0 else None
    tim = run.col("/timing")
    jit = tim["jitter_us"]
    m["jitter_p50_us"] = _pct(jit, 0.5)
    m["jitter_p99_us"] = _pct(jit, 0.99)
    m["jitter_max_us"] = _pct(jit, 1.0)
    per = tim["period_us"]
    m["period_mean_us"] = _num(float(np.nanmean(per))) if np.isfinite(per).any() else None
    m["period_max_us"] = _pct(per, 1.0)
    m["read_p50_us"] = _pct(tim["read_us"], 0.5)
    m["compute_p50_us"] = _pct(tim["compute_us"], 0.5)
    m["write_p50_us"] = _pct(tim["write_us"], 0.5)
    if run.lockstep:
        notes.append("lockstep clock: no wall-clock deadlines, so jitter and period are"
                     " nominal (jitter 0)")
    stats = d.metadata.get("stats")
    missed = tim["missed"]
    logged_overruns = int((tim["overrun"] > 0).sum())  # skipped periods: the next cycle's
    if stats is not None and "overruns" in stats:
        m["overruns"] = _parse_stat(stats["overruns"])
        m["missed_cycles"] = _parse_stat(stats.get("missed_cycles", "0"))
        overrun_source = "stats"
    else:
        m["overruns"] = logged_overruns
        m["missed_cycles"] = int(np.nansum(missed))
        overrun_source = "timing"
        notes.append("no end-of-run statistics: overruns counted from /timing, link health"
                     " not available")
    m["stale_cycles"] = int((run.col("/measurement")["stale"] > 0).sum())
    trips = _estop_trips(run)
    m["estops"] = len(trips)
    link = None
    loop_stats = None
    if stats is not None:
        link = {k[5:]: _parse_stat(v) for k, v in stats.items() if k.startswith("link.")}
        loop_stats = {k: _parse_stat(v) for k, v in stats.items()
                      if not k.startswith(("link.", "knob."))}
    limits, limit_notes, limit_src = run.limits()
    notes.extend(limit_notes)
    for k, v in m.items():
        if isinstance(v, float):
            m[k] = _num(v)
    return {
        "file": str(run.path),
        "truncated": d.truncated,
        "end": d.end,
        "controller": params.get("controller"),
        "clock": params.get("clock"),
        "rig": params.get("rig"),
        "profile": d.metadata.get("run", {}).get("profile"),
        "cycles": len(tim),
        "t_end_s": run.t_end(),
        "final_state": states[-1][1] if states else None,
        "window": win,
        "metrics": m,
        "overruns_source": overrun_source,
        "link": link,
        "loop_stats": loop_stats,
        "estops": trips,
        "estop_frames": _estop_frames(run),
        "limits": {**limits, "source": limit_src},
        "dob_accuracy": dob_accuracy(run),
        "notes": notes,
        "definitions": DEFINITIONS,
    }


def numbers(summary: dict[str, Any]) -> dict[str, float | None]:
    """The summary's comparable numbers: ``metrics`` and ``link.*`` (None: not known)."""
    out: dict[str, float | None] = {}
    for k, v in summary["metrics"].items():
        out[k] = v if isinstance(v, int | float) and not isinstance(v, bool) else None
    for k, v in (summary.get("link") or {}).items():
        out[f"link.{k}"] = v if isinstance(v, int | float) else None
    return out


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """The comparison of two summaries: B − A and B / A of every number of either.

    Returns:
        ``{"a": a, "b": b, "delta": {key: b - a}, "ratio": {key: b / a}, "notes": [..]}``;
        a delta is None when either side is unknown, a ratio also when A is 0. Wall-clock
        timing (jitter, period) is not compared when either run is lockstep (it has no
        deadlines). ``notes`` says what makes the two less comparable: different clocks,
        RUNNING windows of different lengths or ends (the ISE and ITAE integrate over
        them), a run cut short.
    """
    na, nb = numbers(a), numbers(b)
    keys = list(na) + [k for k in nb if k not in na]
    lockstep = "lockstep" in (a.get("clock"), b.get("clock"))
    delta: dict[str, float | None] = {}
    ratio: dict[str, float | None] = {}
    for k in keys:
        va, vb = na.get(k), nb.get(k)
        if lockstep and k.startswith(("jitter", "period")):
            va = vb = None
        delta[k] = None if va is None or vb is None else vb - va
        ratio[k] = None if va is None or vb is None or va == 0 else vb / va
    notes: list[str] = []
    if a.get("clock") != b.get("clock"):
        notes.append(f"A ran {a.get('clock')}, B {b.get('clock')}: wall-clock timing is not"
                     " compared")
    wa, wb = a.get("window") or {}, b.get("window") or {}
    ra, rb = na.get("running_s"), nb.get("running_s")
    if ra is None or rb is None:
        notes.append("a run never reached RUNNING: its metrics are unknown")
    elif abs(ra - rb) > 0.01 * max(ra, rb) or wa.get("ended_by") != wb.get("ended_by"):
        notes.append(f"the RUNNING windows differ (A {ra:.3g} s, ended by "
                     f"{wa.get('ended_by')}; B {rb:.3g} s, ended by {wb.get('ended_by')}):"
                     " ISE and ITAE integrate over different spans")
    for name, r in (("A", a), ("B", b)):
        if r.get("truncated"):
            notes.append(f"{name} was cut short: it covers the cycles the file holds")
    return {"a": a, "b": b, "delta": delta, "ratio": ratio, "notes": notes}


# --- text output ---------------------------------------------------------------------


def _fmt(v: object) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


_ROWS = (
    ("ISE θ", "ise_theta", "rad²·s"), ("ITAE θ", "itae_theta", "rad·s²"),
    ("ISE x", "ise_x", "m²·s"), ("ITAE x", "itae_x", "m·s²"),
    ("peak |current| (RUNNING)", "peak_current_A", "A"),
    ("RMS current (RUNNING)", "rms_current_A", "A"),
    ("peak |force| (RUNNING)", "peak_force_N", "N"),
    ("saturation share", "saturation_share", "of RUNNING cycles"),
    ("chattering Σ|Δforce|", "chattering_total_N", "N"),
    ("chattering per s", "chattering_N_per_s", "N/s"),
    ("jitter p50", "jitter_p50_us", "µs"), ("jitter p99", "jitter_p99_us", "µs"),
    ("jitter max", "jitter_max_us", "µs"),
    ("read / compute / write p50", None, "µs"),
    ("overruns", "overruns", ""), ("missed cycles", "missed_cycles", ""),
    ("stale encoder cycles", "stale_cycles", ""), ("e-stop trips", "estops", ""),
)


def format_summary(s: dict[str, Any]) -> str:
    """The summary as a text table."""
    m = s["metrics"]
    w = s["window"]
    lines = [f"Run report: {s['file']}"]
    cut = "YES (cut short; reported up to its last complete chunk)" if s["truncated"] else "no"
    lines.append(f"  {'truncated':<28} {cut}   end: {s['end']}")
    lines.append(f"  {'controller / clock / rig':<28} {s['controller']} / {s['clock']}"
                 f" / {s['rig']}")
    lines.append(f"  {'cycles / last time':<28} {s['cycles']} / {s['t_end_s']:.3f} s"
                 f"   final state {s['final_state']}")
    if w["start_s"] is not None:
        lines.append(f"  {'window':<28} RUNNING {w['start_s']:.3f} .. {w['end_s']:.3f} s"
                     f" ({w['samples']} cycles; ended by {w['ended_by']}); τ from its start")
    else:
        lines.append(f"  {'window':<28} — (never RUNNING)")
    for label, key, unit in _ROWS:
        if key is None:
            v = " / ".join(_fmt(m[k]) for k in ("read_p50_us", "compute_p50_us", "write_p50_us"))
        else:
            v = _fmt(m[key])
        lines.append(f"  {label:<28} {v:<16} {unit}")
    link = s["link"]
    if link is None:
        lines.append(f"  {'link health':<28} — (no end-of-run statistics)")
    else:
        # refused frames (every reason, counted once: 'rejected') and failed sends; the
        # reasons beside, from the totals (not again per message; 'ignored' is no error)
        good = link.get("good", 0)
        problems = int(link.get("rejected", 0) or 0) + int(link.get("tx_failed", 0) or 0)
        why = {k: v for k, v in link.items() if v and isinstance(v, int) and "." not in k
               and k not in ("good", "rejected", "ignored")}
        lines.append(f"  {'link health':<28} good {good}, problems {problems}"
                     + ("  (" + ", ".join(f"{k} {v}" for k, v in why.items()) + ")"
                        if why else ""))
    if "dob_accuracy" in s:  # (a summary.json of an older report has none)
        lines.extend(dob_lines(s["dob_accuracy"]))
    for e in s["estops"]:
        lines.append(f"  {'ESTOP':<28} {e['t_s']:.3f} s  {e['trip']}: {e['detail']}")
    for f in s["estop_frames"]:
        lines.append(f"  {f['frame'] + ' ' + f['direction']:<28} {f['count']} frames, reason"
                     f" {f['reason']}, {f['first_s']:.3f} .. {f['last_s']:.3f} s"
                     + (f", {f['bad_crc']} with a bad CRC" if f["bad_crc"] else ""))
    for n in s["notes"]:
        lines.append(f"  note: {n}")
    return "\n".join(lines) + "\n"


def format_comparison(c: dict[str, Any]) -> str:
    """The comparison as a text table: A, B, B − A, B / A."""
    a, b = c["a"], c["b"]
    na, nb = numbers(a), numbers(b)
    lines = []
    for name, r in (("Comparison  A", a), ("            B", b)):
        lines.append(f"{name}: {r['controller']} {r['file']}"
                     + ("  (TRUNCATED)" if r["truncated"] else ""))
    lines.append(f"  {'':<26} {'A':>13} {'B':>13} {'B − A':>13} {'B / A':>10}")
    for k, d in c["delta"].items():
        if k.startswith("link.") and not (na.get(k) or nb.get(k)):
            continue  # link counters that are zero in both
        r = c["ratio"][k]
        lines.append(f"  {k:<26} {_fmt(na.get(k)):>13} {_fmt(nb.get(k)):>13} {_fmt(d):>13}"
                     f" {_fmt(r):>10}")
    for n in c.get("notes", []):
        lines.append(f"  note: {n}")
    return "\n".join(lines) + "\n"


# --- writing a report ----------------------------------------------------------------


def _write_json(path: Path, obj: object) -> None:
    path.write_text(json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False) + "\n",
                    encoding="utf-8")


def report_one(run: Run, out: Path) -> tuple[dict[str, Any], list[Path]]:
    """Write one run's figures and ``summary.json`` into ``out``.

    Returns:
        ``(summary, written files)``.
    """
    from hil import report_figures

    out.mkdir(parents=True, exist_ok=True)
    s = summarize(run)
    paths = report_figures.run_figures(run, s, out)
    p = out / "summary.json"
    _write_json(p, s)
    return s, [*paths, p]


def report_two(a: Run, b: Run, out: Path) -> tuple[dict[str, Any], list[Path]]:
    """Write both runs' reports (``out/a``, ``out/b``), the overlays and
    ``comparison.json`` into ``out``.

    Returns:
        ``(comparison, written files)``.
    """
    from hil import report_figures

    sa, pa = report_one(a, out / "a")
    sb, pb = report_one(b, out / "b")
    c = compare(sa, sb)
    paths = report_figures.compare_figures(a, b, out)
    p = out / "comparison.json"
    _write_json(p, c)
    return c, [*pa, *pb, *paths, p]


def default_out(paths: Sequence[str | Path]) -> Path:
    """``./report-<stem>`` for one run, ``./report-<A>-vs-<B>`` for two."""
    stems = [Path(p).stem for p in paths]
    return Path("report-" + "-vs-".join(stems))


def main(paths: Sequence[str | Path], out: str | Path | None = None, as_json: bool = False,
         stdout: TextIO | None = None, stderr: TextIO | None = None) -> int:
    """``hil report``: one run, or two to compare (B − A).

    Args:
        paths: one or two ``.mcap`` run logs.
        out: the folder for figures and JSON (default :func:`default_out`).
        as_json: print the summary (or the comparison) as JSON instead of the table.
        stdout, stderr: where to print (default: the process's).

    Returns:
        0 on success; 2 when a file is missing, unreadable, not an MCAP file or not a run
        log (the message names the file), or when not given one or two files.
    """
    so = sys.stdout if stdout is None else stdout
    se = sys.stderr if stderr is None else stderr
    if len(paths) not in (1, 2):
        se.write(f"hil report: error: give one run log, or two to compare; got {len(paths)}\n")
        return 2
    runs = []
    for p in paths:
        try:
            runs.append(load(p))
        except FileNotFoundError:
            se.write(f"hil report: error: {p}: no such file\n")
            return 2
        except RunFileError as e:
            se.write(f"hil report: error: {e}\n")
            return 2
        except OSError as e:
            se.write(f"hil report: error: {p}: cannot read it: {e.strerror or e}\n")
            return 2
    target = Path(out) if out is not None else default_out(paths)
    try:
        if len(runs) == 1:
            result, written = report_one(runs[0], target)
            text = format_summary(result)
        else:
            result, written = report_two(runs[0], runs[1], target)
            text = (format_summary(result["a"]) + "\n" + format_summary(result["b"]) + "\n"
                    + format_comparison(result))
    except OSError as e:
        se.write(f"hil report: error: cannot write the report into {target}: {e}\n")
        return 2
    if as_json:
        so.write(json.dumps(result, indent=2, ensure_ascii=False, allow_nan=False) + "\n")
    else:
        so.write(text)
        so.write(f"\nwrote {len(written)} files into {target}/\n")
    so.flush()
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m hil.report`` (the same arguments as ``hil report``)."""
    p = argparse.ArgumentParser(prog="hil report", description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="RUN.mcap",
                   help="one run log, or two to compare (B − A)")
    p.add_argument("--out", help="folder for the figures and JSON (default: ./report-<run>)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


if __name__ == "__main__":
    _args = build_parser().parse_args()
    sys.exit(main(_args.runs, _args.out, bool(_args.json)))

"""The bridge's sub-commands: ``hil sim``, ``hil run``, ``hil check``, ``hil rig``."""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TextIO

from hil import cli_args
from hil.app import Session, build, run, stop_on_signals
from hil.cli_args import FLAGS, add_common, overrides  # noqa: F401 (re-exported)
from hil.config import Config, load_config
from hil.loop_stats import LoopStats
from hil.supervisor import Event, State

LEVEL_NAMES = {1: "debug", 2: "info", 3: "WARNING", 4: "ERROR", 5: "FATAL"}


class StatusLine:
    """The live one-line status: state, θ, x, i, loop jitter, overruns.

    On a terminal it rewrites one line; otherwise it prints a line every ``every_s`` of
    run time, so CI logs stay short.
    """

    def __init__(self, out: TextIO, every_s: float = 1.0) -> None:
        self.out = out
        self.tty = out.isatty()
        self.every_s = every_s
        self._next = 0.0
        self._last_wall = 0.0

    def __call__(self, s: dict[str, Any]) -> None:
        if self.tty:
            now = time.monotonic()
            if now - self._last_wall < 0.1:
                return
            self._last_wall = now
        elif s["t"] < self._next:
            return
        self._next = s["t"] + self.every_s
        line = (f"t {s['t']:7.2f} s  {s['state']:<12} θ {math.degrees(s['theta']):+7.2f}°"
                f"  x {s['x']:+.3f} m  i {s['current']:+.3f} A  jitter {s['jitter_us']:6.1f} µs"
                f"  overruns {s['overruns']}")
        if self.tty:
            self.out.write("\r" + line + "\x1b[K")
        else:
            self.out.write(line + "\n")
        self.out.flush()

    def event(self, ev: Event) -> None:
        """Print a supervisor event on its own line."""
        if self.tty:
            self.out.write("\r\x1b[K")
        self.out.write(f"[{ev.t:8.3f} s] {LEVEL_NAMES.get(ev.level, '?'):7} {ev.message}\n")
        self.out.flush()


#: Trips that a starved host causes itself: the loop over its deadline, the drive's
#: watchdog (no command in time), a sample that came too late.
HOST_TRIPS = ("OVERRUN", "STALE_ENCODER", "DRIVE_FAULT")


def host_starved(stats: LoopStats, realtime: bool) -> str:
    """In words, when a real-time run's trip may be the host's own: it fell behind (""
    otherwise: a lockstep run has no deadlines, a clean run nothing to explain)."""
    late = stats.overruns + stats.missed_cycles
    if not realtime or not stats.trip or not late:
        return ""
    what = (f"this machine could not keep up: {stats.overruns} overruns, "
            f"{stats.missed_cycles} missed periods, the latest wake {stats.jitter_max_us / 1e3:.1f}"
            " ms late")
    if stats.trip in HOST_TRIPS:
        return (f"{what}; the trip {stats.trip} is the host's own, and stopping was right."
                " On a shared machine run --lockstep, or give the loop a core of its own"
                " ([realtime] cpu_affinity and sched_fifo_priority in the profile)")
    return f"{what}; the trip {stats.trip} may have come from that"


def summary(stats: LoopStats, session: Session, out: TextIO) -> None:
    """The end-of-run table and the log's path."""
    realtime = session.bridge.clock.realtime
    periods = stats.cycles + stats.missed_cycles  # in real time: the clock's periods
    rows = [
        ("cycles", f"{stats.cycles}", f"{stats.cycles_per_s:,.0f} cycles/s of wall time"
         + (f", of {periods} periods of the clock" if realtime else "")),
        ("final state", stats.final_state,
         stats.trip and f"trip {stats.trip}: {stats.trip_detail}"),
        ("period mean / std", f"{stats.period_mean_us:.1f} / {stats.period_std_us:.1f} µs", ""),
        ("wake jitter p50 / p99 / max",
         f"{stats.jitter_p50_us:.1f} / {stats.jitter_p99_us:.1f} / {stats.jitter_max_us:.1f} µs",
         "" if realtime else "lockstep: no wall-clock deadlines"),
        ("ENCODER → CURRENT_CMD p50 / p99",
         f"{stats.enc_to_cmd_p50_us:.1f} / {stats.enc_to_cmd_p99_us:.1f} µs", ""),
        ("read/compute/write/log p50",
         f"{stats.read_p50_us:.1f} / {stats.compute_p50_us:.1f} / {stats.write_p50_us:.1f}"
         f" / {stats.log_p50_us:.1f} µs", ""),
        ("overruns / missed cycles", f"{stats.overruns} / {stats.missed_cycles}", ""),
        ("encoder timeouts", f"{stats.encoder_timeouts}", ""),
        ("bus load", f"{100 * stats.bus_load:.1f} %",
         f"worst-case stuffing, {stats.bus_bitrate / 1e6:g} Mbit/s"),
    ]
    if 0 < stats.quantile_cycles < stats.cycles:  # a long run: the quantiles are sampled
        rows.append(("p50/p99 above", f"of {stats.quantile_cycles} of the {stats.cycles} cycles",
                     "a uniform sample (maxima exact; hil/loop_stats.py states the error)"))
    bad = {k: v for k, v in stats.link.items() if v and not k.endswith("good") and k != "good"}
    rows.append(("link errors", f"{sum(bad.values())}",
                 ", ".join(f"{k} {v}" for k, v in bad.items())))
    auth = getattr(session.bridge.drive, "auth", None)
    if auth is not None:
        a = auth.as_dict()
        rows.append(("authentication", "on" if a["session_known"] else "on, no session",
                     f"{a['signed']} frames tagged in {a['sessions']} session(s), {a['untagged']}"
                     f" untagged, {a['held']} commands held for a session"))
    out.write("\nRun summary\n")
    for name, value, note in rows:
        out.write(f"  {name:<32} {value:<28} {note}\n")
    starved = host_starved(stats, realtime)
    if starved:
        out.write(f"  {'':<32} {starved}\n")
    ls = session.log_stats
    if ls is not None:
        dropped = sum(ls.dropped.values()) if ls.dropped else 0
        out.write(f"  {'run log':<32} {ls.path}\n")
        out.write(f"  {'':<32} {sum(ls.messages.values())} messages"
                  + (f", {dropped} dropped" if dropped else "")
                  + ("" if ls.complete else " (INCOMPLETE: " + str(ls.writer_error) + ")") + "\n")
        if ls.writer_priority:  # the writer fell behind while the loop ran
            out.write(f"  {'':<32} writer {ls.writer_priority}\n")
    out.flush()


def _load(args: argparse.Namespace, flags: dict[str, dict[str, str]] | None = None,
          **extra: dict[str, Any]) -> Config:
    """The profile with the flags' overrides; ``flags`` names the flags behind ``extra``."""
    named = {s: dict(v) for s, v in FLAGS.items()}
    for section, values in (flags or {}).items():
        named.setdefault(section, {}).update(values)
    return load_config(args.profile, overrides(args, **extra), named)




def _execute(cfg: Config, out: TextIO, *, with_rig: bool | None = None,
             prepare: Callable[[Session], None] | None = None) -> tuple[Session, LoopStats]:
    """Build, run and print the summary. Ctrl-C, SIGTERM and SIGHUP stop the run safely
    and are harmless after it (in the safe stop, the log's close, the summary). A
    real-time run first checks the clock (:mod:`hil.clock_probe`) and says when this
    machine cannot hold the rate."""
    if cfg.run.clock == "realtime":
        from hil.clock_probe import probe

        out.write(probe(cfg.run.period, cfg.realtime.spin).verdict() + "\n")
    session = build(cfg, with_rig=with_rig)
    asked = cfg.log.path
    if asked and session.log is not None and str(session.log.path) != asked:
        out.write(f"run log: {asked} exists, and a run log never overwrites one: this run"
                  f" writes {session.log.path}\n")
    if cfg.log.live:
        out.write(f"live view: ws://{cfg.log.live_host}:{cfg.log.live_port} (Foxglove: Open"
                  " connection, Foxglove WebSocket; the layout docs/foxglove-layout.json)\n")
    with stop_on_signals(session.bridge.stop_event, after=cli_args.AFTER_RUN):
        status = StatusLine(out)
        if prepare is not None:
            prepare(session)
        stats = run(session, on_status=status, on_event=status.event)
        if status.tty:
            out.write("\n")
        summary(stats, session, sys.stdout)
    return session, stats


def exit_status(stats: LoopStats, cfg: Config, out: TextIO) -> int:
    """0 for a run that ended in a controlled stop, 1 for a trip, and 1, said in words,
    for a run in which no encoder sample ever came: no rig answered on the bus."""
    if stats.cycles and stats.encoder_timeouts >= stats.cycles:
        out.write(f"no rig answered on {cfg.bus.interface} {cfg.bus.channel!r}: "
                  f"{stats.cycles} SYNCs and not one encoder sample; is the rig on this bus,"
                  " powered, and at the same bitrate? (`hil check` tests the link)\n")
        return 1
    return 0 if stats.final_state == "STOPPED" else 1


def scenario_words(cfg: Config) -> str:
    """The header's scenario and start, saying which start wins: the profile's ``[rig]
    theta0_deg``, also where the paper's scenario starts elsewhere (its scenario 2 at
    -45°); ``hil paper --over-bus`` runs each scenario from its own start."""
    import math as _math

    from controller.scenarios import SCENARIOS

    k = cfg.rig.scenario
    start = f"start {cfg.rig.theta0_deg:+.1f}° (the profile's [rig] theta0_deg)"
    if not k:
        return f"no scenario disturbances, {start}"
    paper = _math.degrees(SCENARIOS[f"s{k}"].x0[0])
    words = f"scenario {k} (the paper's disturbances), {start}"
    if abs(paper - cfg.rig.theta0_deg) > 0.05:
        words += f"; the paper's scenario {k} starts at {paper:+.1f}°"
    return words


def cmd_sim(args: argparse.Namespace) -> int:
    """``hil sim``: the in-process virtual rig, real time at 1 kHz (or ``--lockstep``)."""
    extra: dict[str, dict[str, Any]] = {"run": {"target": "virtual"}}
    if args.lockstep:
        extra["run"]["clock"] = "lockstep"
    if args.scenario is not None:
        extra["rig"] = {"scenario": args.scenario}
    cfg = _load(args, {"run": {"clock": "--lockstep"}, "rig": {"scenario": "--scenario"}},
                **extra)
    out = sys.stderr
    out.write(f"hil sim: profile {cfg.run.profile}, rig {cfg.rig.profile}, controller "
              f"{cfg.controller.name}, {cfg.run.clock}, {cfg.run.duration:g} s, "
              f"{scenario_words(cfg)}\n")
    _, stats = _execute(cfg, out)
    return exit_status(stats, cfg, out)


def _operator_keys(session: Session, stream: TextIO | None,
                   out: TextIO) -> threading.Thread | None:
    """Read operator commands from ``stream``: a(rm), s(top), r(eset), q(uit)."""
    bridge = session.bridge
    if stream is None:  # no standard input at all (a daemon, a closed descriptor)
        out.write("keys: no standard input, no keys (Ctrl-C stops safely)\n")
        return None
    keys = stream

    def reader() -> None:
        for line in keys:
            key = line.strip().lower()[:1]
            if key == "a":
                bridge.command("arm")
            elif key == "s":
                bridge.command("stop")
            elif key == "r":
                bridge.command("reset")
            elif key == "q":
                bridge.stop_event.set()
                return
            elif key:
                out.write("keys: a = arm, s = stop, r = reset after an e-stop, q = quit\n")
        out.write("keys: standard input is closed, no more keys (Ctrl-C stops safely)\n")

    t = threading.Thread(target=reader, name="operator-keys", daemon=True)
    t.start()
    return t


def cmd_run(args: argparse.Namespace) -> int:
    """``hil run``: the physical rig (or any rig on the bus), interactive arming."""
    # interactive arming unless asked otherwise, whatever the profile says
    extra: dict[str, dict[str, Any]] = {"run": {"target": "external", "clock": "realtime"},
                                        "supervisor": {"auto_arm": bool(args.auto_arm)}}
    cfg = _load(args, **extra)
    out = sys.stderr
    out.write(f"hil run: profile {cfg.run.profile} on {cfg.bus.interface} {cfg.bus.channel},"
              f" controller {cfg.controller.name}\n")
    if not cfg.supervisor.auto_arm:
        out.write("Pre-flight checks run first. Then hold the pendulum upright inside the "
                  f"capture window (±{math.degrees(cfg.supervisor.capture_window):.1f}°) and "
                  "press a + Enter to arm.\nKeys: a = arm, s = stop, r = reset after an "
                  "e-stop, q = quit. Ctrl-C stops safely at any time.\n")

    def prepare(session: Session) -> None:
        if not cfg.supervisor.auto_arm:
            _operator_keys(session, sys.stdin, out)

    _, stats = _execute(cfg, out, with_rig=False, prepare=prepare)
    return exit_status(stats, cfg, out)


def cmd_check(args: argparse.Namespace) -> int:
    """``hil check``: the pre-flight checks only; it never enables the drive."""
    extra: dict[str, dict[str, Any]] = {
        "supervisor": {"auto_arm": False},
        "run": {"clock": "realtime", "duration": args.timeout},
        "log": {"enabled": False} if args.log is None else {},
    }
    if args.external:
        extra["run"]["target"] = "external"
    cfg = _load(args, {"run": {"duration": "--timeout", "target": "--external"}}, **extra)
    out = sys.stdout
    session = build(cfg)
    bridge = session.bridge
    sup = bridge.sup

    def watch(_s: dict[str, Any]) -> None:
        if sup.checks_ok:
            bridge.stop_event.set()

    def event(ev: Event) -> None:
        out.write(f"[{ev.t:7.3f} s] {ev.message}\n")

    with stop_on_signals(bridge.stop_event, after=cli_args.AFTER_RUN):
        run(session, on_status=watch, on_event=event)
    if sup.checks_ok and sup.state is not State.ESTOP:
        out.write("pre-flight: all checks passed (the drive was never enabled)\n")
        return 0
    out.write(f"pre-flight: FAILED, waiting for {sup.waiting_for or 'the checks to hold'}"
              f" after {args.timeout:g} s\n")
    return 1


def cmd_keygen(args: argparse.Namespace) -> int:
    """``hil keygen PATH``: a new authentication key (mode 0600); never overwrites one
    unless ``--force``."""
    from drivers.secoc import KEY_BYTES, write_key

    write_key(args.path, force=bool(args.force))
    print(f"hil keygen: wrote a new {KEY_BYTES}-byte key to {args.path} (mode 0600). Name it"
          " in the profile's [auth] key_file, and give the drive the same key.")
    return 0


def cmd_rig(argv: list[str]) -> int:
    """``hil rig``: a standalone virtual rig on a bus (``python -m virtual_rig``)."""
    from virtual_rig.runner import main

    return main(argv)

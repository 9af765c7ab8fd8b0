"""The virtual rig as its own process: ``python -m virtual_rig`` (and ``hil rig`` later).

::

    python -m virtual_rig --interface socketcan --channel vcan0 --profile rig \\
        [--clock realtime|lockstep] [--truth-log FILE.mcap] [--faults FILE.toml] \\
        [--duration S] [--seed N] [--theta0 RAD] [--x0 M] [--scenario 0|1|2] \\
        [--idle-timeout S] [--bus-option KEY=VALUE ...]

It opens the bus, prints one ``virtual_rig: ready ...`` line on stdout when it listens
(a script can wait for it instead of sleeping), runs :meth:`VirtualRig.run_once` on the
main thread until SIGINT/SIGTERM, ``--duration`` s of rig time (lockstep: plant time,
so a host that stops sending SYNC stops the clock; use ``--idle-timeout``), or
``--idle-timeout`` s of wall time without a frame; then shuts the bus down, closes the
truth log and prints a summary on stderr.

Exit status: 0 after a normal stop, 2 for a bad argument, profile or fault schedule
(the message says what and where), 1 if the bus cannot be opened.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, TextIO

import can

from drivers.bus_hints import open_hint
from drivers.protocol import CONTROL_PERIOD_S
from virtual_rig.disturbance import PaperScenario
from virtual_rig.faults.schedule import FaultSchedule, ScheduleError, load_schedule
from virtual_rig.node_sets import RIG_PROTOCOLS
from virtual_rig.profiles import ProfileError, load_profile
from virtual_rig.rig import VirtualRig
from virtual_rig.truth_log import TruthLog


class RigStartError(RuntimeError):
    """The bus could not be opened; the message says why and what to do."""


@dataclass(frozen=True, slots=True)
class RigRunConfig:
    """Everything ``python -m virtual_rig`` takes (see the module docstring).

    Attributes:
        interface: python-can interface name (``socketcan``, ``virtual``, ...).
        channel: its channel (``vcan0``, ...).
        profile: bundled profile name or TOML path.
        clock: ``realtime`` or ``lockstep``.
        truth_log: MCAP file for the truth, or None.
        faults: fault schedule TOML file, or None.
        duration: stop after this much rig time, s, or None.
        seed: sensor noise seed.
        theta0: initial pole angle, rad (0: upright and at rest, which a frictionless
            plant holds exactly until something pushes it).
        x0: initial cart position, m.
        scenario: the paper's scenario disturbance 1 or 2, or None.
        idle_timeout: stop after this many wall s without a received frame, or None.
        hold: the operator's hand holds the pole at ``theta0`` until the drive first
            applies a non-zero current.
        period: the host's SYNC period, s (lockstep integrates this much per SYNC; the
            drive's watchdog counts in these periods).
        bus_options: more keyword arguments for ``can.Bus``.
        protocol: the rig's protocol (``rig`` or ``cia402``; ``virtual_rig.node_sets``).
    """

    interface: str
    channel: str
    profile: str = "rig"
    clock: str = "realtime"
    truth_log: str | None = None
    faults: str | None = None
    duration: float | None = None
    seed: int = 0
    theta0: float = 0.0
    x0: float = 0.0
    scenario: int | None = None
    hold: bool = False
    period: float = CONTROL_PERIOD_S
    idle_timeout: float | None = None
    bus_options: Mapping[str, Any] = field(default_factory=dict)
    protocol: str = "rig"


@dataclass(frozen=True, slots=True)
class RunSummary:
    """How a run ended.

    Attributes:
        reason: ``signal``, ``stop``, ``duration`` or ``idle``.
        cycles: SYNC frames seen.
        rig_time: rig time at the end, s.
        frames: frames received.
        truth_records: periods written to the truth log.
        drive_state: the drive's state at the end.
        health: the rig's receive counts (:meth:`VirtualRig.health_report`).
        faults_affected: frames affected (or activations) per fault entry.
    """

    reason: str
    cycles: int
    rig_time: float
    frames: int
    truth_records: int
    drive_state: str
    health: dict[str, dict[str, int]]
    faults_affected: dict[int, int]


def open_bus(interface: str, channel: str, **options: Any) -> can.BusABC:
    """Open a python-can bus without reading any python-can config file.

    Raises:
        RigStartError: naming the interface and channel, and what to do
            (:func:`drivers.bus_hints.open_hint`).
    """
    try:
        return can.Bus(interface=interface, channel=channel, ignore_config=True, **options)
    except (OSError, can.CanError, ValueError, ImportError, NotImplementedError) as exc:
        hint = open_hint(interface, channel, exc)
        raise RigStartError(f"cannot open {interface} bus {channel!r}: {exc}{hint}") from exc


def run(
    config: RigRunConfig,
    *,
    stop: threading.Event | None = None,
    out: TextIO | None = None,
) -> RunSummary:
    """Run the rig until a signal, ``stop``, the duration or the idle timeout.

    Installs SIGINT/SIGTERM handlers when called on the main thread (restored after).

    Args:
        config: what to run.
        stop: set it (from another thread) to stop the run.
        out: where the ``ready`` line goes (default stdout).

    Raises:
        ProfileError, ScheduleError: for a bad profile or schedule.
        RigStartError: if the bus cannot be opened.
        ValueError: for a bad clock name or an inconsistent profile.
    """
    out = sys.stdout if out is None else out
    profile = load_profile(config.profile)
    schedule = load_schedule(config.faults) if config.faults else FaultSchedule()
    scenario = PaperScenario.by_number(config.scenario) if config.scenario else None
    stop_event = stop if stop is not None else threading.Event()
    got_signal: list[int] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        got_signal.append(signum)
        stop_event.set()

    bus = open_bus(config.interface, config.channel, **dict(config.bus_options))
    log: TruthLog | None = None
    rig: VirtualRig | None = None
    previous: dict[int, Any] = {}
    try:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                previous[signum] = signal.signal(signum, on_signal)
        rig = VirtualRig(
            bus,
            profile,
            clock=config.clock,
            faults=schedule,
            seed=config.seed,
            initial=(config.theta0, 0.0, config.x0, 0.0),
            scenario=scenario,
            own_bus=True,
            hold=config.hold,
            period=config.period,
            protocol=config.protocol,
        )
        if config.truth_log:
            log = TruthLog(
                config.truth_log,
                metadata={
                    "profile": profile.name,
                    "profile_source": profile.source,
                    "clock": config.clock,
                    "seed": str(config.seed),
                    "faults": config.faults or "",
                    "interface": config.interface,
                    "channel": config.channel,
                },
            )
            rig.subscribe(log.write)
        print(
            f"virtual_rig: ready on {config.interface} {config.channel} "
            f"(profile {profile.name}, clock {config.clock}, {len(schedule)} fault entries)",
            file=out,
            flush=True,
        )
        reason = "stop"
        frames = 0
        last_frame = time.monotonic()
        while not stop_event.is_set():
            n = rig.run_once()
            if n:
                frames += n
                last_frame = time.monotonic()
            if config.duration is not None and rig.time >= config.duration:
                reason = "duration"
                break
            if config.idle_timeout is not None and (
                time.monotonic() - last_frame > config.idle_timeout
            ):
                reason = "idle"
                break
        if got_signal:
            reason = "signal"
        stage = rig.stage
        return RunSummary(
            reason=reason,
            cycles=rig.cycle + 1,
            rig_time=rig.time,
            frames=frames,
            truth_records=log.records if log is not None else 0,
            drive_state=rig.drive.state.name,
            health=rig.health_report(),
            faults_affected=stage.affected if stage is not None else {},
        )
    finally:
        if rig is not None:
            rig.close()
        else:
            bus.shutdown()
        if log is not None:
            log.close()
        for number, handler in previous.items():
            signal.signal(number, handler)


def _option(text: str) -> tuple[str, Any]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--bus-option {text!r}: expected KEY=VALUE")
    value: Any = raw
    if raw.lower() in ("true", "false"):
        value = raw.lower() == "true"
    else:
        for convert in (int, float):
            try:
                value = convert(raw)
                break
            except ValueError:
                pass
    return key, value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m virtual_rig``."""
    parser = argparse.ArgumentParser(
        prog="python -m virtual_rig",
        description="Run the virtual pendulum rig as a CAN peer on a python-can bus.",
    )
    parser.add_argument("--interface", required=True, help="python-can interface, e.g. socketcan")
    parser.add_argument("--channel", required=True, help="bus channel, e.g. vcan0")
    parser.add_argument("--profile", default="rig", help="rig profile name or TOML path")
    parser.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument("--truth-log", metavar="FILE.mcap", help="write the truth here")
    parser.add_argument("--faults", metavar="FILE.toml", help="fault schedule")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S s rig time")
    parser.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    parser.add_argument("--theta0", type=float, default=0.0, help="initial angle, rad")
    parser.add_argument("--x0", type=float, default=0.0, help="initial cart position, m")
    parser.add_argument("--scenario", type=int, choices=(0, 1, 2),
                        help="the paper's disturbances: 0 none (the default), 1 or 2, as"
                             " hil sim --scenario")
    parser.add_argument("--period", type=float, default=CONTROL_PERIOD_S, metavar="S",
                        help="the host's SYNC period in s (default: 0.001)")
    parser.add_argument("--hold", action="store_true",
                        help="hold the pole at --theta0 until the drive first pushes")
    parser.add_argument("--protocol", choices=sorted(RIG_PROTOCOLS), default="rig",
                        help="rig: drivers/pendulum_rig.dbc; cia402: CANopen (CiA 402 drive,"
                             " CiA 406 encoder)")
    parser.add_argument(
        "--idle-timeout", type=float, metavar="S", help="stop after S wall s without a frame"
    )
    parser.add_argument(
        "--bus-option",
        type=_option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra can.Bus keyword argument (repeatable)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m virtual_rig``; returns the exit status."""
    args = build_parser().parse_args(argv)
    config = RigRunConfig(
        interface=args.interface,
        channel=args.channel,
        profile=args.profile,
        clock=args.clock,
        truth_log=args.truth_log,
        faults=args.faults,
        duration=args.duration,
        seed=args.seed,
        theta0=args.theta0,
        x0=args.x0,
        scenario=args.scenario,
        idle_timeout=args.idle_timeout,
        hold=args.hold,
        period=args.period,
        bus_options=dict(args.bus_option),
        protocol=args.protocol,
    )
    try:
        summary = run(config)
    except (ProfileError, ScheduleError, ValueError) as exc:
        print(f"virtual_rig: error: {exc}", file=sys.stderr)
        return 2
    except RigStartError as exc:  # a bus that will not open: a user's error, as in hil
        print(f"virtual_rig: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"virtual_rig: stopped ({summary.reason}) after {summary.cycles} cycles, "
        f"rig time {summary.rig_time:.3f} s, {summary.frames} frames received, "
        f"drive {summary.drive_state}, {summary.truth_records} truth records",
        file=sys.stderr,
    )
    return 0

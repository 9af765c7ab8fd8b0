"""The ``hil`` command line: one entry point, one sub-command per job."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hil import cli_args  # light: argparse only (hil --help imports nothing heavy)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pendulum-hil")
    except PackageNotFoundError:  # run from a checkout that is not installed
        return "(not installed)"


def _verb(name: str) -> Any:
    """``hil.commands.<name>``, imported when the verb runs (not for ``--help``)."""
    def run(args: argparse.Namespace) -> int:
        from hil import commands

        status: int = getattr(commands, name)(args)
        return status

    run.__name__ = name
    return run


def _figure_flags(p: argparse.ArgumentParser) -> None:
    # literal here, checked against hil.figure_style (tests): the CLI imports no matplotlib
    p.add_argument("--dpi", type=int, default=150, help="figure resolution (default: 150)")
    p.add_argument("--format", choices=("png", "pdf", "svg"), default="png",
                   help="figure file format (default: png)")


def _cmd_paper(args: argparse.Namespace) -> int:
    from hil.paper import StudySettings, main

    # the offline study's defaults: continuous with true rates; beside the bus runs, the
    # closest offline comparison: sampled at the bus's 1 kHz with TD rates
    settings = StudySettings(
        mode=args.mode or ("sampled" if args.over_bus else "continuous"),
        dt=args.dt,
        duration=args.duration,
        control_period=args.control_period,
        velocity=args.velocity or ("td" if args.over_bus else "measured"),
        observer=args.observer,
    )
    from hil import figure_style

    figure_style.use(figure_style.FigureStyle(args.dpi, args.format))
    out = None if args.no_figures else Path(args.out)
    if out is not None and out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file: give a folder for the figures"
                                 " (it is created), or --no-figures")
    if args.over_bus:
        from hil import paper_bus

        paper_bus.main(out, args.json, args.duration, args.workers, not args.no_figures,
                       offline=settings)
        return 0
    main(settings, out, args.json, args.workers, not args.no_figures)
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from hil.replay import main

    return main(args.run, as_json=bool(args.json))


def _cmd_report(args: argparse.Namespace) -> int:
    from hil import figure_style
    from hil.report import main

    figure_style.use(figure_style.FigureStyle(args.dpi, args.format))
    return main(args.runs, args.out, bool(args.json))


def _cmd_bench(args: argparse.Namespace) -> int:
    from hil.bench import main

    return main(as_json=bool(args.json), quick=bool(args.quick), only=args.only,
                check=bool(args.check))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hil``."""
    p = argparse.ArgumentParser(
        prog="hil",
        description="pendulum-hil: the paper's controller on a (virtual) CAN inverted pendulum",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    pp = sub.add_parser("paper", help="reproduce the paper's simulation study (Table 2, Figs 2-10)")
    pp.add_argument("--mode", choices=("continuous", "sampled"),
                    help="control inside every RK4 stage, or a ZOH at --control-period"
                         " (default: continuous; with --over-bus: sampled)")
    pp.add_argument("--dt", type=_positive_float, default=1e-3,
                    help="RK4 step in s (default: 0.001)")
    pp.add_argument("--duration", type=_positive_float, default=10.0,
                    help="simulated time in s (default: 10)")
    pp.add_argument("--control-period", type=_positive_float, default=1e-3,
                    help="ZOH period in s for --mode sampled (default: 0.001, i.e. 1 kHz)")
    pp.add_argument("--velocity", choices=("measured", "td"),
                    help="rates from the true state, or from TANH tracking differentiators"
                         " on the positions (default: measured; with --over-bus: td)")
    pp.add_argument("--observer", choices=cli_args.OBSERVERS, default="tanh",
                    help="DOSHFTSM's disturbance estimate: the paper's TANH DOB (5), off"
                         " (n̂ held at 0), or the extended state observer on the positions,"
                         " which also supplies every controller's rates (not the paper's)"
                         " (default: tanh; the offline study only: --over-bus runs its own"
                         " rows)")
    pp.add_argument("--out", default="paper-out", help="folder for the PNG figures"
                    " (default: ./paper-out)")
    pp.add_argument("--no-figures", action="store_true", help="skip the figures")
    _figure_flags(pp)
    pp.add_argument("--json", action="store_true", help="print machine-readable results")
    pp.add_argument("--workers", type=_positive_int, default=2,
                    help="processes to use (default: 2; 1: in this process)")
    pp.add_argument("--over-bus", action="store_true",
                    help="also run Table 2's scenarios through the lockstep HIL stack (virtual"
                         " rig, CAN bus, bridge, supervisor, run log) on the sim and rig-sim"
                         " profiles, with the ablation DOSHFTSM n̂=0; print them beside the"
                         " offline study (--mode/--velocity, default sampled/td), the run logs"
                         " and Figure 6 of each profile's bus run in --out")
    pp.set_defaults(func=_cmd_paper)

    ps = sub.add_parser("sim", help="the main job: the controller on the in-process virtual rig,"
                        " real time at 1 kHz, live status, summary and MCAP log")
    cli_args.add_common(ps, "sim")
    ps.add_argument("--lockstep", action="store_true",
                    help="lockstep clock: as fast as possible, bit-for-bit repeatable")
    ps.add_argument("--scenario", type=int, choices=(0, 1, 2),
                    help="the paper's disturbances on the virtual plant (default: the profile's)")
    ps.set_defaults(func=_verb("cmd_sim"))

    pr = sub.add_parser("run", help="the physical rig (or a rig process) on the bus;"
                        " interactive arming")
    cli_args.add_common(pr, "rig")
    pr.add_argument("--auto-arm", action="store_true",
                    help="arm without an operator key once the checks pass and the pendulum"
                         " is captured (scripts and tests)")
    pr.set_defaults(func=_verb("cmd_run"))

    pc = sub.add_parser("check", help="pre-flight checks only; never enables the drive")
    cli_args.add_common(pc, "rig")
    pc.add_argument("--timeout", type=_positive_float, default=3.0,
                    help="give up after this many s (default: 3)")
    pc.add_argument("--external", action="store_true",
                    help="check a rig on the bus even if the profile names a virtual one")
    pc.set_defaults(func=_verb("cmd_check"))

    prg = sub.add_parser("rig", help="a standalone virtual rig on a bus"
                         " (arguments as python -m virtual_rig --help)", add_help=False)
    prg.set_defaults(func=None)

    prp = sub.add_parser("replay", help="feed a run's received frames through a fresh"
                         " controller and supervisor; compare the commands")
    prp.add_argument("run", metavar="RUN.mcap", help="a run log written by the bridge")
    prp.add_argument("--json", action="store_true", help="print machine-readable results")
    prp.set_defaults(func=_cmd_replay)

    prep = sub.add_parser("report", help="figures and a summary of a run log;"
                          " two run logs: a comparison (B - A)")
    prep.add_argument("runs", nargs="+", metavar="RUN.mcap",
                      help="one run log, or two to compare (A B)")
    prep.add_argument("--out", help="folder for the figures and JSON"
                      " (default: ./report-<run> or ./report-<A>-vs-<B>)")
    prep.add_argument("--json", action="store_true",
                      help="print the summary (or the comparison) as JSON")
    _figure_flags(prep)
    prep.set_defaults(func=_cmd_report)

    pk = sub.add_parser("keygen", help="a new authentication key file (mode 0600) for"
                        " [auth] key_file; refuses to overwrite one")
    pk.add_argument("path", metavar="PATH", help="the key file to write")
    pk.add_argument("--force", action="store_true", help="replace an existing key file")
    pk.set_defaults(func=_verb("cmd_keygen"))

    pb = sub.add_parser("bench", help="benchmarks: per-update timings of each component")
    pb.add_argument("--json", action="store_true", help="print machine-readable results")
    pb.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")
    pb.add_argument("--only", action="append", metavar="NAME",
                    help="run only this benchmark (repeatable): machine, controller, codecs,"
                         " auth, rig, logging, live, full_stack, realtime, memory, paper")
    pb.add_argument("--check", action="store_true",
                    help="exit 1 when a row misses its target (for CI; the default only"
                         " reports, since a shared machine is noisy)")
    pb.set_defaults(func=_cmd_bench)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``hil``; returns the process exit status."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["rig"]:
        from hil.commands import cmd_rig

        return cmd_rig(argv[1:])
    args = parser.parse_args(argv)
    from hil.app import HilError
    from hil.runlog.errors import RunLogError

    try:
        status: int = args.func(args)
        return status
    except (ValueError, HilError, RunLogError, FileNotFoundError, FileExistsError,
            IsADirectoryError, NotADirectoryError,
            PermissionError) as exc:  # user errors: one clear line, no traceback
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before a run started (a run turns Ctrl-C into a stop)
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The ``hil`` program: :func:`main`, then exit with its status. A SIGINT, SIGTERM or
    SIGHUP after the run of ``hil sim``, ``run`` or ``check`` has stopped safely (an
    impatient operator's last Ctrl-C) is ignored, so the exit status stays the run's
    (:data:`hil.cli_args.AFTER_RUN`); ``main`` called as a function keeps the caller's
    handlers, and the other commands keep Python's Ctrl-C."""
    import signal

    cli_args.AFTER_RUN = signal.SIG_IGN
    sys.exit(main())


if __name__ == "__main__":
    entry()

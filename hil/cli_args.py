"""The command line's shared flags (``hil sim``, ``run``, ``check``) and their overrides:
light on purpose, so that ``hil --help`` and ``hil --version`` import no numpy, scipy or
python-can (the verbs import what they need when they run)."""

from __future__ import annotations

import argparse
from typing import Any

#: ``--observer`` choices: :data:`controller.registry.OBSERVERS` written out (tested).
OBSERVERS: tuple[str, ...] = ("tanh", "off", "eso")

#: What SIGINT, SIGTERM and SIGHUP do after a command's run: None brings the caller's
#: handlers back (``main`` called as a function, as the tests do). The ``hil`` program
#: (:func:`hil.cli.entry`) sets ``signal.SIG_IGN``: by then the run has stopped safely, its
#: log is closed and its summary printed, and the process is about to exit with the run's
#: status; an impatient operator's last Ctrl-C must not make that "interrupted" (130) or a
#: death by signal.
AFTER_RUN: Any = None


def add_common(p: argparse.ArgumentParser, default_profile: str) -> None:
    """Flags shared by sim, run and check; CLI values override the profile's."""
    p.add_argument("--profile", default=default_profile,
                   help="run profile: sim, rig-sim, rig, or a TOML path"
                        f" (default: {default_profile})")
    p.add_argument("--duration", type=float,
                   help="run length in s of the run's clock: wall time in real time (however"
                        " many cycles ran), simulated time in lockstep (0: until stopped)")
    # no choices here: the registry is the one list (controller/registry.py), and loading
    # it would import the controllers for --help; the config checks the name against it
    # and a wrong one is refused naming this flag and listing the registry's names
    p.add_argument("--controller", metavar="NAME",
                   help="a controller of the registry: hsm, hftsm, doshftsm, lqr, or one"
                        " added there (default: the profile's)")
    p.add_argument("--observer", choices=OBSERVERS,
                   help="how the law estimates its disturbance (default: the profile's;"
                        " tanh: the paper's (5); off: n̂ held at 0)")
    p.add_argument("--interface", help="python-can interface (virtual, socketcan, pcan, ...)")
    p.add_argument("--channel", help="python-can channel (vcan0, can0, ...)")
    p.add_argument("--bitrate", type=int,
                   help="bit/s, passed to python-can only when given here or in the profile"
                        " (otherwise python-can's configuration or the interface's default);"
                        " socketcan and virtual ignore it: set a SocketCAN bitrate with"
                        " `ip link set can0 type can bitrate 1000000`")
    p.add_argument("--ignore-can-config", action="store_true",
                   help="do not read ~/.canrc or can.conf")
    p.add_argument("--log", metavar="FILE.mcap", help="write the run log here")
    p.add_argument("--log-dir", help="folder for automatic log names (default: the profile's)")
    p.add_argument("--no-log", action="store_true", help="do not write a run log")
    p.add_argument("--live", action="store_true",
                   help="serve the run live on a Foxglove WebSocket server (the log's channels;"
                        " open it in Foxglove with docs/foxglove-layout.json)")
    p.add_argument("--live-port", type=int, help="its port (default: the profile's, 8765)")
    p.add_argument("--live-host", help="the address it binds (default: 127.0.0.1, this"
                                       " machine only: it has no authentication)")


#: The flag behind each override of :func:`overrides`, named in a config error.
FLAGS: dict[str, dict[str, str]] = {
    "run": {"duration": "--duration"},
    "controller": {"name": "--controller", "observer": "--observer"},
    "bus": {"interface": "--interface", "channel": "--channel", "bitrate": "--bitrate",
            "ignore_config": "--ignore-can-config"},
    "log": {"dir": "--log-dir", "path": "--log", "enabled": "--no-log", "live": "--live",
            "live_port": "--live-port", "live_host": "--live-host"},
}


def overrides(args: argparse.Namespace, **extra: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """CLI flags as config overrides (None means: not given)."""
    o: dict[str, dict[str, Any]] = {
        "run": {"duration": args.duration},
        "controller": {"name": args.controller, "observer": args.observer},
        "bus": {"interface": args.interface, "channel": args.channel, "bitrate": args.bitrate,
                "ignore_config": True if args.ignore_can_config else None},
        "log": {"dir": args.log_dir, "path": args.log, "enabled": False if args.no_log else None,
                "live": True if args.live else None, "live_port": args.live_port,
                "live_host": args.live_host},
    }
    for section, values in extra.items():
        o.setdefault(section, {}).update(values)
    return o



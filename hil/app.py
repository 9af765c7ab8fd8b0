"""Assemble a bridge from a :class:`hil.config.Config` and run it safely.

This is the one place that knows how the parts fit: the host bus, an in-process virtual
rig (``run.target = virtual``) or nothing (a real rig, or a rig in another process), the
clock, the controller, the drive adapter, the supervisor, the limiter and the run log.
"""

from __future__ import annotations

import json
import math
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import can

from controller.eso import ESOGains
from controller.model import CartPoleParams
from controller.observer import TanhGains
from controller.registry import make_controller
from drivers.adapters import create_drive, drive_protocol
from drivers.bus_hints import open_hint
from drivers.drive import DriveAdapter
from drivers.protocol import BITRATE, dbc_path
from drivers.secoc import HostAuth, KeyFileError, read_key
from hil.clock import CLOCKS, Clock, make_clock
from hil.config import Config
from hil.limits import CommandLimiter
from hil.loop import Bridge, BusLike, Peer, Recorder, TruthSource, TxTap
from hil.loop_stats import LoopStats
from hil.rtknobs import KnobReport, apply_knobs
from hil.runlog.records import truth_disturbance, truth_state
from hil.supervisor import (
    Event,
    Supervisor,
    default_monitors,
    make_model_observer,
    model_facts,
)
from virtual_rig.disturbance import PaperScenario
from virtual_rig.faults import load_schedule
from virtual_rig.rig import VirtualRig

#: The run log's attachment holding the effective configuration as JSON.
EFFECTIVE_CONFIG = "effective-config.json"


class HilError(RuntimeError):
    """A run cannot start (the message says why and what to do)."""


def open_bus(cfg: Config) -> can.BusABC:
    """The host's python-can bus, by python-can conventions.

    Only what the configuration sets is passed: python-can lets a keyword win over its
    configuration files and ``CAN_*`` environment variables, so an empty interface or
    channel, or a bitrate of 0, leaves that value to them (or to the interface's
    default). socketcan and virtual ignore a bitrate (SocketCAN's is set with ``ip link``).

    Raises:
        HilError: naming the interface and channel when the bus cannot be opened.
    """
    b = cfg.bus
    kwargs: dict[str, Any] = {"ignore_config": b.ignore_config}
    if b.interface:
        kwargs["interface"] = b.interface
    if b.channel:
        kwargs["channel"] = b.channel
    if b.bitrate:
        kwargs["bitrate"] = b.bitrate
    if not b.interface and b.ignore_config:
        raise HilError("no CAN interface: give --interface (socketcan, virtual, pcan, kvaser,"
                       " ...) and --channel, or set [bus] interface in the profile, or let"
                       " python-can's configuration choose (without --ignore-can-config)")
    try:
        return can.Bus(**kwargs)
    except KeyError as exc:  # python-can's configuration named no interface either
        raise HilError(f"no CAN interface: python-can's configuration has no {exc}; give"
                       " --interface and --channel, or set [bus] interface") from exc
    except (OSError, can.CanError, ValueError, ImportError, NotImplementedError) as exc:
        hint = open_hint(b.interface, b.channel, exc)
        raise HilError(f"cannot open the {b.interface} bus {b.channel!r}: {exc}{hint}") from exc


@dataclass
class Session:
    """Everything a run holds; :meth:`close` releases it all (idempotent)."""

    cfg: Config
    bridge: Bridge
    bus: can.BusABC
    rig: VirtualRig | None = None
    log: Any = None
    knobs: KnobReport | None = None
    closers: list[Callable[[], None]] = field(default_factory=list)
    log_stats: Any = None

    def close(self, stats: LoopStats | None = None) -> None:
        """Stop the rig thread, close the log (with the loop's statistics), shut buses."""
        if self.rig is not None:
            self.rig.stop()
        if self.log is not None:
            # exact, so that a replay recomputes every deadline bit for bit
            self.log.add_metadata("loop_clock", {"t0_s": repr(self.bridge.t0),
                                                 "period_s": repr(self.bridge.period),
                                                 "clock": self.bridge.clock.name})
            meta: dict[str, object] = dict(stats.as_flat()) if stats is not None else {}
            auth = getattr(self.bridge.drive, "auth", None)  # what was tagged, not the key
            if auth is not None:
                meta.update({f"auth.{k}": v for k, v in auth.as_dict().items()})
            if self.knobs is not None:
                meta.update({f"knob.{k}": v for k, v in self.knobs.results.items()})
            self.log_stats = self.log.close(meta)
            self.log = None
        if self.knobs is not None:
            self.knobs.restore()
            self.knobs = None
        while self.closers:
            fn = self.closers.pop()
            with suppress(Exception):
                fn()


def _truth_source(rig: VirtualRig) -> Callable[[], tuple[tuple[float, ...], tuple[float, ...]]]:
    # the rig's external force and torque inputs are not part of its truth record; their
    # effect is in n1 and n2 (the lumped disturbance the DOB estimates)
    def truth() -> tuple[tuple[float, ...], tuple[float, ...]]:
        s = rig.truth()
        return (truth_state(theta=s.theta, theta_dot=s.omega, x=s.x, x_dot=s.v, force=s.force),
                truth_disturbance(n1=s.n1, n2=s.n2))

    return truth


def auth_key(cfg: Config) -> bytes | None:
    """The key of ``[auth]``, or None when authentication is off.

    Raises:
        HilError: the key file cannot be used (the message names it and what to do).
    """
    if not cfg.auth.enabled:
        return None
    try:
        return read_key(cfg.auth.key_file)
    except KeyFileError as exc:
        raise HilError(f"{cfg.source}: [auth] key_file: {exc}") from None


def make_bridge(cfg: Config, bus: BusLike, clock: Clock, *, log: Recorder | None = None,
                peer: Peer | None = None, truth: TruthSource | None = None,
                received_times: bool | None = None) -> Bridge:
    """The bridge of a configuration on a bus and a clock: the controller (by name, from
    the registry), the drive adapter (by ``[drive] protocol``), the supervisor with its
    monitors and the limiter, as the configuration says (``hil replay`` builds the same,
    with ``received_times`` of the recorded run: see :class:`hil.loop.Bridge`).
    """
    if cfg.calibration is None:
        raise HilError(f"{cfg.source}: no [calibration] section; the bridge needs counts ↔ SI")
    period = cfg.run.period
    c = cfg.controller
    plant = CartPoleParams(m_c=c.m_c, m_p=c.m_p, L=c.L, g=c.g)
    controller = make_controller(c.name, plant, period, c.velocity,
                                 td_gains=TanhGains(R=c.td_R) if c.td_R else None,
                                 observer=c.observer,
                                 eso_gains=ESOGains(c.eso_omega_theta, c.eso_omega_x))
    protocol = cfg.drive.protocol
    # the configured limit, within what the protocol's current field can carry
    limit = min(cfg.supervisor.current_limit, drive_protocol(protocol).max_current_A)
    key = auth_key(cfg)
    options: dict[str, Any] = {} if key is None else {"auth": HostAuth(key)}

    def drive_factory(tap: TxTap) -> DriveAdapter:
        return create_drive(protocol, tap, current_limit_A=limit,  # type: ignore[arg-type]
                            clock=clock.now, **options)

    # the model monitors judge what the frames say against the controller's nominal model,
    # the calibration's resolutions and force constant (checked on load: hil.config)
    sup = cfg.supervisor_for_run()
    # the run's clock as its configuration says (a replay of it rebuilds the same)
    realtime = CLOCKS[cfg.run.clock].realtime
    facts = model_facts(sup, cfg.calibration, plant, realtime)
    return Bridge(bus, clock, controller, cfg.calibration, drive_factory,
                  Supervisor(sup, default_monitors(sup, facts)),
                  CommandLimiter(cfg.limits.slew_rate, period),
                  log=log, peer=peer, truth=truth,
                  read_timeout=cfg.run.read_timeout or None,
                  bitrate=cfg.bus.bitrate or BITRATE,  # unset: the DBC's, for the bus load
                  received_times=received_times,
                  model_observer=make_model_observer(sup, cfg.calibration, plant, realtime))



def build(cfg: Config, *, with_rig: bool | None = None, log_path: str | Path | None = None,
          lockstep: bool | None = None) -> Session:
    """Build a session from a configuration.

    Args:
        cfg: the configuration.
        with_rig: start an in-process virtual rig (default: ``run.target == "virtual"``).
        log_path: the log file (default: from ``[log]``); ignored when logging is off.
        lockstep: override ``run.clock``.

    Raises:
        HilError: the bus cannot be opened, or the configuration cannot run as asked.
    """
    if cfg.calibration is None:
        raise HilError(f"{cfg.source}: no [calibration] section; the bridge needs counts ↔ SI")
    use_rig = (cfg.run.target == "virtual") if with_rig is None else with_rig
    clock_name = cfg.run.clock if lockstep is None else ("lockstep" if lockstep else "realtime")
    clock = make_clock(clock_name, cfg.run.period, spin=cfg.realtime.spin)
    if not clock.realtime and not use_rig:  # nothing would answer a virtual-time SYNC
        raise HilError(f"{clock_name} needs the in-process virtual rig (run.target ="
                       " 'virtual')")
    closers: list[Callable[[], None]] = []
    bus = open_bus(cfg)
    closers.append(bus.shutdown)
    rig: VirtualRig | None = None
    log: Any = None
    try:
        if use_rig:
            rig = _virtual_rig(cfg, clock)
            closers.append(rig.close)
        if cfg.log.enabled:
            log = _run_log(cfg, clock, clock_name, use_rig, log_path)
        bridge = make_bridge(cfg, bus, clock, log=log, peer=rig,
                             truth=_truth_source(rig) if rig is not None else None)
    except BaseException:
        if log is not None:
            log.close()
        for fn in reversed(closers):
            with suppress(Exception):
                fn()
        raise
    return Session(cfg, bridge, bus, rig, log, None, closers)


def _virtual_rig(cfg: Config, clock: Clock) -> VirtualRig:
    """The in-process virtual rig of ``[rig]`` on a bus of its own."""
    rig_bus = open_bus(cfg)
    try:
        scenario = PaperScenario.by_number(cfg.rig.scenario) if cfg.rig.scenario else None
        faults = load_schedule(cfg.rig.faults) if cfg.rig.faults else None
        # the rig's clock follows the host's kind: virtual time steps on each SYNC
        # with [auth] on the in-process drive verifies with the host's key (else as its
        # profile says): a drive that checks nothing would make such a run test nothing
        return VirtualRig(rig_bus, cfg.rig.profile,
                          clock="realtime" if clock.realtime else "lockstep", faults=faults,
                          seed=cfg.rig.seed, period=cfg.run.period,
                          initial=(math.radians(cfg.rig.theta0_deg), 0.0, cfg.rig.x0, 0.0),
                          scenario=scenario, own_bus=True, hold=cfg.rig.hold_until_driven,
                          auth_key=auth_key(cfg))
    except BaseException:
        rig_bus.shutdown()
        raise


def _run_log(cfg: Config, clock: Clock, clock_name: str, use_rig: bool,
             log_path: str | Path | None) -> Any:
    """The run's MCAP log, with the profile file and the DBC attached, and the effective
    configuration (CLI overrides included) so that ``hil replay`` rebuilds what ran."""
    from hil.runlog import RunLog

    path = log_path if log_path is not None else (cfg.log.path or None)
    folder = Path(cfg.log.dir)
    if path is not None and Path(path).is_dir():
        raise HilError(f"--log {path} is a folder: give a file name (for instance"
                       f" {Path(path) / 'run.mcap'}), or --log-dir {path} for automatic names")
    if path is None and folder.exists() and not folder.is_dir():
        raise HilError(f"the log folder {folder} ([log] dir, --log-dir) is a file: give a"
                       " folder (it is created), or --log FILE.mcap, or --no-log")
    source = Path(cfg.source)
    log = RunLog(path, profile=cfg.run.profile, directory=cfg.log.dir,
                 config=source if source.is_file() else None, dbc=dbc_path(),
                 parameters={"controller": cfg.controller.name, "clock": clock_name,
                             "rig": cfg.rig.profile if use_rig else "external",
                             "interface": cfg.bus.interface, "channel": cfg.bus.channel,
                             "period_s": cfg.run.period},
                 now_ns=lambda: int(clock.now() * 1e9),
                 # the bridge ships after each cycle's command: no thread takes the GIL in
                 # the middle of a cycle
                 shipper="caller",
                 live=(cfg.log.live_host, cfg.log.live_port) if cfg.log.live else None)
    log.attach(EFFECTIVE_CONFIG, json.dumps(cfg.to_mapping(), indent=1).encode(),
               "application/json")
    return log


@contextmanager
def stop_on_signals(stop: threading.Event, after: Any = None) -> Iterator[list[int]]:
    """SIGINT, SIGTERM and SIGHUP (a closed terminal or ssh session) set ``stop`` (a
    controlled stop) instead of raising; afterwards the previous handlers come back, or
    ``after`` (e.g. ``signal.SIG_IGN``) is left in their place. Yields the signals
    received."""
    got: list[int] = []
    previous: dict[signal.Signals, Any] = {}

    def handler(signum: int, _frame: FrameType | None) -> None:
        got.append(signum)
        stop.set()

    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[s] = signal.signal(s, handler)
    try:
        yield got
    finally:
        for s, h in previous.items():
            signal.signal(s, h if after is None else after)


def run(session: Session, duration: float | None = None,
        on_status: Callable[[dict[str, Any]], None] | None = None,
        on_event: Callable[[Event], None] | None = None) -> LoopStats:
    """Run a built session to its end and release everything; always ends safe.

    The loop runs on the calling thread, and the real-time knobs of ``[realtime]``
    (SCHED_FIFO, CPU affinity, timer slack) are applied to that thread only.

    Raises:
        Whatever ended the loop abnormally, after the safe stop and the log's close.
    """
    cfg = session.cfg
    rt = cfg.realtime
    stats: LoopStats | None = None
    if session.bridge.clock.realtime:
        session.knobs = apply_knobs(rt.sched_fifo_priority, rt.cpu_affinity, rt.mlockall,
                                    rt.switch_interval, rt.timer_slack_ns, rt.gc_freeze)
    else:
        session.knobs = apply_knobs(gc_freeze=rt.gc_freeze)
    if session.log is not None:
        session.log.add_metadata("realtime_knobs", session.knobs.results)
    # The handlers stay until the session is closed: a signal during the log's drain
    # (which ends when the writer is done, or after 30 s without progress) must not cut
    # the close short and leave the rig, the bus and the knobs behind.
    with stop_on_signals(session.bridge.stop_event):
        try:
            stats = session.bridge.run(cfg.run.duration if duration is None else duration,
                                       on_status=on_status, on_event=on_event)
        finally:
            session.close(stats if stats is not None else session.bridge.stats)
    return stats

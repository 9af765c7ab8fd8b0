"""Run configuration: TOML files (stdlib ``tomllib``), validated on load.

A configuration is a handful of sections, each a frozen dataclass. Every error a user
can hit names where the value came from (the file, or the command-line flag that
overrode it), the ``[section] key``, the bad value and what is allowed::

    hil/profiles/sim.toml: [run] clock = 'wall': choose one of lockstep, realtime
    command line --duration: [run] duration = -1.0: must be a finite number >= 0

Unknown sections and keys are errors, so a typo never falls back to a default. Shipped
profiles live in ``hil/profiles/`` (``sim``, ``rig-sim``, ``rig``); ``load_config`` takes a
profile name or a path, and CLI flags override file values through ``overrides``.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from controller import registry
from controller.eso import ESOGains
from controller.model import CartPoleParams, NominalModel
from controller.observer import TanhGains
from drivers.adapters import DRIVE_ADAPTERS
from drivers.calibration import RigCalibration
from hil.clock import CLOCKS
from hil.supervisor import SupervisorConfig, model_facts
from virtual_rig.disturbance import PaperScenario


class ConfigError(ValueError):
    """A configuration file or value that is not allowed (the message says which)."""


def _choice(section: str, key: str, value: object, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"[{section}] {key} = {value!r}: choose one of {', '.join(allowed)}")


def _positive(section: str, key: str, value: float, zero_ok: bool = False) -> None:
    ok = math.isfinite(value) and (value >= 0 if zero_ok else value > 0)
    if not ok:
        raise ValueError(f"[{section}] {key} = {value!r}: must be a finite number "
                         + (">= 0" if zero_ok else "> 0"))


@dataclass(frozen=True, slots=True)
class RunSection:
    """[run]: what to run.

    Attributes:
        profile: the profile's name (used in the log file name).
        target: ``virtual`` (an in-process virtual rig) or ``external`` (a real rig, or a
            virtual rig in another process, on the bus).
        clock: ``realtime`` or ``lockstep`` (lockstep needs ``target = virtual``).
        period: control period, s.
        duration: run length, s of the run's clock (wall time in real time, simulated
            time in lockstep); 0 runs until stopped.
        read_timeout: how long a cycle waits for the ENCODER frame in real time, s
            (0: half a period).
    """

    profile: str = "custom"
    target: str = "virtual"
    clock: str = "realtime"
    period: float = 1e-3
    duration: float = 10.0
    read_timeout: float = 0.0

    def __post_init__(self) -> None:
        _choice("run", "target", self.target, ("virtual", "external"))
        _choice("run", "clock", self.clock, tuple(CLOCKS))
        _positive("run", "period", self.period)
        _positive("run", "duration", self.duration, zero_ok=True)
        if 0 < self.duration < self.period:
            raise ValueError(f"[run] duration = {self.duration!r} s: shorter than one period"
                             f" ({self.period} s), it would run no cycle; give at least a"
                             " period, or 0 to run until stopped")
        _positive("run", "read_timeout", self.read_timeout, zero_ok=True)
        if self.read_timeout >= self.period:
            raise ValueError(f"[run] read_timeout = {self.read_timeout!r}: must be shorter than"
                             f" the period ({self.period} s), or 0 for half a period")
        if not CLOCKS[self.clock].realtime and self.target != "virtual":
            raise ValueError(f"[run] clock = {self.clock!r} needs target = 'virtual': a real rig"
                             " (or another process) does not wait for us")


@dataclass(frozen=True, slots=True)
class BusSection:
    """[bus]: the python-can bus (python-can conventions; empty values defer to
    python-can's own configuration: environment variables and ``can.conf``).

    Attributes:
        interface: python-can interface name (``virtual``, ``socketcan``, ``pcan``, ...).
        channel: interface channel (``vcan0``, ``can0``, ``PCAN_USBBUS1``, ...).
        bitrate: bit/s, passed to python-can only when set (> 0); 0 leaves it to
            python-can's configuration, or to the interface's own default. Interfaces
            whose bitrate is set outside the program ignore it: socketcan (``ip link set
            can0 type can bitrate ...``) and the in-process ``virtual`` bus.
        ignore_config: do not read ``~/.canrc``/``can.conf`` (tests set it).
    """

    interface: str = "virtual"
    channel: str = "pendulum-hil"
    bitrate: int = 0
    ignore_config: bool = False

    def __post_init__(self) -> None:
        if self.bitrate < 0:
            raise ValueError(f"[bus] bitrate = {self.bitrate!r}: must be a positive integer"
                             " (bit/s), or 0 to leave it to python-can's configuration")
        if self.interface == "udp_multicast":
            raise ValueError("[bus] interface = 'udp_multicast': refused, its traffic leaves the"
                             " host; use socketcan/vcan or the in-process 'virtual' interface")


@dataclass(frozen=True, slots=True)
class DriveSection:
    """[drive]: the drive's CAN protocol.

    Attributes:
        protocol: the drive adapter (:data:`drivers.adapters.DRIVE_ADAPTERS`): ``rig``, the
            rig's own protocol (``drivers/pendulum_rig.dbc``).
    """

    protocol: str = "rig"

    def __post_init__(self) -> None:
        _choice("drive", "protocol", self.protocol, tuple(DRIVE_ADAPTERS))


@dataclass(frozen=True, slots=True)
class RigSection:
    """[rig]: the in-process virtual rig (``run.target = virtual``).

    Attributes:
        profile: virtual-rig profile name (``paper``, ``rig``) or path.
        theta0_deg: initial pendulum angle, degrees (paper convention).
        x0: initial cart position, m.
        scenario: the paper's disturbances on the plant: 0 none, 1 or 2.
        faults: path of a fault-injection schedule, or empty.
        seed: random seed of sensor noise and faults.
        hold_until_driven: emulate the operator's hand holding the pendulum at its start
            until the drive applies its first non-zero current.
    """

    profile: str = "paper"
    theta0_deg: float = -30.0
    x0: float = 0.0
    scenario: int = 0
    faults: str = ""
    seed: int = 0
    hold_until_driven: bool = True

    def __post_init__(self) -> None:
        if self.scenario not in (0, 1, 2):
            raise ValueError(f"[rig] scenario = {self.scenario!r}: choose one of 0, 1, 2")
        if not (math.isfinite(self.theta0_deg) and abs(self.theta0_deg) <= 180):
            raise ValueError(f"[rig] theta0_deg = {self.theta0_deg!r}: must be in [-180, 180]")
        if not math.isfinite(self.x0):
            raise ValueError(f"[rig] x0 = {self.x0!r}: must be a finite number, m")


@dataclass(frozen=True, slots=True)
class ControllerSection:
    """[controller]: which controller, and where its rates come from.

    Attributes:
        name: a name of :func:`controller.registry.names` (its Table 1 preset).
        velocity: ``td`` (TANH differentiators on the encoder positions; the only choice
            on a rig, whose encoders report positions only).
        td_R: the tracking differentiators' speed factor R, 1/s; 0 (the default) derives
            it from ``[run] period`` (:func:`controller.observer.tracking_gains`: 89 /s at
            1 kHz).
        observer: how the law estimates its disturbance, one of
            :data:`controller.registry.OBSERVERS`: ``tanh`` as the paper gives it, ``off``
            holds DOSHFTSM's n̂ at 0 (the ablation: what the observer buys), ``eso`` the
            extended state observers of :mod:`controller.eso` (rates and n̂; not the
            paper's).
        eso_omega_theta, eso_omega_x: the ESOs' bandwidths, rad/s (``observer = "eso"``).
        m_c, m_p, L, g: the nominal model (34) the controller assumes (kg, kg, m, m/s²);
            the paper's values by default.
    """

    name: str = "doshftsm"
    velocity: str = "td"
    # The paper's numbers live once, in controller/: Table 1's R and the Section 4 plant.
    td_R: float = 0.0
    observer: str = "tanh"
    eso_omega_theta: float = ESOGains().omega_theta
    eso_omega_x: float = ESOGains().omega_x
    m_c: float = CartPoleParams.paper().m_c
    m_p: float = CartPoleParams.paper().m_p
    L: float = CartPoleParams.paper().L
    g: float = CartPoleParams.paper().g

    def __post_init__(self) -> None:
        _choice("controller", "name", self.name, registry.names())
        _choice("controller", "velocity", self.velocity, ("td",))
        _choice("controller", "observer", self.observer, registry.OBSERVERS)
        _positive("controller", "td_R", self.td_R, zero_ok=True)
        for key in ("eso_omega_theta", "eso_omega_x", "m_c", "m_p", "L", "g"):
            _positive("controller", key, getattr(self, key))


@dataclass(frozen=True, slots=True)
class LimitsSection:
    """[limits]: the last stage before encoding.

    Attributes:
        slew_rate: largest |di/dt| of the command, A/s.
    """

    slew_rate: float = 2000.0

    def __post_init__(self) -> None:
        if not self.slew_rate > 0:
            raise ValueError(f"[limits] slew_rate = {self.slew_rate!r}: must be > 0 A/s")


@dataclass(frozen=True, slots=True)
class LogSection:
    """[log]: the MCAP run log.

    Attributes:
        enabled: write a log.
        dir: folder of ``<timestamp>-<profile>.mcap`` files.
        path: an explicit file path instead (empty: automatic name in ``dir``).
        live: also serve the log's channels live on a Foxglove WebSocket server
            (:mod:`hil.live`), from the log's writer process.
        live_host: the address it binds (``127.0.0.1``: this machine only; it has no
            authentication).
        live_port: its TCP port (0: any free one).
    """

    enabled: bool = True
    dir: str = "runs"
    path: str = ""
    live: bool = False
    live_host: str = "127.0.0.1"
    live_port: int = 8765

    def __post_init__(self) -> None:
        if not 0 <= self.live_port <= 65535:
            raise ValueError(f"[log] live_port = {self.live_port!r}: a TCP port, 0-65535")
        if self.live and not self.enabled:
            raise ValueError("[log] live = true needs the run log (enabled = true; drop"
                             " --no-log): the live view is served from the log's writer")
        if self.live and not self.live_host:
            raise ValueError("[log] live_host is empty: give an address (127.0.0.1)")


@dataclass(frozen=True, slots=True)
class RealtimeSection:
    """[realtime]: optional real-time knobs, applied when permitted (the log says which).

    Attributes:
        sched_fifo_priority: SCHED_FIFO priority 1..99 for the loop's thread (the thread
            that runs the bridge; not the other threads, nor the log writer's process),
            0 = leave as is.
        cpu_affinity: CPUs to pin the loop's thread to, empty = leave as is.
        mlockall: lock the process's current and future memory (no page faults in the
            loop).
        switch_interval: the interpreter's GIL switch interval during the run, s.
        spin: how long before each deadline the wait stops sleeping and spins, s (the
            OS sleep overshoots by up to a few hundred µs on a busy VM), at most the
            period; ``spin = period`` never sleeps (busy-waits, one core at 100 %). On a
            VM a sleeping vCPU is slow to wake (``hil sim`` on a 2-core VM: wake jitter
            p99 34-80 µs and 0.2-0.6 % overruns with 0.4 ms, 11-30 µs and ~0.1 % spinning
            the whole period). Not above half the period with SCHED_FIFO (the kernel
            throttles a real-time task that never sleeps).
        timer_slack_ns: the loop thread's timer slack (PR_SET_TIMERSLACK), ns; 0 = leave it
            (the Linux default of 50 µs makes every sleep that much later).
        gc_freeze: collect and freeze what exists before the loop, and pause the cyclic
            garbage collector while it runs (the loop makes no reference cycles; a full
            collection can stall a cycle for milliseconds).
    """

    sched_fifo_priority: int = 0
    cpu_affinity: tuple[int, ...] = ()
    mlockall: bool = False
    switch_interval: float = 0.0005
    spin: float = 0.0004
    timer_slack_ns: int = 1
    gc_freeze: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.sched_fifo_priority <= 99:
            raise ValueError(f"[realtime] sched_fifo_priority = {self.sched_fifo_priority!r}:"
                             " must be 0 (off) or 1..99")
        if any(c < 0 for c in self.cpu_affinity):
            raise ValueError(f"[realtime] cpu_affinity = {list(self.cpu_affinity)!r}: CPU"
                             " numbers must be >= 0")
        _positive("realtime", "switch_interval", self.switch_interval)
        _positive("realtime", "spin", self.spin, zero_ok=True)
        if self.timer_slack_ns < 0:
            raise ValueError(f"[realtime] timer_slack_ns = {self.timer_slack_ns!r}: must be"
                             " >= 0 (0 = leave it)")


@dataclass(frozen=True, slots=True)
class AuthSection:
    """[auth]: authenticated commands (``drivers.secoc``; the DBC documents the layout).

    Attributes:
        enabled: tag every CURRENT_CMD and ESTOP_HOST for the drive's session (learnt from
            DRIVE_SESSION); the drive must hold the same key. An in-process virtual rig
            then verifies with this key too. Off: tags are 0.
        key_file: the key file (``hil keygen PATH``), 32 bytes as 64 hex digits, readable
            by its owner only. A relative path is taken from the folder of the profile
            file that names it (:func:`load_config` stores it resolved).
    """

    enabled: bool = False
    key_file: str = ""

    def __post_init__(self) -> None:
        if self.enabled and not self.key_file.strip():
            raise ValueError("[auth] enabled = true needs key_file = the path of a key file"
                             " (make one with `hil keygen PATH`, and give the drive the same"
                             " key)")


@dataclass(frozen=True)
class Config:
    """A whole run configuration."""

    run: RunSection = field(default_factory=RunSection)
    bus: BusSection = field(default_factory=BusSection)
    drive: DriveSection = field(default_factory=DriveSection)
    rig: RigSection = field(default_factory=RigSection)
    controller: ControllerSection = field(default_factory=ControllerSection)
    calibration: RigCalibration | None = None
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    limits: LimitsSection = field(default_factory=LimitsSection)
    log: LogSection = field(default_factory=LogSection)
    realtime: RealtimeSection = field(default_factory=RealtimeSection)
    auth: AuthSection = field(default_factory=AuthSection)
    #: where it came from, and its text (for the log's attachment)
    source: str = "<defaults>"
    text: str = ""

    def plant(self) -> CartPoleParams:
        """The nominal model (34) the controller assumes (``[controller]``)."""
        c = self.controller
        return CartPoleParams(m_c=c.m_c, m_p=c.m_p, L=c.L, g=c.g)

    def supervisor_for_run(self) -> SupervisorConfig:
        """``[supervisor]``, with the model's absolute tolerances widened by what an
        in-process virtual rig's scenario adds on purpose: the tolerance is what the
        model leaves out of θ̈ and ẍ, and a scenario's disturbances and cart force
        (through (34)'s b at upright, with the relative tolerance) are left out by design.
        A host on a real rig, or on a rig in another process, takes its tolerances from
        the profile alone."""
        sup = self.supervisor
        if self.run.target != "virtual" or not self.rig.scenario:
            return sup
        n1, n2, force = PaperScenario.by_number(self.rig.scenario).bounds()
        _, b1, _, b2 = NominalModel(self.plant()).terms(0.0, 0.0)
        return replace(
            sup, model_accel_tol_theta=sup.model_accel_tol_theta + n1
            + (1 + sup.model_rel_tol_theta) * b1 * force,
            model_accel_tol_x=sup.model_accel_tol_x + n2
            + (1 + sup.model_rel_tol_x) * b2 * force)

    def to_mapping(self) -> dict[str, Any]:
        """Every section and key as plain TOML/JSON values: the effective configuration,
        CLI overrides included; :func:`from_mapping` of it gives this config back."""
        out: dict[str, Any] = {}
        for name in _SECTIONS:
            section = asdict(getattr(self, name))
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in section.items()}
        if self.calibration is not None:
            out["calibration"] = asdict(self.calibration)
        return out


_SECTIONS: dict[str, type] = {
    "run": RunSection,
    "bus": BusSection,
    "drive": DriveSection,
    "rig": RigSection,
    "controller": ControllerSection,
    "supervisor": SupervisorConfig,
    "limits": LimitsSection,
    "log": LogSection,
    "realtime": RealtimeSection,
    "auth": AuthSection,
}


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(section: str, key: str, value: Any, tp: Any) -> Any:
    """Check a TOML value against a dataclass field type (bool, int, float, str, tuple)."""
    origin = typing.get_origin(tp)
    if origin is dict:  # a sub-table of names to strings ([supervisor.reactions])
        _, value_tp = typing.get_args(tp)
        if not isinstance(value, Mapping):
            raise ValueError(f"[{section}] {key} = {value!r}: must be a table"
                             f" ([{section}.{key}])")
        return {str(k): _coerce(section, f"{key}.{k}", v, value_tp) for k, v in value.items()}
    if origin is tuple:
        (item,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
        if not isinstance(value, list):
            raise ValueError(f"[{section}] {key} = {value!r}: must be a list of {item.__name__}")
        return tuple(_coerce(section, f"{key}[{i}]", v, item) for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"unsupported field type {tp}")  # no optional fields in sections
    ok: bool
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if ok:
            value = float(value)
            if not math.isfinite(value):  # TOML has nan and inf; no field means them
                raise ValueError(f"[{section}] {key} = {value!r}: must be a finite number")
    elif tp is str:
        ok = isinstance(value, str)
    else:
        raise TypeError(f"unsupported field type {tp}")
    if not ok:
        raise ValueError(f"[{section}] {key} = {value!r}: must be {_type_name(tp)}")
    return value


class _KeyError(ValueError):
    """A value error caused by one ``[section] key`` (so it can be blamed on its origin)."""

    def __init__(self, message: str, section: str, key: str) -> None:
        super().__init__(message)
        self.section = section
        self.key = key


def _build(section: str, cls: type, table: Mapping[str, Any], base: Any) -> Any:
    hints = typing.get_type_hints(cls)
    allowed = [f.name for f in fields(cls)]
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise _KeyError(f"[{section}] unknown key(s) {unknown}; allowed keys are {allowed}",
                        section, unknown[0])
    values: dict[str, Any] = {}
    for k, v in table.items():
        try:
            values[k] = _coerce(section, k, v, hints[k])
        except ValueError as exc:
            raise _KeyError(str(exc), section, k) from None
    try:
        return replace(base, **values)
    except ValueError as exc:
        msg = str(exc)
        # SupervisorConfig words its errors as "supervisor.key = ..."
        if msg.startswith(f"{section}."):
            msg = f"[{section}] " + msg[len(section) + 1:]
        raise ValueError(msg) from None


def _check_estimators(c: ControllerSection, period: float) -> None:
    """The controller's estimators must be stable at the run's period (checked on load,
    so that a bad profile fails before any bus is opened)."""
    if c.observer == "eso":
        try:
            ESOGains(c.eso_omega_theta, c.eso_omega_x).check_sample_period(period)
        except ValueError as exc:
            raise ValueError(f"[controller] eso bandwidths at [run] period = {period} s: "
                             f"{exc}") from None
    if c.td_R:
        try:
            TanhGains(R=c.td_R).check_sample_period(period, "TanhTD")
        except ValueError as exc:
            raise ValueError(f"[controller] td_R = {c.td_R} at [run] period = {period} s: "
                             f"{exc}") from None


def _check_spin(rt: RealtimeSection, period: float) -> None:
    if rt.spin > period:
        raise ValueError(f"[realtime] spin = {rt.spin!r} s: at most [run] period = {period} s "
                         "(spin = period busy-waits the whole period)")
    if rt.sched_fifo_priority > 0 and rt.spin > 0.5 * period:
        raise ValueError(
            f"[realtime] spin = {rt.spin!r} s with sched_fifo_priority = "
            f"{rt.sched_fifo_priority}: a SCHED_FIFO thread that spins more than half of "
            f"its {period} s period starves the other tasks of its CPU and is throttled by "
            "the kernel (sched_rt_runtime_us: stalls of tens of ms); lower spin to at most "
            f"{0.5 * period} s or set sched_fifo_priority = 0")


#: An error message's leading ``[section] key`` (every rule's message starts with it) and
#: the other keys it names (``target = 'virtual'``).
_LEADING_KEY = re.compile(r"\[(\w+)\] (\w+)")
_NAMED_KEY = re.compile(r"\b(\w+) = ")


def _blame(exc: ValueError, source: str, origins: Mapping[tuple[str, str], str]) -> str:
    """``exc``'s message prefixed with where the offending value came from: ``source``,
    or the origin of the ``[section] key`` it names (e.g. ``command line --duration``).
    A rule between two keys of different origins names the other one's origin too."""
    msg = str(exc)
    if isinstance(exc, _KeyError):
        section, key = exc.section, exc.key
    elif (m := _LEADING_KEY.match(msg)) is not None:
        section, key = m.group(1), m.group(2)
    else:
        return f"{source}: {msg}"
    where = origins.get((section, key), source)
    others = [f"{k} from {origins.get((section, k), source)}"
              for k in dict.fromkeys(_NAMED_KEY.findall(msg))
              if k != key and origins.get((section, k), source) != where
              and (section, k) in origins]
    return f"{where}: {msg}" + (f" ({'; '.join(others)})" if others else "")


def from_mapping(data: Mapping[str, Any], source: str = "<mapping>", text: str = "",
                 base: Config | None = None,
                 origins: Mapping[tuple[str, str], str] | None = None) -> Config:
    """Build and validate a :class:`Config` from parsed TOML.

    Args:
        data: section → key → value.
        source: where ``data`` came from (a file's path), named in errors.
        text: the source's text (kept for the run log).
        base: the configuration ``data`` changes (default: the defaults).
        origins: ``(section, key)`` → where that value came from instead of ``source``
            (e.g. ``"command line --duration"``), named in its errors.

    Raises:
        ConfigError: naming the value's origin, the section, the key, the value and the
            rule.
    """
    cfg = base if base is not None else Config()
    try:
        unknown = [k for k in data if k not in _SECTIONS and k != "calibration"]
        if unknown:
            raise ValueError(f"unknown section(s) {unknown}; allowed are "
                             f"{[*_SECTIONS, 'calibration']}")
        built: dict[str, Any] = {}
        for name, cls in _SECTIONS.items():
            table = data.get(name, {})
            if not isinstance(table, Mapping):
                raise ValueError(f"[{name}] must be a table")
            base_section = getattr(cfg, name)
            if name == "supervisor":  # judged at the run's period (its limits in periods)
                base_section = replace(base_section, period=built["run"].period)
            built[name] = _build(name, cls, table, base_section)
        calib = cfg.calibration
        if "calibration" in data:
            calib = RigCalibration.from_mapping(data["calibration"])
        if built["supervisor"].period != built["run"].period:
            built["supervisor"] = replace(built["supervisor"], period=built["run"].period)
        _check_spin(built["realtime"], built["run"].period)
        _check_estimators(built["controller"], built["run"].period)
        cfg = Config(**built, calibration=calib, source=source, text=text)
        if calib is not None:  # the quick stop must guarantee a deceleration (the model's)
            try:
                model_facts(cfg.supervisor_for_run(), calib, cfg.plant())
            except ValueError as exc:  # worded "supervisor.key = ..."
                raise ValueError(f"[supervisor] {str(exc).removeprefix('supervisor.')}") from None
    except ValueError as exc:
        raise ConfigError(_blame(exc, source, origins or {})) from None
    return cfg


def bundled_profiles() -> list[str]:
    """Names of the shipped run profiles (``hil/profiles/*.toml``)."""
    folder = resources.files("hil.profiles")
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                  if p.name.endswith(".toml"))


def profile_path(name_or_path: str | os.PathLike[str]) -> Path:
    """The file of a profile name or path.

    Raises:
        ConfigError: for an unknown name (listing the shipped ones) or a missing file.
    """
    text = os.fspath(name_or_path)
    if os.sep in text or text.endswith(".toml"):
        p = Path(text)
        if not p.is_file():
            raise ConfigError(f"{text}: no such configuration file")
        return p
    if text not in bundled_profiles():
        raise ConfigError(f"unknown profile {text!r}; shipped profiles are "
                          f"{', '.join(bundled_profiles())}, or give a path to a .toml file")
    return Path(str(resources.files("hil.profiles").joinpath(f"{text}.toml")))


#: What an override is blamed on when ``flags`` does not name its flag.
COMMAND_LINE = "command line"


def load_config(name_or_path: str | os.PathLike[str],
                overrides: Mapping[str, Mapping[str, Any]] | None = None,
                flags: Mapping[str, Mapping[str, str]] | None = None) -> Config:
    """Load a profile by name or path, then apply ``overrides`` (section → key → value,
    from CLI flags; None means "not given"), validating the result.

    Args:
        name_or_path: a shipped profile's name, or a TOML file.
        overrides: values that win over the file's.
        flags: section → key → the flag that gave the override (``"--duration"``), so
            that an error in it names the flag (``command line --duration: [run] ...``);
            an override without one is blamed on ``command line``.

    Raises:
        ConfigError: the file is missing or malformed, or a value is not allowed (named
            with the file, or with the flag if it came from the command line).
    """
    path = profile_path(name_or_path)
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    merged: dict[str, Any] = {k: dict(v) if isinstance(v, Mapping) else v for k, v in data.items()}
    origins: dict[tuple[str, str], str] = {}
    for section, values in (overrides or {}).items():
        merged.setdefault(section, {})
        if not isinstance(merged[section], dict):
            raise ConfigError(f"{path}: [{section}] must be a table")
        given = {k: v for k, v in values.items() if v is not None}
        merged[section].update(given)
        named = (flags or {}).get(section, {})
        for k in given:
            origins[(section, k)] = f"{COMMAND_LINE} {named[k]}" if k in named else COMMAND_LINE
    cfg = from_mapping(merged, str(path), text, origins=origins)
    key = cfg.auth.key_file
    if key and not Path(key).is_absolute():  # next to the profile that names it
        cfg = replace(cfg, auth=replace(cfg.auth, key_file=str(path.parent.resolve() / key)))
    return cfg

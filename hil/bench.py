"""``hil bench``: benchmarks with targets from the issues (medians; the machine is noisy).

Each micro-benchmark times batches of calls with ``time.perf_counter_ns`` and reports
the median over batches of the mean time per call, with the 90th percentile beside it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import can

from controller.contract import Measurement, command
from controller.model import CartPoleParams
from controller.observer import TanhGains
from controller.registry import make_controller, names
from drivers.inproc_bus import INTERFACE as INPROC
from hil.loop_stats import nearest_rank

#: The in-process buses the bus-bound rows are measured on, side by side: python-can's
#: own (the default everywhere) and the project's copy-light one (``drivers.inproc_bus``).
BUSES = ("virtual", INPROC)
#: The label of each bus's ``send`` and what it copies.
_SEND_LABEL = {"virtual": "VirtualBus.send (its deepcopy inside)",
               INPROC: "InprocBus.send (its slot-copy inside)"}


@dataclass
class BenchResult:
    """One benchmark: median and p90 of the per-call time, and its target if any."""

    name: str
    unit: str
    median: float
    p90: float
    target: float | None
    batches: int
    calls_per_batch: int

    @property
    def ok(self) -> bool | None:
        """Whether the median meets the target (None without one)."""
        return None if self.target is None else self.median <= self.target


def time_batches(fn: Callable[[], None], calls: int, batches: int) -> list[float]:
    """Per-call times in µs: the mean of each of ``batches`` batches of ``calls`` calls.

    ``fn`` runs one whole batch of ``calls`` operations (so that loop overhead is the
    caller's choice).
    """
    out = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        fn()
        out.append((time.perf_counter_ns() - t0) / calls / 1000.0)
    return out


def _summary(name: str, samples: list[float], target: float | None, calls: int,
             unit: str = "us") -> BenchResult:
    s = sorted(samples)
    return BenchResult(name, unit, statistics.median(s), nearest_rank(s, 0.9), target,
                       len(s), calls)


def _measurements(n: int) -> list[Measurement]:
    # A balancing-like trajectory: small angle and cart oscillations with their rates.
    return [
        Measurement(0.05 * math.sin(0.013 * k), 0.1 * math.cos(0.007 * k),
                    0.65 * math.cos(0.013 * k), -0.7 * math.sin(0.007 * k))
        for k in range(n)
    ]


def bench_controllers(quick: bool) -> list[BenchResult]:
    """One ``update`` + ``report_applied`` per call, per controller."""
    calls, batches = (200, 15) if quick else (2000, 41)
    ms = _measurements(calls)
    cases = [
        ("controller.update DOSHFTSM (2 TD + 2 DOB)", "doshftsm", "td", 10.0),
        ("controller.update DOSHFTSM (measured rates)", "doshftsm", "measured", None),
        ("controller.update HSM", "hsm", "measured", 5.0),
        ("controller.update HFTSM", "hftsm", "measured", 5.0),
        ("controller.update LQR", "lqr", "measured", None),
    ]
    # The cases above carry the issues' targets; a controller added to the registry
    # without one is still timed.
    covered = {name for _, name, _, _ in cases}
    cases += [(f"controller.update {name}", name, "measured", None)
              for name in names() if name not in covered]
    out = []
    for label, name, vel, target in cases:
        c = make_controller(name, CartPoleParams.paper(), 1e-3, vel)
        c.reset(ms[0])
        update = c.update
        report = c.report_applied

        def run(update: Callable[[Measurement], Any] = update,
                report: Callable[[float], None] = report) -> None:
            for m in ms:
                report(update(m).u)

        out.append(_summary(label, time_batches(run, calls, batches), target, calls))
    return out


def bench_paper(quick: bool) -> list[BenchResult]:
    """Wall time of a whole ``hil paper`` run with figures, in a fresh process."""
    runs = 1 if quick else 3
    samples = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(runs):
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "hil.cli", "paper", "--out", tmp, "--json"],
                check=True, stdout=subprocess.DEVNULL,
            )
            samples.append(time.perf_counter() - t0)
    return [_summary("hil paper (all scenarios, controllers, figures)", samples, 10.0, 1, "s")]


def bench_codecs(quick: bool) -> list[BenchResult]:
    """drivers' hand codecs: every encode and decode (target <= 3 µs each)."""
    from drivers.bench import codec_timings

    t = codec_timings(batch=500 if quick else 2000, repeats=5 if quick else 15)
    return [BenchResult(f"codec {k}", "us", v, v, 3.0, 0, 0) for k, v in t.items()]


def bench_auth(quick: bool) -> list[BenchResult]:
    """Authenticated commands (``drivers.secoc``): what one frame costs the host (sign) and
    the drive (verify), beside the tag alone and the stdlib's one-shot ``hmac.new``."""
    from drivers.bench import auth_timings

    t = auth_timings(batch=500 if quick else 2000, repeats=5 if quick else 15)
    label = {
        "sign_current_cmd": "auth: sign a CURRENT_CMD (freshness, tag, CRC again)",
        "verify_current_cmd": "auth: verify a CURRENT_CMD (freshness, tag, compare)",
        "tag": "  the tag alone (two copies of precomputed SHA-256 states)",
        "tag_hmac_new": "  the same tag by hmac.new per frame (not used; comparison)",
    }
    return [BenchResult(label[k], "us", v, v, None, 0, 0) for k, v in t.items()]


def bench_rig(quick: bool) -> list[BenchResult]:
    """The virtual rig's work per period, its physics alone, and lockstep exchanges over
    each in-process bus (:data:`BUSES`), bare and with the rig."""
    from virtual_rig.bench import exchange_timings, physics_timings, rig_timings

    r = rig_timings(batches=8 if quick else 30)
    p = physics_timings(batches=10 if quick else 50)
    cycles, repeats = (500, 3) if quick else (3000, 7)
    # interleaved, so that each bus's runs fall in the same minutes as the other's
    runs = [(bus, bare_exchange(cycles, bus)) for _ in range(repeats) for bus in BUSES]
    out = []
    for bus in BUSES:
        bare = sorted(us for b, us in runs if b == bus)
        bare_us = statistics.median(bare)
        out += [
            BenchResult(f"bare exchange SYNC→ENCODER→CURRENT_CMD, codecs, {bus}", "us",
                        bare_us, bare[-1], 50.0, 0, 0),
            BenchResult(f"  {bus}: cycles/s (target >= 20000)", "/s", 1e6 / bare_us,
                        1e6 / bare_us, None, 0, 0),
        ]
    out += [
        BenchResult("rig work per 1 ms period (off the stops)", "us", r["rig_period"],
                    r["rig_period"], 20.0, 0, 0),
        BenchResult("  of which physics (RK4 sub-steps)", "us", r["physics_only"],
                    r["physics_only"], None, 0, 0),
    ]
    physics = [("rig_free", "physics alone per period: rig profile, off the stops"),
               ("rig_free_with_truth", "  with its truth record"),
               ("rig_scenario2", "  with the paper's scenario 2 disturbance"),
               ("rig_in_contact", "  pressed against an end stop"),
               ("paper", "  paper profile (ideal actuator, no friction)")]
    out += [BenchResult(label, "us", p[k], p[k], None, 0, 0) for k, label in physics]
    for bus in BUSES:
        e = exchange_timings(cycles=cycles, repeats=repeats, interface=bus)
        out += [
            BenchResult(f"lockstep exchange with the rig's whole work, {bus}", "us",
                        e["cycle_us"], e["cycle_us"], None, 0, 0),
            BenchResult(f"  {bus}: cycles/s", "/s", e["cycles_per_s"], e["cycles_per_s"],
                        None, 0, 0),
            BenchResult(f"  of which the {bus} bus alone (3 sends, recvs)", "us",
                        e["bus_only_cycle_us"], e["bus_only_cycle_us"], None, 0, 0),
            BenchResult(f"  one {_SEND_LABEL[bus]}", "us", e["bus_send_us"],
                        e["bus_send_us"], None, 0, 0),
        ]
    return out


def bare_exchange(cycles: int, interface: str = "virtual") -> float:
    """µs per cycle of the bare protocol exchange over an in-process python-can bus: the
    host encodes and sends SYNC; a responder (the sensor and drive nodes' protocol work,
    no physics) receives and judges it, encodes and sends ENCODER; the host receives and
    judges that, encodes and sends CURRENT_CMD; the responder receives and judges it.

    Args:
        cycles: cycles timed.
        interface: ``virtual`` (python-can's) or ``inproc`` (:mod:`drivers.inproc_bus`).
    """
    import can

    from drivers.frames import FrameReceiver, FrameTransmitter

    ch = f"bench-bare-{os.getpid()}-{time.monotonic_ns()}"
    host = can.Bus(interface=interface, channel=ch, ignore_config=True)
    node = can.Bus(interface=interface, channel=ch, ignore_config=True)
    try:
        htx, hrx = FrameTransmitter(), FrameReceiver(["ENCODER"])
        ntx, nrx = FrameTransmitter(), FrameReceiver(["SYNC", "CURRENT_CMD"])
        t0 = time.perf_counter_ns()
        for k in range(cycles):
            host.send(htx.sync(k & 0xFF))
            msg = node.recv(0)
            assert msg is not None
            nrx.receive(msg)
            node.send(ntx.encoder(0, k & 0xFF, 1234, -5678)[0])
            msg = host.recv(0)
            assert msg is not None
            hrx.receive(msg)
            host.send(htx.current_cmd(True, False, False, 100, switch_on=True)[0])
            msg = node.recv(0)
            assert msg is not None
            nrx.receive(msg)
        return (time.perf_counter_ns() - t0) / cycles / 1000.0
    finally:
        host.shutdown()
        node.shutdown()


def _session(profile: str, clock: str, log_dir: str | None, interface: str = "virtual",
             live: bool = False) -> Any:
    from hil import app
    from hil.config import load_config

    o: dict[str, dict[str, Any]] = {
        "run": {"clock": clock, "duration": 0.0},
        "bus": {"interface": interface, "channel": f"bench-{os.getpid()}-{time.monotonic_ns()}",
                "ignore_config": True},
        "log": {"enabled": log_dir is not None, "dir": log_dir or "runs", "live": live,
                "live_port": 0},
    }
    return app.build(load_config(profile, o))


#: The end-to-end lockstep target: >= 10 000 cycles/s, i.e. <= 100 µs a cycle.
FULL_STACK_TARGET_US = 100.0
#: The host's own stack (no bus, no rig), µs per cycle.
HOST_STACK_TARGET_US = 35.0
#: The loop's own bookkeeping inside an end-to-end cycle, µs.
BOOKKEEPING_TARGET_US = 10.0
_BOOKKEEPING = "the rest: the loop, and the timers' own cost"


def bench_full_stack(quick: bool) -> list[BenchResult]:
    """Lockstep full stack (bus, codecs, rig, controller, supervisor, logging hand-off),
    end to end on each in-process bus (:data:`BUSES`, runs interleaved), with the
    per-stage costs measured alone beside it."""
    from hil.model_monitors import ModelFacts
    from hil.supervisor import Supervisor, SupervisorConfig, default_monitors, observation

    seconds = 3.0 if quick else 10.0
    pairs = 1 if quick else 5
    runs: list[dict[str, Any]] = []  # per pair of runs side by side: bus -> its stats
    with tempfile.TemporaryDirectory() as tmp:
        # `seconds` of simulated time per bus in all, in pairs of runs that fall in the
        # same minute; which bus runs first alternates, so that neither always inherits
        # the other's leftovers (its log writer finishing, a warm cache)
        for i in range(pairs):
            order = BUSES if i % 2 == 0 else BUSES[::-1]
            pair = {bus: _full_stack_run(bus, seconds / pairs, tmp) for bus in order}
            runs.append({bus: st for bus, (st, _) in pair.items()})
            if i == 0:
                run_path = pair[BUSES[0]][1]
        host = [host_stack(run_path, tmp) for _ in range(1 if quick else 3)]
    host_us = sorted(1e6 / h.cycles_per_s for h in host)
    out: list[BenchResult] = []
    for bus in BUSES:
        mine = sorted((pair[bus] for pair in runs), key=lambda st: st.cycles_per_s)
        stats = mine[len(mine) // 2]  # the median run
        out += [
            BenchResult(f"lockstep full stack, logging every channel, {bus}", "/s",
                        stats.cycles_per_s, stats.cycles_per_s, None, stats.cycles, 1),
            BenchResult(f"  {bus}: µs per cycle, end to end (target >= 10000/s)", "us",
                        1e6 / stats.cycles_per_s, 1e6 / mine[0].cycles_per_s,
                        FULL_STACK_TARGET_US, 0, 0),
            BenchResult(f"  {bus}: phase read (SYNC, rig service, ENCODER)", "us",
                        stats.read_p50_us, stats.read_p50_us, None, 0, 0),
            BenchResult(f"  {bus}: phase compute (convert, control, supervise, limit)", "us",
                        stats.compute_p50_us, stats.compute_p50_us, None, 0, 0),
            BenchResult(f"  {bus}: phase write (CURRENT_CMD)", "us",
                        stats.write_p50_us, stats.write_p50_us, None, 0, 0),
            BenchResult(f"  {bus}: phase log (hand-off, shipping every 64 cycles)", "us",
                        stats.log_p50_us, stats.log_p50_us, None, 0, 0),
        ]
    speedup = sorted(pair[BUSES[1]].cycles_per_s / pair[BUSES[0]].cycles_per_s
                     for pair in runs)
    out += [
        BenchResult(f"  {BUSES[1]} over {BUSES[0]}, cycles/s (runs side by side)", "x",
                    statistics.median(speedup), speedup[-1], None, len(speedup), 1),
        BenchResult("host stack alone: codecs, controller, supervisor, logging", "us",
                    statistics.median(host_us), host_us[-1], HOST_STACK_TARGET_US, 0, 0),
        BenchResult("  = cycles/s (the same run's frames replayed; no bus, no rig)",
                    "/s", 1e6 / statistics.median(host_us), 1e6 / host_us[-1], None, 0, 0),
    ]
    n = 2000 if quick else 20000
    for with_log, what in ((False, "no log"), (True, "building the log's records")):
        samples = sorted(loop_bookkeeping(n, with_log) for _ in range(3 if quick else 7))
        out.append(BenchResult(f"loop bookkeeping alone, every other stage a stub ({what})",
                               "us", statistics.median(samples), samples[-1],
                               BOOKKEEPING_TARGET_US if not with_log else None, 0, 0))
    with tempfile.TemporaryDirectory() as tmp:
        stages, total = stage_breakdown(seconds / 2, tmp)
    out.append(BenchResult("stages of an end-to-end cycle (virtual), timed in the stack", "us",
                           total, total, None, 0, 0))
    out.extend(BenchResult(f"    {name}", "us", v, v, None, 0, 0) for name, v in stages.items())
    # the supervisor alone, on a running pendulum's observations, with every monitor the
    # bridge runs (the model monitors with rig-sim's encoders and quick stop)
    sup_cfg = SupervisorConfig(auto_arm=True, check_time=0.01, capture_hold=0.01,
                               ramp_time=0.01, capture_window=0.3, model_holdoff=0.0)
    facts = ModelFacts(theta_quantum=2 * math.pi / 10000, x_quantum=1e-6, brake_decel=46.0)
    sup = Supervisor(sup_cfg, default_monitors(sup_cfg, facts))
    obs = [observation(t=k * 1e-3, encoder_ok=True, encoder_status=0, theta=0.01, x=0.0,
                       theta_dot=0.0, x_dot=0.0, link_errors=0, overrun=False,
                       drive_seen=True, drive_enabled=k > 50, drive_fault=False,
                       estop_frame=None, output_finite=True, drive_braking=False,
                       theta_dot_model=0.0,
                       x_dot_model=0.0, theta_dot_bound=0.01, x_dot_bound=0.001,
                       theta_accel=0.0, x_accel=0.0, theta_accel_tol=1.0, x_accel_tol=1.0)
           for k in range(2000)]
    for o in obs[:200]:
        sup.step(o)

    def run_sup() -> None:
        for o in obs[200:]:
            sup.step(o)

    samples = time_batches(run_sup, len(obs) - 200, 5 if quick else 15)
    out.append(_summary("  supervisor.step alone", samples, None, len(obs) - 200))
    out.append(_model_observer_row(sup_cfg, quick))
    return out


def _model_observer_row(sup_cfg: Any, quick: bool) -> BenchResult:
    """The model observer the loop steps every cycle (its estimates feed the model
    monitors), alone, on rig-sim's encoders."""
    from hil.config import load_config
    from hil.supervisor import make_model_observer

    cal = load_config("rig-sim").calibration
    assert cal is not None
    observer = make_model_observer(sup_cfg, cal, CartPoleParams())
    observer.reset(0.0, 0.0)
    steps = [(5.0 * math.sin(0.01 * k), 0.01 * math.sin(0.013 * k), 0.05 * math.cos(0.007 * k))
             for k in range(2000)]

    def run_observer() -> None:
        step = observer.step
        for u, th, x in steps:
            step(u, th, x, True)

    samples = time_batches(run_observer, len(steps), 5 if quick else 15)
    return _summary("  model observer step alone", samples, None, len(steps))


def loop_bookkeeping(cycles: int, with_log: bool) -> float:
    """µs per cycle of the bridge's own work alone: :class:`~hil.loop.Bridge` run in
    lockstep with every stage the other rows time replaced by one that does nothing: a
    bus that hands over one frame a cycle, a drive adapter whose protocol hooks do nothing
    (its shared part, the lifecycle, limits and the cycle's sample, stays), a controller
    and a supervisor that return constants, and, ``with_log``, a recorder that drops what
    it gets (so the records are still built). What remains is the loop: its phases, the
    conversion to SI and the supervisor's rate estimates, the limiter, the timings."""
    from drivers.codec import EncoderFrame
    from drivers.drive import DriveAdapter, DriveCommand
    from hil.clock import LockstepClock
    from hil.config import load_config
    from hil.limits import CommandLimiter
    from hil.loop import Bridge
    from hil.supervisor import Decision, State, SupervisorConfig

    cal = load_config("sim").calibration
    assert cal is not None
    frame = can.Message(arbitration_id=0x7FF, data=b"\x00")

    class Bus:
        pending: can.Message | None = None

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            return None

        def recv(self, timeout: float | None = None) -> can.Message | None:
            msg, self.pending = self.pending, None
            return msg

    bus = Bus()

    # a decoded ENCODER frame (what the rig protocol's sample is), all zero
    answer = EncoderFrame(crc=0, counter=0, status=0, cycle=0, angle_counts=0, cart_counts=0)

    class Drive(DriveAdapter):
        def _sync(self, k: int) -> bool:
            bus.pending = frame
            return True

        def _parse(self, msg: can.Message) -> bool:
            self.sample = answer
            self.sample_valid = True
            return True

        def _write(self, command: DriveCommand) -> bool:
            return True

        def _estop(self, reason: int) -> bool:
            return True

    class Controller:
        dt = 1e-3
        td_gains = TanhGains()
        plant = CartPoleParams()
        cmd = command(u=0.1, s1=0.0, s2=0.0, S_sosl1=0.0, S_sosl2=0.0, S=0.0, u_eq1=0.0,
                      u_eq2=0.0, u_sw=0.0, n1_hat=0.0, n2_hat=0.0, x2=0.0, x4=0.0,
                      denom=0.5, singular=False)

        def update(self, m: Measurement, periods: int = 1) -> Any:
            return self.cmd

        def reset(self, m: Measurement) -> None:
            return None

        def report_applied(self, u: float) -> None:
            return None

    class Supervisor:
        config = SupervisorConfig()  # (the model observer's tolerances, the sample check's bounds)
        state = State.RUNNING
        events: ClassVar[list[Any]] = []
        trip = None
        trip_detail = ""
        decision = Decision(state=State.RUNNING, enable=True, use_controller=True,
                            current_limit=2.0, estop=None, fault_reset=False,
                            reset_controller=False, quick_stop=False)

        def step(self, o: Any) -> Decision:
            return self.decision

        def request_stop(self) -> None:
            return None

    class NullLog:
        def put(self, topic: str, t_ns: int, record: object) -> None:
            return None

    bridge = Bridge(bus, LockstepClock(1e-3), Controller(), cal,  # type: ignore[arg-type]
                    lambda tap: Drive(current_limit_A=2.4, stale_after_s=1e9,
                                      clock=lambda: 0.0),
                    Supervisor(), CommandLimiter(2000.0, 1e-3),  # type: ignore[arg-type]
                    log=NullLog() if with_log else None)
    st = bridge.run(duration=cycles * 1e-3)
    return 1e6 / st.cycles_per_s


def _full_stack_run(interface: str, seconds: float, log_dir: str,
                    live: bool = False) -> tuple[Any, str]:
    """One lockstep run of the ``sim`` profile on ``interface``, logging every channel
    into ``log_dir`` (and serving it live, with ``live``). Returns its
    :class:`~hil.loop.LoopStats` and the log's path."""
    from hil import app

    s = _session("sim", "lockstep", log_dir, interface, live)
    assert s.log is not None
    path = str(s.log.path)
    return app.run(s, duration=seconds), path


class _StageTimer:
    """Wraps callables so that the time spent in them adds up by stage (ns)."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = {}
        self._active: list[str] = []

    def wrap(self, stage: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        self.ns.setdefault(stage, 0)
        ns = self.ns
        active = self._active
        clock = time.perf_counter_ns

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            active.append(stage)
            try:
                return fn(*args, **kwargs)
            finally:
                active.pop()
                dt = clock() - t0
                ns[stage] += dt
                if active:  # an inner stage's time is not its caller's
                    ns[active[-1]] -= dt

        return timed


def stage_breakdown(seconds: float, log_dir: str) -> tuple[dict[str, float], float]:
    """Where a lockstep cycle's time goes, measured in the running stack: the sends and
    receives of both sides, the codecs, the rig's own work, the controller, the supervisor
    and the log hand-off are wrapped with timers. Returns µs per cycle by stage (the rest
    is the loop's own bookkeeping) and the cycle's total; the ~0.3 µs each of ~25 wrapped
    calls a cycle inflate the total a little."""
    from hil import app

    s = _session("sim", "lockstep", log_dir)
    b, rig, log = s.bridge, s.rig, s.log
    assert rig is not None and log is not None
    tm = _StageTimer()
    drive: Any = b.drive
    for obj in (b.bus, rig.bus):
        obj.send = tm.wrap("bus", obj.send)
        obj.recv = tm.wrap("bus", obj.recv)
    rig.service = tm.wrap("rig (physics, nodes, its codecs)", rig.service)
    # the drive adapter's protocol hooks: judging and decoding what it receives, encoding
    # what it sends (the sends inside are the bus's, not counted here)
    for hook in ("_parse", "_sync", "_write", "_estop"):
        setattr(drive, hook, tm.wrap("codecs (host)", getattr(drive, hook)))
    b.controller.update = tm.wrap("controller", b.controller.update)
    b.controller.report_applied = tm.wrap(
        "controller", b.controller.report_applied)
    b.sup.step = tm.wrap("supervisor", b.sup.step)
    log.put = tm.wrap("logging (hand-off, shipping)", log.put)
    log.ship = tm.wrap("logging (hand-off, shipping)", log.ship)
    stats = app.run(s, duration=seconds)
    n = max(1, stats.cycles)
    per = {k: v / n / 1000.0 for k, v in tm.ns.items()}
    total = 1e6 / stats.cycles_per_s
    per[_BOOKKEEPING] = total - sum(per.values())
    return per, total


def host_stack(run_path: str | os.PathLike[str], log_dir: str) -> Any:
    """The host's whole cycle without the bus or the rig: a lockstep run's received
    frames replayed (:mod:`hil.replay`) through the same bridge code (codecs and E2E
    checks, conversion, rate estimates, controller, supervisor, limiter, CURRENT_CMD
    encoding) logging every channel to a real run log. Returns the loop's statistics."""
    from hil.replay import setup
    from hil.rtknobs import apply_knobs
    from hil.runlog import RunLog

    rs = setup(run_path)
    log = RunLog(directory=log_dir, profile="bench-host", shipper="caller",
                 now_ns=lambda: int(rs.clock.now() * 1e9))
    bridge = rs.bridge(log)
    knobs = apply_knobs(gc_freeze=True)  # as app.run does for a lockstep run
    try:
        return bridge.run(duration=rs.duration)
    finally:
        knobs.restore()
        log.close()


def bench_realtime(quick: bool) -> list[BenchResult]:
    """``hil sim`` in real time at 1 kHz, logging, for 30 s (3 s quick)."""
    from hil import app

    seconds = 3.0 if quick else 30.0
    with tempfile.TemporaryDirectory() as tmp:
        s = _session("sim", "realtime", tmp)
        spin = s.cfg.realtime.spin
        st = app.run(s, duration=seconds)
    ov = 100.0 * st.overruns / max(1, st.cycles)
    bare = sorted(bare_clock_jitter(spin, 1.0 if quick else 10.0))
    bare_p99 = nearest_rank(bare, 0.99)
    return [
        BenchResult(f"real time 1 kHz, {seconds:g} s: wake jitter p50", "us", st.jitter_p50_us,
                    st.jitter_p50_us, None, st.cycles, 1),
        BenchResult("  wake jitter p99 (max beside)", "us", st.jitter_p99_us,
                    st.jitter_max_us, 100.0, 0, 0),
        BenchResult("  ENCODER received → CURRENT_CMD sent p50", "us", st.enc_to_cmd_p50_us,
                    st.enc_to_cmd_p50_us, None, 0, 0),
        BenchResult("  ENCODER received → CURRENT_CMD sent p99 (max beside)", "us",
                    st.enc_to_cmd_p99_us, st.enc_to_cmd_max_us, 100.0, 0, 0),
        BenchResult("  overruns, % of cycles", "%", ov, ov, 0.1, 0, 0),
        BenchResult("  period mean", "us", st.period_mean_us, st.period_mean_us, None, 0, 0),
        BenchResult("  period std", "us", st.period_std_us, st.period_std_us, None, 0, 0),
        BenchResult("  the machine now: the same clock doing no work, jitter p99 (max)",
                    "us", bare_p99, bare[-1], None, len(bare), 1),
    ]


def bare_clock_jitter(spin: float, seconds: float) -> list[float]:
    """Wake lateness (µs) of a 1 kHz :class:`~hil.clock.RealTimeClock` with this
    ``spin`` whose cycles do no work: what the machine alone gives at this moment (a
    VM's host preempts its vCPUs), beside which the loop's figures are read."""
    from hil.clock import RealTimeClock

    clock = RealTimeClock(1e-3, spin=spin)
    clock.start()
    clock.wait()
    return [clock.wait().jitter * 1e6 for _ in range(round(seconds / 1e-3))]


def bench_live(quick: bool) -> list[BenchResult]:
    """The loop's cycle cost with and without the live view (``--live``), lockstep full
    stack on ``inproc``, runs interleaved in pairs; issue 15's goal: <= 2 µs added. The
    server runs in the log's writer process, so what the loop can feel is only a writer
    that falls behind (a lockstep run waits for a writer 128 Ki records behind)."""
    seconds = 2.0 if quick else 6.0
    pairs = 1 if quick else 3
    us: dict[bool, list[float]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(pairs):
            for live in ((False, True) if i % 2 == 0 else (True, False)):
                st, _ = _full_stack_run("inproc", seconds / pairs, tmp, live)
                us[live].append(1e6 / st.cycles_per_s)
    off, on = sorted(us[False]), sorted(us[True])
    mid_off, mid_on = off[len(off) // 2], on[len(on) // 2]
    return [
        BenchResult("lockstep full stack on inproc, logging: µs per cycle", "us", mid_off,
                    off[-1], None, 0, 0),
        BenchResult("  the same with --live (no client connected)", "us", mid_on, on[-1],
                    None, 0, 0),
        BenchResult("  added by --live (median of each; goal <= 2 µs)", "us", mid_on - mid_off,
                    on[-1] - off[0], 2.0, 0, 0),
    ]


def bench_logging(quick: bool) -> list[BenchResult]:
    """The run log's costs on the loop's process and in its writer process."""
    from hil.runlog.bench import bench_handoff

    r = bench_handoff(quick=True) if quick else bench_handoff()
    keys = [("put_us", "log put (control thread)"),
            ("ship_us_per_record", "log shipper per record (loop's process)"),
            ("writer_us_per_msg", "log writer process per message"),
            ("writer_msgs_per_s", "log writer sustained messages/s")]
    return [BenchResult(label, "/s" if k.endswith("per_s") else "us", r[k], r[k], None, 0, 0)
            for k, label in keys if k in r]


def rss_bytes(pid: int | None = None) -> int:
    """Resident set size of a process (default this one), bytes, from
    ``/proc/<pid>/statm`` (Linux); 0 where it cannot be read."""
    try:
        with open(f"/proc/{pid or 'self'}/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


#: RSS growth a long lockstep run may show between its two marks, MB (issue 12).
MEMORY_TARGET_MB = 5.0


def memory_growth(marks: tuple[float, float]) -> dict[str, float]:
    """A lockstep ``sim`` run logging every channel to MCAP, ``marks[1]`` s of simulated
    time: the RSS of the loop's process and of the run log's writer process at
    ``marks[0]`` and at ``marks[1]`` s, MB, and the wall time. (The writer may lag the
    loop; what it holds then is in its RSS too.)"""
    from hil import app

    first, last = marks
    seen: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        s = _session("sim", "lockstep", tmp)
        pid = s.log.writer_pid if s.log is not None else None
        period = s.cfg.run.period

        def status(st: dict[str, Any]) -> None:
            for name, t in (("first", first), ("last", last)):
                # the last status before the end: the run's last 100 cycles are its end
                if name not in seen and st["t"] >= t - 100 * period - 1e-9:
                    seen[name] = st["t"]
                    seen[f"loop_{name}_mb"] = rss_bytes() / 1e6
                    seen[f"writer_{name}_mb"] = rss_bytes(pid) / 1e6 if pid else 0.0

        t0 = time.perf_counter()
        app.run(s, duration=last, on_status=status)
        seen["wall_s"] = time.perf_counter() - t0
    return seen


def bench_memory(quick: bool) -> list[BenchResult]:
    """RSS growth of the loop's process and of the log writer's between 60 s and 600 s
    of a lockstep ``sim`` run logging every channel (6 s and 60 s quick): what a long
    run holds more than a short one (target <= 5 MB each)."""
    first, last = (6.0, 60.0) if quick else (60.0, 600.0)
    m = memory_growth((first, last))
    out = []
    for who, label in (("loop", "the loop's process"), ("writer", "the log writer process")):
        a, b = m.get(f"{who}_first_mb", 0.0), m.get(f"{who}_last_mb", 0.0)
        out += [
            BenchResult(f"memory: {label}, RSS at {first:g} s of a lockstep run", "MB", a, a,
                        None, 0, 0),
            BenchResult(f"  {who}: its growth from {first:g} s to {last:g} s (RSS then beside)",
                        "MB", b - a, b, MEMORY_TARGET_MB, 0, 0),
        ]
    out.append(BenchResult(f"  wall time of the {last:g} s run, with the log's drain", "s",
                           m["wall_s"], m["wall_s"], None, 0, 0))
    return out


def bench_machine(quick: bool) -> list[BenchResult]:
    """The machine's speed this minute, beside which the other rows are read: a plain
    Python loop (``s += i``), ns per turn. On a shared VM it changes by 2× from one minute
    to the next; a row measured twice as slow in a minute where this is twice as slow
    says nothing about the code."""
    turns = 200_000

    def spin() -> None:
        s = 0
        for i in range(turns):
            s += i

    samples = time_batches(spin, turns, 5 if quick else 15)
    return [_summary("the machine now: a plain Python loop turn (s += i)", [x * 1000 for x in
                                                                            samples],
                     None, turns, "ns")]


BENCHES: dict[str, Callable[[bool], list[BenchResult]]] = {
    "machine": bench_machine,
    "controller": bench_controllers,
    "codecs": bench_codecs,
    "auth": bench_auth,
    "rig": bench_rig,
    "logging": bench_logging,
    "live": bench_live,
    "full_stack": bench_full_stack,
    "realtime": bench_realtime,
    "memory": bench_memory,
    "paper": bench_paper,
}


def machine() -> dict[str, Any]:
    """Where the figures came from."""
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }


def main(as_json: bool = False, quick: bool = False, only: list[str] | None = None,
         check: bool = False) -> int:
    """Run the benchmarks (all, or ``only`` those named) and print a table (or JSON).
    Exit status 0: targets are reported, not enforced, because the machine is shared and
    noisy; with ``check``, 1 when a row missed its target (a CI on a quiet machine)."""
    from hil.progress import progress

    names = only or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; choose from {', '.join(BENCHES)}")
    results = [r for n in progress(names, len(names), "hil bench", unit="group")
               for r in BENCHES[n](quick)]
    status = 1 if check and any(r.ok is False for r in results) else 0
    if "machine" in names and len(names) > 1:  # how the machine was when the rows ended
        again = bench_machine(quick)[0]
        results.append(dataclasses.replace(again, name=again.name + ", again at the end"))
    if as_json:
        doc = {
            "machine": machine(),
            "quick": quick,
            "results": [{**asdict(r), "ok": r.ok} for r in results],
        }
        print(json.dumps(doc, indent=2))
        return status
    m = machine()
    print(f"hil bench on {m['processor']}, {m['cpus']} CPUs, Python {m['python']}"
          + (" (quick)" if quick else ""))
    print(f"  {'benchmark':<62} {'median':>12} {'p90/max':>12} {'target':>10}  ")
    for r in results:
        tgt = f"<= {r.target:g}" if r.target is not None else "-"
        verdict = {True: "ok", False: "MISSED", None: ""}[r.ok]
        print(f"  {r.name:<62} {r.median:10.2f}{r.unit:>2} {r.p90:10.2f}{r.unit:>2}"
              f" {tgt:>10}  {verdict}")
    if status:
        print("  some rows missed their targets (--check)")
    return status

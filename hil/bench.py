"""``hil bench``: benchmarks with targets from the issues (medians; the machine is noisy).

Each micro-benchmark times batches of calls with ``time.perf_counter_ns`` and reports
the median over batches of the mean time per call, with the 90th percentile beside it.
"""

from __future__ import annotations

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
from typing import Any

from controller.contract import Measurement
from controller.model import CartPoleParams
from controller.registry import make_controller
from hil.loop import nearest_rank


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


def bench_rig(quick: bool) -> list[BenchResult]:
    """The virtual rig's work per period and a bare lockstep exchange over the bus."""
    from virtual_rig.bench import exchange_timings, rig_timings

    r = rig_timings(batches=8 if quick else 30)
    e = exchange_timings(cycles=500 if quick else 3000, repeats=3 if quick else 7)
    bare = sorted(bare_exchange(500 if quick else 3000) for _ in range(3 if quick else 7))
    bare_us = statistics.median(bare)
    out = [
        BenchResult("bare exchange SYNC→ENCODER→CURRENT_CMD, codecs, no physics", "us",
                    bare_us, bare[-1], 50.0, 0, 0),
        BenchResult("  = cycles/s (target >= 20000)", "/s", 1e6 / bare_us, 1e6 / bare_us,
                    None, 0, 0),
        BenchResult("rig work per 1 ms period (off the stops)", "us", r["rig_period"],
                    r["rig_period"], 20.0, 0, 0),
        BenchResult("  of which physics (RK4 sub-steps)", "us", r["physics_only"],
                    r["physics_only"], None, 0, 0),
        BenchResult("lockstep exchange with the rig's whole work (physics too)", "us",
                    e["cycle_us"], e["cycle_us"], None, 0, 0),
        BenchResult("  = cycles/s", "/s", e["cycles_per_s"], e["cycles_per_s"], None, 0, 0),
        BenchResult("  of which python-can virtual bus alone (3 sends, recvs)", "us",
                    e["bus_only_cycle_us"], e["bus_only_cycle_us"], None, 0, 0),
        BenchResult("  one VirtualBus.send (its deepcopy inside)", "us", e["bus_send_us"],
                    e["bus_send_us"], None, 0, 0),
    ]
    return out


def bare_exchange(cycles: int) -> float:
    """µs per cycle of the bare protocol exchange over python-can's virtual bus: the host
    encodes and sends SYNC; a responder (the sensor and drive nodes' protocol work, no
    physics) receives and judges it, encodes and sends ENCODER; the host receives and
    judges that, encodes and sends CURRENT_CMD; the responder receives and judges it."""
    import can

    from drivers.frames import FrameReceiver, FrameTransmitter

    ch = f"bench-bare-{os.getpid()}-{time.monotonic_ns()}"
    host = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    node = can.Bus(interface="virtual", channel=ch, ignore_config=True)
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
            host.send(htx.current_cmd(True, False, False, 100)[0])
            msg = node.recv(0)
            assert msg is not None
            nrx.receive(msg)
        return (time.perf_counter_ns() - t0) / cycles / 1000.0
    finally:
        host.shutdown()
        node.shutdown()


def _session(profile: str, clock: str, log_dir: str | None) -> Any:
    from hil import app
    from hil.config import load_config

    o: dict[str, dict[str, Any]] = {
        "run": {"clock": clock, "duration": 0.0},
        "bus": {"channel": f"bench-{os.getpid()}-{time.monotonic_ns()}", "ignore_config": True},
        "log": {"enabled": log_dir is not None, "dir": log_dir or "runs"},
    }
    return app.build(load_config(profile, o))


def bench_full_stack(quick: bool) -> list[BenchResult]:
    """Lockstep full stack (bus, codecs, rig, controller, supervisor, logging hand-off),
    end to end, with the per-stage costs measured alone beside it."""
    from hil import app
    from hil.supervisor import Observation, Supervisor, SupervisorConfig

    seconds = 3.0 if quick else 10.0
    with tempfile.TemporaryDirectory() as tmp:
        s = _session("sim", "lockstep", tmp)
        assert s.log is not None
        run_path = s.log.path
        stats = app.run(s, duration=seconds)
        host = [host_stack(run_path, tmp) for _ in range(1 if quick else 3)]
    host_us = sorted(1e6 / h.cycles_per_s for h in host)
    out = [BenchResult("lockstep full stack, logging every channel", "/s",
                       stats.cycles_per_s, stats.cycles_per_s, None, stats.cycles, 1),
           BenchResult("  = µs per cycle, end to end: bus, rig and host (<= 50?)", "us",
                       1e6 / stats.cycles_per_s, 1e6 / stats.cycles_per_s, 50.0, 0, 0),
           BenchResult("  host stack alone: codecs, controller, supervisor, logging", "us",
                       statistics.median(host_us), host_us[-1], 50.0, 0, 0),
           BenchResult("    = cycles/s (the same run's frames replayed; no bus, no rig)",
                       "/s", 1e6 / statistics.median(host_us), 1e6 / host_us[-1], None, 0, 0),
           BenchResult("  phase read (SYNC, rig service, ENCODER)", "us", stats.read_p50_us,
                       stats.read_p50_us, None, 0, 0),
           BenchResult("  phase compute (convert, control, supervise, limit)", "us",
                       stats.compute_p50_us, stats.compute_p50_us, None, 0, 0),
           BenchResult("  phase write (CURRENT_CMD)", "us",
                       stats.write_p50_us, stats.write_p50_us, None, 0, 0),
           BenchResult("  phase log (hand-off, and shipping every 64 cycles)", "us",
                       stats.log_p50_us, stats.log_p50_us, None, 0, 0)]
    with tempfile.TemporaryDirectory() as tmp:
        stages, total = stage_breakdown(seconds / 2, tmp)
    out.append(BenchResult("  stages of an end-to-end cycle, timed in the stack", "us", total,
                           total, None, 0, 0))
    out.extend(BenchResult(f"    {name}", "us", v, v, None, 0, 0)
               for name, v in stages.items())
    # the supervisor alone, on a running pendulum's observations
    sup = Supervisor(SupervisorConfig(auto_arm=True, check_time=0.01, capture_hold=0.01,
                                      ramp_time=0.01, capture_window=0.3))
    obs = [Observation(k * 1e-3, True, 0, 0.01, 0.0, 0.0, 0.0, 0, False, True, k > 50,
                       False, None, True) for k in range(2000)]
    for o in obs[:200]:
        sup.step(o)

    def run_sup() -> None:
        for o in obs[200:]:
            sup.step(o)

    samples = time_batches(run_sup, len(obs) - 200, 5 if quick else 15)
    out.append(_summary("  supervisor.step alone", samples, None, len(obs) - 200))
    return out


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
    b.rx.receive = tm.wrap("codecs (host)", b.rx.receive)
    b.tx.sync = tm.wrap("codecs (host)", b.tx.sync)
    # the command's encoding and frame (its send inside is the bus's, not counted here)
    drive._write = tm.wrap("codecs (host)", drive._write)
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
    per["loop bookkeeping (the rest)"] = total - sum(per.values())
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


BENCHES: dict[str, Callable[[bool], list[BenchResult]]] = {
    "controller": bench_controllers,
    "codecs": bench_codecs,
    "rig": bench_rig,
    "logging": bench_logging,
    "full_stack": bench_full_stack,
    "realtime": bench_realtime,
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


def main(as_json: bool = False, quick: bool = False, only: list[str] | None = None) -> int:
    """Run the benchmarks (all, or ``only`` those named) and print a table (or JSON).
    Exit status 0 either way: targets are reported, not enforced, because the machine is
    shared and noisy."""
    names = only or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; choose from {', '.join(BENCHES)}")
    results = [r for n in names for r in BENCHES[n](quick)]
    if as_json:
        doc = {
            "machine": machine(),
            "quick": quick,
            "results": [{**asdict(r), "ok": r.ok} for r in results],
        }
        print(json.dumps(doc, indent=2))
        return 0
    m = machine()
    print(f"hil bench on {m['processor']}, {m['cpus']} CPUs, Python {m['python']}"
          + (" (quick)" if quick else ""))
    print(f"  {'benchmark':<62} {'median':>12} {'p90/max':>12} {'target':>10}  ")
    for r in results:
        tgt = f"<= {r.target:g}" if r.target is not None else "-"
        verdict = {True: "ok", False: "MISSED", None: ""}[r.ok]
        print(f"  {r.name:<62} {r.median:10.2f}{r.unit:>2} {r.p90:10.2f}{r.unit:>2}"
              f" {tgt:>10}  {verdict}")
    return 0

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
    p90 = s[min(len(s) - 1, math.ceil(0.9 * len(s)) - 1)]
    return BenchResult(name, unit, statistics.median(s), p90, target, len(s), calls)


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


BENCHES: dict[str, Callable[[bool], list[BenchResult]]] = {
    "controller": bench_controllers,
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


def main(as_json: bool = False, quick: bool = False) -> int:
    """Run every benchmark and print a table (or JSON). Exit status 0 either way:
    targets are reported, not enforced, because the machine is shared and noisy."""
    results = [r for fn in BENCHES.values() for r in fn(quick)]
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
    print(f"  {'benchmark':<50} {'median':>10} {'p90':>10} {'target':>10}  ")
    for r in results:
        tgt = f"<= {r.target:g}" if r.target is not None else "-"
        verdict = {True: "ok", False: "MISSED", None: ""}[r.ok]
        print(f"  {r.name:<50} {r.median:8.2f}{r.unit:>2} {r.p90:8.2f}{r.unit:>2}"
              f" {tgt:>10}  {verdict}")
    return 0

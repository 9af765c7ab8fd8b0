"""The loop's end-of-run statistics in constant memory (hil.loop_stats): exact up to the
sample's size, a uniform sample with the stated error beyond it, the same size after any
number of cycles, and the loop's inlined accounting equal to CycleTimings.add."""

from __future__ import annotations

import bisect
import itertools
import math
import random
import statistics
from dataclasses import asdict
from types import SimpleNamespace
from typing import Any

import pytest

from hil.clock import Tick
from hil.loop import Bridge, _Cycle
from hil.loop_stats import SAMPLE_CYCLES, CycleTimings, LoopStats, nearest_rank
from hil.supervisor import Decision, State

PERIOD = 1e-3


def _stats(tm: CycleTimings, cycles: int, last_wake: float | None = None) -> LoopStats:
    return tm.stats(cycles=cycles, elapsed=1.0, last_wake=last_wake, overruns=0, missed=0,
                    timeouts=0, bits=0, bitrate=1_000_000, final_state="", trip="",
                    trip_detail="", link={})


def _run(xs: list[float], realtime: bool, size: int | None = None) -> tuple[CycleTimings,
                                                                          LoopStats]:
    """Feed ``xs`` as every timing of one cycle each (real time: wakes a period apart plus
    the value, so that the periods vary too; a sample every other cycle)."""
    tm = CycleTimings(realtime, PERIOD, size=size)
    prev: float | None = None
    wake = 0.0
    for k, x in enumerate(xs):
        if realtime:
            wake = k * PERIOD + x
            tm.add(x, 2 * x, 3 * x, 4 * x, wake=wake, prev=prev, jitter=x,
                   enc_cmd=x if k % 2 else math.nan)
            prev = wake
        else:
            tm.add(x, 2 * x, 3 * x, 4 * x)
    return tm, _stats(tm, len(xs), wake if realtime else None)


def _data(kind: str, n: int, seed: int) -> list[float]:
    r = random.Random(seed)
    if kind == "lognormal":  # like a phase time: µs, a long right tail
        return [r.lognormvariate(math.log(20e-6), 0.6) for _ in range(n)]
    if kind == "bursty":  # like wake jitter on a VM: mostly µs, 2 % of 50-500 µs
        return [r.uniform(50e-6, 500e-6) if r.random() < 0.02 else r.expovariate(1 / 3e-6)
                for _ in range(n)]
    return [r.uniform(0.0, 1e-3) for _ in range(n)]


@pytest.mark.parametrize("realtime", [False, True])
def test_up_to_the_sample_size_every_statistic_is_exact(realtime: bool) -> None:
    xs = _data("bursty", 5000, 1)
    _, st = _run(xs, realtime)
    assert st.quantile_cycles == st.cycles == 5000
    s = sorted(xs)
    us = 1e6
    assert st.read_p50_us == statistics.median(xs) * us
    assert st.compute_p50_us == statistics.median(2 * x for x in xs) * us
    assert st.log_p50_us == statistics.median(4 * x for x in xs) * us
    if realtime:
        assert st.jitter_p50_us == nearest_rank(s, 0.5) * us
        assert st.jitter_p99_us == nearest_rank(s, 0.99) * us
        assert st.jitter_max_us == s[-1] * us
        ec = sorted(x for k, x in enumerate(xs) if k % 2)
        assert st.enc_to_cmd_p99_us == nearest_rank(ec, 0.99) * us
        assert st.enc_to_cmd_max_us == ec[-1] * us
        periods = [PERIOD + b - a for a, b in itertools.pairwise(xs)]
        assert st.period_mean_us == pytest.approx(statistics.fmean(periods) * us, rel=1e-12)
        assert st.period_std_us == pytest.approx(statistics.pstdev(periods) * us, rel=1e-9)
    else:
        assert st.jitter_p99_us == st.enc_to_cmd_p99_us == st.jitter_max_us == 0.0
        assert st.period_mean_us == PERIOD * us and st.period_std_us == 0.0


@pytest.mark.parametrize("kind", ["lognormal", "bursty", "uniform"])
@pytest.mark.parametrize("seed", [1, 2])
def test_beyond_it_the_quantiles_are_a_uniform_samples_within_the_stated_error(
        kind: str, seed: int) -> None:
    size, n = 2000, 60_000
    xs = _data(kind, n, seed)
    _, st = _run(xs, realtime=True, size=size)
    assert st.quantile_cycles == size and st.cycles == n
    s = sorted(xs)
    for q, got_us in ((0.5, st.jitter_p50_us), (0.99, st.jitter_p99_us)):
        # the rank of the reported value among all the run's values: within 4 standard
        # deviations sqrt(q(1-q)/size) of q (the docstring states 3 for 99.7 %)
        got = got_us / 1e6
        lo = bisect.bisect_left(s, got * (1 - 1e-12))
        hi = bisect.bisect_right(s, got * (1 + 1e-12))
        sigma = math.sqrt(q * (1 - q) / size)
        assert lo / n - 4 * sigma <= q <= hi / n + 4 * sigma, (q, lo / n, hi / n, sigma)
    # the maxima and the mean period are exact, the period's spread near the run's
    assert st.jitter_max_us == s[-1] * 1e6
    assert st.enc_to_cmd_max_us == max(x for k, x in enumerate(xs) if k % 2) * 1e6
    periods = [PERIOD + b - a for a, b in itertools.pairwise(xs)]
    assert st.period_mean_us == pytest.approx(statistics.fmean(periods) * 1e6, rel=1e-9)
    # (the sample's spread: its error grows with the tails, sqrt((kurtosis - 1)/(4·size)))
    spread = 0.3 if kind == "bursty" else 0.1
    assert st.period_std_us == pytest.approx(statistics.pstdev(periods) * 1e6, rel=spread)


def test_the_default_sample_holds_the_stated_error_at_p99() -> None:
    n = 10 * SAMPLE_CYCLES
    xs = _data("bursty", n, 7)
    _, st = _run(xs, realtime=True)
    s = sorted(xs)
    got = st.jitter_p99_us / 1e6
    rank = bisect.bisect_left(s, got * (1 - 1e-12)) / n
    assert abs(rank - 0.99) <= 3 * math.sqrt(0.99 * 0.01 / SAMPLE_CYCLES)  # ±0.17 %


def test_the_sample_is_uniform_over_the_whole_run() -> None:
    size, n = 2000, 200_000
    tm = CycleTimings(False, PERIOD, size=size)
    for k in range(n):
        tm.add(float(k), 0.0, 0.0, 0.0)
    kept = tm.reads[:size]
    assert len(set(kept)) == size  # each slot holds a different cycle
    counts = [0] * 10
    for k in kept:
        counts[int(k * 10 // n)] += 1
    chi2 = sum((c - size / 10) ** 2 / (size / 10) for c in counts)
    assert chi2 < 27.9  # 9 degrees of freedom, p = 0.001
    assert counts[-1] > 0 and counts[0] > 0  # old cycles stay, new ones come in


def test_the_sample_and_its_draws_are_the_same_for_the_same_run() -> None:
    a = _run(_data("lognormal", 30_000, 4), realtime=True, size=1000)[1]
    b = _run(_data("lognormal", 30_000, 4), realtime=True, size=1000)[1]
    assert asdict(a) == asdict(b)


def test_the_footprint_is_the_same_after_n_and_10_n_cycles() -> None:
    for realtime in (False, True):
        tm = CycleTimings(realtime, PERIOD, size=500)
        sizes = []
        for k in range(10_000):
            tm.add(1e-6 * (k % 7), 0.0, 0.0, 0.0, wake=k * PERIOD,
                   prev=(k - 1) * PERIOD if k else None, jitter=1e-6, enc_cmd=2e-6)
            if k + 1 in (1000, 10_000):
                sizes.append((tm.footprint(), len(tm._slots), len(tm._gaps)))
        assert sizes[0] == sizes[1]
        assert sizes[0][0] == (7 if realtime else 4) * 500


def test_a_size_below_one_is_refused() -> None:
    with pytest.raises(ValueError, match="size = 0 cycles: must be >= 1"):
        CycleTimings(False, PERIOD, size=0)


def _cycle(k: int, r: random.Random, sample: bool) -> _Cycle:
    c = _Cycle(Decision(state=State.RUNNING, enable=True, use_controller=True,
                        current_limit=1.0, estop=None, fault_reset=False,
                        reset_controller=False, quick_stop=False))
    deadline = 10.0 + k * PERIOD
    c.t_wake = deadline + r.expovariate(1 / 4e-6)
    c.tick = Tick(k, deadline, c.t_wake, 0)
    c.t_enc = c.t_wake + r.uniform(1e-6, 30e-6)
    c.t_read = c.t_enc + 1e-6
    c.t_compute = c.t_read + r.uniform(10e-6, 40e-6)
    c.t_write = c.t_compute + r.uniform(2e-6, 8e-6)
    c.t_log = c.t_write + 1e-7
    c.t_logged = c.t_log + r.uniform(1e-6, 5e-6)
    c.sample_ok = sample
    return c


@pytest.mark.parametrize("realtime", [False, True])
def test_the_loops_inline_accounting_is_cycle_timings_add(realtime: bool) -> None:
    r = random.Random(5)
    size, n = 64, 5000  # well past the sample's size: its draws are taken too
    inline = CycleTimings(realtime, PERIOD, size=size)
    called = CycleTimings(realtime, PERIOD, size=size)
    loop: Any = SimpleNamespace(clock=SimpleNamespace(realtime=realtime),
                                _tap=SimpleNamespace(sent_at=0.0), period=PERIOD)
    prev: float | None = None
    for k in range(n):
        c = _cycle(k, r, sample=k % 3 != 0)
        c.t_prev_wake = prev
        loop._tap.sent_at = c.t_write - 1e-6 if k % 5 else c.t_enc - 1.0  # both branches
        Bridge._account(loop, c, inline, k)
        sent = loop._tap.sent_at
        enc = (((sent if sent > c.t_enc else c.t_write) - c.t_enc) if c.sample_ok
               else math.nan)
        called.add(c.t_read - c.t_wake, c.t_compute - c.t_read, c.t_write - c.t_compute,
                   c.t_logged - c.t_log, wake=c.t_wake, prev=prev,
                   jitter=c.t_wake - c.tick.deadline, enc_cmd=enc)  # type: ignore[union-attr]
        assert c.t_prev_wake == c.t_wake
        prev = c.t_wake
    assert called.n == n
    inline.n = n  # as Bridge._finish_stats sets it (the loop counts its cycles itself)
    a, b = _stats(inline, n, prev), _stats(called, n, prev)
    assert asdict(a) == asdict(b)
    if realtime:
        assert a.jitter_p99_us > 0 and a.enc_to_cmd_max_us > 0 and a.period_std_us > 0

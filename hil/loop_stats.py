"""The loop's end-of-run statistics, in memory that does not grow with the run.

:class:`CycleTimings` takes each cycle's timings (the loop's ``_account``) and
:meth:`CycleTimings.stats` makes the :class:`LoopStats` of them. What it keeps:

* **exactly**, in a few numbers: the counts, the maxima of the wake jitter and of the
  ENCODER → CURRENT_CMD latency, the first and the last wake (the period's mean, and the
  span of the run for the bus load);
* **the values the quantiles are read from** (jitter, ENCODER → CURRENT_CMD, the wake
  period, read, compute, write, log), of at most ``size`` cycles (:data:`SAMPLE_CYCLES`,
  32 768: 33 s at 1 kHz), in columns allocated once. Until a run has had that many
  cycles every one is kept, and the statistics are exact (the nearest-rank p50/p99 and
  the medians the loop always reported). After that the kept cycles are a **uniform
  random sample of all the run's cycles**: reservoir sampling by Li's Algorithm L (ACM
  TOMS 20(4), 1994), which draws the gap to the next cycle to keep once per kept cycle,
  so that a cycle it passes over costs a decrement; its draws are made 1024 at a time
  (numpy, a generator with a fixed seed: a run's sample depends on its length only).

The error once a run has more than ``size`` cycles: a reported q-quantile is the exact
q-quantile of the sample, so its rank among all the run's cycles is off by a fraction of
them whose standard deviation is ``sqrt(q·(1 − q)/size)``; within 3 of those (99.7 %)
that is ±0.17 % of the cycles at p99 (the value lies between the run's p98.83 and
p99.17) and ±0.83 % at p50. The period's standard deviation is then the sample's: its
relative standard error is about ``sqrt((κ − 1)/(4·size))`` for periods of kurtosis κ
(0.4 % for normal ones; several % when rare long stalls make the tail). The maxima, the
mean period, the bus load and the counts stay exact.
:attr:`LoopStats.quantile_cycles` says how many cycles the sample holds (``cycles`` when
everything is exact).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import asdict, dataclass, field

import numpy as np

from drivers.protocol import BITRATE

#: Cycles whose timings are kept for the quantiles (exact up to this many cycles).
SAMPLE_CYCLES = 1 << 15
#: The seed of the reservoir's draws (fixed: a run's sample depends on its length only).
SAMPLE_SEED = 0x5EED_1C7C
#: Algorithm L's draws made at a time.
_DRAWS = 1024
_TINY = 5e-324
_GAP_MAX = float(1 << 62)
_NAN = math.nan


@dataclass
class LoopStats:
    """End-of-run statistics (times in µs unless the name says otherwise). ``enc_to_cmd``
    runs from the encoder sample taken (received and judged) to the cycle's command handed
    to the bus (real time only). The p50/p99 are nearest-rank quantiles (the medians of
    the phases averaged between the two middle values), exact for runs of up to
    :data:`SAMPLE_CYCLES` cycles and read from a uniform sample of that many cycles in
    longer ones (``quantile_cycles``; see :mod:`hil.loop_stats` for their error); the
    maxima, the mean period and the counts are exact."""

    cycles: int = 0
    duration_s: float = 0.0
    period_mean_us: float = 0.0
    period_std_us: float = 0.0
    jitter_p50_us: float = 0.0
    jitter_p99_us: float = 0.0
    jitter_max_us: float = 0.0
    enc_to_cmd_p50_us: float = 0.0
    enc_to_cmd_p99_us: float = 0.0
    enc_to_cmd_max_us: float = 0.0
    read_p50_us: float = 0.0
    compute_p50_us: float = 0.0
    write_p50_us: float = 0.0
    log_p50_us: float = 0.0
    overruns: int = 0
    missed_cycles: int = 0
    encoder_timeouts: int = 0
    bus_load: float = 0.0
    bus_bitrate: int = BITRATE
    final_state: str = ""
    trip: str = ""
    trip_detail: str = ""
    cycles_per_s: float = 0.0
    quantile_cycles: int = 0
    link: dict[str, int] = field(default_factory=dict)

    def as_flat(self) -> dict[str, object]:
        """One level of str → value, for MCAP metadata."""
        d = asdict(self)
        link = d.pop("link")
        d.update({f"link.{k}": v for k, v in link.items()})
        return d


def nearest_rank(sorted_vals: list[float], q: float) -> float:
    """The nearest-rank ``q`` quantile of sorted values (0 for none)."""
    if not sorted_vals:
        return 0.0
    return sorted_vals[min(len(sorted_vals) - 1, math.ceil(q * len(sorted_vals)) - 1)]


class CycleTimings:
    """The loop's per-cycle timings (s, ``perf_counter`` base) for the end-of-run
    statistics, in constant memory (see the module docstring).

    A cycle asks :meth:`slot` where its values go: an index into the sample's columns
    (:attr:`reads`, :attr:`computes`, :attr:`writes`, :attr:`logs`; in real time also
    :attr:`jitter`, :attr:`enc_cmd` and :attr:`periods`, NaN where a cycle has no value),
    or -1 for a cycle the sample does not keep, whose maxima then go into
    :attr:`jitter_max` and :attr:`enc_max` at once (those of a value that leaves the
    sample go there in :meth:`draw`, and those of the sample's values at the end).
    :meth:`add` does all of that for one cycle; the loop's ``_account`` does the same
    inline (a call a cycle costs ~0.1 µs), and a test checks that both give the same
    statistics.

    Args:
        realtime: the clock passes time by itself (jitter, latency and periods mean
            something; otherwise they are not kept).
        period: the control period, s.
        size: cycles kept for the quantiles (default :data:`SAMPLE_CYCLES`).
        seed: the reservoir's seed.

    Raises:
        ValueError: for a ``size`` below 1.
    """

    __slots__ = ("_gaps", "_gen", "_j", "_logw", "_slots", "computes", "enc_cmd", "enc_max",
                 "jitter", "jitter_max", "logs", "n", "period", "periods", "reads",
                 "realtime", "size", "skip", "wake0", "writes")

    def __init__(self, realtime: bool, period: float, size: int | None = None,
                 seed: int = SAMPLE_SEED) -> None:
        size = SAMPLE_CYCLES if size is None else size
        if size < 1:
            raise ValueError(f"CycleTimings size = {size!r} cycles: must be >= 1")
        self.realtime = realtime
        self.period = period
        self.size = size
        self.n = 0  # cycles counted so far
        # the sample's columns, allocated once: nothing grows while the run goes on
        self.reads = [0.0] * size
        self.computes = [0.0] * size
        self.writes = [0.0] * size
        self.logs = [0.0] * size
        self.jitter = [0.0] * size if realtime else []
        self.enc_cmd = [0.0] * size if realtime else []
        self.periods = [0.0] * size if realtime else []  # wake - previous wake
        self.jitter_max = 0.0
        self.enc_max = 0.0
        self.wake0 = 0.0  # the first wake (real time)
        # Algorithm L's draws for when the sample is full, _DRAWS at a time
        self._gen = np.random.Generator(np.random.PCG64(seed))
        self._logw = 0.0  # log of its weight w
        self._slots: list[int] = []
        self._gaps: list[int] = []
        self._j = 0
        self._draws()
        self.skip = self._gaps[0]  # cycles passed over before the first one kept

    def _draws(self) -> None:
        """The next :data:`_DRAWS` draws of Algorithm L at once (~0.1 ms; one at a time
        in Python each costs ~0.5 µs): for kept cycle j the weight ``w_j =
        w_(j-1)·u_j^(1/size)`` (``w_(-1) = 1``), the gap before it ``⌊log u'_j / log(1 −
        w_j)⌋`` cycles, and the slot it replaces, uniform (u, u' uniform in (0, 1])."""
        u = 1.0 - self._gen.random((3, _DRAWS))
        logw = self._logw + np.cumsum(np.log(u[0]) / self.size)
        self._logw = float(logw[-1])
        # log(1 − w), accurately: log(−expm1(log w)); for a w below 1e-13, −w (where
        # 1 − w rounds to 1); never 0
        log_1mw = np.where(logw < -30.0, -np.exp(logw),
                           np.log(np.maximum(-np.expm1(logw), _TINY)))
        with np.errstate(divide="ignore", over="ignore"):
            gaps = np.log(u[1]) / np.minimum(log_1mw, -_TINY)
        # a gap beyond 2**62 cycles (146 million years at 1 kHz) is as good as never
        self._gaps = np.floor(np.minimum(gaps, _GAP_MAX)).astype(np.int64).tolist()
        self._slots = np.minimum(np.floor((1.0 - u[2]) * self.size),
                                 self.size - 1).astype(np.int64).tolist()
        self._j = 0

    def slot(self) -> int:
        """Count one cycle; the index its values go to in the sample's columns, or -1 if
        the sample does not keep it. (The loop inlines this.)"""
        i = self.n
        self.n = i + 1
        if i < self.size:
            return i
        if self.skip:
            self.skip -= 1
            return -1
        return self.draw()

    def draw(self) -> int:
        """The sample is full and keeps this cycle: the slot it replaces (whose maxima
        are counted now, as it leaves the sample), and the gap before the next one kept."""
        j = self._j
        i = self._slots[j]
        if self.realtime:
            if self.jitter[i] > self.jitter_max:
                self.jitter_max = self.jitter[i]
            if self.enc_cmd[i] > self.enc_max:  # (NaN is never greater)
                self.enc_max = self.enc_cmd[i]
        j += 1
        if j == _DRAWS:
            self._draws()
            j = 0
        self._j = j
        self.skip = self._gaps[j]
        return i

    def add(self, read: float, compute: float, write: float, log: float, *,
            wake: float = _NAN, prev: float | None = None, jitter: float = _NAN,
            enc_cmd: float = _NAN) -> None:
        """One cycle's timings, s. In real time also its wake, the previous cycle's
        (None for the first), its wake jitter and its ENCODER → command latency (NaN: no
        sample this cycle). What the loop's ``_account`` does inline."""
        i = self.slot()
        if i >= 0:
            self.reads[i] = read
            self.computes[i] = compute
            self.writes[i] = write
            self.logs[i] = log
        if self.realtime:
            if i >= 0:
                self.jitter[i] = jitter
                self.enc_cmd[i] = enc_cmd
                if prev is None:
                    self.wake0 = wake
                    self.periods[i] = _NAN
                else:
                    self.periods[i] = wake - prev
            else:  # passed over: its maxima now (the sample's are counted at the end)
                if jitter > self.jitter_max:
                    self.jitter_max = jitter
                if enc_cmd > self.enc_max:
                    self.enc_max = enc_cmd

    def sampled(self) -> int:
        """Cycles in the sample."""
        return min(self.n, self.size)

    def footprint(self) -> int:
        """Values the sample's columns hold: the same after any number of cycles."""
        return sum(len(col) for col in (self.reads, self.computes, self.writes, self.logs,
                                        self.jitter, self.enc_cmd, self.periods))

    def stats(self, *, cycles: int, elapsed: float, last_wake: float | None, overruns: int,
              missed: int, timeouts: int, bits: int, bitrate: int, final_state: str,
              trip: str, trip_detail: str, link: dict[str, int]) -> LoopStats:
        """The run's statistics.

        Args:
            cycles: cycles run; elapsed: their wall time, s; last_wake: the last cycle's
                wake (real time; None for none), s; overruns, missed, timeouts: the
                counts; bits: wire bits sent and received; bitrate: the bus's, bit/s;
                final_state, trip, trip_detail: the supervisor's; link: the link's counts.
        """
        us = 1e6
        m = self.sampled()
        timed = self.realtime and self.n > 1 and last_wake is not None
        js = sorted(self.jitter[:m]) if self.realtime else []
        ec = sorted(x for x in self.enc_cmd[:m] if x == x) if self.realtime else []  # no NaN
        per = [x for x in self.periods[:m] if x == x]
        mean, std = self.period, 0.0
        if timed:
            assert last_wake is not None
            span = last_wake - self.wake0
            mean = span / (self.n - 1)  # exact: the periods' sum telescopes
            if len(per) > 1:
                mu = math.fsum(per) / len(per)
                std = math.sqrt(math.fsum((x - mu) ** 2 for x in per) / len(per))
        else:
            span = cycles * self.period

        def median_us(xs: list[float]) -> float:
            return statistics.median(xs[:m]) * us if m else 0.0

        return LoopStats(
            cycles=cycles,
            duration_s=elapsed,
            period_mean_us=mean * us,
            period_std_us=std * us,
            jitter_p50_us=nearest_rank(js, 0.5) * us,
            jitter_p99_us=nearest_rank(js, 0.99) * us,
            jitter_max_us=max(self.jitter_max, js[-1]) * us if js else 0.0,
            enc_to_cmd_p50_us=nearest_rank(ec, 0.5) * us,
            enc_to_cmd_p99_us=nearest_rank(ec, 0.99) * us,
            enc_to_cmd_max_us=max(self.enc_max, ec[-1]) * us if ec else 0.0,
            read_p50_us=median_us(self.reads),
            compute_p50_us=median_us(self.computes),
            write_p50_us=median_us(self.writes),
            log_p50_us=median_us(self.logs),
            overruns=overruns,
            missed_cycles=missed,
            encoder_timeouts=timeouts,
            bus_load=bits / (span * bitrate) if span > 0 else 0.0,
            bus_bitrate=bitrate,
            final_state=final_state,
            trip=trip,
            trip_detail=trip_detail,
            cycles_per_s=cycles / elapsed if elapsed > 0 else 0.0,
            quantile_cycles=m,
            link=link,
        )

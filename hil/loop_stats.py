"""The loop's end-of-run statistics: per-cycle timings kept during the run, and the
:class:`LoopStats` made of them (medians and nearest-rank quantiles, bus load)."""

from __future__ import annotations

import itertools
import math
import statistics
from dataclasses import asdict, dataclass, field

from drivers.protocol import BITRATE


@dataclass
class LoopStats:
    """End-of-run statistics (times in µs unless the name says otherwise). ``enc_to_cmd``
    runs from the encoder sample taken (received and judged) to the cycle's command handed
    to the bus (real time only)."""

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
    """Per-cycle timings for the end-of-run statistics (s, ``perf_counter`` base): the
    loop appends one of each a cycle (jitter and ENCODER-to-command in real time only)."""

    __slots__ = ("computes", "enc_cmd", "jitter", "logs", "reads", "wakes", "writes")

    def __init__(self) -> None:
        self.jitter: list[float] = []
        self.wakes: list[float] = []
        self.enc_cmd: list[float] = []
        self.reads: list[float] = []
        self.computes: list[float] = []
        self.writes: list[float] = []
        self.logs: list[float] = []

    def stats(self, *, cycles: int, elapsed: float, period: float, realtime: bool,
              overruns: int, missed: int, timeouts: int, bits: int, bitrate: int,
              final_state: str, trip: str, trip_detail: str,
              link: dict[str, int]) -> LoopStats:
        """The run's statistics.

        Args:
            cycles: cycles run; elapsed: their wall time, s; period: the control period,
                s; realtime: the clock passes time by itself (periods and jitter mean
                something); overruns, missed, timeouts: the counts; bits: wire bits sent
                and received; bitrate: the bus's, bit/s; final_state, trip, trip_detail:
                the supervisor's; link: the link's counts.
        """
        us = 1e6
        wakes = self.wakes
        periods = [b - a for a, b in itertools.pairwise(wakes)] if realtime else []
        js = sorted(self.jitter)
        ec = sorted(self.enc_cmd)
        span = (wakes[-1] - wakes[0]) if (realtime and len(wakes) > 1) else cycles * period

        def median_us(xs: list[float]) -> float:
            return statistics.median(xs) * us if xs else 0.0

        return LoopStats(
            cycles=cycles,
            duration_s=elapsed,
            period_mean_us=statistics.fmean(periods) * us if periods else period * us,
            period_std_us=statistics.pstdev(periods) * us if len(periods) > 1 else 0.0,
            jitter_p50_us=nearest_rank(js, 0.5) * us,
            jitter_p99_us=nearest_rank(js, 0.99) * us,
            jitter_max_us=(js[-1] * us) if js else 0.0,
            enc_to_cmd_p50_us=nearest_rank(ec, 0.5) * us,
            enc_to_cmd_p99_us=nearest_rank(ec, 0.99) * us,
            enc_to_cmd_max_us=(ec[-1] * us) if ec else 0.0,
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
            link=link,
        )

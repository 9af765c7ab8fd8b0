"""``hil bench --only logging``: what the run log costs the loop's process and its writer.

Reached through :func:`hil.bench.bench_logging` only; nothing at run time imports it.
"""

from __future__ import annotations

import math
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from controller.contract import Command
from hil.runlog.channels import channel_table
from hil.runlog.encode import ChannelCodec
from hil.runlog.files import unique_path
from hil.runlog.handoff import RunLog
from hil.runlog.mcap_writer import McapLogWriter
from hil.runlog.records import (
    can_frame,
    command,
    measurement,
    timing,
    truth_disturbance,
    truth_state,
)
from hil.runlog.stats import RunStats


def _median_p(samples: list[float], q: float) -> tuple[float, float]:
    s = sorted(samples)
    return statistics.median(s), s[min(len(s) - 1, math.ceil(q * len(s)) - 1)]


def _bench_cycles(n: int, seed: int = 1) -> list[list[tuple[str, Any]]]:
    """``n`` distinct control cycles of the loop's channels, with full-precision values:
    /timing, /measurement (NaN rates, as when not measured), /controller (a Command),
    /command and four CAN frames, plus the virtual rig's two truth channels."""
    import random

    rnd = random.Random(seed)
    g = rnd.gauss
    out = []
    for k in range(n):
        frame_t = 1_700_000_000.0 + k * 1e-3 + g(0, 1e-5)
        cmd = Command._make([*(g(0, 1) for _ in range(14)), False])
        out.append([
            ("/timing", timing(cycle=k, period_us=1000.0 + g(0, 5), jitter_us=abs(g(0, 10)),
                               read_us=40 + g(0, 3), compute_us=25 + g(0, 3),
                               write_us=30 + g(0, 3), overrun=False, missed=0)),
            ("/measurement", measurement(
                theta=g(0, 0.01), theta_dot=math.nan, x=g(0, 0.05), x_dot=math.nan,
                angle_counts=k % 4096, cart_counts=-(k % 977), status=0, counter=k % 16,
                cycle=k, e2e_ok=True, stale=False, theta_dot_model=g(0, 0.1),
                x_dot_model=g(0, 0.1))),
            ("/controller", cmd),  # a NamedTuple: the shipper converts it
            ("/command", command(force_cmd=g(0, 5), force=g(0, 5), current_cmd=g(0, 1),
                                 current=g(0, 1), limited=False, force_limit=20.0,
                                 current_limit=2.5)),
            *[(topic, can_frame(timestamp=frame_t, arbitration_id=0x100 + i,
                                is_extended_id=False, dlc=8,
                                data=bytes(rnd.randrange(256) for _ in range(8)),
                                is_error_frame=False, is_remote_frame=False))
              for i, topic in enumerate(("/can/tx", "/can/rx", "/can/tx", "/can/rx"))],
            ("/truth/state", truth_state(theta=g(0, 0.01), theta_dot=g(0, 0.1), x=g(0, 0.05),
                                         x_dot=g(0, 0.1), force=g(0, 5))),
            ("/truth/disturbance", truth_disturbance(n1=g(0, 0.1), n2=g(0, 0.1))),
        ])
    return out


def _drain_run(d: Path, cycles: list[list[tuple[str, Any]]], n: int,
               compression: str = "zstd") -> tuple[RunStats, float]:
    """Put ``n`` cycles as fast as possible (a lockstep burst), close; the stats and the
    wall time from the first put to the end of close, s (≈ the writer's busy time)."""
    log = RunLog(unique_path(d / "drain.mcap"), compression=compression,
                 fsync_interval_s=None)
    put = log.put
    m = len(cycles)
    t0 = time.perf_counter()
    for k in range(n):
        for topic, rec in cycles[k % m]:
            put(topic, k, rec)
    st = log.close()
    return st, time.perf_counter() - t0


def bench_handoff(quick: bool = False) -> dict[str, float]:
    """Costs of logging, µs, and what the writer sustains (medians; the machine is noisy).

    Keys:
        ``put_us``, ``put_p90_us``: one :meth:`RunLog.put` of a plain tuple on the control
            thread, with the shipper and the writer running.
        ``put_namedtuple_us``: the same for a controller ``Command`` (a NamedTuple).
        ``record_builder_us``, ``record_tuple_us``: building one /measurement record with
            :func:`hil.runlog.records.measurement` (11 keywords), and as a tuple display.
        ``ship_us_per_record``: the shipper thread's CPU per record in the loop's process
            (conversion of non-tuple records, pickling, pipe writes), for a lockstep burst
            of the loop's channels (10 messages a cycle, one a Command, i.e. converted).
        ``pickle_plain_us``, ``pickle_namedtuple_us``, ``pickle_can_message_us``: pickling
            one record in a batch (``pickle.dumps`` of a list), for the record forms.
        ``encode_us_per_msg``: the generated encoder alone, mean over the cycle's channels.
        ``mcap_add_us``: :meth:`hil.runlog.mcap_writer.McapLogWriter.add_message` alone.
        ``writer_us_per_msg``: the writer process's CPU per message (unpickling, encoding,
            MCAP records, zstd level 1, flushes), over that burst.
        ``writer_msgs_per_s``: messages per second the writer sustains (the burst's
            messages over the time from the first put to the end of ``close``).
        ``writer_us_per_msg_lz4``, ``writer_us_per_msg_none``: the same with lz4 and no
            compression (not in ``quick``).
        ``bytes_per_msg_zstd`` (and ``_lz4``, ``_none``): file bytes per message.
        ``lockstep_us_per_cycle_base``, ``lockstep_us_per_cycle_logging``: a lockstep-like
            loop (~40 µs of Python work a cycle) without and with logging its 10 records,
            medians of interleaved rounds of 5000 cycles;
            ``lockstep_log_us_per_cycle``: the paired difference, logging's share of the loop's
            process (puts, the shipper's GIL time, the garbage collector's extra work);
            ``lockstep_log_us_per_cycle_plain``: the same with the Command handed over as
            a plain tuple (no NamedTuple stays GC-tracked in the queue);
            ``lockstep_close_drain_s``: how long close() then waited for the writer to
            drain the round's backlog (5000 cycles).
        ``lateness_med_us``, ``lateness_p99_us``: wake lateness of a 1 kHz
            :class:`hil.clock.RealTimeClock` loop that logs the cycle's 10 records, pooled
            over interleaved rounds; ``lateness_base_med_us``, ``lateness_base_p99_us``:
            the same loop without a log; ``lateness_p99_round_median_us`` and
            ``lateness_base_p99_round_median_us``: the median of the rounds' p99s (less
            swayed by one noisy second of the host).
        ``shipper_hold_p99_us``, ``shipper_hold_max_us``: how long one shipper step held
            the GIL in those runs (what logging can add to one wake-up).
    """
    calls, batches = (1000, 9) if quick else (2000, 31)
    cycles = _bench_cycles(500)
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as dname:
        d = Path(dname)
        out.update(_bench_put(d, cycles, calls, batches))
        out.update(_bench_builders(calls, batches))
        out.update(_bench_pickle(cycles, batches))
        out.update(_bench_writer_pieces(d, cycles, calls, batches))
        out.update(_bench_drain(d, cycles, quick))
        out.update(_bench_lockstep(d, cycles, quick))
        out.update(_lateness_ab(d, 2 if quick else 8, 0.5 if quick else 1.0, cycles))
    return out


def _bench_put(d: Path, cycles: list[list[tuple[str, Any]]], calls: int, batches: int
               ) -> dict[str, float]:
    """put(): the control thread's whole share of logging (a plain tuple, a Command)."""
    log = RunLog(d / "put.mcap", fsync_interval_s=None)
    put = log.put
    rec = cycles[0][0][1]
    cmd = cycles[0][2][1]  # a Command
    samples, nt_samples = [], []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for i in range(calls):
            put("/timing", i, rec)
        samples.append((time.perf_counter_ns() - t0) / calls / 1000.0)
        t0 = time.perf_counter_ns()
        for i in range(calls):
            put("/controller", i, cmd)
        nt_samples.append((time.perf_counter_ns() - t0) / calls / 1000.0)
        time.sleep(0.02)  # let the shipper and the writer keep up
    log.close()
    out: dict[str, float] = {}
    out["put_us"], out["put_p90_us"] = _median_p(samples, 0.9)
    out["put_namedtuple_us"] = statistics.median(nt_samples)
    return out


def _bench_builders(calls: int, batches: int) -> dict[str, float]:
    """Building one /measurement record (13 fields) by name with its builder, against
    the tuple display it returns, in a loop over local values as the bridge's is."""
    build = measurement
    th, thd, x, xd, ac, cc, st, ctr, cyc, ok, stale, thm, xm = (
        0.1, 0.2, 0.3, 0.4, 1234, -567, 0, 7, 42, True, False, 0.21, 0.41)
    kw, lit = [], []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            build(theta=th, theta_dot=thd, x=x, x_dot=xd, angle_counts=ac, cart_counts=cc,
                  status=st, counter=ctr, cycle=cyc, e2e_ok=ok, stale=stale,
                  theta_dot_model=thm, x_dot_model=xm)
        kw.append((time.perf_counter_ns() - t0) / calls / 1000.0)
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            (th, thd, x, xd, ac, cc, st, ctr, cyc, ok, stale, thm, xm)  # noqa: B018 - the cost
        lit.append((time.perf_counter_ns() - t0) / calls / 1000.0)
    return {"record_builder_us": statistics.median(kw),
            "record_tuple_us": statistics.median(lit)}


def _bench_pickle(cycles: list[list[tuple[str, Any]]], batches: int) -> dict[str, float]:
    """Pickling one record in a batch, by form (distinct records: no memo hits)."""
    import pickle

    import can

    forms = {
        "pickle_plain_us": [tuple(c[2][1]) for c in cycles],
        "pickle_namedtuple_us": [c[2][1] for c in cycles],
        "pickle_can_message_us": [can.Message(timestamp=c[4][1][0], arbitration_id=0x181,
                                              data=c[4][1][4]) for c in cycles],
    }
    out = {}
    for key, recs in forms.items():
        batch = [("/x", 1_000_000 + i, r) for i, r in enumerate(recs)]
        best = []
        for _ in range(batches):
            t0 = time.perf_counter_ns()
            pickle.dumps(batch, protocol=pickle.HIGHEST_PROTOCOL)
            best.append((time.perf_counter_ns() - t0) / len(batch) / 1000.0)
        out[key] = statistics.median(best)
    return out


def _bench_writer_pieces(d: Path, cycles: list[list[tuple[str, Any]]], calls: int,
                         batches: int) -> dict[str, float]:
    """The writer's pieces, timed on this thread: the generated encoders, and
    :meth:`~hil.runlog.mcap_writer.McapLogWriter.add_message`."""
    specs = channel_table()
    codecs = {t: ChannelCodec(specs[t]) for t, _ in cycles[0]}
    plain = [[(t, codecs[t].values(r)) for t, r in c] for c in cycles]
    encs = {t: c.encoders()[0] for t, c in codecs.items()}
    enc = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        n = 0
        for c in plain[:100]:
            for t, v in c:
                encs[t](v, 1_700_000_000_000_000_000)
                n += 1
        enc.append((time.perf_counter_ns() - t0) / n / 1000.0)
    with open(d / "w.mcap", "wb") as f:
        w = McapLogWriter(f, chunk_size=1 << 30)
        w.start()
        cid = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
        data = codecs["/controller"].encode_values(plain[0][2][1], 0)
        adds = []
        for _ in range(batches):
            t0 = time.perf_counter_ns()
            for i in range(calls):
                w.add_message(cid, i, data, i)
            adds.append((time.perf_counter_ns() - t0) / calls / 1000.0)
            w.flush()
        w.finish()
    return {"encode_us_per_msg": statistics.median(enc),
            "mcap_add_us": statistics.median(adds)}


def _bench_drain(d: Path, cycles: list[list[tuple[str, Any]]], quick: bool
                 ) -> dict[str, float]:
    """The writer process draining a lockstep burst (by compression), and the shipper's
    CPU per record in it."""
    n_cycles = 3000 if quick else 20_000
    msgs = n_cycles * len(cycles[0])
    out = {}
    for comp, suffix in (("zstd", ""), ("lz4", "_lz4"), ("", "_none")):
        if quick and comp != "zstd":
            continue
        st, wall = _drain_run(d, cycles, n_cycles, comp)
        assert st.complete and st.total_messages == msgs, st
        out[f"writer_us_per_msg{suffix}"] = st.writer_cpu_us_per_message
        out[f"bytes_per_msg_{comp or 'none'}"] = st.path.stat().st_size / msgs
        if comp == "zstd":
            out["ship_us_per_record"] = st.shipper_cpu_us_per_record
            out["writer_msgs_per_s"] = msgs / wall
    return out


def _bench_lockstep(d: Path, cycles: list[list[tuple[str, Any]]], quick: bool
                    ) -> dict[str, float]:
    """A lockstep-like loop without and with logging, in interleaved rounds (the host's
    speed drifts by tens of % over seconds)."""
    base_r: list[float] = []
    log_r: list[float] = []
    plain_r: list[float] = []
    drain = []
    plain = [[(t, r if type(r) is tuple else tuple(r)) for t, r in c] for c in cycles]
    for _ in range(2 if quick else 8):
        base_r.append(_lockstep(d, 5000, None)[0])
        us, drain_s = _lockstep(d, 5000, cycles)
        log_r.append(us)
        drain.append(drain_s)
        plain_r.append(_lockstep(d, 5000, plain)[0])
    return {
        "lockstep_us_per_cycle_base": statistics.median(base_r),
        "lockstep_us_per_cycle_logging": statistics.median(log_r),
        "lockstep_log_us_per_cycle": statistics.median(
            [b - a for a, b in zip(base_r, log_r, strict=True)]),
        "lockstep_log_us_per_cycle_plain": statistics.median(
            [b - a for a, b in zip(base_r, plain_r, strict=True)]),
        "lockstep_close_drain_s": statistics.median(drain),
    }


def _loop_lateness(d: Path, seconds: float, cycles: list[list[tuple[str, Any]]] | None
                   ) -> tuple[list[float], RunStats | None]:
    """Wake lateness samples (µs) of a 1 kHz :class:`hil.clock.RealTimeClock` loop (sleep,
    then spin on ``time.sleep(0)``) that logs one cycle's records per period (no log at
    all if ``cycles`` is None), and the log's stats."""
    from hil.clock import RealTimeClock

    n = int(seconds / 1e-3)
    log = RunLog(unique_path(d / "lat.mcap"), fsync_interval_s=None) if cycles else None
    clock = RealTimeClock(1e-3)
    clock.start()
    clock.wait()  # tick 0 returns at once
    late = []
    for k in range(n):
        tick = clock.wait()
        late.append(tick.jitter * 1e6)
        if log is not None and cycles is not None:
            t = time.perf_counter_ns()
            for topic, rec in cycles[k % len(cycles)]:
                log.put(topic, t, rec)
    return late, log.close() if log is not None else None


def _lockstep(d: Path, n: int, cycles: list[list[tuple[str, Any]]] | None
              ) -> tuple[float, float]:
    """A lockstep-like loop: ``n`` cycles of ~40 µs of Python work each, logging one
    cycle's records per cycle (or not). Its µs per cycle, and the s close() then took."""
    log = RunLog(unique_path(d / "lockstep.mcap"), fsync_interval_s=None) if cycles else None
    x = 0.1
    t0 = time.perf_counter()
    for k in range(n):
        for _ in range(330):  # ~40 µs: stands in for controller, codecs, supervisor, rig
            x = math.sin(x) + 0.5 * math.cos(x) * 1e-3 + 0.1
        if log is not None and cycles is not None:
            for topic, rec in cycles[k % len(cycles)]:
                log.put(topic, k * 1_000_000, rec)
    t1 = time.perf_counter()
    if log is not None:
        st = log.close()
        assert st.complete and st.total_dropped == 0, st
    return (t1 - t0) / n * 1e6, time.perf_counter() - t1


def _lateness_ab(d: Path, rounds: int, seconds: float,
                 cycles: list[list[tuple[str, Any]]]) -> dict[str, float]:
    """Interleaved rounds without and with logging (the host's own jitter drifts over
    seconds; interleaving compares like with like): pooled median and p99 of each, the
    median over rounds of each round's p99, and the shipper's GIL holds."""
    base: list[float] = []
    logged: list[float] = []
    base_p99: list[float] = []
    logged_p99: list[float] = []
    hold_p99: list[float] = []
    hold_max = 0.0
    for _ in range(rounds):
        b, _ = _loop_lateness(d, seconds, None)
        lg, st = _loop_lateness(d, seconds, cycles)
        assert st is not None
        base += b
        logged += lg
        base_p99.append(_median_p(b, 0.99)[1])
        logged_p99.append(_median_p(lg, 0.99)[1])
        hold_p99.append(st.shipper_hold_p99_us)
        hold_max = max(hold_max, st.shipper_hold_max_us)
    out = {}
    out["lateness_med_us"], out["lateness_p99_us"] = _median_p(logged, 0.99)
    out["lateness_base_med_us"], out["lateness_base_p99_us"] = _median_p(base, 0.99)
    out["lateness_p99_round_median_us"] = statistics.median(logged_p99)
    out["lateness_base_p99_round_median_us"] = statistics.median(base_p99)
    out["shipper_hold_p99_us"] = statistics.median(hold_p99)
    out["shipper_hold_max_us"] = hold_max
    return out


def _main(argv: list[str]) -> int:  # pragma: no cover - manual use
    quick = "--quick" in argv
    for k, v in bench_handoff(quick).items():
        print(f"{k:28s} {v:10.3f}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main(sys.argv[1:]))

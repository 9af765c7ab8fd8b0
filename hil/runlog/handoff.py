"""The run log in the loop's process: :class:`RunLog`, its queue, its hand-over.

The control loop hands each record over with :meth:`RunLog.put`, which appends a tuple to
a ``collections.deque`` and returns: no encoding, no I/O, no lock, no wake-up call
(~0.15 µs). A **shipper thread** in the loop's process wakes every ``poll_interval_s``
(10 ms), pops everything queued, pickles it and writes it to a pipe
(:mod:`hil.runlog.shipping`); or, with ``shipper="caller"`` (what the bridge uses), the
loop does that itself between cycles (:meth:`RunLog.ship`). A **writer process**
(:mod:`hil.runlog.writer`, started and watched by :mod:`hil.runlog.process`) reads the
pipe, encodes and writes MCAP.

Why it is shaped like this:

* **The loop's GIL does only the hand-off.** Encoding and writing happen in the writer
  process; what stays in the loop's process is ``put`` and shipping, ~0.45 µs per record
  of GIL time, in steps that hold the GIL for ~25 µs at real-time rates
  (:mod:`hil.runlog.shipping` says why and how).
* **Or the loop ships.** With ``shipper="caller"`` there is no shipper thread while the
  log is open: the loop calls :meth:`RunLog.ship` after a cycle's command has gone out
  (:class:`hil.loop.Bridge` does, every 10 ms in real time, every 64 cycles in
  lockstep), so no other thread of the process ever takes the GIL in the middle of a
  cycle. A SIGKILL then loses what was queued since the last call (10 ms). In real time
  it ships with ``block=False``: a batch the pipe has no room for (the writer starved of
  CPU, stopped, or stuck on a slow disk) waits in the loop's process and goes out later,
  in order, while :meth:`RunLog.put` drops beyond ``max_queue``; the loop never waits for
  its log. (A writer that stays behind that long also loses more than 10 ms to a SIGKILL
  of the loop's process: what waited.)
* **Bounded queue, newest dropped.** ``put`` never blocks: when ``max_queue`` records are
  queued (waiting in the deque plus shipped and not yet written by the writer, known from
  a shared counter) it drops the record and counts it per topic (:attr:`RunStats.dropped`).
  The bound is generous (2 M): it is what a real-time writer may fall behind by (a few
  minutes of records) before the loop loses any. Dropping the newest keeps what is
  logged contiguous up to the overload and costs the loop nothing. The shipper records
  the high-water mark at every wake-up. It may block on a full pipe; the control thread
  never does. The writer reads the pipe eagerly and keeps the backlog in its own memory.
* **Lockstep goes no faster than its log.** A lockstep run can produce records faster
  than one core encodes them (the writer sustains ~75-200 k messages/s here, 7-20 k
  cycles/s of 10 messages; on a loaded machine much less). A blocking ship (lockstep)
  that leaves the writer more than ``max_backlog`` records (128 Ki, ~10 s of a lockstep
  run's records and ~10 MB of the writer's memory) waits until it has worked off half
  (:attr:`RunStats.held_back_s`), so that a run of any length holds a bounded backlog
  instead of one that grows until ``max_queue`` drops records (a 600 s lockstep ``sim``
  run dropped 2.7 M of its ~7 M records that way, its two processes at 190 and 160 MB).
  A short run, or one whose writer keeps up, never waits.

Time: every message's ``log_time`` and ``publish_time`` are Unix epoch ns, computed as
``t_ns + epoch_offset_ns`` where ``t_ns`` is the time the caller passes, on the loop's
time base (``now_ns``, by default ``time.perf_counter_ns``: CLOCK_MONOTONIC on Linux, the
base of :class:`hil.clock.RealTimeClock`), and ``epoch_offset_ns`` is sampled once when
the log opens (``time.time_ns() - now_ns()``); the writer adds it. Log times are
therefore monotonic and never jump with NTP. A lockstep run passes its virtual time
(``now_ns`` returning virtual ns): the log then starts at the wall-clock start of the run
and advances by virtual time. The mapping is written to the ``clock`` metadata record.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import dataclasses
import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from types import TracebackType

from mcap.writer import CompressionType

from hil.runlog.channels import CHANNELS, ChannelSpec, channel_table
from hil.runlog.errors import RunLogError
from hil.runlog.files import (
    DBC_MEDIA_TYPE,
    TOML_MEDIA_TYPE,
    create_exclusive,
    default_run_path,
    read_attachment,
)
from hil.runlog.metadata import opening_metadata, str_map
from hil.runlog.process import WriterProcess
from hil.runlog.scheduling import SchedulingWatch
from hil.runlog.scheduling import writer_cpus as cpus_for_writer
from hil.runlog.shipping import PipeFeed, Shipper
from hil.runlog.stats import RunStats
from hil.runlog.wire import SLOT_CHANNELS, SLOT_CONSUMED, SLOT_FLUSHED, Item, WriterConfig

_log = logging.getLogger(__name__)

#: close() with no timeout gives up when the writer has made no progress for this long, s.
CLOSE_STALL_S = 30.0

_COMPRESSION_NAMES = {CompressionType.ZSTD: "zstd", CompressionType.LZ4: "lz4",
                      CompressionType.NONE: ""}


def _check_settings(flush_interval_s: float, poll_interval_s: float,
                    startup_timeout_s: float, max_queue: int, lift_after_s: float | None,
                    ship_batch: int, shipper: str, compression: CompressionType | str) -> str:
    """Check :class:`RunLog`'s settings; returns the compression's name.

    Raises:
        ValueError: naming the setting that is wrong and what it must be.
    """
    for name, v in (("flush_interval_s", flush_interval_s),
                    ("poll_interval_s", poll_interval_s),
                    ("startup_timeout_s", startup_timeout_s)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"RunLog {name} = {v!r}: must be a finite number of s > 0")
    if max_queue < 1:
        raise ValueError(f"RunLog max_queue = {max_queue!r}: must be >= 1")
    if lift_after_s is not None and not (math.isfinite(lift_after_s) and lift_after_s > 0):
        raise ValueError(f"RunLog lift_after_s = {lift_after_s!r}: a finite number of s > 0"
                         ", or None (never)")
    if ship_batch < 1:
        raise ValueError(f"RunLog ship_batch = {ship_batch!r}: must be >= 1")
    if shipper not in ("thread", "caller"):
        raise ValueError(f"RunLog shipper = {shipper!r}: 'thread' (a shipper thread "
                         "wakes every poll_interval_s) or 'caller' (the owner calls "
                         "ship())")
    comp = (_COMPRESSION_NAMES[compression] if isinstance(compression, CompressionType)
            else compression)
    if comp not in ("zstd", "lz4", ""):
        raise ValueError(f"RunLog compression = {compression!r}: zstd, lz4 or none")
    return comp


class RunLog:
    """One MCAP file per run, encoded and written by a writer process.

    Args:
        path: the file; default :func:`default_run_path` of ``directory`` and ``profile``.
            An existing file is never overwritten: a ``-1``, ``-2``, ... suffix is added
            (see :attr:`path` for the name used). Parent directories are created.
        profile: the config profile's name (file name and ``run`` metadata).
        directory: where the default path goes.
        channels: the channel table (default :data:`hil.runlog.CHANNELS`).
        config: path of the run's TOML config, attached under its file name
            (media type ``application/toml``).
        dbc: path of the DBC file, attached under its file name (``text/x-dbc``).
        parameters: arbitrary parameters for the ``parameters`` metadata record (values
            are written with ``str``).
        now_ns: the loop's time base in ns (see the module docstring).
        epoch_offset_ns: ns to add to ``t_ns`` for Unix epoch ns; default sampled now as
            ``time.time_ns() - now_ns()``.
        max_queue: the queue bound, records (queued plus shipped and not yet written);
            records beyond it are dropped and counted.
        flush_interval_s: longest time between chunk flushes while data arrives, s.
        poll_interval_s: the shipper's wake-up period, s: a record waits at most this long
            in the loop's process.
        chunk_size: a chunk is also closed when it grows past this many bytes.
        compression: chunk compression, ``CompressionType`` or ``"zstd"``/``"lz4"``/``""``
            (zstd level 1 by default).
        fsync_interval_s: longest time between ``os.fsync`` calls, s; None never syncs
            (a SIGKILL loses nothing flushed either way; fsync guards against power loss).
        startup_timeout_s: how long to wait for the writer process to open the file, s.
        writer_nice: added to the writer process's nice value, so that under CPU overload
            the loop's process wins (the writer also drops a SCHED_FIFO policy it would
            inherit from a real-time thread).
        writer_idle: run the writer under SCHED_IDLE (Linux; then ``writer_nice`` does not
            apply): it gets only CPU time nothing else wants, so a waking loop never waits
            for it. On a machine whose cores other processes keep busy it would starve:
            once it is ``lift_after_s`` behind, and for the final drain at close(), it is
            raised to SCHED_OTHER at nice ``writer_nice`` where Linux allows (see
            :mod:`hil.runlog.scheduling`).
        writer_cpus: the CPUs the writer may use; default those the calling thread is not
            pinned to (all, if it is not pinned).
        lift_after_s: how far behind (s) a SCHED_IDLE writer may fall, waiting for a CPU
            rather than working, before it is raised to SCHED_OTHER (``writer_idle``);
            None: only for the final drain at close(). The default keeps a SIGKILL's loss
            near the flush window on a machine whose cores other processes keep busy.
        ship_batch: records per pickle when a shipper wake-up finds at most 1024 queued
            (real-time rates); bounds how long one step holds the loop process's GIL
            (~0.3 µs a record, ~1 µs on a core that was idle). At lockstep rates a wake-up
            ships everything in one pickle.
        shipper: ``"thread"`` (default): a shipper thread wakes every
            ``poll_interval_s``. ``"caller"``: no thread runs while the log is open; the
            owner calls :meth:`ship` (one pickle per call), and :meth:`close` drains the
            rest. A real-time loop wants this: a thread that wakes on its own takes the
            GIL from the loop in the middle of a cycle (with the thread, wake jitter p99
            was ~350 µs in ``hil sim`` on a 2-core VM; with the loop shipping after each
            cycle's command, ~20 µs).
        max_backlog: records the writer process may have to write when a blocking
            :meth:`ship` (lockstep) returns: beyond it the ship waits until the writer
            has worked off half (:attr:`RunStats.held_back_s` says how long), so that a
            long lockstep run holds a bounded backlog (~10 MB in the writer by default)
            instead of one that grows with the run until ``max_queue`` drops records.
        live: ``(host, port)``: the writer also serves every message on a Foxglove
            WebSocket server there (:mod:`hil.live`); None: no live view.

    Raises:
        RunLogError: if the file cannot be created or the writer process cannot start.
        ValueError: for a bad parameter.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | None = None,
        *,
        profile: str = "run",
        directory: str | os.PathLike[str] = "runs",
        channels: Iterable[ChannelSpec] = CHANNELS,
        config: str | os.PathLike[str] | None = None,
        dbc: str | os.PathLike[str] | None = None,
        parameters: Mapping[str, object] | None = None,
        now_ns: Callable[[], int] = time.perf_counter_ns,
        epoch_offset_ns: int | None = None,
        max_queue: int = 2_000_000,
        flush_interval_s: float = 0.05,
        poll_interval_s: float = 0.01,
        chunk_size: int = 256 * 1024,
        compression: CompressionType | str = CompressionType.ZSTD,
        fsync_interval_s: float | None = 1.0,
        startup_timeout_s: float = 60.0,
        writer_nice: int = 5,
        writer_idle: bool = True,
        writer_cpus: Iterable[int] | None = None,
        ship_batch: int = 32,
        shipper: str = "thread",
        lift_after_s: float | None = 0.1,
        max_backlog: int = 1 << 17,
        live: tuple[str, int] | None = None,
    ) -> None:
        comp = _check_settings(flush_interval_s, poll_interval_s, startup_timeout_s,
                               max_queue, lift_after_s, ship_batch, shipper, compression)
        if max_backlog < 1:
            raise ValueError(f"RunLog max_backlog = {max_backlog!r}: must be >= 1")
        self._specs = channel_table(tuple(channels))
        self._now_ns = now_ns
        self.epoch_offset_ns = (
            time.time_ns() - now_ns() if epoch_offset_ns is None else int(epoch_offset_ns)
        )
        attachments = tuple(read_attachment(src, media) for src, media in
                            ((config, TOML_MEDIA_TYPE), (dbc, DBC_MEDIA_TYPE))
                            if src is not None)
        target = Path(path) if path is not None else default_run_path(directory, profile)
        try:
            self.path = create_exclusive(target)
        except OSError as e:
            raise RunLogError(f"{target}: cannot create the run log: {e}") from e

        # The queue: put() appends while fewer than _cap records wait (the bound less
        # what the writer has not consumed yet; 0 once closing or the writer is dead).
        self._q: collections.deque[Item] = collections.deque()
        self._capacity = max_queue
        self._cap = max_queue
        self._dropped: dict[str, int] = {}  # by put() on the control thread
        self._close_lock = threading.RLock()
        self._result: RunStats | None = None
        t_open = time.perf_counter()
        cfg = WriterConfig(
            path=str(self.path), specs=tuple(self._specs.values()),
            epoch_offset_ns=self.epoch_offset_ns,
            metadata=opening_metadata(
                profile=profile, file_name=self.path.name, now_ns=now_ns,
                epoch_offset_ns=self.epoch_offset_ns, parameters=parameters,
                flush_interval_s=flush_interval_s, poll_interval_s=poll_interval_s,
                max_queue=max_queue, compression=comp),
            attachments=attachments, compression=comp, chunk_size=chunk_size,
            flush_interval_s=flush_interval_s, fsync_interval_s=fsync_interval_s,
            nice=writer_nice, idle=writer_idle, cpus=cpus_for_writer(writer_cpus),
            sys_path=tuple(sys.path),
            live_host=live[0] if live is not None else "", live_port=live[1] if live else 0,
        )
        try:
            self._proc = WriterProcess(cfg, SLOT_CHANNELS + len(self._specs),
                                       startup_timeout_s, self.path, self._drop_from_now)
        except BaseException:
            with contextlib.suppress(OSError):
                self.path.unlink()
            raise
        self._watch = SchedulingWatch(self._proc.pid, self.path.name, idle=writer_idle,
                                      nice=writer_nice, lift_after_s=lift_after_s,
                                      t_open=t_open)
        self._feed = PipeFeed(self._proc, self._specs, batch=ship_batch,
                              caller=shipper == "caller", name=self.path.name)
        self._shipper = Shipper(self._q, self._dropped, self._feed, self._proc, self._watch,
                                capacity=max_queue, poll_s=poll_interval_s,
                                caller=shipper == "caller", name=self.path.name,
                                set_bound=self._set_bound, max_backlog=max_backlog)
        # A run that forgets close() still ends with a footer at interpreter exit (atexit
        # runs before daemon threads are stopped).
        atexit.register(self.close)

    def _set_bound(self, n: int) -> None:
        """From now on put() queues while fewer than ``n`` records wait."""
        self._cap = n

    def _drop_from_now(self) -> None:
        """The writer is dead or failed: put() drops everything from now on."""
        self._set_bound(0)

    # --- the control thread's side ------------------------------------------------------

    def put(self, topic: str, t_ns: int, record: object) -> None:
        """Hand one record to the logger; never blocks, never raises for a full queue.

        Args:
            topic: a channel topic of the table (e.g. ``"/timing"``). An unknown topic is
                counted as an encode error, not raised here.
            t_ns: the record's time on the loop's time base, integer ns (see the module
                docstring), e.g. ``int(tick.deadline * 1e9)`` or ``time.perf_counter_ns()``.
            record: best a plain tuple in the channel's field order with builtin values
                (float, int, bool, str, bytes, None), as the builders of
                :mod:`hil.runlog.records` return it; also a NamedTuple, a mapping, or an
                object with the fields as attributes (converted by the shipper thread).
                It is read later on the shipper thread: do not mutate it afterwards (pass
                ``bytes``, not a reused ``bytearray``).

        Any thread may call it (``deque.append`` is atomic); the drop counter is exact
        for one producer and may miss a count when several drop at the same instant.
        """
        q = self._q
        if len(q) < self._cap:
            q.append((topic, t_ns, record))
        else:
            self._dropped[topic] = self._dropped.get(topic, 0) + 1

    def now_ns(self) -> int:
        """The current time on the loop's time base, ns (for records that carry none)."""
        return self._now_ns()

    def epoch_ns(self, t_ns: int) -> int:
        """The log time (Unix epoch ns) that ``t_ns`` on the loop's time base maps to."""
        return t_ns + self.epoch_offset_ns

    def attach(self, name: str, data: bytes, media_type: str, create_time_ns: int = 0) -> None:
        """Add an attachment (written by the writer process; never dropped for a full
        queue; if the writer died it is lost, counted as ``(attach)`` in the drops).

        Args:
            name: its name in the file, e.g. ``"config.toml"``.
            data: its bytes.
            media_type: e.g. ``"application/toml"``.
            create_time_ns: when the source was created/modified, Unix epoch ns (0 unknown).

        Raises:
            RunLogError: after :meth:`close`.
        """
        self._check_open("attach")
        self._q.append((None, "attach",
                        (int(create_time_ns), time.time_ns(), str(name), str(media_type),
                         bytes(data))))

    def add_metadata(self, name: str, data: Mapping[str, object]) -> None:
        """Add a metadata record (values written with ``str``; never dropped for a full
        queue; if the writer died it is lost, counted as ``(metadata)`` in the drops).

        Raises:
            RunLogError: after :meth:`close`.
        """
        self._check_open("add_metadata")
        self._q.append((None, "metadata", (str(name), str_map(data))))

    def _check_open(self, what: str) -> None:
        if self._shipper.closing:
            raise RunLogError(f"RunLog.{what}() after close(): {self.path} is finished")

    @property
    def error(self) -> BaseException | None:
        """Why the writer process stopped (a :class:`RunLogError`), or None while it runs."""
        dead = self._proc.dead
        return RunLogError(dead) if dead is not None else None

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has finished."""
        return self._result is not None

    @property
    def writer_pid(self) -> int | None:
        """The writer process's pid."""
        return self._proc.pid

    @property
    def shipped(self) -> int:
        """Records handed to the writer process so far."""
        return self._feed.shipped

    @property
    def flushed_messages(self) -> dict[str, int]:
        """Messages per topic that the writer has flushed to the file so far (live)."""
        return self._flushed_messages()

    @property
    def deferred_ships(self) -> int:
        """Batches that a non-blocking :meth:`ship` found no room for in the pipe, kept
        and sent later (a writer that fell behind)."""
        return self._feed.deferred

    @property
    def caller_ships(self) -> bool:
        """Whether the owner ships (``shipper="caller"``): then it calls :meth:`ship`."""
        return self._shipper.caller

    def ship(self, block: bool = True) -> None:
        """Caller mode: move everything queued to the writer process now, on this thread.

        For a loop that has slack after its cycle's work (the bridge calls it every 10 ms
        in real time, every 64 cycles in lockstep): no other thread of the process
        then wants the GIL in the middle of a cycle. The cost is the pickling (~0.3 µs a
        record) and one pipe write.

        Args:
            block: a full pipe (the writer behind: no CPU for it, stopped, a slow disk)
                makes the write wait, and so does a writer with more than
                ``max_backlog`` records to write (lockstep: the loop goes no faster than
                its log).
                With False (real time) it never waits: a batch the pipe has no room for
                is kept, in order, and goes out at a later call with room (or at close);
                while batches wait, what they hold counts against ``max_queue``, so a
                writer that stays behind makes :meth:`put` drop (counted), never the
                loop wait. Where the room cannot be known (not Linux), it blocks.

        Raises:
            RunLogError: if this log ships on its own thread (``shipper="thread"``).
        """
        if not self._shipper.caller:
            raise RunLogError(f"RunLog.ship(): {self.path.name} ships on its own thread "
                              "(shipper='thread'); ship() is for shipper='caller'")
        self._shipper.ship(block)

    # --- statistics ---------------------------------------------------------------------

    def _flushed_messages(self) -> dict[str, int]:
        out = {}
        for i, topic in enumerate(self._specs):
            n = self._proc.counter(SLOT_CHANNELS + i)
            if n:
                out[topic] = n
        return out

    def _snapshot(self, complete: bool, error: str | None) -> RunStats:
        feed, shipper = self._feed, self._shipper
        hold_p99, hold_max = feed.hold_stats()
        return RunStats(
            path=self.path,
            messages=self._flushed_messages(),
            dropped=shipper.merged_drops(),
            high_water=shipper.high_water,
            capacity=self._capacity,
            encode_errors=feed.encode_errors,
            first_encode_error=feed.first_encode_error,
            writer_error=error,
            flushes=0,
            writer_cpu_us_per_message=0.0,
            complete=complete,
            shipper_cpu_us_per_record=shipper.cpu_us_per_record(),
            shipper_hold_p99_us=hold_p99,
            shipper_hold_max_us=hold_max,
            writer_priority=self._watch.priority,
            held_back_s=shipper.held_back_s,
        )

    # --- closing ------------------------------------------------------------------------

    def _wait_for_writer(self, timeout_s: float | None) -> str | None:
        """Wait for the shipper to hand over everything and the writer to finish.

        Returns:
            None, or why the wait was given up (the writer is then killed).
        """
        start = time.monotonic()
        last_progress, seen = start, -1
        thread = self._shipper.thread
        while thread.is_alive():
            thread.join(0.1)
            now = time.monotonic()
            done = self._proc.counter(SLOT_CONSUMED)
            if done != seen:
                seen, last_progress = done, now
            if timeout_s is not None and now - start > timeout_s:
                why = f"still busy after {timeout_s} s"
            elif timeout_s is None and now - last_progress > CLOSE_STALL_S:
                why = f"made no progress for {CLOSE_STALL_S} s"
            else:
                continue
            self._proc.abandon()
            thread.join(10.0)
            backlog = self._feed.shipped - self._proc.counter(SLOT_CONSUMED)
            return (f"the writer process {why} with {backlog} records to write; killed, "
                    "the file is left without a footer (readable up to its last flushed "
                    "chunk)")
        return None

    def close(self, stats: Mapping[str, object] | None = None,
              timeout_s: float | None = None) -> RunStats:
        """Stop logging, let the writer drain, write the end-of-run stats and the footer.

        Idempotent: later calls return the first call's result. Safe from a ``finally``,
        from another thread (it waits for a :meth:`ship` in progress), or from a signal
        handler that interrupts a running close (that call returns the stats so far at
        once). Not from a signal handler that interrupts :meth:`ship` on its own thread:
        that raises :class:`RunLogError` (set a flag there, and close from the loop's
        ``finally``, as :mod:`hil.app` does). Never raises for a failed writer: a writer
        process that died is reported in :attr:`RunStats.writer_error` (and logged); the
        file then keeps what was flushed and has no footer, like a killed run.

        Args:
            stats: the end-of-run statistics (values written with ``str``) for the
                ``stats`` metadata record, written before the summary.
            timeout_s: the longest wait for the writer to drain and finish, s. The
                default, None, waits as long as the writer makes progress (a lockstep run
                leaves at most ``max_backlog`` records: ~3-5 µs each) and gives up after
                :data:`CLOSE_STALL_S` (30 s) without any. A writer given up on is killed and
                the file is left without a footer.

        Returns:
            The logger's statistics: the writer's counts (messages per topic, encode
            errors, flushes, CPU per message) and the loop side's (drops, high water,
            shipper CPU per record).

        Raises:
            RunLogError: if called from the shipper thread itself, or while this thread is
                inside :meth:`ship` (a signal handler).
        """
        shipper = self._shipper
        if threading.current_thread() is shipper.thread:
            raise RunLogError("RunLog.close() called from its own shipper thread")
        if shipper.in_ship == threading.get_ident():
            raise RunLogError(f"RunLog.close() on {self.path.name} interrupted ship() on the"
                              " same thread (a signal handler?): close it from the loop's"
                              " finally instead")
        with self._close_lock:
            if self._result is not None:
                return self._result
            if shipper.closing:  # re-entered, e.g. from a signal handler during close
                return self._snapshot(False, "close() interrupted while closing")
            shipper.begin_close(str_map(stats) if stats is not None else None)
            self._watch.lift_for_close()
            shipper.drain()
            result = self._result_of(self._wait_for_writer(timeout_s))
            self._proc.end()
            self._result = result
            atexit.unregister(self.close)
            return result

    def _result_of(self, gave_up: str | None) -> RunStats:
        """The writer's statistics with the loop side's drops, or, if it did not finish
        the file, the loop side's snapshot with what went wrong."""
        final = self._proc.final
        if final is not None and gave_up is None:
            late = self._shipper.merged_drops()  # also what put() dropped while closing
            return dataclasses.replace(final, path=self.path, dropped=late,
                                       writer_priority=self._watch.priority)
        error = gave_up or self._proc.dead or "the writer process did not finish the file"
        unflushed = self._feed.shipped - self._proc.counter(SLOT_FLUSHED)
        if unflushed > 0:  # shipped, not in the file, counted nowhere else
            error += (f"; about {unflushed} records handed to it before were not "
                      "flushed to the file")
        _log.error("run log %s: %s", self.path, error)
        return self._snapshot(False, error)

    def __enter__(self) -> RunLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

"""The MCAP run logger: one file per run, written off the control thread.

The control loop hands each record over with :meth:`RunLog.put`, which appends a tuple to
a ``collections.deque`` and returns; no encoding, no I/O, no lock, no wake-up call. A
writer thread polls the queue, turns records into JSON messages by the channel table of
:mod:`hil.schemas`, and writes MCAP.

Why it is shaped like this:

* **No wake-up from the loop.** Notifying a condition costs a lock round trip on the
  control thread; the writer instead wakes every ``poll_interval_s`` (10 ms), so a record
  waits at most that long before it is encoded.
* **Short batches, then a real sleep.** The writer holds the GIL while it encodes. A
  control thread waking from its deadline sleep (or spinning on ``time.sleep(0)``, which
  hands the GIL over) must take it back; if the writer never lets go, that happens only
  when the 5 ms switch interval forces it. So the writer encodes for at most
  ``batch_budget_s`` (100 µs, about 5 records), then sleeps ``batch_pause_s`` (100 µs)
  if more are queued; ``time.sleep(0)`` would not do, the writer could take the GIL
  straight back. A control thread thus waits at most about one batch for the GIL.
* **Bounded queue, newest dropped.** ``put`` never blocks: when ``max_queue`` records are
  waiting it drops the record and counts it per topic (:attr:`RunStats.dropped`). The
  writer also records the queue's high-water mark (sampled at every batch). Dropping the
  newest keeps what is logged contiguous up to the overload and costs the loop nothing.
* **Chunks closed by time.** Every ``flush_interval_s`` (50 ms) the open chunk is closed
  and the file object flushed (``mcap.writer.Writer.flush()``, mcap >= 1.6), so a killed
  process loses at most ``flush_interval_s + poll_interval_s`` plus one batch of data,
  and the file stays readable with ``NonSeekingReader``. The kernel keeps flushed data
  across a SIGKILL; ``os.fsync`` (every ``fsync_interval_s``, 1 s) is for power loss.
  Chunks also close when they exceed ``chunk_size``. With an mcap that has no
  ``Writer.flush`` (< 1.6) chunks close by size only, and the chunk size is cut to 4 KiB
  so that a loop at 1 kHz still closes one every few ms.

Time: every message's ``log_time`` and ``publish_time`` are Unix epoch ns, computed as
``t_ns + epoch_offset_ns`` where ``t_ns`` is the time the caller passes, on the loop's
time base (``now_ns``, by default ``time.perf_counter_ns``: CLOCK_MONOTONIC on Linux, the
base of :class:`hil.clock.RealTimeClock`), and ``epoch_offset_ns`` is sampled once when
the log opens (``time.time_ns() - now_ns()``). Log times are therefore monotonic and never
jump with NTP. A lockstep run passes its virtual time (``now_ns`` returning virtual ns):
the log then starts at the wall-clock start of the run and advances by virtual time. The
mapping is written to the ``clock`` metadata record.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import datetime as _dt
import importlib.metadata
import logging
import math
import os
import platform
import re
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.writer import CompressionType, Writer

from controller.contract import Command
from hil.runread import RunAttachment, RunData, RunFileError, read_run
from hil.schemas import CHANNELS, ChannelCodec, ChannelSpec, channel_table, foxglove_level

__all__ = [
    "RunAttachment",
    "RunData",
    "RunFileError",
    "RunLog",
    "RunLogError",
    "RunLogHandler",
    "RunStats",
    "bench_handoff",
    "default_run_path",
    "read_run",
    "unique_path",
    "versions",
]

_log = logging.getLogger(__name__)

#: Media types of the attachments the logger adds itself.
TOML_MEDIA_TYPE = "application/toml"
DBC_MEDIA_TYPE = "text/x-dbc"

_FALLBACK_CHUNK_SIZE = 4096


def _chunk_closer(w: Writer) -> Callable[[], None] | None:
    """``w.flush`` (close the open chunk, write it, flush the stream) if this mcap has it."""
    fn = getattr(w, "flush", None)
    return fn if callable(fn) else None


def _finisher(w: Writer) -> Callable[[], None]:
    # mcap's ``finish`` is unannotated; give it a type once instead of at each call.
    fn: Callable[[], None] = w.finish
    return fn
_Item = tuple[str | None, int, object]


class RunLogError(RuntimeError):
    """The run log cannot be opened or used (the message says why and what to do)."""


def versions() -> dict[str, str]:
    """Versions of the software a run depends on, for the ``versions`` metadata record."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("pendulum-hil", "python-can", "mcap", "numpy", "cantools"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _safe_profile(profile: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9_-]+", "_", profile).strip("_")
    return cleaned or "run"


def default_run_path(
    directory: str | os.PathLike[str] = "runs",
    profile: str = "run",
    when: _dt.datetime | None = None,
) -> Path:
    """``<directory>/<UTC timestamp>-<profile>.mcap``, e.g. ``runs/20260101T120000Z-sim.mcap``.

    Args:
        directory: where runs go.
        profile: the config profile's name (characters unsafe in file names become ``_``).
        when: the start time (default now); a naive datetime is taken as UTC.
    """
    t = when or _dt.datetime.now(_dt.UTC)
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.UTC)
    stamp = t.astimezone(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(directory) / f"{stamp}-{_safe_profile(profile)}.mcap"


def unique_path(path: str | os.PathLike[str]) -> Path:
    """``path`` if it does not exist, else the first free ``<stem>-1<suffix>``, ``-2``, ..."""
    p = Path(path)
    if not p.exists():
        return p
    for i in range(1, 10_000):
        q = p.with_name(f"{p.stem}-{i}{p.suffix}")
        if not q.exists():
            return q
    raise RunLogError(f"{p}: 10000 runs of that name already exist; choose another path")


def _open_exclusive(path: Path) -> tuple[Path, IO[bytes]]:
    """Create and open the first free variant of ``path``; never truncates a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        p = unique_path(path)
        try:
            return p, open(p, "xb")
        except FileExistsError:  # created between the check and the open: try the next
            continue
    raise RunLogError(f"{path}: could not create a new file next to it")


@dataclass(frozen=True)
class RunStats:
    """What the logger did, as known at :meth:`RunLog.close`.

    Attributes:
        path: the file.
        messages: topic → messages written.
        dropped: topic → records dropped because the queue was full or the log closed.
        high_water: the most records seen waiting in the queue (sampled per batch).
        capacity: the queue bound (``max_queue``).
        encode_errors: records that did not fit their channel (or named no channel).
        first_encode_error: the first such error, or None.
        writer_error: why the writer thread died or the file could not be finished, or None.
        flushes: chunk flushes (time- or close-triggered).
        writer_cpu_us_per_message: the writer thread's CPU time per message written, µs
            (encoding, MCAP records, compression, flushes).
        complete: True when the footer and summary were written.
    """

    path: Path
    messages: dict[str, int]
    dropped: dict[str, int]
    high_water: int
    capacity: int
    encode_errors: int
    first_encode_error: str | None
    writer_error: str | None
    flushes: int
    writer_cpu_us_per_message: float
    complete: bool

    @property
    def total_messages(self) -> int:
        """Messages written over all topics."""
        return sum(self.messages.values())

    @property
    def total_dropped(self) -> int:
        """Records dropped over all topics."""
        return sum(self.dropped.values())

    def as_metadata(self) -> dict[str, str]:
        """A str → str map for the ``runlog`` metadata record."""
        out = {
            "messages": str(self.total_messages),
            "dropped": str(self.total_dropped),
            "queue_high_water": str(self.high_water),
            "queue_capacity": str(self.capacity),
            "encode_errors": str(self.encode_errors),
            "flushes": str(self.flushes),
            "writer_cpu_us_per_message": f"{self.writer_cpu_us_per_message:.3f}",
        }
        if self.first_encode_error:
            out["first_encode_error"] = self.first_encode_error
        if self.writer_error:
            out["writer_error"] = self.writer_error
        for topic, n in sorted(self.messages.items()):
            out[f"messages{topic}"] = str(n)
        for topic, n in sorted(self.dropped.items()):
            out[f"dropped{topic}"] = str(n)
        return out


def _str_map(m: Mapping[str, object]) -> dict[str, str]:
    return {str(k): str(v) for k, v in m.items()}


class RunLog:
    """One MCAP file per run, written by a background thread.

    Args:
        path: the file; default :func:`default_run_path` of ``directory`` and ``profile``.
            An existing file is never overwritten: a ``-1``, ``-2``, ... suffix is added
            (see :attr:`path` for the name used). Parent directories are created.
        profile: the config profile's name (file name and ``run`` metadata).
        directory: where the default path goes.
        channels: the channel table (default :data:`hil.schemas.CHANNELS`).
        config: path of the run's TOML config, attached under its file name
            (media type ``application/toml``).
        dbc: path of the DBC file, attached under its file name (``text/x-dbc``).
        parameters: arbitrary parameters for the ``parameters`` metadata record (values
            are written with ``str``).
        now_ns: the loop's time base in ns (see the module docstring).
        epoch_offset_ns: ns to add to ``t_ns`` for Unix epoch ns; default sampled now as
            ``time.time_ns() - now_ns()``.
        max_queue: the queue bound; records beyond it are dropped and counted.
        flush_interval_s: longest time between chunk flushes while data arrives, s.
        poll_interval_s: the writer's wake-up period when the queue is empty, s.
        batch_budget_s: how long the writer encodes before it pauses, s (>= 1 record).
        batch_pause_s: the pause between batches when more are queued, s (lets the
            control thread take the GIL).
        chunk_size: a chunk is also closed when it grows past this many bytes.
        compression: chunk compression (zstd by default; lz4 or none).
        fsync_interval_s: longest time between ``os.fsync`` calls, s; None never syncs
            (a SIGKILL loses nothing flushed either way; fsync guards against power loss).

    Raises:
        RunLogError: if the file cannot be created.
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
        max_queue: int = 100_000,
        flush_interval_s: float = 0.05,
        poll_interval_s: float = 0.01,
        batch_budget_s: float = 100e-6,
        batch_pause_s: float = 100e-6,
        chunk_size: int = 256 * 1024,
        compression: CompressionType = CompressionType.ZSTD,
        fsync_interval_s: float | None = 1.0,
    ) -> None:
        for name, v in (("flush_interval_s", flush_interval_s),
                        ("poll_interval_s", poll_interval_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RunLog {name} = {v!r}: must be a finite number of s > 0")
        if max_queue < 1:
            raise ValueError(f"RunLog max_queue = {max_queue!r}: must be >= 1")
        self._specs = channel_table(tuple(channels))
        self._now_ns = now_ns
        self.epoch_offset_ns = (
            time.time_ns() - now_ns() if epoch_offset_ns is None else int(epoch_offset_ns)
        )
        target = Path(path) if path is not None else default_run_path(directory, profile)
        try:
            self.path, self._stream = _open_exclusive(target)
        except OSError as e:
            raise RunLogError(f"{target}: cannot create the run log: {e}") from e

        self._has_flush = callable(getattr(Writer, "flush", None))
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_size if self._has_flush else min(chunk_size, _FALLBACK_CHUNK_SIZE),
            compression=compression,
        )
        self._close_chunk = _chunk_closer(self._writer)
        self._q: collections.deque[_Item] = collections.deque()
        self._cap = max_queue
        self._capacity = max_queue
        self._dropped: dict[str, int] = {}
        self._high_water = 0
        self._flush_interval = flush_interval_s
        self._poll = poll_interval_s
        self._budget = batch_budget_s
        self._pause = batch_pause_s
        self._fsync_interval = fsync_interval_s
        self._last_fsync = time.monotonic()
        self._registered: dict[str, tuple[int, ChannelCodec]] = {}
        self._counts: dict[str, int] = {}
        self._bad_topics: set[str] = set()
        self._encode_errors = 0
        self._first_encode_error: str | None = None
        self._flushes = 0
        self._writer_cpu_ns = 0
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._close_lock = threading.RLock()
        self._closing = False
        self._result: RunStats | None = None

        try:
            self._write_preamble(profile, config, dbc, parameters)
        except Exception as e:
            self._stream.close()
            raise RunLogError(f"{self.path}: cannot write the run log header: {e}") from e
        self._thread = threading.Thread(
            target=self._run, name=f"runlog-writer:{self.path.name}", daemon=True
        )
        self._thread.start()
        # A run that forgets close() still ends with a footer at interpreter exit (atexit
        # runs before daemon threads are stopped).
        atexit.register(self.close)

    # --- the control thread's side ------------------------------------------------------

    def put(self, topic: str, t_ns: int, record: object) -> None:
        """Hand one record to the logger; never blocks, never raises for a full queue.

        Args:
            topic: a channel topic of the table (e.g. ``"/timing"``). An unknown topic is
                counted as an encode error by the writer, not raised here.
            t_ns: the record's time on the loop's time base, integer ns (see the module
                docstring), e.g. ``int(tick.deadline * 1e9)`` or ``time.perf_counter_ns()``.
            record: a tuple/NamedTuple in the channel's field order, a mapping, or an object
                with the fields as attributes; values plain floats/ints/strs/bools (bytes
                for hex fields). It is encoded later on the writer thread: do not mutate it
                afterwards (pass ``bytes``, not a reused ``bytearray``).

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
        """Add an attachment (written by the writer thread, never dropped).

        Args:
            name: its name in the file, e.g. ``"config.toml"``.
            data: its bytes.
            media_type: e.g. ``"application/toml"``.
            create_time_ns: when the source was created/modified, Unix epoch ns (0 unknown).
        """
        self._check_open("attach")
        log_time = time.time_ns()
        blob = bytes(data)

        def op(w: Writer) -> None:
            w.add_attachment(create_time_ns, log_time, name, media_type, blob)

        self._q.append((None, 0, op))

    def add_metadata(self, name: str, data: Mapping[str, object]) -> None:
        """Add a metadata record (values written with ``str``; never dropped)."""
        self._check_open("add_metadata")
        m = _str_map(data)

        def op(w: Writer) -> None:
            w.add_metadata(name, m)

        self._q.append((None, 0, op))

    def _check_open(self, what: str) -> None:
        if self._closing:
            raise RunLogError(f"RunLog.{what}() after close(): {self.path} is finished")

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, or None while it is healthy."""
        return self._error

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has finished."""
        return self._result is not None

    # --- the writer thread --------------------------------------------------------------

    def _write_preamble(
        self,
        profile: str,
        config: str | os.PathLike[str] | None,
        dbc: str | os.PathLike[str] | None,
        parameters: Mapping[str, object] | None,
    ) -> None:
        """Header, metadata and attachments known at open (before the thread starts)."""
        w = self._writer
        vers = versions()
        w.start(profile="", library=f"pendulum-hil/{vers['pendulum-hil']}")
        w.add_metadata("run", {
            "profile": profile,
            "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
            "file": self.path.name,
            "host": platform.node(),
        })
        w.add_metadata("versions", vers)
        w.add_metadata("clock", {
            "log_time": "Unix epoch ns = t_ns (loop time base) + epoch_offset_ns",
            "time_base": getattr(self._now_ns, "__qualname__", repr(self._now_ns)),
            "epoch_offset_ns": str(self.epoch_offset_ns),
        })
        if parameters is not None:
            w.add_metadata("parameters", _str_map(parameters))
        w.add_metadata("runlog_config", {
            "flush_interval_s": str(self._flush_interval),
            "poll_interval_s": str(self._poll),
            "max_queue": str(self._capacity),
            "chunk_flush": "mcap Writer.flush" if self._has_flush else "size only (old mcap)",
        })
        for src, media in ((config, TOML_MEDIA_TYPE), (dbc, DBC_MEDIA_TYPE)):
            if src is None:
                continue
            sp = Path(src)
            try:
                data = sp.read_bytes()
                mtime = sp.stat().st_mtime_ns
            except OSError as e:
                raise RunLogError(f"{sp}: cannot read it to attach to the run log: {e}") from e
            w.add_attachment(mtime, time.time_ns(), sp.name, media, data)
        self._stream.flush()

    def _run(self) -> None:
        cpu0 = time.thread_time_ns()
        try:
            self._loop()
        except BaseException as e:  # the thread must end with a record of why
            self._error = e
            self._cap = 0
            _log.error("run log %s: writer thread died (%r); nothing more is logged, "
                       "the file keeps what was flushed", self.path, e)
        finally:
            self._writer_cpu_ns = time.thread_time_ns() - cpu0

    def _loop(self) -> None:
        q = self._q
        pop = q.popleft
        write = self._write_item
        budget, pause, poll = self._budget, self._pause, self._poll
        clock = time.perf_counter
        last_flush = time.monotonic()
        dirty = False
        while True:
            stopping = self._stop.is_set()
            n = len(q)
            if n > self._high_water:
                self._high_water = n
            if q:
                # One batch: encode until the time budget is spent, then let go of the GIL.
                end = clock() + budget
                write(pop())
                while q and clock() < end:
                    write(pop())
                dirty = True
            now = time.monotonic()
            if dirty and ((stopping and not q) or now - last_flush >= self._flush_interval):
                self._flush(now)
                last_flush = now
                dirty = False
            if stopping and not q:
                return
            if q:
                if not stopping:
                    time.sleep(pause)
            else:
                self._stop.wait(poll)

    def _write_item(self, item: _Item) -> None:
        topic, t_ns, record = item
        if topic is None:
            assert callable(record)
            record(self._writer)
            return
        reg = self._registered.get(topic)
        if reg is None:
            reg = self._register(topic)
            if reg is None:
                return
        channel_id, codec = reg
        try:
            log_time = int(t_ns) + self.epoch_offset_ns
            if log_time < 0:
                raise ValueError(f"t_ns = {t_ns!r} maps to a log time before 1970")
            data = codec.encode(log_time, record)
        except Exception as e:  # a bad record must not stop the log
            self._encode_error(topic, f"{topic}: {type(e).__name__}: {e}")
            return
        seq = self._counts[topic]
        self._writer.add_message(channel_id, log_time, data, log_time, seq)
        self._counts[topic] = seq + 1

    def _register(self, topic: str) -> tuple[int, ChannelCodec] | None:
        spec = self._specs.get(topic)
        if spec is None:
            self._encode_error(topic, f"{topic}: no such channel in the channel table")
            return None
        sid = self._writer.register_schema(spec.schema_name, "jsonschema", spec.schema_bytes())
        cid = self._writer.register_channel(topic, "json", sid)
        reg = (cid, ChannelCodec(spec))
        self._registered[topic] = reg
        self._counts[topic] = 0
        return reg

    def _encode_error(self, topic: str, text: str) -> None:
        self._encode_errors += 1
        if self._first_encode_error is None:
            self._first_encode_error = text
        if topic not in self._bad_topics:
            self._bad_topics.add(topic)
            _log.warning("run log %s: record not logged (%s); further errors on %s are "
                         "only counted", self.path.name, text, topic)

    def _flush(self, now: float) -> None:
        if self._close_chunk is not None:
            self._close_chunk()
        else:
            self._stream.flush()
        self._flushes += 1
        if self._fsync_interval is not None and now - self._last_fsync >= self._fsync_interval:
            os.fsync(self._stream.fileno())
            self._last_fsync = now

    # --- closing ------------------------------------------------------------------------

    def _snapshot(self, complete: bool, error: str | None) -> RunStats:
        n = sum(self._counts.values())
        return RunStats(
            path=self.path,
            messages={t: c for t, c in self._counts.items() if c},
            dropped=dict(self._dropped),
            high_water=self._high_water,
            capacity=self._capacity,
            encode_errors=self._encode_errors,
            first_encode_error=self._first_encode_error,
            writer_error=error,
            flushes=self._flushes,
            writer_cpu_us_per_message=self._writer_cpu_ns / n / 1000.0 if n else 0.0,
            complete=complete,
        )

    def _finish_file(self, stats: Mapping[str, object] | None) -> None:
        """Drain what is left, write the end-of-run metadata, the summary and footer."""
        while self._q:
            self._write_item(self._q.popleft())
        if stats is not None:
            self._writer.add_metadata("stats", _str_map(stats))
        self._writer.add_metadata("runlog", self._snapshot(True, None).as_metadata())
        _finisher(self._writer)()
        self._stream.flush()
        if self._fsync_interval is not None:
            os.fsync(self._stream.fileno())

    def close(self, stats: Mapping[str, object] | None = None,
              timeout_s: float = 5.0) -> RunStats:
        """Stop logging, drain the queue, write the end-of-run stats and the footer.

        Idempotent: later calls return the first call's result. Safe from a ``finally``
        or a signal handler (a call that interrupts a running close returns the stats so
        far at once). Never raises for a failed writer: a writer thread that died is
        reported in :attr:`RunStats.writer_error` (and logged); the file then keeps what
        was flushed and has no footer, like a killed run.

        Args:
            stats: the end-of-run statistics (values written with ``str``) for the
                ``stats`` metadata record, written before the summary.
            timeout_s: how long to wait for the writer to drain, s. A full default queue
                (100 000 records at ~15 µs) drains in about 1.5 s. If the writer is
                still busy after it, the file is left without a footer.

        Returns:
            The logger's own statistics.

        Raises:
            RunLogError: if called from the writer thread itself.
        """
        if threading.current_thread() is getattr(self, "_thread", None):
            raise RunLogError("RunLog.close() called from its own writer thread")
        with self._close_lock:
            if self._result is not None:
                return self._result
            if self._closing:  # re-entered, e.g. from a signal handler during close
                return self._snapshot(False, "close() interrupted while closing")
            self._closing = True
            self._cap = 0  # from now on put() drops
            self._stop.set()
            self._thread.join(timeout_s)
            error: str | None = None
            complete = False
            if self._thread.is_alive():
                error = (f"writer thread still busy after {timeout_s} s; the file is left "
                         "without a footer (readable up to its last flushed chunk)")
            elif self._error is not None:
                error = f"writer thread died: {self._error!r}"
            else:
                try:
                    self._finish_file(stats)
                    complete = True
                except Exception as e:
                    error = f"finishing the file failed: {e!r}"
            if not self._thread.is_alive():
                with contextlib.suppress(OSError):
                    self._stream.close()
            if error:
                _log.error("run log %s: %s", self.path, error)
            self._result = self._snapshot(complete, error)
            atexit.unregister(self.close)
            return self._result

    def __enter__(self) -> RunLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class RunLogHandler(logging.Handler):
    """A ``logging`` handler that sends records to a run log's ``foxglove.Log`` channel.

    Python levels map to ``foxglove.LogLevel`` (DEBUG 1 ... CRITICAL 5). The message is
    formatted on the calling thread (events, not per-cycle data), and timed with the
    log's time base.

    Args:
        log: the run log.
        topic: the channel, ``/supervisor/log`` by default.
        name: the Log ``name``; default the logger's name.
    """

    def __init__(self, log: RunLog, topic: str = "/supervisor/log",
                 name: str | None = None, level: int = logging.NOTSET) -> None:
        super().__init__(level)
        self._runlog = log
        self._topic = topic
        self._name = name

    def emit(self, record: logging.LogRecord) -> None:
        """Hand the record to the run log (never blocks)."""
        try:
            msg = self.format(record)
            self._runlog.put(self._topic, self._runlog.now_ns(), (
                foxglove_level(record.levelno), msg, self._name or record.name,
                record.pathname, record.lineno,
            ))
        except Exception:
            self.handleError(record)


# --- benchmark --------------------------------------------------------------------------


def _median_p90(samples: list[float]) -> tuple[float, float]:
    s = sorted(samples)
    return statistics.median(s), s[min(len(s) - 1, math.ceil(0.9 * len(s)) - 1)]


_BENCH_CMD = Command(1.5, 0.01, -0.02, 0.3, -0.4, 0.05, 1.0, -0.5, 0.2, 0.001, -0.002,
                     0.6, -0.7, 12.5, False)


def bench_handoff(quick: bool = False) -> dict[str, float]:
    """Costs of logging, µs (medians over batches; the machine is noisy).

    Keys:
        ``put_us``, ``put_p90_us``: one :meth:`RunLog.put` of a controller Command on the
            control thread, with the writer running.
        ``encode_us``: one record → JSON bytes on the writer thread.
        ``writer_us_per_msg``: encode + MCAP ``add_message`` + chunk compression, per
            message, timed on this thread (what the writer spends per message).
        ``writer_cpu_us_per_msg``: the writer thread's CPU time per message in the
            ``put`` run (includes polling and flushes).
        ``cycle_us_8msgs``: 8 messages per cycle (the loop's channels), hand-off plus
            writer: the total CPU budget logging takes per control cycle.
        ``lateness_med_us``, ``lateness_p99_us``: wake lateness of a 1 kHz deadline
            loop that logs 8 records per cycle; ``lateness_base_p99_us`` without logging.
    """
    calls, batches = (1000, 9) if quick else (2000, 31)
    with tempfile.TemporaryDirectory() as d:
        log = RunLog(Path(d) / "bench.mcap", max_queue=calls * batches + 10,
                     fsync_interval_s=None)
        put = log.put
        cmd = _BENCH_CMD
        samples = []
        for _ in range(batches):
            t0 = time.perf_counter_ns()
            for i in range(calls):
                put("/controller", i, cmd)
            samples.append((time.perf_counter_ns() - t0) / calls / 1000.0)
        st = log.close(timeout_s=120.0)  # the backlog is far beyond a run's
        put_med, put_p90 = _median_p90(samples)

        codec = ChannelCodec(channel_table()["/controller"])
        enc = []
        for _ in range(batches):
            t0 = time.perf_counter_ns()
            for i in range(calls // 4):
                codec.encode(i, cmd)
            enc.append((time.perf_counter_ns() - t0) / (calls // 4) / 1000.0)

        wsamples = []
        with open(Path(d) / "w.mcap", "wb") as f:
            w = Writer(f, chunk_size=256 * 1024)
            w.start()
            spec = channel_table()["/controller"]
            cid = w.register_channel("/controller", "json",
                                     w.register_schema(spec.schema_name, "jsonschema",
                                                       spec.schema_bytes()))
            for _ in range(batches):
                t0 = time.perf_counter_ns()
                for i in range(calls // 4):
                    w.add_message(cid, i, codec.encode(i, cmd), i)
                close_chunk = _chunk_closer(w)
                if close_chunk is not None:
                    close_chunk()
                wsamples.append((time.perf_counter_ns() - t0) / (calls // 4) / 1000.0)
            _finisher(w)()

        lat = _loop_lateness(Path(d), 0.3 if quick else 1.0, True)
        base = _loop_lateness(Path(d), 0.3 if quick else 1.0, False)
    writer_med = statistics.median(wsamples)
    return {
        "put_us": put_med,
        "put_p90_us": put_p90,
        "encode_us": statistics.median(enc),
        "writer_us_per_msg": writer_med,
        "writer_cpu_us_per_msg": st.writer_cpu_us_per_message,
        "cycle_us_8msgs": 8 * (put_med + writer_med),
        "lateness_med_us": lat[0],
        "lateness_p99_us": lat[1],
        "lateness_base_p99_us": base[1],
    }


def _loop_lateness(d: Path, seconds: float, logging_on: bool) -> tuple[float, float]:
    """Median and p99 wake lateness (µs) of a 1 kHz sleep-then-spin deadline loop."""
    period = 1e-3
    n = int(seconds / period)
    log = RunLog(unique_path(d / "lat.mcap"), fsync_interval_s=None) if logging_on else None
    late = []
    t0 = time.perf_counter() + 0.01
    rec_t = (0, 1000.0, 3.0, 40.0, 25.0, 30.0, False, 0)
    rec_m = (0.01, float("nan"), 0.02, float("nan"), 10, -20, 0, 1, 2, True, False)
    frame = (0.0, 0x101, False, 8, b"\x01\x02\x03\x04\x05\x06\x07\x08", False, False)
    for k in range(n):
        deadline = t0 + k * period
        rest = deadline - time.perf_counter() - 200e-6
        if rest > 0:
            time.sleep(rest)
        while time.perf_counter() < deadline:
            time.sleep(0)
        woke = time.perf_counter()
        late.append((woke - deadline) * 1e6)
        if log is not None:
            t = time.perf_counter_ns()
            log.put("/timing", t, rec_t)
            log.put("/measurement", t, rec_m)
            log.put("/controller", t, _BENCH_CMD)
            log.put("/command", t, (1.0, 1.0, 0.5, 0.5, False, 10.0, 5.0))
            for topic in ("/can/tx", "/can/rx", "/can/tx", "/can/rx"):
                log.put(topic, t, frame)
    if log is not None:
        log.close()
    s = sorted(late)
    return statistics.median(s), s[min(len(s) - 1, int(0.99 * len(s)))]


def _main(argv: list[str]) -> int:  # pragma: no cover - manual use
    quick = "--quick" in argv
    for k, v in bench_handoff(quick).items():
        print(f"{k:24s} {v:9.3f}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main(sys.argv[1:]))

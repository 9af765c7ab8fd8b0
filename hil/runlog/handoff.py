"""The MCAP run logger: one file per run, encoded and written by a process of its own.

The control loop hands each record over with :meth:`RunLog.put`, which appends a tuple to
a ``collections.deque`` and returns: no encoding, no I/O, no lock, no wake-up call
(~0.15 µs). A **shipper thread** in the loop's process wakes every ``poll_interval_s``
(10 ms), pops everything queued, pickles it and writes it to a pipe; or, with
``shipper="caller"`` (what the bridge uses), the loop does that itself between cycles
(:meth:`RunLog.ship`). A **writer process**
(:mod:`hil.runlog.writer`) reads the pipe, encodes JSON by the channel table
(:mod:`hil.runlog.channels`, a generated encoder per channel) and writes MCAP
(:mod:`hil.runlog.mcap_writer`). It is a fresh interpreter (``subprocess``, fork+exec, safe in a
threaded process) that imports only its own module: ``multiprocessing``'s ``spawn`` and
``forkserver`` would re-run the loop script's ``__main__`` in it, which for a HIL script
without a main guard means its bus and drive code. It starts in :class:`RunLog`'s
constructor (~0.15 s), which returns once the writer has opened the file.

Why it is shaped like this:

* **The loop's GIL does only the hand-off.** Encoding JSON and writing MCAP cost ~4-6 µs
  per message (most of it CPython's float repr); in a thread of the loop's process that
  holds the GIL the control loop and an in-process virtual rig need. In a process of its
  own it runs on the other core under its own GIL, under SCHED_IDLE (``writer_idle``: a
  waking loop never waits for it; it is never SCHED_FIFO, and off the loop's CPUs if the
  loop is pinned). What stays in the loop's process is ``put`` and the shipper: ~0.45 µs
  per record of GIL time (pickling ~0.25-0.35 µs in fast mode; the pipe writes release
  the GIL). At real-time rates the shipper pickles ``ship_batch`` (32) records at a time
  and writes each pickle at once, so one step holds the GIL for ~25 µs (median; p90
  ~80-100 µs: a core that idled runs it ~3× slower than a warm one, and in a VM the
  host's steal time counts too); :attr:`RunStats.shipper_hold_max_us` says
  what logging can add to one wake-up of the loop, and a step that ends before the
  deadline is absorbed by :class:`~hil.clock.RealTimeClock`'s 200 µs spin. At lockstep
  rates (over 1024 records at a wake-up) it ships everything in one pickle and one
  write: there every GIL release would cost it a switch interval (5 ms).
* **Plain tuples are the fast path.** A record should be a plain ``tuple`` of builtins
  (float, int, bool, str, bytes, None) in the channel's field order: pickling one costs
  ~0.25 µs, the writer's generated encoder takes it as it is, and the garbage collector
  untracks it at its first young collection. Other records (a NamedTuple such as
  :class:`~controller.contract.Command`, a python-can ``Message``, a mapping, any object
  with the fields as attributes) are converted to that tuple by the shipper, which is
  cheaper than pickling them (~1 µs for a NamedTuple, ~1.7 µs for a ``can.Message``), but
  while they wait in the queue they stay GC-tracked: in a lockstep run, with thousands
  queued, full collections then cost the loop's process a few µs a cycle (``tuple(cmd)``
  at the call site avoids that). Values of classes defined in ``__main__`` (which the
  writer cannot import) are turned into JSON-ready builtins field by field, at a higher
  cost; values of importable classes (Enums, numpy scalars) are unpickled by the writer,
  which has the parent's ``sys.path``.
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
  The bound is generous (2 M) because a lockstep run produces records faster than one
  core encodes them (the writer sustains ~150-200 k messages/s here, i.e. 15-20 k cycles/s
  of 10 messages): the writer lags and drains at close. Dropping the newest keeps what is
  logged contiguous up to the overload and costs the loop nothing. The shipper records
  the high-water mark at every wake-up. It may block on a full pipe; the control thread
  never does. The writer reads the pipe eagerly and keeps the backlog as pickles (~70 B a
  record) in its own memory, so that little of it is lost with the loop's process.
* **Chunks closed by time.** Every ``flush_interval_s`` (50 ms) with new data the writer
  closes the open chunk and flushes the file, so it stays readable with
  ``NonSeekingReader``; ``os.fsync`` every ``fsync_interval_s`` (1 s) guards against power
  loss (the kernel keeps flushed data across a SIGKILL).
* **Compression: zstd level 1.** ~0.3 µs per message in the writer, as fast as lz4 (and
  no slower than no compression, which writes ~3.5× the bytes) for 64 B a message against
  lz4's 108 and 234 uncompressed; zstd's default level 3 costs twice as much for the same
  size.

What a SIGKILL loses:

* **of the loop's process** (the parent): the writer sees end of file on its pipe,
  writes everything it had received, a ``runlog`` metadata record with
  ``end = parent-eof`` and the footer: the file is complete (``read_run(...).truncated``
  is False, :attr:`~hil.runlog.RunData.end` is ``"parent-eof"``). Lost are the records
  not yet shipped (at most the last ``poll_interval_s``, 10 ms, plus a batch being
  pickled) and the ``stats`` record (close never ran). Another process forked from the
  loop's (``os.fork``) would hold the pipe open and delay this until it exits.
* **of the writer process**: the file keeps every chunk flushed before, i.e. all but the
  last ``poll_interval_s + flush_interval_s`` (60 ms), has no footer and is read with
  ``NonSeekingReader`` (``truncated`` is True). The loop's process carries on: from then
  on :meth:`RunLog.put` drops (counted), and :meth:`RunLog.close` reports the death in
  :attr:`RunStats.writer_error`, with the messages known to be in the file.

Ctrl-C and SIGTERM to the process group do not stop the writer (it ignores both): the
loop's process closes the log, or dies and the writer finishes the file.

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

import array
import atexit
import collections
import contextlib
import dataclasses
import datetime as _dt
import io
import logging
import math
import os
import pickle
import platform
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from types import TracebackType
from typing import Any

from mcap.writer import CompressionType

from hil.runlog.channels import CHANNELS, ChannelSpec, channel_table, foxglove_level
from hil.runlog.encode import ChannelCodec
from hil.runlog.writer import (
    BOOT,
    COUNT_HEADER,
    SLOT_CHANNELS,
    SLOT_CONSUMED,
    SLOT_FLUSHED,
    ParentCounts,
    RunStats,
    WriterConfig,
    shared_counters,
    str_map,
)

_log = logging.getLogger(__name__)

#: How long a lagging writer's CPU and run-queue times are watched before it is judged
#: starved (see :meth:`RunLog._starved`), s.
STARVED_WINDOW_S = 0.05

#: Media types of the attachments the logger adds itself.
TOML_MEDIA_TYPE = "application/toml"
DBC_MEDIA_TYPE = "text/x-dbc"

#: close() with no timeout gives up when the writer has made no progress for this long, s.
CLOSE_STALL_S = 30.0
#: A shipper wake-up that finds more records queued than this is at lockstep rates.
_REALTIME_MAX = 1024
#: A pipe write that took longer than this (s) had to wait for the GIL: lockstep rates.
_CONTENDED_S = 0.5e-3

_COMPRESSION_NAMES = {CompressionType.ZSTD: "zstd", CompressionType.LZ4: "lz4",
                      CompressionType.NONE: ""}

_Item = tuple[str | None, Any, Any]


class RunLogError(RuntimeError):
    """The run log cannot be opened or used (the message says why and what to do)."""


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


def _create_exclusive(path: Path) -> Path:
    """Create the first free variant of ``path`` (empty); never truncates a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        p = unique_path(path)
        try:
            with open(p, "xb"):
                return p
        except FileExistsError:  # created between the check and the open: try the next
            continue
    raise RunLogError(f"{path}: could not create a new file next to it")


def _read_attachment(src: str | os.PathLike[str], media: str) -> tuple[int, int, str, str,
                                                                        bytes]:
    sp = Path(src)
    try:
        data = sp.read_bytes()
        mtime = sp.stat().st_mtime_ns
    except OSError as e:
        raise RunLogError(f"{sp}: cannot read it to attach to the run log: {e}") from e
    return (mtime, time.time_ns(), sp.name, media, data)


def _writer_cpus(requested: Iterable[int] | None) -> tuple[int, ...] | None:
    """The writer's CPUs: as requested, else those the calling thread is not pinned to."""
    if requested is not None:
        return tuple(sorted(set(requested)))
    try:
        mine = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        return None
    rest = set(range(os.cpu_count() or 1)) - mine
    return tuple(sorted(rest)) if rest else None


#: The pipe buffer the loop's side asks for (Linux).
_PIPE_BYTES = 1 << 20
#: Room a non-blocking ship leaves unused in the pipe (its pages are partly filled).
_PIPE_MARGIN = 1 << 16


def _enlarge_pipe(fd: int) -> None:
    """Ask for a 1 MiB pipe buffer (Linux), so the shipper rarely waits on a write."""
    import fcntl

    setsz = getattr(fcntl, "F_SETPIPE_SZ", None)
    if setsz is not None:
        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, setsz, _PIPE_BYTES)


try:  # for _pipe_room (imported here: not in the first real-time cycle)
    import fcntl as _fcntl
    import termios as _termios
except ImportError:  # pragma: no cover - not POSIX
    _fcntl = _termios = None  # type: ignore[assignment]


def _pipe_room(fd: int) -> tuple[int, int] | None:
    """(bytes a write to pipe ``fd`` can take now without blocking, its capacity), on
    Linux (the capacity less what is unread); None where that cannot be known."""
    if _fcntl is None:
        return None
    try:
        size = int(_fcntl.fcntl(fd, getattr(_fcntl, "F_GETPIPE_SZ", 1032)))
        unread = array.array("i", [0])
        _fcntl.ioctl(fd, _termios.FIONREAD, unread)
        return size - unread[0], size
    except (OSError, AttributeError):
        return None


class _PortablePickler(pickle.Pickler):
    """Refuses values of classes defined in ``__main__``: the writer cannot import them.

    ``reducer_override`` is not called for None, bools and exact ints, floats, bytes,
    strs, tuples and lists, so plain records pay nothing for the check.
    """

    def reducer_override(self, obj: Any) -> Any:
        if type(obj).__module__ == "__main__":
            raise pickle.PicklingError(f"{type(obj).__qualname__} is defined in __main__")
        return NotImplemented


def _dumps(count: int, obj: object) -> memoryview:
    """One data-pipe message: the count header and the pickle of ``obj``.

    The pickler runs in fast mode (no memo): a third cheaper on batches of records, which
    hold no shared or self-referencing objects worth the memo (a self-referencing value
    fails, and its record is then converted to plain values; see ``_portable``). Not
    ``marshal``, though faster still: it turns anything with the buffer protocol, numpy
    scalars included, into bytes without a word.
    """
    f = io.BytesIO()
    f.write(COUNT_HEADER.pack(count))
    p = _PortablePickler(f, protocol=pickle.HIGHEST_PROTOCOL)
    p.fast = True
    p.dump(obj)
    return f.getbuffer()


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
            raised to SCHED_OTHER at nice ``writer_nice`` where Linux allows (CAP_SYS_NICE
            or RLIMIT_NICE; otherwise it stays idle and a warning says so). A 2 s lockstep
            ``hil sim`` under two CPU hogs closed in 60 s without that, 2 s with it.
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
    ) -> None:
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
        self._specs = channel_table(tuple(channels))
        self._now_ns = now_ns
        self.epoch_offset_ns = (
            time.time_ns() - now_ns() if epoch_offset_ns is None else int(epoch_offset_ns)
        )
        attachments = tuple(_read_attachment(src, media) for src, media in
                            ((config, TOML_MEDIA_TYPE), (dbc, DBC_MEDIA_TYPE))
                            if src is not None)
        target = Path(path) if path is not None else default_run_path(directory, profile)
        try:
            self.path = _create_exclusive(target)
        except OSError as e:
            raise RunLogError(f"{target}: cannot create the run log: {e}") from e

        self._q: collections.deque[_Item] = collections.deque()
        self._capacity = max_queue
        self._cap = max_queue
        self._dropped: dict[str, int] = {}  # by put() on the control thread
        self._lost: dict[str, int] = {}  # by the shipper (writer dead, log closing)
        self._high_water = 0
        self._poll = poll_interval_s
        self._ship_batch = ship_batch
        self._codecs: dict[str, ChannelCodec | None] = {}
        self._warned: set[str] = set()
        self._encode_errors = 0
        self._first_encode_error: str | None = None
        self._shipped = 0
        # Caller mode, ship(block=False): pickled batches waiting for room in the pipe
        # (in order), and how many records they hold.
        self._pending: collections.deque[tuple[memoryview, list[_Item]]] = collections.deque()
        self._pending_n = 0
        self._deferred_ships = 0
        self._block = True
        self._ship_lock = threading.Lock()
        self._ship_thread: int | None = None  # the thread inside ship(), if any
        self._shipper_cpu_ns = 0
        self._caller_ship_ns = 0  # time spent in ship() by the owner (caller mode)
        self._caller_ships = shipper == "caller"
        # How long each shipper step held the GIL (pop, convert, pickle), s: what logging
        # can add to a wake-up of the loop thread. The last 10 000 steps.
        self._holds: collections.deque[float] = collections.deque(maxlen=10_000)
        self._hold_start = 0.0
        self._dead: str | None = None
        # A SCHED_IDLE writer that falls behind is raised to SCHED_OTHER (see _check_lag):
        # (when, records handed over by then) marks not yet consumed, oldest first.
        self._lift_after_s = lift_after_s
        self._lag_marks: collections.deque[tuple[float, int]] = collections.deque()
        self._sched_sample: tuple[float, int] | None = None  # (when, CPU ns so far)
        self._starved_seen = False  # the verdict of the last complete window
        self._t_open = time.perf_counter()
        self._writer_priority = ""  # what happened to the writer's policy, for the stats
        self._final: RunStats | None = None
        self._abort = False
        self._stop = threading.Event()
        self._close_lock = threading.RLock()
        self._closing = False
        self._close_stats: dict[str, str] | None = None
        self._result: RunStats | None = None

        meta: list[tuple[str, dict[str, str]]] = [
            ("run", {
                "profile": profile,
                "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
                "file": self.path.name,
                "host": platform.node(),
            }),
            ("clock", {
                "log_time": "Unix epoch ns = t_ns (loop time base) + epoch_offset_ns",
                "time_base": getattr(now_ns, "__qualname__", repr(now_ns)),
                "epoch_offset_ns": str(self.epoch_offset_ns),
            }),
        ]
        if parameters is not None:
            meta.append(("parameters", str_map(parameters)))
        meta.append(("runlog_config", {
            "writer": "own process",
            "flush_interval_s": str(flush_interval_s),
            "poll_interval_s": str(poll_interval_s),
            "max_queue": str(max_queue),
            "compression": "zstd level 1" if comp == "zstd" else comp or "none",
            "chunk_flush": "time and size (hil.runlog_mcap)",
        }))
        cfg = WriterConfig(
            path=str(self.path), specs=tuple(self._specs.values()),
            epoch_offset_ns=self.epoch_offset_ns, metadata=tuple(meta),
            attachments=attachments, compression=comp, chunk_size=chunk_size,
            flush_interval_s=flush_interval_s, fsync_interval_s=fsync_interval_s,
            nice=writer_nice, idle=writer_idle, cpus=_writer_cpus(writer_cpus),
            sys_path=tuple(sys.path),
        )
        self._shared: memoryview | None = None
        self._counts_at_release: list[int] = []
        self._writer_idle = writer_idle
        self._writer_nice = writer_nice
        self._lifting = writer_idle and lift_after_s is not None and hasattr(os, "SCHED_IDLE")
        try:
            self._start_writer(cfg, startup_timeout_s)
        except BaseException:
            with contextlib.suppress(OSError):
                self.path.unlink()
            raise
        self._shipper = threading.Thread(
            target=self._ship_main, name=f"runlog-shipper:{self.path.name}", daemon=True
        )
        if not self._caller_ships:  # caller mode: the thread only does the final drain
            self._shipper.start()
        # A run that forgets close() still ends with a footer at interpreter exit (atexit
        # runs before daemon threads are stopped).
        atexit.register(self.close)

    def _start_writer(self, cfg: WriterConfig, timeout_s: float) -> None:
        """Start the writer process, send it its configuration, wait until it has opened
        the file (see :mod:`hil.runlog.writer` for why not ``multiprocessing``)."""
        slots = SLOT_CHANNELS + len(self._specs)
        shm = tempfile.TemporaryFile()  # noqa: SIM115 - kept open with the mapping
        shm.truncate(8 * slots)
        data_r, data_w = os.pipe()
        status_r, status_w = os.pipe()
        _enlarge_pipe(data_w)
        root = str(Path(__file__).resolve().parent.parent)  # where this hil is imported from
        args = [root, str(data_r), str(status_w), str(shm.fileno()), str(slots)]
        try:
            proc = subprocess.Popen(
                [sys.executable, "-c", BOOT, *args],
                pass_fds=(data_r, status_w, shm.fileno()), stdin=subprocess.DEVNULL,
            )
        except OSError as e:
            os.close(data_w)  # data_r and status_w are closed below
            os.close(status_r)
            shm.close()
            raise RunLogError(f"{self.path}: cannot start the run log's writer process "
                              f"({sys.executable}): {e}") from e
        finally:
            with contextlib.suppress(OSError):
                os.close(data_r)
            with contextlib.suppress(OSError):
                os.close(status_w)
        self._proc = proc
        self._data = Connection(data_w, readable=False)
        self._status = Connection(status_r, writable=False)
        self._shm_file = shm
        self._shm, self._shared = shared_counters(shm.fileno(), slots)
        try:
            self._data.send_bytes(pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL))
            reply = self._status.recv() if self._status.poll(timeout_s) else None
        except (EOFError, OSError):
            reply = ("died",)
        except BaseException:  # e.g. Ctrl-C while waiting: no writer may be left behind
            proc.kill()
            proc.wait()
            self._release()
            raise
        if reply is not None and reply[0] == "opened":
            return
        if reply is None or reply[0] != "died":
            proc.kill()
        try:
            code = proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        self._release()
        if reply is None:
            raise RunLogError(f"{self.path}: the writer process did not open the file within "
                              f"{timeout_s} s")
        if reply[0] == "error":
            raise RunLogError(str(reply[1]))
        raise RunLogError(f"{self.path}: the run log's writer process exited with code {code} "
                          "before opening the file (see its stderr)")

    def _release(self) -> None:
        """Close the pipes and the shared counters (the counters are copied first)."""
        for conn in (self._data, self._status):
            with contextlib.suppress(OSError):
                conn.close()
        if self._shared is not None:
            self._counts_at_release = list(self._shared)
            self._shared.release()
            self._shared = None
            self._shm.close()
            self._shm_file.close()

    # --- the control thread's side ------------------------------------------------------

    def put(self, topic: str, t_ns: int, record: object) -> None:
        """Hand one record to the logger; never blocks, never raises for a full queue.

        Args:
            topic: a channel topic of the table (e.g. ``"/timing"``). An unknown topic is
                counted as an encode error, not raised here.
            t_ns: the record's time on the loop's time base, integer ns (see the module
                docstring), e.g. ``int(tick.deadline * 1e9)`` or ``time.perf_counter_ns()``.
            record: best a plain tuple in the channel's field order with builtin values
                (float, int, bool, str, bytes, None); also a NamedTuple, a mapping, or an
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
        if self._closing:
            raise RunLogError(f"RunLog.{what}() after close(): {self.path} is finished")

    @property
    def error(self) -> BaseException | None:
        """Why the writer process stopped (a :class:`RunLogError`), or None while it runs."""
        return RunLogError(self._dead) if self._dead is not None else None

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has finished."""
        return self._result is not None

    @property
    def writer_pid(self) -> int | None:
        """The writer process's pid."""
        pid: int | None = self._proc.pid
        return pid

    @property
    def shipped(self) -> int:
        """Records handed to the writer process so far."""
        return self._shipped

    @property
    def flushed_messages(self) -> dict[str, int]:
        """Messages per topic that the writer has flushed to the file so far (live)."""
        return self._flushed_messages()

    @property
    def deferred_ships(self) -> int:
        """Batches that a non-blocking :meth:`ship` found no room for in the pipe, kept
        and sent later (a writer that fell behind)."""
        return self._deferred_ships

    @property
    def caller_ships(self) -> bool:
        """Whether the owner ships (``shipper="caller"``): then it calls :meth:`ship`."""
        return self._caller_ships

    def ship(self, block: bool = True) -> None:
        """Caller mode: move everything queued to the writer process now, on this thread.

        For a loop that has slack after its cycle's work (the bridge calls it every 10 ms
        in real time, every 64 cycles in lockstep): no other thread of the process
        then wants the GIL in the middle of a cycle. The cost is the pickling (~0.3 µs a
        record) and one pipe write.

        Args:
            block: a full pipe (the writer behind: no CPU for it, stopped, a slow disk)
                makes the write wait (lockstep: the loop goes no faster than its log).
                With False (real time) it never waits: a batch the pipe has no room for
                is kept, in order, and goes out at a later call with room (or at close);
                while batches wait, what they hold counts against ``max_queue``, so a
                writer that stays behind makes :meth:`put` drop (counted), never the
                loop wait. Where the room cannot be known (not Linux), it blocks.

        Raises:
            RunLogError: if this log ships on its own thread (``shipper="thread"``).
        """
        if not self._caller_ships:
            raise RunLogError(f"RunLog.ship(): {self.path.name} ships on its own thread "
                              "(shipper='thread'); ship() is for shipper='caller'")
        if self._closing or not (self._q or self._pending):
            return
        t0 = time.perf_counter_ns()
        with self._ship_lock:  # a close() on another thread waits for this ship
            if self._closing:
                return
            self._ship_thread = threading.get_ident()
            self._block = block
            try:
                self._poll_status()
                self._ship()
            finally:
                self._block = True
                self._ship_thread = None
                self._caller_ship_ns += time.perf_counter_ns() - t0

    # --- the shipper thread -------------------------------------------------------------

    def _ship_main(self) -> None:
        self._shipper_cpu0 = cpu0 = time.thread_time_ns()
        try:
            while not self._stop.wait(self._poll):
                self._poll_status()
                self._ship()
            self._cap = 0
            self._poll_status()
            self._ship()
            self._send_close()
        except Exception as e:  # the shipper must end with a record of why
            self._writer_gone(f"the shipper thread failed: {e!r}")
        finally:
            self._shipper_cpu_ns = time.thread_time_ns() - cpu0

    def _ship(self) -> None:
        """Move everything queued to the writer process (or count it lost)."""
        if self._pending:
            self._send_pending()
        q = self._q
        n = len(q)
        consumed = self._counter(SLOT_CONSUMED)
        queued = n + self._shipped - consumed + self._pending_n
        if queued > self._high_water:
            self._high_water = queued
        if self._lifting and self._dead is None:  # (a dead writer is reported as such)
            self._check_lag(consumed)
        if n:
            self._hold_start = time.perf_counter()
            pop = q.popleft
            items = [pop() for _ in range(n)]
            # At real-time rates small pickles, each written at once: the write releases
            # the GIL, so one step holds it for ~ship_batch records. At lockstep rates one
            # pickle and one write: there the loop thread takes the GIL at each release and
            # the shipper waits a switch interval (5 ms) to get it back. A write that took
            # long says so: the rest of the wake-up then goes in one pickle.
            step = self._ship_batch if n <= _REALTIME_MAX and not self._caller_ships else n
            lo = 0
            while lo < n:
                if self._dead is not None:
                    self._count_lost(items[lo:])
                    break
                hi = min(n, lo + step)
                if self._send_items(items[lo:hi]) > _CONTENDED_S:
                    step = n
                lo = hi
        if not self._closing and self._dead is None:
            self._cap = max(0, self._capacity - (self._shipped - self._counter(SLOT_CONSUMED))
                            - self._pending_n)
            if self._lifting:
                handed = self._shipped + self._pending_n
                marks = self._lag_marks
                if not marks or marks[-1][1] < handed:
                    marks.append((time.perf_counter(), handed))

    def _check_lag(self, consumed: int) -> None:
        """A SCHED_IDLE writer gets only CPU time nothing else wants: on a machine whose
        cores other processes keep busy it may get none, and a SIGKILL would then lose
        far more than the last flush window (or nothing of the run would reach the file).
        Once records handed to it more than ``lift_after_s`` ago are still not consumed
        and it is starved (:meth:`_starved`: not merely busy, as at its cold start), it is
        raised to SCHED_OTHER at nice ``writer_nice`` for the rest of the run."""
        marks = self._lag_marks
        while marks and marks[0][1] <= consumed:
            marks.popleft()
        if not marks:
            self._sched_sample = None  # caught up: a later lag is judged afresh
            self._starved_seen = False
            return
        behind = time.perf_counter() - marks[0][0]
        limit: float = self._lift_after_s  # type: ignore[assignment]
        # the scheduler times are watched from half the limit on, so that the verdict is
        # there when the lag reaches it
        if behind > 0.5 * limit and self._starved() and behind > limit:
            marks.clear()
            self._lift_writer(f"{behind * 1e3:.0f} ms behind", during_run=True)

    def _sched_times(self) -> tuple[int, bool] | None:
        """The writer's CPU time so far, ns (``/proc/<pid>/schedstat``), and whether it is
        runnable now (state R in ``/proc/<pid>/stat``: running, or waiting for a CPU), or
        None where Linux's /proc cannot tell."""
        pid = self._proc.pid
        try:
            with open(f"/proc/{pid}/schedstat", "rb") as f:
                ran = int(f.read().split()[0])
            with open(f"/proc/{pid}/stat", "rb") as f:
                state = f.read().rsplit(b")", 1)[1].split()[0]
            return ran, state == b"R"
        except (OSError, ValueError, IndexError):
            return None

    def _starved(self) -> bool:
        """Whether the lagging writer is runnable but got less than half of a CPU over the
        last complete window of at least :data:`STARVED_WINDOW_S` (the first call starts
        one; until one is complete, False). A writer that is behind because it is busy
        (its cold start, a burst) runs instead, and one blocked on the disk is not
        runnable: raising either would not help. Where /proc cannot tell, the lag alone
        decides. (Its run-queue wait is no measure: Linux adds it up only when the task
        gets a CPU, which a starved one does not.)"""
        times = self._sched_times()
        if times is None:
            return True
        now = time.perf_counter()
        prev = self._sched_sample
        if prev is None:
            self._sched_sample = (now, times[0])
        elif now - prev[0] >= STARVED_WINDOW_S:
            self._sched_sample = (now, times[0])
            self._starved_seen = times[1] and (times[0] - prev[1]) < 0.5e9 * (now - prev[0])
        return self._starved_seen

    def _lift_writer(self, why: str, during_run: bool) -> None:
        """SCHED_IDLE → SCHED_OTHER at nice ``writer_nice`` (Linux allows leaving
        SCHED_IDLE with CAP_SYS_NICE or a high enough RLIMIT_NICE, ``ulimit -e``). During
        the run it is said in the log and kept for the stats (``writer_priority``)."""
        self._lifting = False
        pid = self._proc.pid
        at = f"{time.perf_counter() - self._t_open:.1f} s"
        try:
            if os.sched_getscheduler(pid) != os.SCHED_IDLE:
                return
            os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError) as e:
            if during_run:
                self._writer_priority = (f"SCHED_IDLE; {why} at {at}, could not be raised "
                                         f"({e})")
                _log.warning("run log %s: the writer is %s and stays SCHED_IDLE (%s; raising "
                             "it needs CAP_SYS_NICE or RLIMIT_NICE): records may be dropped",
                             self.path.name, why, e)
            return
        nice = ""
        if self._writer_nice > 0:
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, pid,
                               os.getpriority(os.PRIO_PROCESS, pid) + self._writer_nice)
                nice = f" nice +{self._writer_nice}"
        if during_run:
            self._writer_priority = f"SCHED_IDLE, then SCHED_OTHER{nice} ({why} at {at})"
            _log.warning("run log %s: the writer was %s under SCHED_IDLE: raised to "
                         "SCHED_OTHER%s for the rest of the run", self.path.name, why, nice)

    def _send_items(self, part: list[_Item]) -> float:
        """Convert, pickle and write one batch; returns the seconds the write took
        (including getting the GIL back)."""
        start = self._hold_start
        bad = False
        for i, item in enumerate(part):
            if type(item[2]) is not tuple and item[0] is not None:
                plain = self._plain_item(item)
                if plain is None:
                    bad = True
                else:
                    part[i] = plain
        if bad:  # records that could not be converted (counted as encode errors)
            part = [it for it in part if it[0] is None or type(it[2]) is tuple]
            if not part:
                return 0.0
        try:
            buf = _dumps(len(part), ("batch", part))
        except Exception:  # some value cannot be pickled as it is: convert record by record
            part = self._portable(part)
            buf = _dumps(len(part), ("batch", part))
        now = time.perf_counter()
        self._holds.append(now - start)  # the GIL is released in the write
        if self._pending or not self._room_for(len(buf)):
            self._pending.append((buf, part))  # after those already waiting: in order
            self._pending_n += len(part)
            self._deferred_ships += 1
            self._hold_start = time.perf_counter()
            return 0.0
        if not self._write(buf, part):
            return 0.0
        self._hold_start = done = time.perf_counter()
        return done - now

    def _room_for(self, nbytes: int) -> bool:
        """A blocking ship always has room; a non-blocking one if the pipe can take the
        batch now (and always for a batch larger than the pipe: it must wait anyway)."""
        if self._block:
            return True
        pipe = _pipe_room(self._data.fileno())
        if pipe is None:
            return True
        room, size = pipe
        # the byte count is not the whole truth: the pipe holds whole pages, so keep a
        # margin of 16 of them
        need = nbytes + 8 + _PIPE_MARGIN
        return need <= room or need > size

    def _write(self, buf: memoryview, part: list[_Item]) -> bool:
        try:
            self._data.send_bytes(buf)
        except OSError as e:
            # its pipe broke: name the exit code if it died (whichever way it was noticed)
            self._writer_gone(None, f"the writer process is gone ({e.__class__.__name__})")
            self._count_lost(part)
            return False
        self._shipped += len(part)
        return True

    def _send_pending(self) -> None:
        """Write the batches that waited for room, in order, as far as there is room
        (all of them when blocking: at close, or a blocking ship)."""
        pending = self._pending
        while pending:
            buf, part = pending[0]
            if self._dead is not None:
                pending.popleft()
                self._pending_n -= len(part)
                self._count_lost(part)
                continue
            if not self._room_for(len(buf)):
                return
            pending.popleft()
            self._pending_n -= len(part)
            self._write(buf, part)

    def _codec(self, topic: str) -> ChannelCodec | None:
        # Only for ChannelCodec.values(): its encoders are never compiled in this process.
        try:
            return self._codecs[topic]
        except KeyError:
            spec = self._specs.get(topic)
            c = self._codecs[topic] = ChannelCodec(spec) if spec is not None else None
            return c

    def _plain_item(self, item: _Item) -> _Item | None:
        topic, t, rec = item
        codec = self._codec(str(topic))
        if codec is None:
            self._encode_error(str(topic), f"{topic}: no such channel in the channel table")
            return None
        try:
            return (topic, t, codec.values(rec))
        except Exception as e:
            self._encode_error(str(topic), f"{topic}: {type(e).__name__}: {e}")
            return None

    def _portable(self, part: list[_Item]) -> list[_Item]:
        out = []
        for item in part:
            try:
                _dumps(1, item)
                out.append(item)
                continue
            except Exception as e:
                first = e
            topic, t, rec = item
            codec = self._codec(str(topic)) if topic is not None else None
            try:
                assert codec is not None, "a control item that cannot be pickled"
                plain = (topic, t, codec.plain(rec))
                _dumps(1, plain)
                out.append(plain)
            except Exception as e:
                self._encode_error(str(topic), f"{topic}: cannot hand the record to the "
                                   f"writer process ({type(first).__name__}: {first}; {e})")
        return out

    def _encode_error(self, topic: str, text: str) -> None:
        self._encode_errors += 1
        if self._first_encode_error is None:
            self._first_encode_error = text
        if topic not in self._warned:
            self._warned.add(topic)
            _log.warning("run log %s: record not logged (%s); further errors on %s are "
                         "only counted", self.path.name, text, topic)

    def _count_lost(self, items: Iterable[_Item]) -> None:
        lost = self._lost
        for topic, kind, _ in items:
            name = topic if topic is not None else f"({kind})"  # an attachment, metadata
            lost[name] = lost.get(name, 0) + 1

    def _poll_status(self) -> None:
        st = self._status
        try:
            while st.poll(0):
                self._on_status(st.recv())
        except (EOFError, OSError):
            self._writer_gone(None)

    def _on_status(self, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        if kind == "warning":
            _log.warning("run log %s: %s", self.path.name, msg[1])
        elif kind == "failed":
            self._writer_gone(f"the writer process failed: {msg[1]}")
        elif kind == "closed":
            self._final = msg[1]
        else:  # pragma: no cover - the writer sends no other kind
            _log.error("run log %s: unexpected message from the writer: %r", self.path, msg)

    def _writer_gone(self, why: str | None, alive: str = "the writer process died") -> None:
        """The writer process died or failed: from now on everything is dropped. With no
        ``why``, the reason is its exit code, or ``alive`` if it has not exited within 1 s."""
        self._cap = 0
        if self._dead is not None:
            return
        if why is None:
            try:
                code = self._proc.wait(1.0)
            except subprocess.TimeoutExpired:
                code = None
            why = alive if code is None else f"the writer process died (exit code {code})"
        self._dead = why
        _log.error("run log %s: %s; nothing more is logged, the file keeps what was flushed",
                   self.path, why)

    def _send_close(self) -> None:
        if self._dead is None:
            counts = ParentCounts(
                dropped=self._merged_drops(), high_water=self._high_water,
                capacity=self._capacity, encode_errors=self._encode_errors,
                first_encode_error=self._first_encode_error,
                shipper_cpu_us_per_record=self._shipper_cpu_us(),
                shipper_hold_us=self._hold_stats(),
            )
            try:
                self._data.send_bytes(_dumps(0, ("close", self._close_stats, counts)))
            except OSError:
                self._writer_gone(None)
        while self._dead is None and self._final is None and not self._abort:
            try:
                if self._status.poll(0.05):
                    self._on_status(self._status.recv())
            except (EOFError, OSError):
                self._writer_gone(None)
        self._count_lost(self._pop_all())  # put() racing the close

    def _pop_all(self) -> list[_Item]:
        q = self._q
        return [q.popleft() for _ in range(len(q))]

    def _shipper_cpu_us(self) -> float:
        cpu = self._shipper_cpu_ns
        if not cpu and threading.current_thread() is self._shipper:  # still running
            cpu = time.thread_time_ns() - self._shipper_cpu0
        cpu += self._caller_ship_ns  # wall time in ship(): CPU time, nothing contends
        return cpu / self._shipped / 1000.0 if self._shipped else 0.0

    def _hold_stats(self) -> tuple[float, float]:
        holds = sorted(self._holds)
        if not holds:
            return (0.0, 0.0)
        return (holds[min(len(holds) - 1, math.ceil(0.99 * len(holds)) - 1)] * 1e6,
                holds[-1] * 1e6)

    def _merged_drops(self) -> dict[str, int]:
        out = dict(self._dropped)
        for t, n in self._lost.items():
            out[t] = out.get(t, 0) + n
        return out

    # --- closing ------------------------------------------------------------------------

    def _counter(self, slot: int) -> int:
        shared = self._shared
        return int(shared[slot]) if shared is not None else self._counts_at_release[slot]

    def _flushed_messages(self) -> dict[str, int]:
        out = {}
        for i, topic in enumerate(self._specs):
            n = self._counter(SLOT_CHANNELS + i)
            if n:
                out[topic] = n
        return out

    def _snapshot(self, complete: bool, error: str | None) -> RunStats:
        return RunStats(
            path=self.path,
            messages=self._flushed_messages(),
            dropped=self._merged_drops(),
            high_water=self._high_water,
            capacity=self._capacity,
            encode_errors=self._encode_errors,
            first_encode_error=self._first_encode_error,
            writer_error=error,
            flushes=0,
            writer_cpu_us_per_message=0.0,
            complete=complete,
            shipper_cpu_us_per_record=self._shipper_cpu_us(),
            shipper_hold_p99_us=self._hold_stats()[0],
            shipper_hold_max_us=self._hold_stats()[1],
            writer_priority=self._writer_priority,
        )

    def _wait_for_writer(self, timeout_s: float | None) -> str | None:
        """Wait for the shipper to hand over everything and the writer to finish.

        Returns:
            None, or why the wait was given up (the writer is then killed).
        """
        start = time.monotonic()
        last_progress, seen = start, -1
        while self._shipper.is_alive():
            self._shipper.join(0.1)
            now = time.monotonic()
            done = self._counter(SLOT_CONSUMED)
            if done != seen:
                seen, last_progress = done, now
            if timeout_s is not None and now - start > timeout_s:
                why = f"still busy after {timeout_s} s"
            elif timeout_s is None and now - last_progress > CLOSE_STALL_S:
                why = f"made no progress for {CLOSE_STALL_S} s"
            else:
                continue
            self._abort = True
            self._proc.kill()
            self._shipper.join(10.0)
            backlog = self._shipped - self._counter(SLOT_CONSUMED)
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
                may leave a backlog of many seconds: ~3-5 µs per record) and gives up after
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
        if threading.current_thread() is getattr(self, "_shipper", None):
            raise RunLogError("RunLog.close() called from its own shipper thread")
        if self._ship_thread == threading.get_ident():
            raise RunLogError(f"RunLog.close() on {self.path.name} interrupted ship() on the"
                              " same thread (a signal handler?): close it from the loop's"
                              " finally instead")
        with self._close_lock:
            if self._result is not None:
                return self._result
            if self._closing:  # re-entered, e.g. from a signal handler during close
                return self._snapshot(False, "close() interrupted while closing")
            with self._ship_lock:  # a ship() in progress on another thread ends first
                self._closing = True
            self._cap = 0  # from now on put() drops
            self._close_stats = str_map(stats) if stats is not None else None
            self._stop.set()
            if self._writer_idle and not self._writer_priority:
                # the loop is done: the final drain need not wait for idle CPU time
                # (minutes under two CPU hogs)
                self._lift_writer("closing", during_run=False)
            if self._caller_ships:  # the final drain and the close, on the thread
                try:
                    self._shipper.start()
                except RuntimeError:  # at interpreter exit (3.12+ starts no new threads)
                    self._ship_main()  # drain and close here instead
            gave_up = self._wait_for_writer(timeout_s)
            final = self._final
            if final is not None and gave_up is None:
                late = self._merged_drops()  # also what put() dropped while closing
                result = dataclasses.replace(final, path=self.path, dropped=late,
                                             writer_priority=self._writer_priority)
            else:
                error = gave_up or self._dead or "the writer process did not finish the file"
                unflushed = self._shipped - self._counter(SLOT_FLUSHED)
                if unflushed > 0:  # shipped, not in the file, counted nowhere else
                    error += (f"; about {unflushed} records handed to it before were not "
                              "flushed to the file")
                _log.error("run log %s: %s", self.path, error)
                result = self._snapshot(False, error)
            # End of file on its pipe ends a writer that never got the close message
            # (the shipper died): it then finishes the file by itself.
            with contextlib.suppress(OSError):
                self._data.close()
            try:
                self._proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(10.0)
            self._release()
            self._result = result
            atexit.unregister(self.close)
            return result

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

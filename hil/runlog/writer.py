"""The run log's writer process: record batches in over a pipe, an MCAP file out.

:class:`hil.runlog.RunLog` starts it as a fresh interpreter (``python -c`` :data:`BOOT`,
fork+exec through ``subprocess``, which is safe in a threaded process) that imports only
this module. Not ``multiprocessing``'s ``spawn`` or ``forkserver``: both re-run the
parent's ``__main__`` in the child, which for a HIL script without a main guard would
re-execute its top-level code (bus, drive) in the writer. It talks to it over three
channels (``multiprocessing.connection.Connection`` framing over inherited pipe fds):

* the **data pipe** (parent → writer): ``send_bytes`` messages, each an 8-byte item count
  followed by a pickle: ``("batch", [(topic, t_ns, values), ...])`` or ``("close", stats,
  parent_counts)``. An item whose topic is None is a control item: ``(None, "attach",
  (create_time, log_time, name, media_type, data))`` or ``(None, "metadata", (name,
  {str: str}))``.
* the **status pipe** (writer → parent): ``("opened",)`` or ``("error", text)`` once the
  file is open or could not be; ``("failed", text)`` if writing fails later;
  ``("closed", RunStats)`` after the footer.
* a **shared counter array** (an ``mmap`` of an unlinked temporary file; no locks, no
  blocking; aligned 8-byte stores are atomic): slot 0
  is the number of items the writer has consumed (the parent bounds its queue by items
  shipped minus consumed), slot 1 the messages flushed to the file, slot ``2 + i`` those
  of channel ``i`` of the table. A parent whose writer died still knows what reached the
  file.

The writer reads the data pipe eagerly (so the parent's sends never wait behind the
encoding), keeps the pickled batches in memory, and encodes them in slices of
:attr:`WriterConfig.slice_items`. Every :attr:`WriterConfig.flush_interval_s` with new
data it closes the chunk and flushes the file; every :attr:`WriterConfig.fsync_interval_s`
it also fsyncs.

It ignores SIGINT and SIGTERM: Ctrl-C or a service stop reaches the whole process group,
and the writer must outlive its parent's handling of it. It ends on the close message, or
on end of file of the data pipe (the parent died, e.g. SIGKILL): it then writes what it
has received, a ``runlog`` metadata record with ``end = parent-eof``, the summary and the
footer. SIGXFSZ is ignored so that a file size limit shows up as an OSError (reported)
instead of killing the process.
"""

from __future__ import annotations

import collections
import contextlib
import importlib.metadata
import mmap
import os
import pickle
import platform
import signal
import struct
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from hil.runlog.channels import ChannelSpec
from hil.runlog.encode import ChannelCodec
from hil.runlog.mcap_writer import McapLogWriter

#: Header of every data-pipe message: the number of items in it (unsigned 64-bit).
COUNT_HEADER = struct.Struct("<Q")
#: Shared counter slots.
SLOT_CONSUMED = 0
SLOT_FLUSHED = 1
SLOT_CHANNELS = 2

#: MCAP times are unsigned 64-bit ns.
_MAX_LOG_TIME = 1 << 64
END_CLOSE = "close"
END_PARENT_EOF = "parent-eof"


def versions() -> dict[str, str]:
    """Versions of the software a run depends on, for the ``versions`` metadata record."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("pendulum-hil", "python-can", "mcap", "numpy", "cantools"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def str_map(m: Mapping[str, object]) -> dict[str, str]:
    """``m`` with keys and values made ``str`` (MCAP metadata is str → str)."""
    return {str(k): str(v) for k, v in m.items()}


@dataclass(frozen=True)
class RunStats:
    """What the logger did, as known at :meth:`hil.runlog.RunLog.close`.

    Attributes:
        path: the file.
        messages: topic → messages written (for a writer that died: those flushed).
        dropped: topic → records dropped because the queue was full, the writer had died,
            or the log was closing.
        high_water: the most records seen queued: waiting in the parent plus handed to the
            writer process and not yet written (sampled every shipper wake-up).
        capacity: the queue bound (``max_queue``).
        encode_errors: records that did not fit their channel (or named no channel).
        first_encode_error: the first such error, or None.
        writer_error: why the writer process died or the file could not be finished, or
            None.
        flushes: chunk flushes (time- or close-triggered).
        writer_cpu_us_per_message: the writer process's CPU time per message written, µs
            (unpickling, encoding, MCAP records, compression, flushes, idle polling).
        complete: True when the footer and summary were written.
        shipper_cpu_us_per_record: CPU time of the shipper thread in the loop's process
            per record shipped, µs (conversion, pickling, pipe writes).
        shipper_hold_p99_us, shipper_hold_max_us: how long one shipper step held the loop
            process's GIL (popping, converting and pickling one batch), p99 and maximum
            over the last 10 000 steps, µs: what logging can add to a wake-up of the loop
            thread (the OS descheduling the shipper in a step counts too).
        writer_priority: "" if the writer kept its scheduling policy while the loop ran
            (a SCHED_IDLE writer is raised for the final drain at close, not said here);
            else what happened: raised when it fell behind, or could not be.
        end: how the file ended: ``"close"`` (:meth:`~hil.runlog.RunLog.close`),
            ``"parent-eof"`` (the writer finished it after its parent died; the parent's
            counts, drops and high water, are then unknown and 0), or ``""`` (not
            finished).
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
    shipper_cpu_us_per_record: float = 0.0
    end: str = ""
    shipper_hold_p99_us: float = 0.0
    shipper_hold_max_us: float = 0.0
    writer_priority: str = ""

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
            "end": self.end,
            "messages": str(self.total_messages),
            "dropped": str(self.total_dropped),
            "queue_high_water": str(self.high_water),
            "queue_capacity": str(self.capacity),
            "encode_errors": str(self.encode_errors),
            "flushes": str(self.flushes),
            "writer_cpu_us_per_message": f"{self.writer_cpu_us_per_message:.3f}",
            "shipper_cpu_us_per_record": f"{self.shipper_cpu_us_per_record:.3f}",
            "shipper_hold_p99_us": f"{self.shipper_hold_p99_us:.1f}",
            "shipper_hold_max_us": f"{self.shipper_hold_max_us:.1f}",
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


@dataclass(frozen=True)
class ParentCounts:
    """The parent's side of the statistics, sent with the close message."""

    dropped: dict[str, int] = field(default_factory=dict)
    high_water: int = 0
    capacity: int = 0
    encode_errors: int = 0
    first_encode_error: str | None = None
    shipper_cpu_us_per_record: float = 0.0
    shipper_hold_us: tuple[float, float] = (0.0, 0.0)  # p99, max


@dataclass(frozen=True)
class WriterConfig:
    """Everything the writer process needs, sent once at its start.

    Attributes:
        path: the file, created empty by the parent (the writer never creates or
            truncates one).
        specs: the channel table.
        epoch_offset_ns: added to each record's ``t_ns`` to give its log time.
        metadata: records written at open, in order: ``(name, {str: str})``; the writer
            adds ``versions`` after the first.
        attachments: ``(create_time, log_time, name, media_type, data)`` written at open.
        library: the MCAP header's library string (without the version).
        compression: ``"zstd"``, ``"lz4"`` or ``""``.
        zstd_level: the zstd level.
        chunk_size: chunks also close past this many uncompressed bytes.
        flush_interval_s: longest time data waits in an open chunk, s.
        fsync_interval_s: longest time between fsyncs, s; None never.
        idle_wait_s: how long the writer blocks on an empty pipe at most, s.
        slice_items: items encoded between looks at the pipe and the flush clock.
        nice: added to the writer's nice value (lower priority than the loop's process).
        idle: run the writer under SCHED_IDLE (Linux): it uses only CPU time nothing else
            wants, so the loop's wake-ups never wait for it.
        cpus: the CPUs the writer may run on; None: all (undoing a loop's pinning).
        sys_path: the parent's ``sys.path``, appended to the writer's, so that values of
            the parent's importable classes (Enums, numpy scalars) unpickle.
    """

    path: str
    specs: tuple[ChannelSpec, ...]
    epoch_offset_ns: int
    metadata: tuple[tuple[str, dict[str, str]], ...]
    attachments: tuple[tuple[int, int, str, str, bytes], ...]
    library: str = "pendulum-hil"
    compression: str = "zstd"
    zstd_level: int = 1
    chunk_size: int = 256 * 1024
    flush_interval_s: float = 0.05
    fsync_interval_s: float | None = 1.0
    idle_wait_s: float = 0.05
    slice_items: int = 500
    nice: int = 0
    idle: bool = False
    cpus: tuple[int, ...] | None = None
    sys_path: tuple[str, ...] = ()


class _Channel:
    """One registered channel: its id, encoder, codec and sequence counter."""

    __slots__ = ("cid", "codec", "encode", "index", "seq", "topic")

    def __init__(self, topic: str, cid: int, codec: ChannelCodec, index: int) -> None:
        self.topic = topic
        self.cid = cid
        self.codec = codec
        self.encode = codec.encoders()[0]
        self.index = index  # position in the channel table (shared counter slot)
        self.seq = 0


class _Writer:
    """The writer process's state and loop (one instance per process)."""

    def __init__(self, cfg: WriterConfig, status: Connection, shared: Any) -> None:
        self.cfg = cfg
        self.status = status
        self.shared = shared
        self.specs = {s.topic: (i, s) for i, s in enumerate(cfg.specs)}
        self.offset = cfg.epoch_offset_ns
        self.channels: dict[str | None, _Channel] = {}
        self.bad_topics: set[str] = set()
        self.encode_errors = 0
        self.first_encode_error: str | None = None
        self.flushes = 0
        self.consumed = 0
        self.cpu0 = time.process_time_ns()
        self.stream = open(cfg.path, "r+b")  # noqa: SIM115 - closed in finish()/fail()
        try:
            if self.stream.seek(0, os.SEEK_END) != 0:
                raise OSError(f"{cfg.path}: not empty; the writer never overwrites a file")
            self.w = McapLogWriter(self.stream, chunk_size=cfg.chunk_size,
                                   compression=cfg.compression, zstd_level=cfg.zstd_level)
            self._preamble()
        except BaseException:
            self.stream.close()
            raise
        self.last_fsync = time.monotonic()

    def _preamble(self) -> None:
        w, cfg = self.w, self.cfg
        vers = versions()
        w.start(profile="", library=f"{cfg.library}/{vers['pendulum-hil']}")
        for i, (name, meta) in enumerate(cfg.metadata):
            w.add_metadata(name, meta)
            if i == 0:
                w.add_metadata("versions", vers)
        if not cfg.metadata:
            w.add_metadata("versions", vers)
        for create_time, log_time, att_name, media, blob in cfg.attachments:
            w.add_attachment(create_time, log_time, att_name, media, blob)
        self.stream.flush()

    # --- items ----------------------------------------------------------------------------

    def write_items(self, items: list[Any], lo: int, hi: int) -> None:
        """Encode and add items ``lo:hi`` of a batch (the hot loop)."""
        channels = self.channels
        add = self.w.add_message
        off = self.offset
        for k in range(lo, hi):
            topic, t, rec = items[k]
            try:
                ch = channels.get(topic)
            except TypeError:  # an unhashable topic: no channel can have it
                self.encode_error(repr(topic), f"{topic!r}: not a topic (a str is)")
                continue
            if ch is None:
                if topic is None:
                    self._control(t, rec)
                    continue
                ch = self._register(topic)
                if ch is None:
                    continue
            try:
                log_time = t + off
                if type(log_time) is not int:
                    log_time = int(t) + off
                if log_time < 0:
                    raise ValueError(f"t_ns = {t!r} maps to a log time before 1970")
                if log_time >= _MAX_LOG_TIME:
                    raise ValueError(f"t_ns = {t!r} maps to a log time beyond MCAP's 64 bits")
                data = ch.encode(rec, log_time)
            except Exception as e:  # a bad record must not stop the log
                self._bad_record(ch, rec, e)
                continue
            add(ch.cid, log_time, data, ch.seq)
            ch.seq += 1

    def _bad_record(self, ch: _Channel, rec: object, e: Exception) -> None:
        if isinstance(rec, tuple):
            try:  # for a wrong length, the codec's message names the fields
                ch.codec.values(rec)
            except Exception as e2:
                e = e2
        self.encode_error(ch.topic, f"{ch.topic}: {type(e).__name__}: {e}")

    def _register(self, topic: str) -> _Channel | None:
        found = self.specs.get(topic) if isinstance(topic, str) else None
        if found is None:
            self.encode_error(str(topic), f"{topic}: no such channel in the channel table")
            return None
        index, spec = found
        sid = self.w.register_schema(spec.schema_name, "jsonschema", spec.schema_bytes())
        ch = _Channel(topic, self.w.register_channel(topic, "json", sid), ChannelCodec(spec),
                      index)
        self.channels[topic] = ch
        return ch

    def _control(self, kind: str, payload: Any) -> None:
        if kind == "attach":
            create_time, log_time, name, media, blob = payload
            self.w.add_attachment(create_time, log_time, name, media, blob)
        elif kind == "metadata":
            name, data = payload
            self.w.add_metadata(name, data)
        else:  # a record put with topic None (the parent's control items have a kind)
            self.encode_error("None", f"None: not a topic (a record put with topic None, t ="
                              f" {kind!r})")

    def encode_error(self, topic: str, text: str, n: int = 1) -> None:
        self.encode_errors += n
        if self.first_encode_error is None:
            self.first_encode_error = text
        if topic not in self.bad_topics:  # the parent logs it, through its logging setup
            self.bad_topics.add(topic)
            with contextlib.suppress(OSError):
                self.status.send(("warning", f"record not logged ({text}); further errors "
                                             f"on {topic} are only counted"))

    # --- flushing -------------------------------------------------------------------------

    def flush(self, now: float) -> None:
        self.w.flush()
        self.flushes += 1
        fs = self.cfg.fsync_interval_s
        if fs is not None and now - self.last_fsync >= fs:
            os.fsync(self.stream.fileno())
            self.last_fsync = now
        self.publish_counts()

    def publish_counts(self) -> None:
        shared = self.shared
        counts = self.w.message_counts()
        total = 0
        for ch in self.channels.values():
            n = counts.get(ch.cid, 0)
            shared[SLOT_CHANNELS + ch.index] = n
            total += n
        shared[SLOT_FLUSHED] = total

    def messages(self) -> dict[str, int]:
        return {str(ch.topic): ch.seq for ch in self.channels.values() if ch.seq}

    def cpu_us_per_message(self) -> float:
        n = sum(ch.seq for ch in self.channels.values())
        cpu = time.process_time_ns() - self.cpu0
        return cpu / n / 1000.0 if n else 0.0

    def finish(self, stats: Mapping[str, str] | None, parent: ParentCounts | None,
               end: str) -> RunStats:
        """Write the end-of-run metadata, the summary and the footer; close the file."""
        p = parent or ParentCounts()
        if stats is not None:
            self.w.add_metadata("stats", dict(stats))
        first = self.first_encode_error or p.first_encode_error
        result = RunStats(
            path=Path(self.cfg.path),
            messages=self.messages(),
            dropped=dict(p.dropped),
            high_water=p.high_water,
            capacity=p.capacity,
            encode_errors=self.encode_errors + p.encode_errors,
            first_encode_error=first,
            writer_error=None,
            flushes=self.flushes + 1,
            writer_cpu_us_per_message=self.cpu_us_per_message(),
            complete=True,
            shipper_cpu_us_per_record=p.shipper_cpu_us_per_record,
            end=end,
            shipper_hold_p99_us=p.shipper_hold_us[0],
            shipper_hold_max_us=p.shipper_hold_us[1],
        )
        self.w.add_metadata("runlog", result.as_metadata())
        self.w.finish()
        if self.cfg.fsync_interval_s is not None:
            os.fsync(self.stream.fileno())
        self.stream.close()
        self.publish_counts()
        return result

    # --- the loop -------------------------------------------------------------------------

    def run(self, data: Connection) -> None:
        """Receive, encode and write until the close message or end of file."""
        self.cpu0 = time.process_time_ns()  # the per-message CPU excludes the preamble
        cfg = self.cfg
        inbox: collections.deque[bytes] = collections.deque()
        batch: list[Any] | None = None
        pos = 0
        eof = False
        close: tuple[Any, ...] | None = None
        dirty = False
        last_flush = time.monotonic()
        flush_every = cfg.flush_interval_s
        step = max(1, cfg.slice_items)
        shared = self.shared
        while True:
            while not eof and data.poll(0):
                try:
                    inbox.append(data.recv_bytes())
                except (EOFError, OSError):
                    eof = True
            if batch is None and inbox:
                batch, last = self._unpack(inbox.popleft())
                pos = 0
                if last is not None:
                    close = last
                    inbox.clear()  # nothing follows the close message
            if batch is not None:
                end = min(pos + step, len(batch))
                self.write_items(batch, pos, end)
                self.consumed += end - pos
                shared[SLOT_CONSUMED] = self.consumed
                pos = end
                dirty = True
                if pos >= len(batch):
                    batch = None
            now = time.monotonic()
            if dirty and now - last_flush >= flush_every:
                self.flush(now)
                last_flush = now
                dirty = False
            if batch is None and not inbox:
                if close is not None:
                    _, stats, parent = close
                    result = self.finish(stats, parent, END_CLOSE)
                    with contextlib.suppress(OSError):
                        self.status.send(("closed", result))
                    return
                if eof:
                    self.finish(None, None, END_PARENT_EOF)
                    return
                wait = cfg.idle_wait_s
                if dirty:
                    wait = min(wait, max(0.0, last_flush + flush_every - now))
                data.poll(wait)

    def _unpack(self, raw: bytes) -> tuple[list[Any] | None, tuple[Any, ...] | None]:
        """A data-pipe message as (batch items, None) or (None, close message)."""
        (n,) = COUNT_HEADER.unpack_from(raw)
        try:
            msg = pickle.loads(memoryview(raw)[COUNT_HEADER.size:])
        except Exception as e:  # e.g. a value of a class this process cannot import
            self.consumed += n
            self.shared[SLOT_CONSUMED] = self.consumed
            self.encode_error("(batch)", f"a batch of {n} records could not be unpickled in "
                              f"the writer process ({type(e).__name__}: {e}); log builtins "
                              "or values of importable classes", n)
            return None, None
        if msg[0] == "batch":
            return msg[1], None
        assert msg[0] == "close", msg[0]
        return None, msg


def _quiet_signals() -> None:
    for name in ("SIGINT", "SIGTERM", "SIGXFSZ"):
        sig = getattr(signal, name, None)
        if sig is not None:
            with contextlib.suppress(OSError, ValueError):
                signal.signal(sig, signal.SIG_IGN)


def _leave_the_loop_alone(cfg: WriterConfig) -> None:
    """Undo what the writer inherited from a real-time loop thread: SCHED_FIFO and CPU
    pinning (the writer must not compete with the loop at its priority or on its core),
    then take SCHED_IDLE (``cfg.idle``: a waking loop always preempts the writer at once)
    or lower the priority by ``cfg.nice``."""
    with contextlib.suppress(OSError, AttributeError):
        if cfg.idle:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        elif os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError, AttributeError, ValueError):
        cpus = set(cfg.cpus) if cfg.cpus is not None else set(range(os.cpu_count() or 1))
        os.sched_setaffinity(0, cpus)
    if cfg.nice:
        with contextlib.suppress(OSError, AttributeError):
            os.nice(cfg.nice)


def writer_main(cfg: WriterConfig, data: Connection, status: Connection, shared: Any) -> None:
    """Open the file, report, then write until the close message or end of file."""
    _leave_the_loop_alone(cfg)
    try:
        writer = _Writer(cfg, status, shared)
    except Exception as e:
        with contextlib.suppress(OSError):
            status.send(("error", f"{cfg.path}: cannot open the run log: "
                                  f"{type(e).__name__}: {e}"))
        return
    status.send(("opened",))
    try:
        writer.run(data)
    except BaseException as e:  # the parent must learn why; the file keeps what was flushed
        with contextlib.suppress(OSError):
            status.send(("failed", f"{type(e).__name__}: {e}"))
        with contextlib.suppress(Exception):
            writer.stream.close()
        raise SystemExit(1) from e


#: What the writer's interpreter runs (``python -c BOOT ROOT DATA_FD STATUS_FD SHM_FD N``):
#: signals first (a Ctrl-C during the imports must not kill it), then only this module.
BOOT = (
    "import signal as s\n"
    "for n in ('SIGINT', 'SIGTERM'): s.signal(getattr(s, n), s.SIG_IGN)\n"
    "import sys\n"
    "sys.path.insert(0, sys.argv[1])\n"
    "from hil.runlog.writer import main\n"
    "main(sys.argv[2:])\n"
)


def shared_counters(fd: int, slots: int) -> tuple[mmap.mmap, memoryview]:
    """Map the shared counter file: ``slots`` signed 64-bit counters."""
    m = mmap.mmap(fd, 8 * slots)
    return m, memoryview(m).cast("q")


def main(argv: list[str]) -> None:
    """The writer process's entry point: ``DATA_FD STATUS_FD SHM_FD SLOTS``.

    The first data-pipe message is the pickled :class:`WriterConfig`.
    """
    _quiet_signals()
    data = Connection(int(argv[0]), writable=False)
    status = Connection(int(argv[1]), readable=False)
    _m, shared = shared_counters(int(argv[2]), int(argv[3]))
    try:
        raw = data.recv_bytes()
    except (EOFError, OSError):
        return  # the parent gave up before sending the configuration
    cfg = pickle.loads(raw)
    assert isinstance(cfg, WriterConfig), type(cfg)
    sys.path.extend(p for p in cfg.sys_path if p not in sys.path)
    writer_main(cfg, data, status, shared)

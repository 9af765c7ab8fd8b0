"""The run log's writer process: record batches in over a pipe, an MCAP file out.

:class:`hil.runlog.RunLog` starts it (:mod:`hil.runlog.process`) as a fresh interpreter
(``python -c`` :data:`BOOT`) that imports only this module and what it needs (the channel
table, the encoders, the MCAP writer: not the loop side's modules). It talks to the
loop's process over a data pipe, a status pipe and shared counters
(:mod:`hil.runlog.wire`).

The writer reads the data pipe eagerly (so the parent's sends never wait behind the
encoding), keeps the pickled batches in memory (~70 B a record, so that little of a
backlog is lost with the loop's process), and encodes them in slices of
:attr:`~hil.runlog.wire.WriterConfig.slice_items`, by the channel table's generated
encoders (:mod:`hil.runlog.encode`), into MCAP (:mod:`hil.runlog.mcap_writer`). It sustains
~150-200 k messages/s here; a lockstep run can produce records faster, and then waits
for it once it has ``max_backlog`` records to write (:class:`hil.runlog.RunLog`), so
that the backlog here stays bounded. Its chunk index goes to a spill file
(:mod:`hil.runlog.mcap_writer`): the writer holds the same memory after an hour as after
a minute.

* **Chunks closed by time.** Every ``flush_interval_s`` (50 ms) with new data the writer
  closes the open chunk and flushes the file, so it stays readable with
  ``NonSeekingReader``; ``os.fsync`` every ``fsync_interval_s`` (1 s) guards against power
  loss (the kernel keeps flushed data across a SIGKILL).
* **Compression: zstd level 1.** ~0.3 µs per message in the writer, as fast as lz4 (and
  no slower than no compression, which writes ~3.5× the bytes) for 64 B a message against
  lz4's 108 and 234 uncompressed; zstd's default level 3 costs twice as much for the same
  size.

It ignores SIGINT and SIGTERM: Ctrl-C or a service stop reaches the whole process group,
and the writer must outlive its parent's handling of it. It ends on the close message, or
on end of file of the data pipe (the parent died, e.g. SIGKILL): it then writes what it
has received, a ``runlog`` metadata record with ``end = parent-eof``, the summary and the
footer. SIGXFSZ is ignored so that a file size limit shows up as an OSError (reported)
instead of killing the process. Its scheduling is set first thing
(:func:`hil.runlog.scheduling.leave_the_loop_alone`).
"""

from __future__ import annotations

import collections
import contextlib
import os
import pickle
import signal
import sys
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from hil.runlog.encode import ChannelCodec
from hil.runlog.mcap_writer import McapLogWriter
from hil.runlog.metadata import versions
from hil.runlog.scheduling import leave_the_loop_alone
from hil.runlog.stats import ParentCounts, RunStats
from hil.runlog.wire import (
    COUNT_HEADER,
    END_CLOSE,
    END_PARENT_EOF,
    SLOT_CHANNELS,
    SLOT_CONSUMED,
    SLOT_FLUSHED,
    WriterConfig,
    shared_counters,
)

#: MCAP times are unsigned 64-bit ns.
_MAX_LOG_TIME = 1 << 64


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


class _Inbox:
    """The data pipe, read eagerly: raw messages waiting, the batch being encoded (and
    how far), the close message once it came, and whether the pipe reached its end."""

    __slots__ = ("batch", "close", "eof", "pos", "raw")

    def __init__(self) -> None:
        self.raw: collections.deque[bytes] = collections.deque()
        self.batch: list[Any] | None = None
        self.pos = 0
        self.close: tuple[Any, ...] | None = None
        self.eof = False

    def receive(self, data: Connection) -> None:
        """Take every message the pipe holds now (never waits)."""
        while not self.eof and data.poll(0):
            try:
                self.raw.append(data.recv_bytes())
            except (EOFError, OSError):
                self.eof = True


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
        self.step = max(1, cfg.slice_items)
        self.cpu0 = time.process_time_ns()
        self.stream = open(cfg.path, "r+b")  # noqa: SIM115 - closed in finish()/fail()
        try:
            if self.stream.seek(0, os.SEEK_END) != 0:
                raise OSError(f"{cfg.path}: not empty; the writer never overwrites a file")
            self.w = McapLogWriter(self.stream, chunk_size=cfg.chunk_size,
                                   compression=cfg.compression, zstd_level=cfg.zstd_level,
                                   spill_dir=os.path.dirname(os.path.abspath(cfg.path)))
            self._preamble()
        except BaseException:
            self.stream.close()
            raise
        self.last_fsync = time.monotonic()
        self.live: Any = None
        if cfg.live_host:
            from hil.live import LiveView  # only in a live run

            try:
                self.live = LiveView(cfg.live_host, cfg.live_port, cfg.specs)
            except BaseException:
                self.stream.close()
                raise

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
        live = self.live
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
            if live is not None:  # the same bytes, to the live view's clients
                live.publish(topic, log_time, data)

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
            held_back_s=p.held_back_s,
        )
        self.w.add_metadata("runlog", result.as_metadata())
        if self.live is not None:
            self.w.add_metadata("live", {"published": str(self.live.published),
                                         "port": str(self.live.port)})
            self.live.close()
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
        flush_every = self.cfg.flush_interval_s
        box = _Inbox()
        dirty = False
        last_flush = time.monotonic()
        while True:
            box.receive(data)
            if box.batch is None and box.raw:
                self._take(box)
            if box.batch is not None:
                self._write_slice(box)
                dirty = True
            now = time.monotonic()
            if dirty and now - last_flush >= flush_every:
                self.flush(now)
                last_flush = now
                dirty = False
            if box.batch is None and not box.raw:
                if box.close is not None or box.eof:
                    self._end(box.close)
                    return
                wait = self.cfg.idle_wait_s
                if dirty:
                    wait = min(wait, max(0.0, last_flush + flush_every - now))
                data.poll(wait)

    def _take(self, box: _Inbox) -> None:
        """Unpickle the next message waiting: a batch to encode, or the close message
        (nothing follows it)."""
        batch, close = self._unpack(box.raw.popleft())
        box.batch, box.pos = batch, 0
        if close is not None:
            box.close = close
            box.raw.clear()

    def _write_slice(self, box: _Inbox) -> None:
        """Encode the next slice of the batch (then look at the pipe and the clock)."""
        batch = box.batch
        assert batch is not None
        end = min(box.pos + self.step, len(batch))
        self.write_items(batch, box.pos, end)
        self.consumed += end - box.pos
        self.shared[SLOT_CONSUMED] = self.consumed
        box.pos = end
        if end >= len(batch):
            box.batch = None

    def _end(self, close: tuple[Any, ...] | None) -> None:
        """Finish the file: closed by the parent (report the stats), or its end of file."""
        if close is None:
            self.finish(None, None, END_PARENT_EOF)
            return
        _, stats, parent = close
        result = self.finish(stats, parent, END_CLOSE)
        with contextlib.suppress(OSError):
            self.status.send(("closed", result))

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


def writer_main(cfg: WriterConfig, data: Connection, status: Connection, shared: Any) -> None:
    """Open the file, report, then write until the close message or end of file."""
    leave_the_loop_alone(cfg.idle, cfg.nice, cfg.cpus)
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
#: signals first (a Ctrl-C during the imports must not kill it), then only this module
#: (the package's names are imported when first used: none of the loop side's modules).
BOOT = (
    "import signal as s\n"
    "for n in ('SIGINT', 'SIGTERM'): s.signal(getattr(s, n), s.SIG_IGN)\n"
    "import sys\n"
    "sys.path.insert(0, sys.argv[1])\n"
    "from hil.runlog.writer import main\n"
    "main(sys.argv[2:])\n"
)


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

"""Shipping: the queued records of the loop's process pickled onto the writer's pipe.

:class:`Shipper` decides when: a shipper thread that wakes every ``poll_interval_s``, or
the log's owner calling :meth:`RunLog.ship <hil.runlog.RunLog.ship>` (``shipper=
"caller"``); each wake-up pops everything queued, and the queue's bound follows what the
writer has consumed. At close it drains the queue and sends the close message.
:class:`PipeFeed` does the hand-over: it converts what is not a plain tuple, pickles the
items in batches (:func:`~hil.runlog.wire.dumps`) and writes each batch to the data pipe;
a non-blocking ship keeps a batch the pipe has no room for and sends it later, in order.
It counts what it could not hand over (the writer dead: :attr:`PipeFeed.lost`; a record
that does not fit its channel: :attr:`PipeFeed.encode_errors`) and how long each step
held the GIL (:attr:`PipeFeed.holds`).

**The loop's GIL does only the hand-off.** Encoding JSON and writing MCAP cost ~4-6 µs per
message (most of it CPython's float repr); in a thread of the loop's process that holds
the GIL the control loop and an in-process virtual rig need. In a process of its own it
runs on the other core under its own GIL (:mod:`hil.runlog.scheduling`). What stays in
the loop's process is ``put`` and shipping: ~0.45 µs per record of GIL time (pickling
~0.25-0.35 µs in fast mode; the pipe writes release the GIL). At real-time rates the
shipper pickles ``ship_batch`` (32) records at a time and writes each pickle at once, so
one step holds the GIL for ~25 µs (median; p90 ~80-100 µs: a core that idled runs it ~3×
slower than a warm one, and in a VM the host's steal time counts too);
:attr:`RunStats.shipper_hold_max_us <hil.runlog.RunStats.shipper_hold_max_us>` says what
logging can add to one wake-up of the loop, and a step that ends before the deadline is
absorbed by :class:`~hil.clock.RealTimeClock`'s 200 µs spin. At lockstep rates (over 1024
records at a wake-up) it ships everything in one pickle and one write: there every GIL
release would cost it a switch interval (5 ms).

**Plain tuples are the fast path.** A record should be a plain ``tuple`` of builtins
(float, int, bool, str, bytes, None) in the channel's field order (what the builders of
:mod:`hil.runlog.records` return): pickling one costs ~0.25 µs, the writer's generated
encoder takes it as it is, and the garbage collector untracks it at its first young
collection. Other records (a NamedTuple such as :class:`~controller.contract.Command`, a
python-can ``Message``, a mapping, any object with the fields as attributes) are
converted to that tuple here, which is cheaper than pickling them (~1 µs for a
NamedTuple, ~1.7 µs for a ``can.Message``), but while they wait in the queue they stay
GC-tracked: in a lockstep run, with thousands queued, full collections then cost the
loop's process a few µs a cycle (``controller_record(cmd)`` at the call site avoids
that). Values of classes defined in ``__main__`` (which the writer cannot import) are
turned into JSON-ready builtins field by field, at a higher cost; values of importable
classes (Enums, numpy scalars) are unpickled by the writer, which has the parent's
``sys.path``.
"""

from __future__ import annotations

import array
import collections
import logging
import math
import operator
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from itertools import repeat

from hil.runlog.channels import ChannelSpec
from hil.runlog.encode import ChannelCodec
from hil.runlog.process import WriterProcess
from hil.runlog.scheduling import SchedulingWatch
from hil.runlog.stats import ParentCounts
from hil.runlog.wire import SLOT_CONSUMED, Item, dumps

_log = logging.getLogger(__name__)

#: an item's record (its third member), and the one type of record shipped as it is
_RECORD = operator.itemgetter(2)
_PLAIN = {tuple}
#: A wake-up that finds more records queued than this is at lockstep rates.
_REALTIME_MAX = 1024
#: A pipe write that took longer than this (s) had to wait for the GIL: lockstep rates.
_CONTENDED_S = 0.5e-3
#: Room a non-blocking ship leaves unused in the pipe (its pages are partly filled).
_PIPE_MARGIN = 1 << 16
#: How often a blocking ship held back by the writer's backlog looks again, s.
_HOLD_POLL_S = 0.001
#: A writer that consumed nothing for this long is no longer waited for, s.
_STALL_S = 30.0

try:  # for pipe_room (imported here: not in the first real-time cycle)
    import fcntl as _fcntl
    import termios as _termios
except ImportError:  # pragma: no cover - not POSIX
    _fcntl = _termios = None  # type: ignore[assignment]


def pipe_room(fd: int) -> tuple[int, int] | None:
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


class PipeFeed:
    """Hands batches of queued items to the writer process's data pipe.

    Args:
        proc: the writer process (its data pipe, and whether it is dead).
        specs: the channel table, topic → spec (to convert records that are not tuples).
        batch: records per pickle at real-time rates (``ship_batch``).
        caller: the log's owner ships (``shipper="caller"``): one pickle per call.
        name: the run's file name, for the warnings.
    """

    def __init__(self, proc: WriterProcess, specs: Mapping[str, ChannelSpec], *,
                 batch: int, caller: bool, name: str) -> None:
        self._proc = proc
        self._specs = specs
        self._batch = batch
        self._caller = caller
        self._name = name
        self._codecs: dict[str, ChannelCodec | None] = {}
        self._warned: set[str] = set()
        #: records written to the pipe so far
        self.shipped = 0
        #: topic (or ``(attach)``, ``(metadata)``) → items not handed over: writer dead
        self.lost: dict[str, int] = {}
        self.encode_errors = 0
        self.first_encode_error: str | None = None
        #: pickled batches waiting for room in the pipe (in order), and their records
        self.pending: collections.deque[tuple[memoryview, list[Item]]] = collections.deque()
        self.pending_n = 0
        #: batches a non-blocking ship found no room for
        self.deferred = 0
        #: whether a write may wait for room in the pipe (False: keep the batch instead)
        self.block = True
        #: how long each step held the GIL (pop, convert, pickle), s: what logging can add
        #: to a wake-up of the loop thread. The last 10 000 steps.
        self.holds: collections.deque[float] = collections.deque(maxlen=10_000)
        self._hold_start = 0.0

    def ship(self, items: list[Item], start: float) -> None:
        """Convert, pickle and write ``items`` (popped since ``start``, a
        ``time.perf_counter()``), or count them lost once the writer is dead.

        At real-time rates small pickles, each written at once: the write releases the
        GIL, so one step holds it for ~``batch`` records. At lockstep rates one pickle and
        one write: there the loop thread takes the GIL at each release and the shipper
        waits a switch interval (5 ms) to get it back. A write that took long says so: the
        rest of the wake-up then goes in one pickle.
        """
        self._hold_start = start
        n = len(items)
        step = self._batch if n <= _REALTIME_MAX and not self._caller else n
        lo = 0
        while lo < n:
            if self._proc.dead is not None:
                self.count_lost(items[lo:])
                break
            hi = min(n, lo + step)
            if self.send_items(items[lo:hi]) > _CONTENDED_S:
                step = n
            lo = hi

    def send_items(self, part: list[Item]) -> float:
        """Convert, pickle and write one batch; returns the seconds the write took
        (including getting the GIL back)."""
        start = self._hold_start
        bad = False
        # the usual batch holds plain tuples only: found in one pass in C (the types of
        # its records), the loop below is for the others
        if set(map(type, map(_RECORD, part))) != _PLAIN:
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
            buf = dumps(len(part), ("batch", part))
        except Exception:  # some value cannot be pickled as it is: convert record by record
            part = self.portable(part)
            buf = dumps(len(part), ("batch", part))
        now = time.perf_counter()
        self.holds.append(now - start)  # the GIL is released in the write
        if self.pending or not self._room_for(len(buf)):
            self.pending.append((buf, part))  # after those already waiting: in order
            self.pending_n += len(part)
            self.deferred += 1
            self._hold_start = time.perf_counter()
            return 0.0
        if not self._write(buf, part):
            return 0.0
        self._hold_start = done = time.perf_counter()
        return done - now

    def _room_for(self, nbytes: int) -> bool:
        """A blocking ship always has room; a non-blocking one if the pipe can take the
        batch now (and always for a batch larger than the pipe: it must wait anyway)."""
        if self.block:
            return True
        pipe = pipe_room(self._proc.data.fileno())
        if pipe is None:
            return True
        room, size = pipe
        # the byte count is not the whole truth: the pipe holds whole pages, so keep a
        # margin of 16 of them
        need = nbytes + 8 + _PIPE_MARGIN
        return need <= room or need > size

    def _write(self, buf: memoryview, part: list[Item]) -> bool:
        try:
            self._proc.data.send_bytes(buf)
        except OSError as e:
            # its pipe broke: name the exit code if it died (whichever way it was noticed)
            self._proc.gone(None, f"the writer process is gone ({e.__class__.__name__})")
            self.count_lost(part)
            return False
        self.shipped += len(part)
        return True

    def send_pending(self) -> None:
        """Write the batches that waited for room, in order, as far as there is room
        (all of them when blocking: at close, or a blocking ship)."""
        pending = self.pending
        while pending:
            buf, part = pending[0]
            if self._proc.dead is not None:
                pending.popleft()
                self.pending_n -= len(part)
                self.count_lost(part)
                continue
            if not self._room_for(len(buf)):
                return
            pending.popleft()
            self.pending_n -= len(part)
            self._write(buf, part)

    def _codec(self, topic: str) -> ChannelCodec | None:
        # Only for ChannelCodec.values(): its encoders are never compiled in this process.
        try:
            return self._codecs[topic]
        except KeyError:
            spec = self._specs.get(topic)
            c = self._codecs[topic] = ChannelCodec(spec) if spec is not None else None
            return c

    def _plain_item(self, item: Item) -> Item | None:
        topic, t, rec = item
        codec = self._codec(str(topic))
        if codec is None:
            self.encode_error(str(topic), f"{topic}: no such channel in the channel table")
            return None
        try:
            return (topic, t, codec.values(rec))
        except Exception as e:
            self.encode_error(str(topic), f"{topic}: {type(e).__name__}: {e}")
            return None

    def portable(self, part: list[Item]) -> list[Item]:
        """``part`` with each item that cannot be pickled as it is made of plain values
        (or left out, counted as an encode error)."""
        out = []
        for item in part:
            try:
                dumps(1, item)
                out.append(item)
                continue
            except Exception as e:
                first = e
            topic, t, rec = item
            codec = self._codec(str(topic)) if topic is not None else None
            try:
                assert codec is not None, "a control item that cannot be pickled"
                plain = (topic, t, codec.plain(rec))
                dumps(1, plain)
                out.append(plain)
            except Exception as e:
                self.encode_error(str(topic), f"{topic}: cannot hand the record to the "
                                  f"writer process ({type(first).__name__}: {first}; {e})")
        return out

    def encode_error(self, topic: str, text: str) -> None:
        """Count a record that does not fit its channel; the first of a topic is logged."""
        self.encode_errors += 1
        if self.first_encode_error is None:
            self.first_encode_error = text
        if topic not in self._warned:
            self._warned.add(topic)
            _log.warning("run log %s: record not logged (%s); further errors on %s are "
                         "only counted", self._name, text, topic)

    def count_lost(self, items: Iterable[Item]) -> None:
        """Count items that will never reach the writer, by topic."""
        lost = self.lost
        for topic, kind, _ in items:
            name = topic if topic is not None else f"({kind})"  # an attachment, metadata
            lost[name] = lost.get(name, 0) + 1

    def hold_stats(self) -> tuple[float, float]:
        """p99 and maximum of :attr:`holds`, µs (0 for none)."""
        holds = sorted(self.holds)
        if not holds:
            return (0.0, 0.0)
        return (holds[min(len(holds) - 1, math.ceil(0.99 * len(holds)) - 1)] * 1e6,
                holds[-1] * 1e6)


class Shipper:
    """When the queue's records go: a shipper thread, or the owner's :meth:`ship` calls;
    and, at close, the final drain and the close message (on the thread either way).

    Args:
        q: the queue :meth:`RunLog.put <hil.runlog.RunLog.put>` appends to.
        dropped: the drops ``put`` counts by topic (the same dict, for the statistics).
        feed: the hand-over to the pipe.
        proc: the writer process.
        watch: the writer's scheduling watch.
        capacity: the queue's bound, records (``max_queue``).
        poll_s: the thread's wake-up period, s.
        caller: the owner ships (no thread runs until close).
        name: the run's file name (the thread's name).
        set_bound: sets how many records ``put`` may queue (what the bound leaves).
        max_backlog: a blocking :meth:`ship` (lockstep) that leaves the writer more than
            this many records to write waits until it has worked off half of them.
    """

    def __init__(self, q: collections.deque[Item], dropped: dict[str, int], feed: PipeFeed,
                 proc: WriterProcess, watch: SchedulingWatch, *, capacity: int,
                 poll_s: float, caller: bool, name: str,
                 set_bound: Callable[[int], None], max_backlog: int = 1 << 17) -> None:
        self._q = q
        self._max_backlog = max_backlog
        #: how long blocking ships waited for the writer's backlog, s
        self.held_back_s = 0.0
        self._dropped = dropped
        self._feed = feed
        self._proc = proc
        self._watch = watch
        self._capacity = capacity
        self._poll = poll_s
        self.caller = caller
        self._set_bound = set_bound
        #: the most records seen queued: waiting here plus not yet consumed by the writer
        self.high_water = 0
        #: set once close() began: nothing more is shipped by ship()
        self.closing = False
        self._close_stats: dict[str, str] | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        #: the thread inside ship(), if any
        self.in_ship: int | None = None
        self._cpu0 = 0
        self._cpu_ns = 0
        self._caller_ns = 0  # time spent in ship() by the owner (caller mode)
        self.thread = threading.Thread(target=self._main, name=f"runlog-shipper:{name}",
                                       daemon=True)
        if not caller:  # caller mode: the thread only does the final drain
            self.thread.start()

    def ship(self, block: bool) -> None:
        """Caller mode: ship everything queued now, on this thread (see
        :meth:`RunLog.ship <hil.runlog.RunLog.ship>`)."""
        if self.closing or not (self._q or self._feed.pending):
            return
        t0 = time.perf_counter_ns()
        with self._lock:  # a close() on another thread waits for this ship
            if self.closing:
                return
            self.in_ship = threading.get_ident()
            self._feed.block = block
            try:
                self._proc.poll_status()
                self.step()
                if block:
                    self._hold_back()
            finally:
                self._feed.block = True
                self.in_ship = None
                self._caller_ns += time.perf_counter_ns() - t0

    def _hold_back(self) -> None:
        """A blocking ship (lockstep) that left the writer more than ``max_backlog``
        records to write waits until it has worked off half of them: the loop goes no
        faster than its log (the writer reads its pipe eagerly, so a full pipe never
        says so), and neither process holds a backlog that grows with the run. While it
        waits, a SCHED_IDLE writer that starves is raised as in :meth:`step`. It gives up
        when the writer is dead, or has made no progress for :data:`_STALL_S` (then the
        queue's bound, ``max_queue``, drops what does not fit)."""
        feed, proc, watch = self._feed, self._proc, self._watch
        consumed = proc.counter(SLOT_CONSUMED)
        if feed.shipped - consumed <= self._max_backlog:
            return
        low = feed.shipped - self._max_backlog // 2  # consumed once this far
        start = last = time.monotonic()
        while consumed < low and proc.dead is None:
            time.sleep(_HOLD_POLL_S)
            now = time.monotonic()
            seen, consumed = consumed, proc.counter(SLOT_CONSUMED)
            if consumed != seen:
                last = now
            elif now - last > _STALL_S:
                _log.warning("run log %s: the writer made no progress for %.0f s with %d "
                             "records to write; the loop goes on without waiting",
                             self.thread.name, _STALL_S, feed.shipped - consumed)
                break
            proc.poll_status()
            if watch.watching and proc.dead is None:  # a starved idle writer is raised
                watch.check(consumed)
        self.held_back_s += time.monotonic() - start

    def begin_close(self, stats: dict[str, str] | None) -> None:
        """No more ship() (one in progress on another thread ends first); the final drain
        sends ``stats`` for the ``stats`` record. Then :meth:`drain`."""
        with self._lock:
            self.closing = True
        self._set_bound(0)  # from now on put() drops
        self._close_stats = stats
        self._stop.set()

    def drain(self) -> None:
        """Start the final drain and the close (in caller mode the thread starts now)."""
        if self.caller:
            try:
                self.thread.start()
            except RuntimeError:  # at interpreter exit (3.12+ starts no new threads)
                self._main()  # drain and close here instead

    def _main(self) -> None:
        self._cpu0 = cpu0 = time.thread_time_ns()
        try:
            while not self._stop.wait(self._poll):
                self._proc.poll_status()
                self.step()
            self._set_bound(0)
            self._proc.poll_status()
            self.step()
            self._send_close()
        except Exception as e:  # the shipper must end with a record of why
            self._proc.gone(f"the shipper thread failed: {e!r}")
        finally:
            self._cpu_ns = time.thread_time_ns() - cpu0

    def step(self) -> None:
        """Move everything queued to the writer process (or count it lost), and bound the
        queue by what the writer has not consumed yet."""
        feed, proc, watch = self._feed, self._proc, self._watch
        if feed.pending:
            feed.send_pending()
        q = self._q
        n = len(q)
        consumed = proc.counter(SLOT_CONSUMED)
        queued = n + feed.shipped - consumed + feed.pending_n
        if queued > self.high_water:
            self.high_water = queued
        if watch.watching and proc.dead is None:  # (a dead writer is reported as such)
            watch.check(consumed)
        if n:
            start = time.perf_counter()
            # n pops, in C (not list(q) and clear(): put() may append meanwhile, on
            # another thread)
            feed.ship(list(map(operator.call, repeat(q.popleft, n))), start)
        if not self.closing and proc.dead is None:
            self._set_bound(max(0, self._capacity - (feed.shipped - proc.counter(SLOT_CONSUMED))
                                - feed.pending_n))
            if watch.watching:
                watch.handed(feed.shipped + feed.pending_n)

    def _send_close(self) -> None:
        if self._proc.dead is None:
            self._proc.send_close(self._close_stats, self.parent_counts())
        self._proc.wait_closed()
        q = self._q
        self._feed.count_lost([q.popleft() for _ in range(len(q))])  # put() racing close

    def merged_drops(self) -> dict[str, int]:
        """Topic → records dropped by ``put`` or lost on the way."""
        out = dict(self._dropped)
        for t, n in self._feed.lost.items():
            out[t] = out.get(t, 0) + n
        return out

    def cpu_us_per_record(self) -> float:
        """The shipper thread's CPU time, plus the owner's time in ship(), per record
        shipped, µs."""
        cpu = self._cpu_ns
        if not cpu and threading.current_thread() is self.thread:  # still running
            cpu = time.thread_time_ns() - self._cpu0
        cpu += self._caller_ns  # wall time in ship(): CPU time, nothing contends
        shipped = self._feed.shipped
        return cpu / shipped / 1000.0 if shipped else 0.0

    def parent_counts(self) -> ParentCounts:
        """The loop side's statistics, for the close message."""
        feed = self._feed
        return ParentCounts(
            dropped=self.merged_drops(), high_water=self.high_water,
            capacity=self._capacity, encode_errors=feed.encode_errors,
            first_encode_error=feed.first_encode_error,
            shipper_cpu_us_per_record=self.cpu_us_per_record(),
            shipper_hold_us=feed.hold_stats(),
            held_back_s=self.held_back_s,
        )

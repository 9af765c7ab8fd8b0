"""What crosses between the loop's process and the writer process.

The writer process (:mod:`hil.runlog.writer`) is started by :mod:`hil.runlog.process` and
talks to the loop's process over three channels (``multiprocessing.connection.Connection``
framing over inherited pipe fds):

* the **data pipe** (parent → writer): ``send_bytes`` messages, each an 8-byte item count
  followed by a pickle (:func:`dumps`): first the :class:`WriterConfig`, then
  ``("batch", [(topic, t_ns, values), ...])`` or ``("close", stats, parent_counts)``. An
  item whose topic is None is a control item: ``(None, "attach", (create_time, log_time,
  name, media_type, data))`` or ``(None, "metadata", (name, {str: str}))``.
* the **status pipe** (writer → parent): ``("opened",)`` or ``("error", text)`` once the
  file is open or could not be; ``("warning", text)`` for a record it could not encode;
  ``("failed", text)`` if writing fails later; ``("closed", RunStats)`` after the footer.
* a **shared counter array** (an ``mmap`` of an unlinked temporary file; no locks, no
  blocking; aligned 8-byte stores are atomic): slot :data:`SLOT_CONSUMED` is the number of
  items the writer has consumed (the parent bounds its queue by items shipped minus
  consumed), :data:`SLOT_FLUSHED` the messages flushed to the file, ``SLOT_CHANNELS + i``
  those of channel ``i`` of the table. A parent whose writer died still knows what
  reached the file.
"""

from __future__ import annotations

import io
import mmap
import pickle
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # annotations only: the writer process needs none of these modules
    from hil.runlog.channels import ChannelSpec
    from hil.runlog.files import Attachment
    from hil.runlog.metadata import Record

#: Header of every data-pipe message: the number of items in it (unsigned 64-bit).
COUNT_HEADER = struct.Struct("<Q")
#: Shared counter slots.
SLOT_CONSUMED = 0
SLOT_FLUSHED = 1
SLOT_CHANNELS = 2

#: How a file ended (the ``end`` of the ``runlog`` record): closed by the run, or
#: finished by the writer after its parent died.
END_CLOSE = "close"
END_PARENT_EOF = "parent-eof"

#: A queued item: (topic, t_ns, record), or (None, kind, payload) for a control item.
Item = tuple[str | None, Any, Any]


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
        live_host, live_port: serve every message also on a Foxglove WebSocket server
            there (:mod:`hil.live`); an empty host: no live view.
    """

    path: str
    specs: tuple[ChannelSpec, ...]
    epoch_offset_ns: int
    metadata: tuple[Record, ...]
    attachments: tuple[Attachment, ...]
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
    live_host: str = ""
    live_port: int = 0


def shared_counters(fd: int, slots: int) -> tuple[mmap.mmap, memoryview]:
    """Map the shared counter file: ``slots`` signed 64-bit counters."""
    m = mmap.mmap(fd, 8 * slots)
    return m, memoryview(m).cast("q")


class PortablePickler(pickle.Pickler):
    """Refuses values of classes defined in ``__main__``: the writer cannot import them.

    ``reducer_override`` is not called for None, bools and exact ints, floats, bytes,
    strs, tuples and lists, so plain records pay nothing for the check.
    """

    def reducer_override(self, obj: Any) -> Any:
        if type(obj).__module__ == "__main__":
            raise pickle.PicklingError(f"{type(obj).__qualname__} is defined in __main__")
        return NotImplemented


def dumps(count: int, obj: object) -> memoryview:
    """One data-pipe message: the count header and the pickle of ``obj``.

    The pickler runs in fast mode (no memo): a third cheaper on batches of records, which
    hold no shared or self-referencing objects worth the memo (a self-referencing value
    fails, and its record is then converted to plain values; see
    :meth:`hil.runlog.shipping.Shipper.portable`). Not ``marshal``, though faster still: it
    turns anything with the buffer protocol, numpy scalars included, into bytes without a
    word.
    """
    f = io.BytesIO()
    f.write(COUNT_HEADER.pack(count))
    p = PortablePickler(f, protocol=pickle.HIGHEST_PROTOCOL)
    p.fast = True
    p.dump(obj)
    return f.getbuffer()

"""The rig's own truth log: its true state and disturbance per period, as MCAP.

When the rig runs as its own process, the host cannot ask it for the truth in-process;
the rig writes it here instead, and ``hil report`` can merge the two files by time.
Written with the ``mcap`` library directly (``virtual_rig`` does not import ``hil``):

* channel ``/truth/state``: ``{"cycle", "t", "theta", "omega", "x", "v", "current",
  "force", "contact"}`` (s, rad, rad/s, m, m/s, A, N);
* channel ``/truth/disturbance``: ``{"cycle", "t", "n1", "n2"}`` (rad/s², m/s²), the
  true lumped disturbance in the paper's form (3);

JSON messages with a jsonschema schema each (Foxglove reads them as they are), one
message per channel per period. ``log_time`` = the run's start (wall clock, ns since
the Unix epoch) + rig time; ``publish_time`` the same; ``sequence`` the cycle. Chunks
are small (``chunk_size``, default 32 KiB, about 100 periods), so a crash loses at most
a fraction of a second. A metadata record ``virtual_rig`` holds the profile, clock,
seed and fault schedule source. Non-finite values are written as null.

The file's memory does not grow with it: ``mcap.writer.Writer`` keeps every chunk's
index record for the summary, ~0.6 kB a chunk (~24 MB an hour at 1 kHz), so the log
hands it a stand-in for that list (:class:`_SpilledChunkIndexes`) that serialises each
record into a spill file (in memory up to 256 KiB, then an unnamed temporary file) and
gives them back, in blocks, when the summary is written. (That list is the writer's
private ``_Writer__chunk_indices``; should a later ``mcap`` not have it, the log works
as before and ``tests/virtual_rig/test_rig_truth_log.py`` says the memory grows.)
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Iterator, Mapping
from typing import IO, Any

from mcap.data_stream import RecordBuilder
from mcap.records import McapRecord
from mcap.writer import CompressionType, Writer

from virtual_rig.state import RigState

STATE_TOPIC = "/truth/state"
DISTURBANCE_TOPIC = "/truth/disturbance"

_NUMBER = {"type": ["number", "null"]}

STATE_SCHEMA: dict[str, Any] = {
    "title": "virtual_rig.TruthState",
    "description": "True state of the virtual rig at one SYNC instant (paper's signs).",
    "type": "object",
    "properties": {
        "cycle": {"type": "integer", "description": "rig period index"},
        "t": {**_NUMBER, "description": "rig time, s"},
        "theta": {**_NUMBER, "description": "pole angle from upright, rad"},
        "omega": {**_NUMBER, "description": "pole rate, rad/s"},
        "x": {**_NUMBER, "description": "cart position from track centre, m"},
        "v": {**_NUMBER, "description": "cart velocity, m/s"},
        "current": {**_NUMBER, "description": "motor current, A"},
        "force": {**_NUMBER, "description": "motor force on the cart, N"},
        "contact": {"type": "boolean", "description": "cart at an end stop"},
    },
    "required": ["cycle", "t", "theta", "omega", "x", "v", "current", "force", "contact"],
}

DISTURBANCE_SCHEMA: dict[str, Any] = {
    "title": "virtual_rig.TruthDisturbance",
    "description": "True lumped disturbance of the virtual rig, the paper's form (3).",
    "type": "object",
    "properties": {
        "cycle": {"type": "integer", "description": "rig period index"},
        "t": {**_NUMBER, "description": "rig time, s"},
        "n1": {**_NUMBER, "description": "disturbance on theta'', rad/s^2"},
        "n2": {**_NUMBER, "description": "disturbance on x_c'', m/s^2"},
    },
    "required": ["cycle", "t", "n1", "n2"],
}


def _num(value: float) -> float | None:
    return value if math.isfinite(value) else None


#: Bytes of chunk index records kept in memory before the spill file goes to disk.
SPILL_IN_MEMORY = 256 * 1024
#: ``mcap.writer.Writer``'s list of chunk index records (a private attribute).
_CHUNK_INDEXES = "_Writer__chunk_indices"


class _Serialised:
    """Records already serialised, written as they are into the summary."""

    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data

    def write(self, stream: RecordBuilder) -> None:
        stream.write(self.data)


class _SpilledChunkIndexes(list):  # type: ignore[type-arg]
    """Stands in for ``mcap.writer.Writer``'s list of chunk index records (which it only
    appends to, and reads back once, in ``finish``): each record is serialised into a
    spill file as it comes, and read back in blocks."""

    def __init__(self, spill_dir: str | None) -> None:
        super().__init__()
        self._spill: IO[bytes] = tempfile.SpooledTemporaryFile(  # noqa: SIM115 - close()
            max_size=SPILL_IN_MEMORY, dir=spill_dir, prefix=".truth-chunk-index-")
        self._n = 0

    def append(self, record: McapRecord) -> None:
        rb = RecordBuilder()
        record.write(rb)
        self._spill.write(rb.end())  # type: ignore[no-untyped-call]
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[_Serialised]:
        self._spill.seek(0)
        while block := self._spill.read(1 << 16):
            yield _Serialised(block)
        self._spill.seek(0, os.SEEK_END)

    def close(self) -> None:
        self._spill.close()


class TruthLog:
    """Write the rig's truth to an MCAP file, one record per period.

    Use as a context manager, or call :meth:`close`; pass :meth:`write` to
    ``VirtualRig.subscribe``.

    Args:
        path: the file to create (overwritten).
        metadata: key/value strings for the ``virtual_rig`` metadata record.
        chunk_size: bytes per MCAP chunk.
        start_wall_ns: wall time of rig time 0, ns since the epoch (default: now).

    Raises:
        OSError: if the file cannot be created.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, str] | None = None,
        chunk_size: int = 32 * 1024,
        start_wall_ns: int | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(
            self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD
        )
        self._indexes: _SpilledChunkIndexes | None = None
        if isinstance(getattr(self._writer, _CHUNK_INDEXES, None), list):
            self._indexes = _SpilledChunkIndexes(os.path.dirname(os.path.abspath(self.path)))
            setattr(self._writer, _CHUNK_INDEXES, self._indexes)
        self._writer.start(profile="", library="pendulum-hil virtual_rig")
        state_schema = self._writer.register_schema(
            name=STATE_SCHEMA["title"],
            encoding="jsonschema",
            data=json.dumps(STATE_SCHEMA).encode(),
        )
        dist_schema = self._writer.register_schema(
            name=DISTURBANCE_SCHEMA["title"],
            encoding="jsonschema",
            data=json.dumps(DISTURBANCE_SCHEMA).encode(),
        )
        self._state_ch = self._writer.register_channel(
            STATE_TOPIC, message_encoding="json", schema_id=state_schema
        )
        self._dist_ch = self._writer.register_channel(
            DISTURBANCE_TOPIC, message_encoding="json", schema_id=dist_schema
        )
        self.start_wall_ns = time.time_ns() if start_wall_ns is None else start_wall_ns
        meta = {"start_wall_ns": str(self.start_wall_ns)}
        meta.update(metadata or {})
        self._writer.add_metadata("virtual_rig", meta)
        self.records = 0
        self._closed = False

    def write(self, cycle: int, state: RigState) -> None:
        """Append one period's truth (the ``VirtualRig.subscribe`` signature)."""
        stamp = self.start_wall_ns + round(state.t * 1e9)
        t = _num(state.t)
        body = {
            "cycle": cycle,
            "t": t,
            "theta": _num(state.theta),
            "omega": _num(state.omega),
            "x": _num(state.x),
            "v": _num(state.v),
            "current": _num(state.current),
            "force": _num(state.force),
            "contact": bool(state.contact),
        }
        disturbance = {"cycle": cycle, "t": t, "n1": _num(state.n1), "n2": _num(state.n2)}
        add = self._writer.add_message
        add(self._state_ch, stamp, json.dumps(body).encode(), stamp, cycle & 0xFFFFFFFF)
        add(self._dist_ch, stamp, json.dumps(disturbance).encode(), stamp, cycle & 0xFFFFFFFF)
        self.records += 1

    def flush(self) -> None:
        """Finish the chunk in progress and flush it to the file."""
        self._writer.flush()  # type: ignore[no-untyped-call]

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._stream.close()
            if self._indexes is not None:
                self._indexes.close()

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

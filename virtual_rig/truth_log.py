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
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from typing import IO, Any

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

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

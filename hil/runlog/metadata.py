"""What a run log says about itself: the metadata records written when it opens.

In order: ``run`` (profile, start time, file, host), ``versions`` (added by the writer
after the first record), ``clock`` (how log times map to the loop's time base),
``parameters`` (the caller's, if any) and ``runlog_config`` (how it writes). The end of
the run adds ``stats`` (the caller's) and ``runlog`` (:meth:`RunStats.as_metadata
<hil.runlog.stats.RunStats.as_metadata>`). MCAP metadata maps str to str.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import platform
from collections.abc import Callable, Mapping

#: A metadata record: its name and its str → str map.
Record = tuple[str, dict[str, str]]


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


def opening_metadata(*, profile: str, file_name: str, now_ns: Callable[[], int],
                     epoch_offset_ns: int, parameters: Mapping[str, object] | None,
                     flush_interval_s: float, poll_interval_s: float, max_queue: int,
                     compression: str) -> tuple[Record, ...]:
    """The records a run log opens with (the writer adds ``versions`` after the first).

    Args:
        profile: the config profile's name.
        file_name: the run's file name.
        now_ns: the loop's time base (named in ``clock``).
        epoch_offset_ns: ns added to the loop's time for Unix epoch ns.
        parameters: the caller's parameters, or None for no ``parameters`` record.
        flush_interval_s, poll_interval_s, max_queue: the log's settings, s, s, records.
        compression: ``"zstd"``, ``"lz4"`` or ``""``.
    """
    meta: list[Record] = [
        ("run", {
            "profile": profile,
            "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
            "file": file_name,
            "host": platform.node(),
        }),
        ("clock", {
            "log_time": "Unix epoch ns = t_ns (loop time base) + epoch_offset_ns",
            "time_base": getattr(now_ns, "__qualname__", repr(now_ns)),
            "epoch_offset_ns": str(epoch_offset_ns),
        }),
    ]
    if parameters is not None:
        meta.append(("parameters", str_map(parameters)))
    meta.append(("runlog_config", {
        "writer": "own process",
        "flush_interval_s": str(flush_interval_s),
        "poll_interval_s": str(poll_interval_s),
        "max_queue": str(max_queue),
        "compression": "zstd level 1" if compression == "zstd" else compression or "none",
        # The module's name when this record was first written (now
        # hil.runlog.mcap_writer), kept so that the files stay the same.
        "chunk_flush": "time and size (hil.runlog_mcap)",
    }))
    return tuple(meta)

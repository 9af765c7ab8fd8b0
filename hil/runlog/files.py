"""Where a run log goes, and the files it attaches: never overwriting a file.

A run's file is created here, empty and exclusively (``open(..., "xb")``), before the
writer process starts: the writer only ever opens a file that exists and is empty.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
import time
from pathlib import Path

from hil.runlog.errors import RunLogError

#: Media types of the attachments the logger adds itself.
TOML_MEDIA_TYPE = "application/toml"
DBC_MEDIA_TYPE = "text/x-dbc"

#: An attachment as the writer takes it: (create_time ns, log_time ns, name, media type,
#: data).
Attachment = tuple[int, int, str, str, bytes]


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
    """``path`` if it does not exist, else the first free ``<stem>-1<suffix>``, ``-2``, ...

    Raises:
        RunLogError: if 10 000 variants exist already.
    """
    p = Path(path)
    if not p.exists():
        return p
    for i in range(1, 10_000):
        q = p.with_name(f"{p.stem}-{i}{p.suffix}")
        if not q.exists():
            return q
    raise RunLogError(f"{p}: 10000 runs of that name already exist; choose another path")


def create_exclusive(path: Path) -> Path:
    """Create the first free variant of ``path`` (empty); never truncates a file.

    Raises:
        RunLogError: if no free variant could be created; OSError from the file system.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        p = unique_path(path)
        try:
            with open(p, "xb"):
                return p
        except FileExistsError:  # created between the check and the open: try the next
            continue
    raise RunLogError(f"{path}: could not create a new file next to it")


def read_attachment(src: str | os.PathLike[str], media: str) -> Attachment:
    """A file to attach, read now: its modification time is the create time.

    Raises:
        RunLogError: the file cannot be read.
    """
    sp = Path(src)
    try:
        data = sp.read_bytes()
        mtime = sp.stat().st_mtime_ns
    except OSError as e:
        raise RunLogError(f"{sp}: cannot read it to attach to the run log: {e}") from e
    return (mtime, time.time_ns(), sp.name, media, data)

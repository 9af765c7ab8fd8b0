"""Read a run log back: channels, attachments and metadata, also of a truncated file.

A run whose writer process was killed has no summary and no footer; its data section
still holds every chunk that was flushed. (A run whose own process was killed is finished
by the writer: complete, with ``end = parent-eof`` in its ``runlog`` record; see
:attr:`RunData.end`.) :func:`read_run` checks for a valid footer first and reads with
:class:`mcap.reader.SeekingReader` when there is one; otherwise it scans linearly with
:class:`mcap.reader.NonSeekingReader` and stops at the end of the last complete record,
reporting ``truncated=True`` (a record the writer did not finish, e.g. one it was killed
in the middle of writing, is ignored; see :func:`complete_prefix`). Chunk CRCs are
checked, so damaged data is an error, not garbage.
"""

from __future__ import annotations

import io
import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, SeekingReader

MCAP_MAGIC = b"\x89MCAP0\r\n"
_MIN_COMPLETE = 2 * len(MCAP_MAGIC) + 9 + 20  # magics + a footer record (opcode, len, body)


class RunFileError(ValueError):
    """A file that :func:`read_run` cannot read; the message names the file and why."""


@dataclass(frozen=True)
class RunAttachment:
    """An attachment of a run log.

    Attributes:
        name: the attachment's name (e.g. ``config.toml``).
        media_type: its media type (e.g. ``application/toml``).
        data: its bytes.
        log_time: when it was added, Unix epoch ns.
        create_time: when its source was last modified, Unix epoch ns (0 if unknown).
    """

    name: str
    media_type: str
    data: bytes
    log_time: int
    create_time: int

    @property
    def text(self) -> str:
        """The data decoded as UTF-8 (invalid bytes replaced)."""
        return self.data.decode("utf-8", errors="replace")


@dataclass
class RunData:
    """A run log read back.

    Attributes:
        path: the file.
        channels: topic → list of ``(log_time_ns, message)`` in file order (the order the
            logger received them); NaN was logged as ``None``.
        schemas: topic → the channel's JSON schema.
        schema_names: topic → the schema's name (e.g. ``foxglove.Log``).
        attachments: name → attachment.
        metadata: record name → its str → str map (a repeated name keeps the last).
        truncated: True when the file has no valid footer (the run did not close); the
            channels then hold everything up to the last complete chunk.
    """

    path: Path
    channels: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    schemas: dict[str, dict[str, Any]] = field(default_factory=dict)
    schema_names: dict[str, str] = field(default_factory=dict)
    attachments: dict[str, RunAttachment] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False

    @property
    def end(self) -> str:
        """How the run's log ended: ``"close"`` (closed by the run), ``"parent-eof"`` (the
        run's process died and the writer process finished the file), ``"truncated"`` (no
        footer: the writer itself died), or ``"unknown"`` (a complete file without a
        ``runlog`` record, e.g. from another writer)."""
        if self.truncated:
            return "truncated"
        return self.metadata.get("runlog", {}).get("end") or "unknown"

    def messages(self, topic: str) -> list[dict[str, Any]]:
        """The messages of one topic without their times ([] if the topic is absent)."""
        return [m for _, m in self.channels.get(topic, [])]

    def times(self, topic: str) -> list[int]:
        """The log times of one topic's messages, Unix epoch ns."""
        return [t for t, _ in self.channels.get(topic, [])]


def has_valid_footer(stream: IO[bytes]) -> bool:
    """Whether a seekable MCAP stream ends with a readable footer (and summary).

    Leaves the stream position undefined.
    """
    size = stream.seek(0, io.SEEK_END)
    if size < _MIN_COMPLETE:
        return False
    stream.seek(-len(MCAP_MAGIC), io.SEEK_END)
    if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return False
    stream.seek(0)
    try:
        SeekingReader(stream).get_summary()
    except (McapError, struct.error, ValueError, OSError, StopIteration):
        return False
    return True


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length


def complete_prefix(stream: IO[bytes]) -> int:
    """The size of the stream's leading complete records (magic, then whole records).

    A writer killed in the middle of a write leaves a file that ends inside a record;
    reading stops at its start. Leaves the stream position undefined.
    """
    size = stream.seek(0, io.SEEK_END)
    pos = len(MCAP_MAGIC)
    while pos + _RECORD_HEAD.size <= size:
        stream.seek(pos)
        _op, length = _RECORD_HEAD.unpack(stream.read(_RECORD_HEAD.size))
        end = pos + _RECORD_HEAD.size + length
        if end > size:
            break
        pos = end
    return min(pos, size)


class _Prefix:
    """The first ``size`` bytes of a stream, as the readable the MCAP readers take."""

    def __init__(self, stream: IO[bytes], size: int) -> None:
        self._stream = stream
        self._left = size
        stream.seek(0)

    def read(self, n: int = -1) -> bytes:
        n = self._left if n < 0 else min(n, self._left)
        data = self._stream.read(n)
        self._left -= len(data)
        return data


def _linear(stream: IO[bytes]) -> NonSeekingReader:
    return NonSeekingReader(_Prefix(stream, complete_prefix(stream)),  # type: ignore[arg-type]
                            validate_crcs=True)


def _seeking(stream: IO[bytes]) -> SeekingReader:
    stream.seek(0)
    return SeekingReader(stream, validate_crcs=True)


def _until_eof(it: Iterator[Any], truncated: bool) -> Iterator[Any]:
    """Yield from ``it``; in a truncated file, stop quietly at the end of the data."""
    try:
        yield from it
    except EndOfFile:
        if not truncated:
            raise


def read_run(path: str | os.PathLike[str]) -> RunData:
    """Read a run log written by :class:`hil.runlog.RunLog`.

    Args:
        path: the ``.mcap`` file.

    Returns:
        The channels, schemas, attachments and metadata; ``truncated`` tells whether the
        file lacked a valid footer (a killed run), in which case everything up to the last
        complete chunk is returned.

    Raises:
        FileNotFoundError: if the file does not exist.
        RunFileError: (a ValueError) if the file is not an MCAP file, is broken before its
            end, or holds channels that are not JSON (the message names the file and the
            problem).
    """
    p = Path(path)
    with p.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            what = "it is empty" if not head else f"it starts with {head!r}"
            raise RunFileError(f"{p}: not an MCAP file ({what}, expected the MCAP magic)")
        truncated = not has_valid_footer(f)
        run = RunData(path=p, truncated=truncated)
        try:
            _read_into(run, f)
        except RunFileError:
            raise
        except EndOfFile as e:  # only raised for a file that claimed to be complete
            raise RunFileError(f"{p}: the file ends inside a record despite its footer") from e
        except Exception as e:  # mcap, struct, zstd/lz4 errors: all mean broken data
            raise RunFileError(f"{p}: broken MCAP data: {type(e).__name__}: {e}") from e
    return run


def _read_into(run: RunData, f: IO[bytes]) -> None:
    p, truncated = run.path, run.truncated
    if truncated:
        msgs = _linear(f).iter_messages(log_time_order=False)
    else:
        msgs = _seeking(f).iter_messages(log_time_order=False)
    for schema, channel, message in _until_eof(msgs, truncated):
        topic = channel.topic
        if channel.message_encoding != "json":
            raise RunFileError(
                f"{p}: channel {topic!r} has message encoding {channel.message_encoding!r}; "
                "read_run reads the JSON channels of hil run logs"
            )
        if topic not in run.channels:
            run.channels[topic] = []
            if schema is not None and schema.encoding == "jsonschema":
                run.schemas[topic] = json.loads(schema.data)
                run.schema_names[topic] = schema.name
        try:
            obj = json.loads(message.data)
        except json.JSONDecodeError as e:
            raise RunFileError(
                f"{p}: message {message.sequence} on {topic!r} at log time "
                f"{message.log_time} is not valid JSON: {e}"
            ) from e
        run.channels[topic].append((message.log_time, obj))

    atts = _linear(f).iter_attachments() if truncated else _seeking(f).iter_attachments()
    for a in _until_eof(atts, truncated):
        run.attachments[a.name] = RunAttachment(
            a.name, a.media_type, bytes(a.data), a.log_time, a.create_time
        )
    metas = _linear(f).iter_metadata() if truncated else _seeking(f).iter_metadata()
    for m in _until_eof(metas, truncated):
        run.metadata[m.name] = dict(m.metadata)

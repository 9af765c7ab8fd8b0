"""A small chunked MCAP writer for the run log's writer process.

Why not ``mcap.writer.Writer``: its ``add_message`` builds a ``Message`` dataclass and
packs five fields one ``struct.pack`` at a time into a ``BytesIO`` (about 3 µs per
message on this project's machines, as much as encoding the JSON). Here a message is one
precompiled ``struct.pack`` appended to a ``bytearray`` (about 0.2 µs), and its message
index entry two ``array`` appends. Everything that is not per message (header, schemas,
channels, metadata, attachments, chunk and summary records, footer) is serialised by
``mcap.records``, the same code ``mcap.writer.Writer`` uses, so the file layout is the
library's:

* the data section holds the header, schema and channel records (outside chunks, written
  when registered, so always before the chunk of their first message), metadata and
  attachment records, and chunks, each followed by its message index records;
* :meth:`McapLogWriter.flush` closes the open chunk (compressed, with the CRC of its
  uncompressed records) and flushes the stream, so that a reader streaming the file
  (``mcap.reader.NonSeekingReader``) finds every message up to there even if the writer
  dies before :meth:`~McapLogWriter.finish`;
* :meth:`McapLogWriter.finish` writes the data end, the summary (schemas, channels,
  statistics, chunk, attachment and metadata indexes, summary offsets) and the footer
  with the summary CRC.

**Memory that does not grow with the file.** A chunk's index record is needed only for
the summary: it is serialised when the chunk closes and kept in a spill file (a
``tempfile.SpooledTemporaryFile``: in memory up to :data:`SPILL_IN_MEMORY` bytes, ~1500
chunks, then on disk, next to the log if ``spill_dir`` says so, a file without a name
that goes with the process), and the summary is
written from it in blocks at the end, its CRC computed as it goes. A run of any length
holds the same (a chunk every 50 ms for an hour is ~72 000 index records, ~12 MB, which
the writer held before).

Publish time is the log time. The data section CRC is not computed (0, as
``mcap.writer.Writer`` does by default).
"""

from __future__ import annotations

import struct
import sys
import tempfile
import zlib
from array import array
from collections.abc import Callable, Mapping
from typing import IO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"

#: Compression names as written in chunk records ("" = none).
COMPRESSIONS = ("zstd", "lz4", "")

# opcode, record length, channel id, sequence, log time, publish time (then the data).
_MESSAGE = struct.Struct("<BQHIQQ").pack
_MESSAGE_FIXED = 2 + 4 + 8 + 8
# opcode, record length, message start, message end, uncompressed size, uncompressed crc.
_CHUNK_HEAD = struct.Struct("<BQQQQI").pack
_U32 = struct.Struct("<I").pack
_U64 = struct.Struct("<Q").pack
# opcode, record length, channel id, byte length of the (time, offset) pairs.
_INDEX_HEAD = struct.Struct("<BQHI").pack
_LITTLE = sys.byteorder == "little"
#: Bytes of chunk index records the spill file keeps in memory before it goes to disk.
SPILL_IN_MEMORY = 256 * 1024
_COPY_BLOCK = 1 << 16


def _compressor(name: str, zstd_level: int) -> Callable[[bytes], bytes] | None:
    if name == "zstd":
        import zstandard

        fn: Callable[[bytes], bytes] = zstandard.ZstdCompressor(level=zstd_level).compress
        return fn
    if name == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        lz: Callable[[bytes], bytes] = lz4.frame.compress
        return lz
    if name == "":
        return None
    raise ValueError(f"MCAP compression {name!r}: expected one of {COMPRESSIONS}")


def _record_bytes(rec: McapRecord) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    data: bytes = rb.end()  # type: ignore[no-untyped-call]
    return data


class McapLogWriter:
    """Writes one MCAP file: register channels, add messages, flush chunks, finish.

    Args:
        stream: a binary stream positioned at the start of an empty file.
        chunk_size: a chunk is closed when its uncompressed records pass this many bytes
            (besides the caller's :meth:`flush`).
        compression: ``"zstd"``, ``"lz4"`` or ``""`` (none).
        zstd_level: the zstd level (1: as fast as lz4 here, and a third of lz4's size).
        spill_dir: where the chunk index spill file goes once it leaves memory (default
            the system's temporary directory).

    Raises:
        ValueError: for an unknown compression.
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 256 * 1024,
                 compression: str = "zstd", zstd_level: int = 1,
                 spill_dir: str | None = None) -> None:
        self._stream = stream
        self._compress = _compressor(compression, zstd_level)
        self._compression = compression
        self._chunk_size = chunk_size
        self._pos = 0  # bytes written to the stream
        self._chunk = bytearray()
        self._index: dict[int, array[int]] = {}  # channel id → (log time, offset) pairs
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        # the chunk index records, serialised, for the summary (see the module docstring)
        self._chunk_index_spill: IO[bytes] = tempfile.SpooledTemporaryFile(  # noqa: SIM115
            max_size=SPILL_IN_MEMORY, dir=spill_dir, prefix=".mcap-chunk-index-")  # finish()
        self._chunk_index_bytes = 0
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}  # channel id → messages in closed chunks
        self._start_time: int | None = None
        self._end_time = 0
        self._finished = False
        self.chunks = 0

    # --- writing -------------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def start(self, profile: str = "", library: str = "") -> None:
        """Write the magic and the header record."""
        self._write(MCAP_MAGIC)
        self._write(_record_bytes(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema record; returns its id (1, 2, ...)."""
        sc = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(sc)
        self._write(_record_bytes(sc))
        return sc.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        """Add a channel record; returns its id (1, 2, ...)."""
        ch = Channel(id=len(self._channels) + 1, topic=topic,
                     message_encoding=message_encoding, schema_id=schema_id,
                     metadata=dict(metadata or {}))
        self._channels.append(ch)
        self._index[ch.id] = array("Q")
        self._counts[ch.id] = 0
        self._write(_record_bytes(ch))
        return ch.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        """Append a message to the open chunk (publish time = log time).

        Args:
            channel_id: a registered channel's id.
            log_time: ns (Unix epoch for run logs), 0 <= log_time < 2**64.
            data: the encoded message.
            sequence: the channel's message counter (taken modulo 2**32).

        Raises:
            KeyError: for an unregistered channel; struct.error for an out-of-range time.
        """
        idx = self._index[channel_id]
        head = _MESSAGE(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id,
                        sequence & 0xFFFFFFFF, log_time, log_time)  # checks the ranges
        buf = self._chunk
        idx.append(log_time)
        idx.append(len(buf))
        buf += head
        buf += data
        if len(buf) > self._chunk_size:
            self._close_chunk()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a metadata record (str → str)."""
        rec = _record_bytes(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(rec),
                                                    name=name))
        self._write(rec)

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        """Add an attachment record (times in ns; ``create_time`` 0 if unknown)."""
        rec = _record_bytes(Attachment(create_time=create_time, log_time=log_time, name=name,
                                       media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._pos, length=len(rec), log_time=log_time, create_time=create_time,
            data_size=len(data), name=name, media_type=media_type))
        self._write(rec)

    @property
    def pending_messages(self) -> int:
        """Messages in the open chunk (not yet written to the stream)."""
        return sum(len(a) for a in self._index.values()) // 2

    def message_counts(self) -> dict[int, int]:
        """Channel id → messages in closed chunks (those written to the stream)."""
        return dict(self._counts)

    def _close_chunk(self) -> None:
        buf = self._chunk
        if not buf:
            return
        records = bytes(buf)
        buf.clear()
        start: int | None = None
        end = 0
        live: list[tuple[int, array[int]]] = []
        for cid, idx in self._index.items():
            if not idx:
                continue
            times = idx[0::2]
            lo, hi = min(times), max(times)
            start = lo if start is None or lo < start else start
            end = max(end, hi)
            self._counts[cid] += len(times)
            live.append((cid, idx))
        assert start is not None
        data = self._compress(records) if self._compress is not None else records
        comp = self._compression.encode()
        body_len = 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(data)
        chunk_start = self._pos
        self._write(_CHUNK_HEAD(Opcode.CHUNK, body_len, start, end, len(records),
                                zlib.crc32(records)) + _U32(len(comp)) + comp
                    + _U64(len(data)))
        self._write(data)
        chunk_len = self._pos - chunk_start
        index_start = self._pos
        offsets: dict[int, int] = {}
        for cid, idx in live:
            offsets[cid] = self._pos
            if not _LITTLE:  # pragma: no cover - MCAP is little-endian
                idx.byteswap()
            pairs = idx.tobytes()
            self._write(_INDEX_HEAD(Opcode.MESSAGE_INDEX, 2 + 4 + len(pairs), cid, len(pairs))
                        + pairs)
            del idx[:]
        rec = _record_bytes(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=chunk_len, message_index_offsets=offsets,
            message_index_length=self._pos - index_start, compression=self._compression,
            compressed_size=len(data), uncompressed_size=len(records)))
        self._chunk_index_spill.write(rec)
        self._chunk_index_bytes += len(rec)
        if self._start_time is None or start < self._start_time:
            self._start_time = start
        self._end_time = max(self._end_time, end)
        self.chunks += 1

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and flush the stream."""
        self._close_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Close the open chunk, write the summary and the footer, flush the stream.

        The stream stays open. Calling it again does nothing.
        """
        if self._finished:
            return
        self._close_chunk()
        self._write(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self._pos
        crc = 0
        offsets: list[SummaryOffset] = []

        def out(data: bytes) -> None:
            nonlocal crc
            self._write(data)
            crc = zlib.crc32(data, crc)

        def group(opcode: Opcode, records: list[McapRecord]) -> None:
            if records:
                begin = self._pos
                out(b"".join(_record_bytes(r) for r in records))
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=begin,
                                             group_length=self._pos - begin))

        group(Opcode.SCHEMA, list(self._schemas))
        group(Opcode.CHANNEL, list(self._channels))
        group(Opcode.STATISTICS, [Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=self.chunks,
            message_start_time=self._start_time or 0,
            message_end_time=self._end_time,
            channel_message_counts={c: n for c, n in self._counts.items() if n},
        )])
        if self._chunk_index_bytes:  # from the spill file, a block at a time
            begin = self._pos
            spill = self._chunk_index_spill
            spill.seek(0)
            while block := spill.read(_COPY_BLOCK):
                out(block)
            offsets.append(SummaryOffset(group_opcode=Opcode.CHUNK_INDEX, group_start=begin,
                                         group_length=self._pos - begin))
        group(Opcode.ATTACHMENT_INDEX, list(self._attachment_indexes))
        group(Opcode.METADATA_INDEX, list(self._metadata_indexes))
        summary_offset_start = self._pos
        out(b"".join(_record_bytes(o) for o in offsets))
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                  summary_offset_start)
        crc = zlib.crc32(footer_head, crc)
        self._write(_record_bytes(Footer(summary_start=summary_start,
                                         summary_offset_start=summary_offset_start,
                                         summary_crc=crc)))
        self._write(MCAP_MAGIC)
        self._stream.flush()
        self._chunk_index_spill.close()
        self._finished = True

"""The run log's MCAP writer: files that mcap's readers take, with correct indexes."""

from __future__ import annotations

import contextlib
import io
import json
import struct
import zlib
from pathlib import Path
from typing import Any

import pytest
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer

from hil.runlog import read_run
from hil.runlog.mcap_writer import McapLogWriter


def _write(w: Any, *, ours: bool, flush_every: int = 37) -> None:
    """The same content through either writer: two schemas, channels registered
    mid-stream, messages out of time order, metadata and an attachment between chunks."""
    w.start(profile="", library="test")
    w.add_metadata("run", {"profile": "sim"})
    s1 = w.register_schema("a.A", "jsonschema", b'{"type":"object"}')
    c1 = w.register_channel("/a", "json", s1)
    c2 = None
    for i in range(400):
        t = 1_000_000 + i * 1000 - (500 if i % 10 == 3 else 0)
        w.add_message(c1, t, json.dumps({"i": i}).encode(), *(
            (i,) if ours else (t, i)))
        if i == 150:
            s2 = w.register_schema("b.B", "jsonschema", b"{}")
            c2 = w.register_channel("/b", "json", s2)
            w.add_attachment(5, 6, "notes.txt", "text/plain", b"hello")
        if c2 is not None and i % 3 == 0:
            w.add_message(c2, t + 1, b'{"j":true}', *((i,) if ours else (t + 1, i)))
        if i % flush_every == 0:
            w.flush()
    w.add_metadata("end", {"k": "v"})
    w.finish()


def _records(data: bytes) -> list[Any]:
    """The records of a piece of an MCAP data section."""
    out: list[Any] = []
    with contextlib.suppress(EndOfFile):
        out.extend(StreamReader(io.BytesIO(data), skip_magic=True, emit_chunks=True).records)
    return out


def _ours(compression: str = "zstd", chunk_size: int = 2048) -> bytes:
    b = io.BytesIO()
    _write(McapLogWriter(b, chunk_size=chunk_size, compression=compression), ours=True)
    return b.getvalue()


def _theirs() -> bytes:
    b = io.BytesIO()
    _write(Writer(b, chunk_size=2048, compression=CompressionType.ZSTD), ours=False)
    return b.getvalue()


def _content(data: bytes, seeking: bool) -> tuple[Any, ...]:
    r = (SeekingReader(io.BytesIO(data), validate_crcs=True) if seeking
         else NonSeekingReader(io.BytesIO(data), validate_crcs=True))
    msgs = [(c.topic, c.message_encoding, s and s.name, m.log_time, m.publish_time, m.sequence,
             m.data) for s, c, m in r.iter_messages(log_time_order=False)]
    r = (SeekingReader(io.BytesIO(data)) if seeking else NonSeekingReader(io.BytesIO(data)))
    atts = [(a.name, a.media_type, a.data, a.log_time, a.create_time)
            for a in r.iter_attachments()]
    r = (SeekingReader(io.BytesIO(data)) if seeking else NonSeekingReader(io.BytesIO(data)))
    meta = [(m.name, m.metadata) for m in r.iter_metadata()]
    return msgs, atts, meta


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_same_content_as_the_mcap_writer(compression: str) -> None:
    ours, theirs = _ours(compression), _theirs()
    for seeking in (True, False):
        assert _content(ours, seeking) == _content(theirs, seeking)
    assert len(_content(ours, True)[0]) == 400 + 84


def test_summary_statistics_and_time_order() -> None:
    data = _ours()
    r = SeekingReader(io.BytesIO(data), validate_crcs=True)
    summary = r.get_summary()
    assert summary is not None and summary.statistics is not None
    stats = summary.statistics
    assert stats.message_count == 484 and stats.channel_message_counts == {1: 400, 2: 84}
    assert (stats.schema_count, stats.channel_count) == (2, 2)
    assert (stats.attachment_count, stats.metadata_count) == (1, 2)
    assert stats.chunk_count == len(summary.chunk_indexes) > 10
    times = [m.log_time for _, _, m in r.iter_messages(log_time_order=True)]
    assert times == sorted(times) and stats.message_start_time == times[0]
    assert stats.message_end_time == times[-1]
    only_b = list(r.iter_messages(topics=["/b"], log_time_order=True))
    assert len(only_b) == 84


def test_indexes_point_at_their_records() -> None:
    data = _ours()
    summary = SeekingReader(io.BytesIO(data)).get_summary()
    assert summary is not None
    for ci in summary.chunk_indexes:
        stream = io.BytesIO(data[ci.chunk_start_offset:ci.chunk_start_offset + ci.chunk_length])
        recs = _records(stream.getvalue())
        assert len(recs) == 1 and isinstance(recs[0], Chunk)
        chunk = recs[0]
        assert (chunk.message_start_time, chunk.message_end_time) == (
            ci.message_start_time, ci.message_end_time)
        assert ci.compressed_size == len(chunk.data)
        raw, _ = get_chunk_data_stream(chunk, validate_crc=True)
        body = raw.read(chunk.uncompressed_size)
        assert ci.uncompressed_size == len(body)
        end = ci.chunk_start_offset + ci.chunk_length
        index_bytes = data[end:end + ci.message_index_length]
        idx_recs = _records(index_bytes)
        assert all(isinstance(x, MessageIndex) for x in idx_recs)
        for cid, off in ci.message_index_offsets.items():
            (mi,) = [x for x in idx_recs if isinstance(x, MessageIndex) and x.channel_id == cid]
            assert off - end == index_bytes.find(struct.pack("<BQH", Opcode.MESSAGE_INDEX,
                                                             6 + 16 * len(mi.records), cid))
            for log_time, offset in mi.records:
                op, _length, ch, _seq, lt = struct.unpack_from("<BQHIQ", body, offset)
                assert (op, ch, lt) == (Opcode.MESSAGE, cid, log_time)


def test_footer_crc_and_summary_offsets() -> None:
    data = _ours()
    op, length, summary_start, offsets_start, crc = struct.unpack_from("<BQQQI", data,
                                                                       len(data) - 8 - 29)
    assert (op, length) == (Opcode.FOOTER, 20)
    assert crc == zlib.crc32(data[summary_start:len(data) - 8 - 4])
    groups = _records(data[offsets_start:len(data) - 8 - 29])
    for g in groups:
        assert data[g.group_start] == g.group_opcode
    assert {g.group_opcode for g in groups} == {
        Opcode.SCHEMA, Opcode.CHANNEL, Opcode.STATISTICS, Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX}


def test_a_file_cut_anywhere_reads_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    b = io.BytesIO()
    w = McapLogWriter(b, chunk_size=1 << 20)
    w.start()
    cid = w.register_channel("/a", "json", w.register_schema("a", "jsonschema", b"{}"))
    cuts = []
    for i in range(300):
        w.add_message(cid, i, b'{"i":%d}' % i, i)
        if i % 50 == 49:
            w.flush()
            cuts.append((b.tell(), i + 1))
    data = b.getvalue()
    for end, n in cuts:
        for extra in (0, 1, 5, 9, 30):  # in the next chunk's header or body
            cut = tmp_path / "cut.mcap"
            cut.write_bytes(data[:end + extra])
            run = read_run(cut)
            assert run.truncated and [m["i"] for m in run.messages("/a")] == list(range(n))


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="compression 'gzip'"):
        McapLogWriter(io.BytesIO(), compression="gzip")
    w = McapLogWriter(io.BytesIO())
    w.start()
    with pytest.raises(KeyError):
        w.add_message(9, 0, b"{}", 0)
    cid = w.register_channel("/a", "json", 0)
    w.add_message(cid, 0, b"{}", 2**32 + 5)  # the sequence wraps (u32)
    with pytest.raises(struct.error):
        w.add_message(cid, -1, b"{}", 0)
    w.finish()
    w.finish()  # a second finish does nothing


def _chunks(w: McapLogWriter, cid: int, n: int, start: int) -> None:
    for i in range(start, start + n):
        w.add_message(cid, i, b'{"i":%d}' % i, i)
        w.flush()  # one chunk per message: the run log's 50 ms flushes, many times over


def test_the_chunk_index_does_not_grow_in_memory_with_the_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tracemalloc

    import hil.runlog.mcap_writer as mw

    monkeypatch.setattr(mw, "SPILL_IN_MEMORY", 4096)
    path = tmp_path / "long.mcap"
    with path.open("wb") as f:
        tracemalloc.start()
        try:
            w = McapLogWriter(f, spill_dir=str(tmp_path))
            w.start()
            cid = w.register_channel("/a", "json", w.register_schema("a", "jsonschema", b"{}"))
            _chunks(w, cid, 300, 0)
            after_n = tracemalloc.get_traced_memory()[0]
            _chunks(w, cid, 2700, 300)
            after_10n = tracemalloc.get_traced_memory()[0]
        finally:
            tracemalloc.stop()
        w.finish()
    # ~1 kB a chunk before (its ChunkIndex kept for the summary): 2.7 MB here
    assert after_10n - after_n < 64 * 1024, after_10n - after_n
    assert list(tmp_path.iterdir()) == [path]  # the spill file went with the writer
    r = SeekingReader(io.BytesIO(path.read_bytes()), validate_crcs=True)
    summary = r.get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 3000
    assert [m.log_time for _, _, m in r.iter_messages(log_time_order=True)] == list(range(3000))
    data = path.read_bytes()  # the summary CRC, computed block by block, is the whole's
    _, _, summary_start, _, crc = struct.unpack_from("<BQQQI", data, len(data) - 8 - 29)
    assert crc == zlib.crc32(data[summary_start:len(data) - 8 - 4])

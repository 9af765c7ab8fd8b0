"""The rig's truth log (virtual_rig.truth_log): a readable, indexed MCAP file whose
writer holds as much memory after many chunks as after a few."""

from __future__ import annotations

import io
import math
import tracemalloc
from pathlib import Path

import pytest
from mcap.reader import SeekingReader

import virtual_rig.truth_log as tl
from virtual_rig.state import RigState
from virtual_rig.truth_log import DISTURBANCE_TOPIC, STATE_TOPIC, TruthLog


def _state(k: int) -> RigState:
    t = k * 1e-3
    return RigState(t=t, theta=0.1 * math.sin(t), omega=0.1 * math.cos(t), x=0.01 * k,
                    v=0.01, current=0.5, force=6.0, n1=0.01, n2=-0.02, contact=False)


def test_the_truth_log_reads_back_with_every_chunk_indexed(tmp_path: Path) -> None:
    path = tmp_path / "truth.mcap"
    with TruthLog(path, chunk_size=2048, metadata={"profile": "rig"}) as log:
        for k in range(2000):
            log.write(k, _state(k))
    assert log.records == 2000
    r = SeekingReader(io.BytesIO(path.read_bytes()), validate_crcs=True)
    summary = r.get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 100
    assert summary.statistics is not None
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)
    msgs = list(r.iter_messages(topics=[STATE_TOPIC], log_time_order=True))
    assert [m.sequence for _, _, m in msgs] == list(range(2000))
    assert len(list(r.iter_messages(topics=[DISTURBANCE_TOPIC]))) == 2000
    assert list(tmp_path.iterdir()) == [path]  # no spill file left behind


def test_the_writer_holds_as_much_after_10_n_chunks_as_after_n(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tl, "SPILL_IN_MEMORY", 4096, raising=False)
    tracemalloc.start()
    try:
        log = TruthLog(tmp_path / "long.mcap", chunk_size=512)  # a chunk every ~2 periods
        for k in range(600):
            log.write(k, _state(k))
        after_n = tracemalloc.get_traced_memory()[0]
        for k in range(600, 6000):
            log.write(k, _state(k))
        after_10n = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    log.close()
    # before: ~0.6 kB a chunk for the summary's chunk index, ~1.6 MB here
    assert after_10n - after_n < 64 * 1024, after_10n - after_n
    summary = SeekingReader(io.BytesIO((tmp_path / "long.mcap").read_bytes()),
                            validate_crcs=True).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 2000

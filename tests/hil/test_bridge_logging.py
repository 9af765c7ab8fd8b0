"""The bridge ships its own log records (``RunLog(shipper="caller")``): no logging thread
runs while the loop does, the records reach the writer process during the run, and the
file holds every cycle."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import pytest

from hil import app
from hil.config import load_config
from hil.runlog import read_run


@pytest.mark.slow
def test_the_loop_ships_its_log_and_no_logging_thread_runs(tmp_path: Path) -> None:
    cfg = load_config("sim", {
        "run": {"clock": "lockstep", "duration": 0.0},
        "bus": {"channel": f"ship-{uuid.uuid4().hex}", "ignore_config": True},
        "log": {"enabled": True, "dir": str(tmp_path)},
    })
    s = app.build(cfg)
    log = s.log
    assert log is not None and log.caller_ships
    path = log.path
    threads: list[bool] = []
    written: list[int] = []

    def status(_: dict[str, Any]) -> None:
        threads.append(any(t.name.startswith("runlog-shipper") and t.is_alive()
                           for t in threading.enumerate()))
        written.append(log.shipped)

    stats = app.run(s, duration=5.0, on_status=status)
    assert threads and not any(threads)
    # handed to the writer while the loop ran (every 64 cycles), not only at close
    assert written[-1] > 0 and written == sorted(written)
    run = read_run(path)
    assert not run.truncated
    assert len(run.messages("/timing")) == stats.cycles == 5000
    assert len(run.messages("/measurement")) == stats.cycles


def _session(tmp_path: Path) -> app.Session:
    cfg = load_config("sim", {
        "run": {"clock": "lockstep", "duration": 0.0},
        "bus": {"channel": f"txlog-{uuid.uuid4().hex}", "ignore_config": True},
        "log": {"enabled": True, "dir": str(tmp_path)},
    })
    return app.build(cfg)


def test_sent_and_received_frames_have_timestamps_on_one_base(tmp_path: Path) -> None:
    s = _session(tmp_path)
    assert s.log is not None
    path = s.log.path
    t_before = time.time()
    app.run(s, duration=1.0)
    t_after = time.time()
    run = read_run(path)
    for topic in ("/can/rx", "/can/tx"):
        stamps = [m["timestamp"] for m in run.messages(topic)]
        assert stamps and t_before <= stamps[0] and stamps[-1] <= t_after, topic
        assert stamps == sorted(stamps), topic
    # a cycle's SYNC goes out before its ENCODER answer comes in
    tx = {t: m["timestamp"] for t, m in run.channels["/can/tx"] if m["arbitration_id"] == 0x80}
    rx = {t: m["timestamp"] for t, m in run.channels["/can/rx"] if m["arbitration_id"] == 0x181}
    assert all(tx[t] <= rx[t] for t in set(tx) & set(rx))


def test_a_frame_the_bus_refuses_is_counted_not_logged_as_sent(tmp_path: Path) -> None:
    s = _session(tmp_path)
    assert s.log is not None
    path = s.log.path
    bus = s.bridge.bus
    real_send = bus.send
    refused: list[int] = []
    broken = threading.Event()

    def send(msg: can.Message, timeout: float | None = None) -> None:
        if broken.is_set():
            refused.append(msg.arbitration_id)
            raise can.CanOperationError("Transmit buffer full")
        real_send(msg, timeout)

    bus.send = send  # type: ignore[method-assign]

    broken_after: list[float] = []

    def status(st: dict[str, Any]) -> None:  # called after every 100th cycle
        if st["t"] >= 0.45 and not broken.is_set():
            broken.set()
            broken_after.append(st["t"])

    stats = app.run(s, duration=1.0, on_status=status)  # a status every 100 cycles
    run = read_run(path)
    assert refused
    # nothing after the bus broke is on /can/tx...
    t0 = run.channels["/timing"][0][0]
    tx_cycles = {round((t - t0) / 1e6) for t, _ in run.channels["/can/tx"]}
    last = round(broken_after[0] * 1000)
    assert tx_cycles == set(range(last + 1))
    # ...every refusal is counted, the first one said in the log
    assert stats.link["tx_failed"] == len(refused)
    texts = [m["message"] for m in run.messages("/supervisor/log")]
    assert sum("send failed: frame" in x for x in texts) == 1, texts
    assert any("final disabled, zero-current command could not be sent" in x for x in texts)

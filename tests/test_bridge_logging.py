"""The bridge ships its own log records (``RunLog(shipper="caller")``): no logging thread
runs while the loop does, the records reach the writer process during the run, and the
file holds every cycle."""

from __future__ import annotations

import threading
import uuid
from pathlib import Path
from typing import Any

from hil import app
from hil.config import load_config
from hil.runread import read_run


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

"""Issue 15's rough edges: each bad input gets one clear line and exit 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


def _hil(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *argv], capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize(("argv", "needle"), [
    (["paper", "--duration", "0.1", "--out", "{file}"], "is a file: give a folder"),
    (["sim", "--lockstep", "--duration", "0.1", "--log-dir", "{file}"],
     "is a file: give a folder"),
    (["check", "--interface", "", "--channel", "", "--ignore-can-config"],
     "no CAN interface: give --interface"),
])
def test_a_bad_input_is_one_clear_line_and_exit_2(tmp_path: Path, argv: list[str],
                                                 needle: str) -> None:
    file = tmp_path / "a-file"
    file.write_text("not a folder")
    p = _hil(*(a.replace("{file}", str(file)) for a in argv))
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert needle in p.stderr and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert file.read_text() == "not a folder"  # and the file is left alone


def test_replay_of_an_mcap_the_bridge_did_not_write_says_so(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/foo", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    p = _hil("replay", str(path))
    assert p.returncode == 2, p.stderr
    assert "not a pendulum-hil run log" in p.stderr and "/foo" in p.stderr
    assert "older bridge" not in p.stderr


def test_a_run_with_no_rig_on_the_bus_fails_and_says_so() -> None:
    # a virtual channel nobody else is on: every SYNC goes unanswered
    p = _hil("run", "--interface", "virtual", "--channel", "pendulum-hil-lonely-test",
             "--ignore-can-config", "--duration", "0.5", "--no-log", "--auto-arm")
    assert p.returncode == 1, (p.returncode, p.stderr[-2000:])
    assert "no rig answered on virtual 'pendulum-hil-lonely-test'" in p.stderr
    assert "not one encoder sample" in p.stderr

"""Ctrl-C, SIGTERM and SIGHUP end a ``hil sim`` with a controlled stop: zero current, the
drive disabled, the log closed (a subprocess, so real signals reach a real run).

The signals' runs are in lockstep, so that the run is balancing (RUNNING) when the signal
comes: beside two CPU hogs a real-time loop got a quarter of its periods, in bursts of a
few ms, and the paper's plant ran away before any signal (CART_SPEED, the truth at 11
m/s). What a signal does is the same in both clocks (a stop event the loop reads every
cycle); one real-time run checks what a loaded machine can promise of it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import uuid
from importlib import resources
from pathlib import Path

import pytest

from drivers.codec import decode_current_cmd
from drivers.protocol import CURRENT_CMD_ID
from hil.config import profile_path
from hil.runlog import RunData, read_run

pytestmark = [pytest.mark.slow]


def start_sim(tmp_path: Path, *, lockstep: bool = True) -> tuple[subprocess.Popen[str], Path]:
    log = tmp_path / "run.mcap"
    prof = profile_path("sim")
    if not lockstep:
        # The sim profile, with overrun trips out of reach and a virtual drive whose
        # watchdog waits 1 s, not 10 ms: a loaded CI machine must not turn this into an
        # overrun trip or a stalled-host watchdog trip first.
        rig = tmp_path / "paper-patient-watchdog.toml"
        rig.write_text(resources.files("virtual_rig.profiles").joinpath("paper.toml")
                       .read_text().replace("[nodes]\n", "[nodes]\nwatchdog_periods = 1000\n"))
        text = re.sub(r"(?m)^overrun_(streak|window_max) = .*$", "", prof.read_text())
        text = text.replace("[supervisor]\n",
                            "[supervisor]\noverrun_streak = 100000\noverrun_window_max = 1000\n")
        assert '[rig]\nprofile = "paper"\n' in text
        text = text.replace('[rig]\nprofile = "paper"\n', f'[rig]\nprofile = "{rig}"\n')
        prof = tmp_path / "sim-signals.toml"
        prof.write_text(text)
    p = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "sim", "--profile", str(prof), "--duration", "0",
         "--log", str(log), *(["--lockstep"] if lockstep else []),
         "--channel", f"sig-{uuid.uuid4().hex}", "--ignore-can-config"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return p, log


def wait_for(p: subprocess.Popen[str], needle: str, timeout: float = 60.0) -> list[str]:
    assert p.stderr is not None
    lines = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = p.stderr.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return lines
    p.kill()
    raise AssertionError(f"never saw {needle!r}: {''.join(lines)}")


@pytest.mark.parametrize(("sig", "repeat"), [(signal.SIGINT, 1), (signal.SIGTERM, 1),
                                           (signal.SIGHUP, 1), (signal.SIGINT, 8)],
                         ids=["SIGINT", "SIGTERM", "SIGHUP", "SIGINT x8"])
def test_signal_is_a_controlled_stop_and_the_log_is_complete(tmp_path: Path, sig: int,
                                                             repeat: int) -> None:
    # (x8: an impatient operator; the later ones land in the safe stop and the log's
    # close, which must still complete)
    p, log = start_sim(tmp_path)
    wait_for(p, "RUNNING")
    time.sleep(0.3)  # let it balance for a moment
    for _ in range(repeat):  # (5 ms apart: in the stop, the safe stop and the log's close)
        p.send_signal(sig)
        time.sleep(0.005)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert "STOPPED: controlled stop" in err
    assert "Run summary" in out and str(log) in out
    data = read_run(log)
    _assert_stopped_safe_and_complete(data)
    states = [m["state"] for _, m in data.channels["/supervisor/state"]]
    assert states[-1] == "STOPPED" and "RUNNING" in states


def _assert_stopped_safe_and_complete(data: RunData) -> None:
    """The drive ran and was left disabled at zero current; every cycle is in the file."""
    assert not data.truncated
    cmds = [decode_current_cmd(bytes.fromhex(m["data"])) for _, m in data.channels["/can/tx"]
            if m["arbitration_id"] == CURRENT_CMD_ID]
    assert any(c is not None and c.enable and c.current_mA != 0 for c in cmds)  # it ran
    last = cmds[-1]
    assert last is not None and not last.enable and last.current_mA == 0
    # complete: every cycle the loop ran is in the file (not a count of cycles, which a
    # loaded machine that skips periods cannot promise)
    assert "stats" in data.metadata
    assert int(data.metadata["stats"]["cycles"]) == len(data.channels["/timing"]) > 0


@pytest.mark.realtime
def test_a_signal_ends_a_real_time_run_safely_whatever_state_it_is_in(tmp_path: Path) -> None:
    # In real time, on a loaded machine, the run may have tripped before the signal
    # came (the plant runs away while the loop waits for a CPU). Either way SIGINT ends
    # it at once, safe, with its log complete: a controlled stop from RUNNING (exit 0),
    # or the end of a latched e-stop (exit 1, its trip named).
    p, log = start_sim(tmp_path, lockstep=False)
    wait_for(p, "RUNNING")
    time.sleep(0.3)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert "Run summary" in out and str(log) in out, err
    assert "Traceback" not in err
    data = read_run(log)
    _assert_stopped_safe_and_complete(data)
    states = [m["state"] for _, m in data.channels["/supervisor/state"]]
    assert "RUNNING" in states
    if "ESTOP" in states:  # a trip of its own, not the signal's (an interrupt would be)
        assert p.returncode == 1 and states[-1] == "ESTOP" and "ESTOP: trip" in err, err
        assert "loop ended by" not in err and "interrupted" not in err, err
    else:
        assert p.returncode == 0 and states[-1] == "STOPPED", err
        assert "STOPPED: controlled stop" in err


#: ``hil`` as the program runs it (``hil.cli.entry``), with signals sent to itself right
#: after the run of ``hil sim`` has ended (its safe stop done, its log closed, its summary
#: printed): an impatient operator's last presses.
LATE_SIGNALS = """
import os, signal, sys
from hil import cli, commands

execute = commands._execute

def execute_then_signals(*args, **kwargs):
    result = execute(*args, **kwargs)
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        os.kill(os.getpid(), s)
    print("signals sent", flush=True)
    return result

commands._execute = execute_then_signals
sys.argv = ["hil", *sys.argv[1:]]
cli.entry()
"""


def test_signals_after_the_run_leave_its_exit_status_alone(tmp_path: Path) -> None:
    script = tmp_path / "late.py"
    script.write_text(LATE_SIGNALS)
    p = subprocess.run(
        [sys.executable, str(script), "sim", "--lockstep", "--duration", "0.5", "--no-log",
         "--channel", f"late-{uuid.uuid4().hex}", "--ignore-can-config"],
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 0, p.stderr  # not 130 ("interrupted") nor killed by SIGINT
    assert "signals sent" in p.stdout and "Run summary" in p.stdout
    assert "interrupted" not in p.stderr and "Traceback" not in p.stderr


def test_main_as_a_function_gives_the_callers_handlers_back() -> None:
    from hil.cli import main

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    assert main(["sim", "--lockstep", "--duration", "0.2", "--no-log", "--channel",
                 f"late-{uuid.uuid4().hex}", "--ignore-can-config"]) == 0
    assert {s: signal.getsignal(s) for s in before} == before

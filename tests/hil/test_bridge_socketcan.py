"""Two processes over a real SocketCAN ``vcan0``: ``hil rig`` and ``hil run``.

These need a kernel with SocketCAN and a ``vcan0`` interface. This machine has neither;
``.ci/run`` runs them inside the vcan VM::

    ../shared/tools/vcan-vm/run-in-vcan-vm -- .venv/bin/python -m pytest -q -m socketcan tests/

Elsewhere they skip, saying so. The runs are real time (a rig process cannot be stepped
from another process); the VM is slow at system calls and has one CPU for both
processes, so these tests use a copy of the ``rig-sim`` profile whose overrun trips are
out of reach, and assert no wall-clock timing except where the watchdog's own timeout
is the subject (with the slack stated there).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

import can
from socketcan_env import CHANNEL, MARKS

from drivers.codec import decode_drive_status, decode_estop
from drivers.protocol import (
    CURRENT_CMD_ID,
    DRIVE_STATUS_ID,
    ESTOP_DRIVE_ID,
    DriveFault,
    DriveState,
    EstopReason,
)
from hil.config import load_config, profile_path
from hil.runlog import read_run

WAIT = 60.0  # s: upper bound for a child to start inside the VM (imports are slow there)
PERIOD = 0.01  # s: the loop period inside the VM (see relaxed_profile)


pytestmark = MARKS

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def relaxed_profile(tmp_path: Path) -> Path:
    """rig-sim for the VM: under user-mode Linux every system call (the clock read
    included: there is no vDSO) costs tens of µs and both processes share one CPU, so the
    loop runs at 100 Hz (10 ms, with 8 ms to wait for each answer; the controller
    balances the rig at that rate too), overrun and staleness trips are out of reach, and
    the model monitors allow a sample to be half a period off its instant.
    On a real Linux host with vcan the shipped profile runs at 1 kHz."""
    text = re.sub(r"(?m)^(overrun_(streak|window_max)|period) = .*$", "",
                  profile_path("rig-sim").read_text())
    text = re.sub(r"(?m)^(stale_periods|model_(holdoff|still_timeout|bandwidth)) = .*$", "",
                  text)
    # (and a sample may be far off its instant: model_jitter half a period, which the
    # model observer bounds with poles at 50 rad/s, not 200)
    text = text.replace("[supervisor]\n", "[supervisor]\noverrun_streak = 100000\n"
                        "overrun_window_max = 1000\nstale_periods = 10\n"
                        f"model_jitter = {0.5 * PERIOD}\nmodel_bandwidth = 50.0\n"
                        # UML at 100 Hz: the model consistency check is not judged here
                        "model_holdoff = 5.0\nmodel_still_timeout = 0.0\n"
                        "model_still_timeout_x = 0.0\n")
    text = text.replace("[run]\n", f"[run]\nperiod = {PERIOD}\nread_timeout = {0.8 * PERIOD}\n")
    p = tmp_path / "rig-sim-vm.toml"
    p.write_text(text)
    return p


def rig_profile(tmp_path: Path) -> Path:
    """The rig profile, answering SYNC at once: a 0.2 ms reply latency is a timer the
    rig process would have to hit, and timers are coarse under user-mode Linux."""
    text = re.sub(r"(?m)^reply_latency = .*$", "reply_latency = 0.0",
                  resources.files("virtual_rig.profiles").joinpath("rig.toml").read_text())
    p = tmp_path / "rig-vm.toml"
    p.write_text(text)
    return p


def start_rig(tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    child = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "rig", "--interface", "socketcan", "--channel",
         CHANNEL, "--profile", str(rig_profile(tmp_path)), "--hold", "--theta0", "0.0873",
         "--scenario", "1", "--period", str(PERIOD), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    assert child.stdout is not None
    line = child.stdout.readline()
    if not line.startswith("virtual_rig: ready on socketcan vcan0"):
        child.kill()
        raise AssertionError(f"rig did not start: {line!r} {child.stderr.read()!r}")  # type: ignore[union-attr]
    return child


def stop(child: subprocess.Popen[str]) -> str:
    child.send_signal(signal.SIGTERM)
    _, err = child.communicate(timeout=WAIT)
    return err


def host_cmd(profile: Path, log: Path, duration: str) -> list[str]:
    return [sys.executable, "-m", "hil.cli", "run", "--profile", str(profile), "--interface",
            "socketcan", "--channel", CHANNEL, "--auto-arm", "--duration", duration,
            "--log", str(log)]


def test_hil_rig_and_hil_run_balance_over_vcan0(tmp_path: Path) -> None:
    prof = relaxed_profile(tmp_path)
    log = tmp_path / "host.mcap"
    rig = start_rig(tmp_path)
    try:
        p = subprocess.run(host_cmd(prof, log, "6"), capture_output=True, text=True,
                           timeout=300, env=ENV)
    finally:
        stop(rig)
    assert p.returncode == 0, p.stderr
    assert "RUNNING" in p.stderr and "STOPPED: controlled stop" in p.stderr
    data = read_run(log)
    states = [m["state"] for _, m in data.channels["/supervisor/state"]]
    assert states[-2:] == ["RUNNING", "STOPPED"], states
    cfg = load_config(prof)
    t_run = next(t for t, m in data.channels["/supervisor/state"] if m["state"] == "RUNNING")
    meas = [m for t, m in data.channels["/measurement"] if t > t_run and not m["stale"]]
    assert len(meas) > 300  # seconds of balancing, measured over the real bus
    assert max(abs(m["theta"]) for m in meas) < cfg.supervisor.theta_balance
    assert max(abs(m["x"]) for m in meas) < cfg.supervisor.cart_soft_limit


def test_a_killed_host_is_caught_by_the_drive_watchdog(tmp_path: Path) -> None:
    """SIGKILL the host while it balances: the virtual drive's watchdog zeroes the force
    within its timeout (10 periods), and the host's MCAP file is readable."""
    prof = relaxed_profile(tmp_path)
    log = tmp_path / "host.mcap"
    listener = can.Bus(interface="socketcan", channel=CHANNEL, ignore_config=True)
    rig = start_rig(tmp_path)
    frames: list[can.Message] = []
    try:
        host = subprocess.Popen(host_cmd(prof, log, "0"), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=ENV)
        assert host.stderr is not None
        seen = []
        end = time.monotonic() + WAIT
        while time.monotonic() < end:
            line = host.stderr.readline()
            seen.append(line)
            if "drive enabled" in line or not line:
                break
        assert any("drive enabled" in s for s in seen), "".join(seen)
        # kill it while it drives the rig (the VM is too slow to promise a long balance)
        t_kill = time.monotonic() + 0.3
        while time.monotonic() < t_kill:  # balance for a second, recording the bus
            m = listener.recv(0.05)
            if m is not None:
                frames.append(m)
        host.send_signal(signal.SIGKILL)
        host.wait(timeout=WAIT)
        seen.append(host.stderr.read())  # what it said up to the kill (a trip, if any)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            m = listener.recv(0.05)
            if m is not None:
                frames.append(m)
    finally:
        stop(rig)
        listener.shutdown()
    cmds = [m for m in frames if m.arbitration_id == CURRENT_CMD_ID]
    assert cmds, "the host never commanded"
    last_cmd = cmds[-1].timestamp
    trips = [m for m in frames if m.arbitration_id == ESTOP_DRIVE_ID and m.timestamp > last_cmd]
    later = [decode_drive_status(m.data) for m in frames if m.timestamp > last_cmd]
    assert trips, (f"the drive never tripped after the host died; it reported {later[:5]};"
                   f" the host said: {''.join(seen)[-2000:]}")
    est = decode_estop(trips[0].data)
    assert est is not None and est.reason == int(EstopReason.WATCHDOG)
    timeout = 10 * PERIOD  # the rig profile's watchdog: 10 periods
    dt = trips[0].timestamp - last_cmd
    # The drive decides on its own clock; the bus timestamps add the VM's scheduling
    # delay of the rig process (one CPU, shared): 50 ms of slack bound that here.
    assert timeout - PERIOD <= dt <= timeout + 0.05, dt
    # from then on the drive is in FAULT with the WATCHDOG bit, and its measured current
    # is zero once the current loop (tau = 0.16 ms) has decayed: after 2 ms
    after = [decode_drive_status(m.data) for m in frames
             if m.arbitration_id == DRIVE_STATUS_ID and m.timestamp > trips[0].timestamp]
    assert after and all(st is not None and st.state == int(DriveState.FAULT)
                         and st.faults & int(DriveFault.WATCHDOG) for st in after)
    settled = [decode_drive_status(m.data) for m in frames if m.arbitration_id ==
               DRIVE_STATUS_ID and m.timestamp > trips[0].timestamp + 2e-3]
    assert settled and all(st is not None and st.current_mA == 0 for st in settled)
    # the host's log survived the SIGKILL and reads
    data = read_run(log)
    assert data.channels["/measurement"], "the log lost everything"

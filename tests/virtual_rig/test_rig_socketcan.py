"""The rig as its own process on a real SocketCAN bus (``vcan0``), a host in this process.

These need a kernel with SocketCAN and a ``vcan0`` interface. This machine has neither;
run them inside the vcan VM::

    /work/shared/tools/vcan-vm/run-in-vcan-vm -- \\
        .venv/bin/python -m pytest -q -m socketcan tests/virtual_rig/test_rig_socketcan.py

Elsewhere they skip, saying so. Marker: ``socketcan``. Everything runs in lockstep
(the host's SYNC is the clock), except one real-time smoke test that checks only that
every SYNC is answered; no wall-clock timing is asserted anywhere.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, cast

import can
import pytest
from socketcan_env import CHANNEL, MARKS, REASON

from drivers.e2e import data_id_seed, e2e_crc
from drivers.protocol import (
    DRIVE_STATUS_ID,
    ENCODER_DATA_ID,
    ENCODER_ID,
    DriveFault,
    DriveState,
    dbc_path,
    load_dbc,
)
from virtual_rig.nodes import profile_calibration
from virtual_rig.probe import HostProbe
from virtual_rig.profiles import load_profile

WAIT = 30.0  # s: upper bound for a child to start inside the VM (imports are slow there)


pytestmark = MARKS


def _bus() -> can.BusABC:
    return can.Bus(interface="socketcan", channel=CHANNEL, ignore_config=True)


class RigProcess:
    """``python -m virtual_rig`` on vcan0, started and stopped by a test."""

    def __init__(self, *args: str) -> None:
        self.child = subprocess.Popen(
            [sys.executable, "-m", "virtual_rig", "--interface", "socketcan",
             "--channel", CHANNEL, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        assert self.child.stdout is not None
        line = self.child.stdout.readline()  # the rig prints this once its socket is bound
        if not line.startswith("virtual_rig: ready on socketcan vcan0"):
            self.child.kill()
            raise AssertionError(f"rig did not start: {line!r} {self.child.stderr.read()!r}")  # type: ignore[union-attr]

    def stop(self) -> str:
        self.child.send_signal(signal.SIGTERM)
        _, err = self.child.communicate(timeout=WAIT)
        assert self.child.returncode == 0, err
        assert "stopped (signal)" in err
        return err


@pytest.fixture
def host() -> Iterator[HostProbe]:
    bus = _bus()
    try:
        yield HostProbe(bus)
    finally:
        bus.shutdown()


def _cycle(probe: HostProbe, current_mA: int = 0, *, enable: bool = False,
           command: bool = True, switch_on: bool | None = None) -> None:  # fmt: skip
    probe.sync()
    assert probe.wait_encoder(WAIT) is not None, f"no answer to SYNC {probe.cycle}"
    if command:
        probe.command(current_mA, enable=enable, switch_on=switch_on)


def _drain(probe: HostProbe, seconds: float = 0.2) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = probe.bus.recv(0.02)
        if msg is not None:
            probe.on_frame(msg)


def test_lockstep_rig_process_answers_every_sync_with_calibrated_counts(
    host: HostProbe, tmp_path: Path
) -> None:
    from mcap.reader import make_reader

    log = tmp_path / "truth.mcap"
    rig = RigProcess("--profile", "rig", "--clock", "lockstep", "--theta0", "0.6",
                     "--truth-log", str(log))  # fmt: skip
    samples = []
    try:
        for k in range(300):
            enable = k >= 3  # shutdown, switch on at cycle 2, enable operation from 3
            _cycle(host, round(400 * math.sin(0.03 * k)) if enable else 0, enable=enable,
                   switch_on=k >= 2)
            enc = host.encoder_for(host.cycle)
            assert enc is not None
            samples.append((enc.angle_counts, enc.cart_counts))
        _drain(host)
    finally:
        rig.stop()
    assert host.answered == 300 and host.sync_mismatch == 0
    assert host.health.rejected == 0 and host.health.stream("ENCODER").lost_frames == 0
    assert host.status is not None and host.status.state == DriveState.OPERATION_ENABLED
    # The rig's own truth log, from the other process, against what the host measured.
    import json

    with log.open("rb") as f:
        states = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages()
                  if ch.topic == "/truth/state"]  # fmt: skip
    assert len(states) == 300
    cal = profile_calibration(load_profile("rig"))
    for (angle, cart), truth in zip(samples, states, strict=True):
        theta, x = cal.measurement(angle, cart)
        assert abs(math.remainder(theta - truth["theta"], 2 * math.pi)) <= cal.angle.rad_per_count
        assert abs(x - truth["x"]) <= 1.0 / cal.cart.counts_per_metre


def test_the_watchdog_trips_over_vcan0(host: HostProbe) -> None:
    rig = RigProcess("--profile", "rig", "--clock", "lockstep")
    try:
        _cycle(host)
        _cycle(host, switch_on=True)
        for _ in range(10):
            _cycle(host, 100, enable=True)
        last_valid = host.cycle
        tripped = None
        for _ in range(30):
            _cycle(host, command=False)
            _drain(host, 0.01)
            if host.status is not None and host.status.faults & DriveFault.WATCHDOG:
                tripped = host.cycle
                break
    finally:
        rig.stop()
    assert tripped is not None and abs(tripped - last_valid - 10) <= 1
    assert host.drive_estops == 1


def test_scheduled_faults_are_counted_by_the_host_over_vcan0(
    host: HostProbe, tmp_path: Path
) -> None:
    faults = tmp_path / "faults.toml"
    faults.write_text(
        '[[fault]]\nfault = "corrupt_crc"\nmessage = "ENCODER"\nstart_cycle = 20\n'
        'duration = 10\n\n[[fault]]\nfault = "babble"\nid = 5\nstart_cycle = 40\n'
        "duration = 5\nburst = 2\n",
        encoding="utf-8",
    )
    rig = RigProcess("--profile", "rig", "--clock", "lockstep", "--faults", str(faults))
    try:
        for _ in range(20):
            _cycle(host)
        # The ten corrupted answers never count, nor does the first good one after them:
        # its alive counter jumped, and the host resynchronises on it.
        for _ in range(11):
            host.sync()
            assert host.wait_encoder(0.3) is None
        for _ in range(29):
            _cycle(host)
        _drain(host)
    finally:
        rig.stop()
    assert host.health.stream("ENCODER").bad_crc == 10
    assert host.health.unknown_id == 10


def test_candump_captures_the_rig_and_cantools_decodes_it(
    host: HostProbe, tmp_path: Path
) -> None:
    candump = shutil.which("candump")
    if candump is None:
        pytest.skip("can-utils' candump is not installed (apt-get install -y can-utils)")
    dump = tmp_path / "candump.txt"
    stdbuf = shutil.which("stdbuf")
    argv = ([stdbuf, "-oL"] if stdbuf else []) + [candump, CHANNEL]
    with dump.open("w") as out:
        recorder = subprocess.Popen(argv, stdout=out, stderr=subprocess.PIPE, text=True)
    try:
        # Wait until candump demonstrably listens: it has printed a marker frame.
        marker = can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False)
        deadline = time.monotonic() + WAIT
        while "7FF" not in dump.read_text() and time.monotonic() < deadline:
            host.bus.send(marker)
            time.sleep(0.05)
        assert "7FF" in dump.read_text(), "candump never printed the marker frame"
        rig = RigProcess("--profile", "rig", "--clock", "lockstep", "--theta0", "0.2")
        try:
            _cycle(host)
            _cycle(host, switch_on=True)
            for _ in range(38):
                _cycle(host, 300, enable=True)
            _drain(host)
        finally:
            rig.stop()
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.communicate(timeout=WAIT)
    lines = [ln for ln in dump.read_text().splitlines() if ln.strip() and " 7FF " not in ln]
    db = load_dbc()
    encoders: list[tuple[bytes, Mapping[str, Any]]] = []
    statuses: list[Mapping[str, Any]] = []
    pattern = re.compile(r"^\s*(\S+)\s+([0-9A-F]{3})\s+\[(\d)\]\s*((?:[0-9A-F]{2}\s*)*)$")
    for line in lines:
        match = pattern.match(line)
        assert match, line
        frame_id = int(match.group(2), 16)
        data = bytes.fromhex(match.group(4).replace(" ", ""))
        assert len(data) == int(match.group(3))
        if frame_id == ENCODER_ID:
            encoders.append((data, cast(Mapping[str, Any], db.decode_message(frame_id, data))))
        elif frame_id == DRIVE_STATUS_ID:
            statuses.append(cast(Mapping[str, Any], db.decode_message(frame_id, data)))
    assert [sig["SYNC_CYCLE"] for _, sig in encoders] == list(range(40))
    assert [sig["ALIVE_COUNTER"] for _, sig in encoders] == [k % 16 for k in range(40)]
    seed = data_id_seed(ENCODER_DATA_ID)
    assert all(sig["CRC"] == e2e_crc(seed, data) for data, sig in encoders)
    assert str(statuses[0]["STATE"]) == "SWITCH_ON_DISABLED"
    assert str(statuses[-1]["STATE"]) == "OPERATION_ENABLED"
    # And the cantools command line reads candump's output as it is.
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc_path())],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    assert result.stdout.count("ENCODER(") == 40
    assert "STATE: OPERATION_ENABLED" in result.stdout
    assert "CURRENT: 300 mA" in result.stdout  # the host's commands, captured too


def test_a_real_time_rig_process_answers_every_sync(host: HostProbe) -> None:
    rig = RigProcess("--profile", "rig", "--clock", "realtime")
    try:
        for _ in range(100):
            _cycle(host)
            time.sleep(0.001)
    finally:
        rig.stop()
    assert host.answered == 100 and host.sync_mismatch == 0
    assert host.health.stream("ENCODER").rejected == 0


def test_environment_marker() -> None:
    # Inside the VM the tool says so; a run there that skipped would be a setup error.
    if os.environ.get("VCAN_VM") == "1":
        assert REASON is None

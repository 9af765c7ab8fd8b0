"""``python -m virtual_rig`` and ``run()``: arguments, errors, the truth MCAP log, and a
clean stop on SIGINT/SIGTERM (bus shut down, log closed and readable)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from virtual_rig.probe import HostProbe
from virtual_rig.runner import RigRunConfig, RunSummary, main, run
from virtual_rig.truth_log import DISTURBANCE_TOPIC, STATE_TOPIC

WAIT = 20.0  # s: upper bound for a child process to start (imports are slow under load)


def _read_truth(path: Path) -> tuple[dict[str, list[dict[str, object]]], dict[str, str]]:
    with path.open("rb") as f:
        reader = make_reader(f)
        by_topic: dict[str, list[dict[str, object]]] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            json.loads(schema.data)  # the schema is valid JSON
            by_topic.setdefault(channel.topic, []).append(json.loads(message.data))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        summary = reader.get_summary()
    assert summary is not None, "no summary: the file was not closed properly"
    return by_topic, meta["virtual_rig"]


@contextlib.contextmanager
def rig_in_thread(config: RigRunConfig,
                  channel: str) -> Iterator[tuple[can.BusABC, list[RunSummary]]]:
    """``run(config)`` on a thread, with a host bus on ``channel``; stopped and joined (and
    the bus shut) on the way out, the run's summary then in the list."""
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    stop = threading.Event()
    result: list[RunSummary] = []
    out = open(os.devnull, "w")  # noqa: SIM115 - closed below
    worker = threading.Thread(target=lambda: result.append(run(config, stop=stop, out=out)))
    worker.start()
    try:
        yield host, result
    finally:
        stop.set()
        worker.join(WAIT)
        host.shutdown()
        out.close()
    assert not worker.is_alive()


def test_run_serves_a_host_in_lockstep_and_logs_the_truth(tmp_path: Path) -> None:
    channel = "test_rig_process-run"
    log = tmp_path / "truth.mcap"
    config = RigRunConfig(
        interface="virtual",
        channel=channel,
        profile="rig",
        clock="lockstep",
        truth_log=str(log),
        theta0=0.2,
    )
    with rig_in_thread(config, channel) as (host, result):
        probe = HostProbe(host)
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline:  # wait for the rig to listen (first answer)
            probe.sync()
            if probe.wait_encoder(0.2) is not None:
                break
        for _ in range(100):
            probe.sync()
            assert probe.wait_encoder(WAIT) is not None
            probe.command()
    summary = result[0]
    assert summary.reason == "stop"
    # SYNCs sent before the rig's bus existed went nowhere; every later one was answered.
    assert summary.cycles == probe.answered == 101
    assert summary.truth_records == summary.cycles
    assert summary.health["encoder"]["good"] == summary.cycles
    topics, meta = _read_truth(log)
    states, disturbances = topics[STATE_TOPIC], topics[DISTURBANCE_TOPIC]
    assert len(states) == len(disturbances) == summary.cycles
    assert [s["cycle"] for s in states] == list(range(summary.cycles))
    assert states[0]["theta"] == 0.2 and states[50]["t"] == pytest.approx(50 * 1e-3)
    assert set(states[0]) == {"cycle", "t", "theta", "omega", "x", "v", "current", "force",
                              "contact"}  # fmt: skip
    assert set(disturbances[0]) == {"cycle", "t", "n1", "n2"}
    assert meta["profile"] == "rig" and meta["clock"] == "lockstep"


def test_bad_arguments_profiles_and_schedules_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--interface", "virtual", "--channel", "x", "--clock", "sundial"])
    assert info.value.code == 2
    assert main(["--interface", "virtual", "--channel", "x", "--profile", "rigg"]) == 2
    assert "unknown rig profile 'rigg'" in capsys.readouterr().err
    faults = tmp_path / "f.toml"
    faults.write_text('[[fault]]\nfault = "drop"\nmessage = "ENCODR"\n', encoding="utf-8")
    args = ["--interface", "virtual", "--channel", "x", "--faults", str(faults)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert str(faults) in err and "fault #1" in err and "'message' = 'ENCODR'" in err


def _socketcan_missing() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError):
        return True
    return False


@pytest.mark.skipif(not _socketcan_missing(), reason="this kernel has SocketCAN")
def test_an_unavailable_bus_exits_2_and_says_what_to_do(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # 2 since 4746bd2: a bus that will not open is a user's error, as in hil
    assert main(["--interface", "socketcan", "--channel", "vcan0", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "cannot open socketcan bus 'vcan0'" in err and "run-in-vcan-vm" in err


def _start_child(*args: str) -> subprocess.Popen[str]:
    child = subprocess.Popen(
        [sys.executable, "-m", "virtual_rig", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert child.stdout is not None
    line = child.stdout.readline()  # blocks until the rig listens (or dies)
    assert line.startswith("virtual_rig: ready on"), (line, child.stderr and child.stderr.read())
    return child


@pytest.mark.realtime
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_process_cleanly(tmp_path: Path, signum: int) -> None:
    log = tmp_path / "truth.mcap"
    child = _start_child(
        "--interface", "virtual", "--channel", "alone", "--clock", "realtime",
        "--truth-log", str(log),
    )  # fmt: skip
    child.send_signal(signum)
    _, err = child.communicate(timeout=WAIT)
    assert child.returncode == 0, err
    assert "stopped (signal)" in err
    topics, meta = _read_truth(log)  # closed: summary present
    assert meta["clock"] == "realtime"
    assert topics == {}  # nobody sent SYNC


@pytest.mark.realtime
def test_duration_ends_a_real_time_run(tmp_path: Path) -> None:
    child = _start_child("--interface", "virtual", "--channel", "alone2", "--duration", "0.2")
    _, err = child.communicate(timeout=WAIT)
    assert child.returncode == 0 and "stopped (duration)" in err


def test_run_serves_a_canopen_host_with_protocol_cia402() -> None:
    """``python -m virtual_rig --protocol cia402``: the CANopen nodes on the bus."""
    channel = "test_rig_process-cia402"
    config = RigRunConfig(interface="virtual", channel=channel, clock="lockstep",
                          protocol="cia402")
    tpdos: list[int] = []
    with rig_in_thread(config, channel) as (host, result):
        deadline = time.monotonic() + WAIT
        booted: set[int] = set()
        while booted != {0x701, 0x702} and time.monotonic() < deadline:
            msg = host.recv(0.2)
            if msg is not None and bytes(msg.data) == b"\x00":
                booted.add(msg.arbitration_id)
        host.send(can.Message(arbitration_id=0x000, data=b"\x01\x00", is_extended_id=False))
        for k in range(20):
            host.send(can.Message(arbitration_id=0x080, data=bytes((k + 1,)),
                                  is_extended_id=False))
            while (msg := host.recv(0.5)) is not None:
                tpdos.append(msg.arbitration_id)
                if msg.arbitration_id == 0x281:  # the drive's TPDO2 is the last of a cycle
                    break
    assert booted == {0x701, 0x702}
    assert tpdos.count(0x181) == tpdos.count(0x281) == tpdos.count(0x182) == 20
    assert result[0].drive_state == "SWITCH_ON_DISABLED" and result[0].cycles == 20
    assert result[0].health["drive"]["sync"] == 20


def test_the_protocol_flag_names_the_known_protocols(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--interface", "virtual", "--channel", "x", "--protocol", "canopen"])
    assert "choose from 'cia402', 'rig'" in capsys.readouterr().err


def test_hil_rig_takes_the_scenarios_hil_sim_takes() -> None:
    from virtual_rig.runner import build_parser

    for k in (0, 1, 2):
        args = build_parser().parse_args(["--interface", "virtual", "--channel", "x",
                                          "--scenario", str(k)])
        assert args.scenario == k

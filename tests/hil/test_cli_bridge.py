"""``hil run``, ``hil check`` and ``hil sim`` from the command line, in this process, with
a virtual rig on a background thread as the "external" rig on the same virtual bus."""

from __future__ import annotations

import io
import itertools
import math
import re
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.codec import decode_current_cmd
from drivers.protocol import CURRENT_CMD_ID, DriveState
from hil import commands
from hil.cli import main
from hil.config import profile_path
from hil.runlog import read_run
from virtual_rig.disturbance import PaperScenario
from virtual_rig.profiles import load_profile
from virtual_rig.rig import VirtualRig

_channels = itertools.count()

#: The loop period of these tests, s. A rig on a thread of the test's own process must
#: get the GIL and a CPU to answer each SYNC; on a loaded 2-core machine that takes
#: milliseconds now and then, so a 1 kHz host would never see its pre-flight condition
#: "the encoder answered every SYNC" hold (the checks are right to refuse). At 200 Hz it
#: has 4 ms to answer, and the controller balances the rig at that rate too. These tests
#: are about the commands and the operator's keys; timing has its own tests.
PERIOD = 0.005


@pytest.fixture
def channel() -> str:
    return f"test-cli-{next(_channels)}"


@pytest.fixture
def rig(channel: str) -> Iterator[VirtualRig]:
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    # a rig thread of this process waits for the GIL: a generous drive watchdog (1 s), so
    # that a stall of the test process is not what these tests see
    base = load_profile("rig")
    profile = replace(base, nodes=replace(base.nodes, watchdog_periods=1000))
    r = VirtualRig(bus, profile, clock="realtime", initial=(math.radians(3.0), 0.0, 0.0, 0.0),
                   scenario=PaperScenario.scenario_1(), own_bus=True, hold=True,
                   period=PERIOD)
    r.start()
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def profile(tmp_path: Path) -> Path:
    """rig-sim with room for a rig on a thread of this process (see PERIOD): 200 Hz with
    a 4 ms answer window, and overrun and staleness trips out of reach (this is about the
    commands, not timing); so is model consistency (MODEL_MISMATCH), which judges each
    sample as taken within model_jitter of its SYNC: a rig thread waiting for the GIL and
    a CPU takes it milliseconds later now and then (beside two CPU hogs: "x reads still
    ... for 5 ms"), where a real rig's encoder samples at the SYNC."""
    text = re.sub(r"(?m)^(overrun_(streak|window_max)|stale_periods|period|read_timeout"
                  r"|model_holdoff) = .*$", "", profile_path("rig-sim").read_text())
    text = text.replace("[supervisor]\n", "[supervisor]\noverrun_streak = 100000\n"
                        "overrun_window_max = 1000\nstale_periods = 50\n"
                        "model_holdoff = 1e9\n")
    text = text.replace("[run]\n", f"[run]\nperiod = {PERIOD}\n"
                        f"read_timeout = {0.8 * PERIOD}\n")
    p = tmp_path / "rig-sim-thread.toml"
    p.write_text(text)
    return p


@pytest.mark.realtime
def test_hil_check_passes_and_never_enables(rig: VirtualRig, channel: str, profile: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    # a bus monitor on the same bus (a candump): every frame the host sent
    monitor = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        # (it stops as soon as the checks pass; the timeout only bounds a loaded machine's
        # wait for them: the rig's thread may miss SYNCs, and the checks start again)
        status = main(["check", "--profile", str(profile), "--interface", "virtual",
                       "--channel", channel, "--ignore-can-config", "--external",
                       "--timeout", "60"])
        frames = []
        while (msg := monitor.recv(0)) is not None:
            frames.append(msg)
    finally:
        monitor.shutdown()
    out = capsys.readouterr().out
    assert status == 0, out
    assert "all checks passed" in out
    assert rig.drive.commands > 0  # it talked to the drive (watchdog fed)...
    assert rig.released_at is None  # ...but never pushed: the pole is still held
    cmds = [decode_current_cmd(m.data) for m in frames if m.arbitration_id == CURRENT_CMD_ID]
    # the monitor saw every command (the rig's thread may not have taken the last ones)...
    assert len(cmds) >= rig.drive.commands > 0
    assert not any(c is None or c.enable or c.current_mA for c in cmds)  # ...none enables
    assert rig.drive.state != DriveState.OPERATION_ENABLED


@pytest.mark.realtime
def test_hil_check_fails_clearly_without_a_rig(channel: str, profile: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["check", "--profile", str(profile), "--interface", "virtual", "--channel",
                   channel, "--ignore-can-config", "--external", "--timeout", "0.5"])
    out = capsys.readouterr().out
    assert status == 1
    assert "FAILED, waiting for the encoder to answer every SYNC" in out


@pytest.mark.slow
@pytest.mark.realtime
def test_hil_run_arms_on_the_operator_key_and_balances(
    rig: VirtualRig, channel: str, profile: Path, tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("a\n"))
    log = tmp_path / "run.mcap"
    status = main(["run", "--profile", str(profile), "--interface", "virtual", "--channel",
                   channel, "--ignore-can-config", "--duration", "6", "--log", str(log)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "press a + Enter to arm" in captured.err
    assert "RUNNING" in captured.err and "STOPPED: controlled stop" in captured.err
    assert rig.released_at is not None
    data = read_run(log)
    states = data.channels["/supervisor/state"]
    assert [m["state"] for _, m in states][-1] == "STOPPED"
    # balanced while it ran, to the stop (the rig's thread goes on after it: from then on
    # the disabled drive lets the pole fall, so its truth after the run says nothing)
    t_run = next(t for t, m in states if m["state"] == "RUNNING")
    t_stop = states[-1][0]
    running = [m["theta"] for t, m in data.channels["/measurement"] if t_run <= t <= t_stop]
    assert (t_stop - t_run) * 1e-9 > 2.0  # the operator armed early enough
    assert max(abs(th) for th in running) < math.radians(10)
    assert "/truth/state" not in data.channels  # an external rig's truth is not ours
    # the operator's key is in the log, so a replay repeats it at the same cycle
    assert any(m["message"] == "operator: arm" for _, m in data.channels["/supervisor/log"])
    from hil.replay import replay

    res = replay(log)
    assert res.commands > 0.25 * 6 / PERIOD  # 6 s of wall time, less what a loaded one skips
    assert res.identical or (res.first_mismatch is not None and res.notes), res


@pytest.mark.realtime
def test_hil_run_without_the_key_never_arms(
    rig: VirtualRig, channel: str, profile: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    # The run goes on until 1 s of its clock after the checks passed (an arming without
    # the key would show by then: capture_hold is 0.3 s), however long a loaded machine
    # takes to pass them; --duration only bounds a hang.
    t_ok: list[float] = []
    run = commands.run

    def run_until_a_second_after_the_checks(session: Any, on_status: Any = None,
                                            on_event: Any = None) -> Any:
        bridge = session.bridge

        def status(s: dict[str, Any]) -> None:
            if on_status is not None:
                on_status(s)
            if bridge.sup.checks_ok and not t_ok:
                t_ok.append(s["t"])
            if t_ok and s["t"] >= t_ok[0] + 1.0:
                bridge.stop_event.set()

        return run(session, on_status=status, on_event=on_event)

    monkeypatch.setattr(commands, "run", run_until_a_second_after_the_checks)
    status = main(["run", "--profile", str(profile), "--interface", "virtual", "--channel",
                   channel, "--ignore-can-config", "--duration", "120", "--no-log"])
    err = capsys.readouterr().err
    assert status == 0, err
    assert t_ok, err  # the checks passed, and the run went on a second past them...
    assert "ARMING" not in err and "checks passed; waiting for the operator" in err
    assert rig.released_at is None  # ...and never pushed
    assert "standard input is closed, no more keys (Ctrl-C stops safely)" in err


@pytest.mark.realtime
def test_hil_run_without_standard_input_says_so_and_runs(
    rig: VirtualRig, channel: str, profile: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr("sys.stdin", None)  # e.g. started by a service manager
    status = main(["run", "--profile", str(profile), "--interface", "virtual", "--channel",
                   channel, "--ignore-can-config", "--duration", "1.0", "--no-log"])
    err = capsys.readouterr().err
    assert status == 0, err
    assert "no standard input, no keys (Ctrl-C stops safely)" in err
    assert "STOPPED: controlled stop" in err and rig.released_at is None


def test_bad_profile_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--profile", "nope"]) == 2
    err = capsys.readouterr().err
    assert "hil sim: error: unknown profile 'nope'" in err


def test_hil_sim_lockstep_prints_the_summary_and_log_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    log = tmp_path / "sim.mcap"
    status = main(["sim", "--lockstep", "--duration", "2", "--ignore-can-config",
                   "--channel", f"test-cli-sim-{next(_channels)}", "--log", str(log)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "Run summary" in captured.out and str(log) in captured.out
    assert "RUNNING" in captured.err
    # the live status line: state, θ, x, i, loop jitter, overruns (a line a second here,
    # stderr not being a terminal)
    status_lines = re.findall(
        r"(?m)^t +(\d+\.\d\d) s  (\w+) +θ +([+-]\d+\.\d\d)°  x ([+-]\d\.\d{3}) m"
        r"  i ([+-]\d+\.\d{3}) A  jitter +(\d+\.\d) µs  overruns (\d+)$", captured.err)
    assert len(status_lines) >= 2, captured.err
    assert {st for _, st, *_ in status_lines} <= {"CHECKING", "WAIT_CAPTURE", "ARMING",
                                                   "RUNNING"}
    assert status_lines[-1][1] == "RUNNING"
    data = read_run(log)
    assert not data.truncated
    for topic in ("/can/rx", "/can/tx", "/measurement", "/controller", "/command",
                  "/supervisor/state", "/supervisor/log", "/timing", "/truth/state",
                  "/truth/disturbance"):
        assert data.channels.get(topic), topic
    assert {a for a in data.attachments} >= {"sim.toml", "pendulum_rig.dbc"}
    assert {"versions", "parameters", "stats"} <= set(data.metadata)


def test_a_bad_flag_is_blamed_on_the_command_line_not_the_profile(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["sim", "--lockstep", "--duration", "-1", "--ignore-can-config"]) == 2
    err = capsys.readouterr().err
    assert "hil sim: error: command line --duration: [run] duration = -1.0" in err, err
    assert "must be a finite number >= 0" in err and "sim.toml" not in err


@pytest.fixture
def bus_kwargs(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, object]]:
    """The keywords of every ``can.Bus(...)`` the bridge opens; the buses are real
    virtual ones (configuration files ignored)."""
    seen: list[dict[str, object]] = []
    real = can.Bus

    def spy(**kwargs: object) -> can.BusABC:
        seen.append(kwargs)
        return real(interface="virtual", channel=str(kwargs.get("channel", "test-cli-bus")),
                    ignore_config=True)

    monkeypatch.setattr(can, "Bus", spy)
    return seen


def test_python_can_config_keeps_the_bitrate_unless_one_is_set(
    bus_kwargs: list[dict[str, object]],
) -> None:
    from hil.app import open_bus
    from hil.config import load_config

    # an empty interface: python-can's can.conf / CAN_* environment decide, bitrate too
    open_bus(load_config("sim", {"bus": {"interface": "", "channel": ""}})).shutdown()
    assert bus_kwargs[-1] == {"ignore_config": False}
    open_bus(load_config("sim", {"bus": {"interface": "", "bitrate": 250_000}})).shutdown()
    assert bus_kwargs[-1]["bitrate"] == 250_000 and "interface" not in bus_kwargs[-1]
    open_bus(load_config("rig")).shutdown()  # rig.toml sets it (socketcan ignores it)
    assert bus_kwargs[-1]["bitrate"] == 1_000_000


def test_the_bitrate_flag_reaches_the_bus(bus_kwargs: list[dict[str, object]],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"test-cli-bitrate-{next(_channels)}"
    argv = ["sim", "--lockstep", "--duration", "0.05", "--ignore-can-config", "--no-log",
            "--channel", channel]
    assert main(argv) == 0, capsys.readouterr().err
    assert bus_kwargs and all("bitrate" not in k for k in bus_kwargs)
    bus_kwargs.clear()
    assert main([*argv, "--bitrate", "500000"]) == 0, capsys.readouterr().err
    assert bus_kwargs and all(k["bitrate"] == 500_000 and k["ignore_config"] is True
                              for k in bus_kwargs)

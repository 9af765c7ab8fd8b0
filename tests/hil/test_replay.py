"""``hil replay``: a run's received frames through a fresh bridge give its commands."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import pytest

from drivers.codec import decode_current_cmd
from hil import app
from hil.cli import main
from hil.config import load_config
from hil.replay import ReplayError, replay
from hil.runlog import read_run

_channels = itertools.count()


def record(tmp_path: Path, profile: str, clock: str, seconds: float, **extra: dict) -> Path:
    log = tmp_path / f"{profile}-{clock}.mcap"
    o: dict = {"run": {"clock": clock, "duration": seconds},
               "bus": {"channel": f"test-replay-{next(_channels)}", "ignore_config": True},
               "log": {"path": str(log)}}
    for k, v in extra.items():
        o.setdefault(k, {}).update(v)
    s = app.build(load_config(profile, o))
    app.run(s)
    assert log.exists()
    return log


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_a_lockstep_run_replays_bit_identically(tmp_path: Path, profile: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    log = record(tmp_path, profile, "lockstep", 3.0)
    res = replay(log)
    assert res.identical, res
    assert res.cycles == 3000 and res.commands >= 3000
    assert res.max_current_dev_mA == 0 and res.max_force_dev_N == 0
    assert main(["replay", str(log)]) == 0
    assert "bit-identical" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.4, 0.7])
def test_a_run_cut_short_replays_bit_identically_up_to_its_last_cycle(
        tmp_path: Path, fraction: float) -> None:
    whole = record(tmp_path, "sim", "lockstep", 3.0)
    cut = tmp_path / "cut.mcap"
    raw = whole.read_bytes()
    cut.write_bytes(raw[: int(fraction * len(raw))])
    data = read_run(cut)
    assert data.truncated and 0 < len(data.channels["/timing"]) < 3000
    res = replay(cut)
    assert res.identical, res
    assert res.commands >= len(data.channels["/timing"]) - 1
    assert any("cut short" in n for n in res.notes), res.notes
    assert main(["replay", str(cut)]) == 0


@pytest.mark.slow
def test_a_run_with_faults_and_a_trip_replays_bit_identically(tmp_path: Path) -> None:
    faults = tmp_path / "f.toml"
    # random drops and corrupted status frames once it runs (CHECKING would, rightly,
    # never pass with them), then an outage that trips it
    faults.write_text('[[fault]]\nfault = "drop"\nmessage = "ENCODER"\nprobability = 0.2\n'
                      'start_s = 0.6\n'
                      '[[fault]]\nfault = "bit_flip"\nmessage = "DRIVE_STATUS"\n'
                      'probability = 0.3\nstart_s = 0.6\n'
                      '[[fault]]\nfault = "drop"\nmessage = "ENCODER"\nstart_s = 1.5\n'
                      'duration = 0.01\n')
    log = record(tmp_path, "sim", "lockstep", 2.5, rig={"faults": str(faults), "seed": 3},
                 supervisor={"stale_periods": 4, "e2e_max_errors": 500})
    data = read_run(log)
    states = [m["state"] for _, m in data.channels["/supervisor/state"]]
    assert "RUNNING" in states and "ESTOP" in states  # it ran, then the outage tripped it
    res = replay(log)
    assert res.identical, res


@pytest.mark.slow
@pytest.mark.realtime
def test_a_real_time_run_replays_and_reports(tmp_path: Path) -> None:
    log = record(tmp_path, "sim", "realtime", 1.5)
    res = replay(log)
    # 1.5 s of wall time: every cycle that ran in it is replayed (on a loaded machine some
    # periods are skipped: counted as missed, not run)
    stats = read_run(log).metadata["stats"]
    assert int(stats["cycles"]) + int(stats["missed_cycles"]) == 1500
    # (how many of the 1500 periods ran is the machine's: beside two CPU hogs a quarter)
    assert res.clock == "realtime" and res.cycles == int(stats["cycles"]) > 0
    assert res.commands >= res.cycles
    # usually identical (the loop's time origin is logged exactly); otherwise the result
    # must say by how much and why
    if not res.identical:
        assert res.first_mismatch is not None and res.notes


def _replay_with(log: Path, section: str, key: str, value: object) -> Any:
    """Replay ``log`` with one key of its effective configuration changed."""
    import hil.replay as rp

    original = rp.from_mapping

    def changed(mapping: dict, *a: object, **k: object) -> object:
        mapping = json.loads(json.dumps(mapping))
        mapping[section][key] = value
        return original(mapping, *a, **k)  # type: ignore[arg-type]

    rp.from_mapping = changed  # type: ignore[assignment]
    try:
        return replay(log)
    finally:
        rp.from_mapping = original


def test_a_replay_notices_a_different_controller(tmp_path: Path) -> None:
    """The comparison is real: the same frames through HSM instead of DOSHFTSM differ."""
    log = record(tmp_path, "sim", "lockstep", 2.0)
    data = read_run(log)
    eff = json.loads(data.attachments["effective-config.json"].data)
    assert eff["controller"]["name"] == "doshftsm"
    res = _replay_with(log, "controller", "name", "hsm")
    assert not res.identical and res.frame_mismatches > 100
    assert res.max_current_dev_mA > 0


@pytest.mark.slow
@pytest.mark.parametrize("reaction", ["STO", "SS1"])
def test_a_replay_compares_the_e_stops_too(tmp_path: Path, reaction: str) -> None:
    """A run that tripped on the cart's soft limit, replayed with a wider limit: the
    commands match until the recorded trip, where the recorded ESTOP_HOST (STO) or quick
    stop (SS1) has no twin."""
    log = record(tmp_path, "sim", "lockstep", 2.0, supervisor={
        "cart_soft_limit": 0.3,
        "reactions": {"CART_LIMIT": reaction, "STOPPING_DISTANCE": reaction}})
    data = read_run(log)
    assert "ESTOP" in [m["state"] for _, m in data.channels["/supervisor/state"]]
    res = _replay_with(log, "supervisor", "cart_soft_limit", 3.0)
    assert not res.identical and res.first_mismatch is not None
    k, recorded, replayed = res.first_mismatch
    trip = next(m["cycle"] for _, m in data.channels["/supervisor/state"]
                if m["state"] == "ESTOP")
    assert k == trip  # the commands matched up to the recorded trip
    if reaction == "STO":
        assert "estop:" in recorded and "estop:" not in replayed, res.first_mismatch
    else:  # the drive's quick stop, at 0 mA, where the replay kept balancing
        cmd = decode_current_cmd(bytes.fromhex(recorded))
        again = decode_current_cmd(bytes.fromhex(replayed))
        assert cmd is not None and cmd.quick_stop and cmd.current_mA == 0, recorded
        assert again is not None and not again.quick_stop and again.enable, replayed


def test_a_log_without_what_a_replay_needs_is_a_clear_error(tmp_path: Path) -> None:
    from hil.runlog import RunLog

    p = tmp_path / "bare.mcap"
    with RunLog(p, profile="x") as log:
        log.put("/timing", 1000, (0, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
    with pytest.raises(ReplayError, match=r"effective-config\.json"):
        replay(p)
    assert main(["replay", str(p)]) == 2


def test_a_missing_file_is_one_clear_line(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "nope.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil replay: error: ") and "nope.mcap" in err
    assert main(["replay", str(tmp_path)]) == 2  # a directory
    assert "Is a directory" in capsys.readouterr().err


@pytest.mark.slow
def test_a_replay_compares_the_supervisor_states_and_says_where_forces_differ(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A longer pre-flight check in the replay: the commands stay zero and disabled, the
    same as recorded, through CHECKING, but the supervisor leaves CHECKING later; the
    state comparison sees it first, at the recorded change's cycle."""
    log = record(tmp_path, "sim", "lockstep", 2.0)
    data = read_run(log)
    recorded = [(m["state"], m["cycle"]) for _, m in data.channels["/supervisor/state"]]
    i, k_change = next((i, k) for i, (state, k) in enumerate(recorded)
                       if state == "WAIT_CAPTURE")
    eff = json.loads(data.attachments["effective-config.json"].data)
    res = _replay_with(log, "supervisor", "check_time",
                       eff["supervisor"]["check_time"] + 0.05)
    assert not res.identical and res.state_changes == len(recorded)
    assert res.first_state_mismatch is not None
    j, a, b = res.first_state_mismatch
    assert (j, a) == (i, f"WAIT_CAPTURE@{k_change}"), res.first_state_mismatch
    assert b.startswith("WAIT_CAPTURE@") and int(b.split("@")[1]) > k_change
    # the frames and forces part later, once the recorded run armed
    assert res.first_mismatch is not None and res.first_mismatch[0] > k_change
    assert res.first_force_mismatch is not None
    assert res.first_force_mismatch[0] >= res.first_mismatch[0]
    assert main(["replay", str(log)]) == 0  # the unchanged replay still matches
    out = capsys.readouterr().out
    assert f"the {len(recorded)} supervisor state changes match" in out

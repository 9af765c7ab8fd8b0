"""``hil paper --over-bus``: the paper's study through the lockstep HIL stack. Short runs:
a row per controller and the ablation, numbers recomputed here from the run logs, the
JSON's fields, and runs that trip, never run or cannot start reported as rows."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.codec import decode_drive_status
from hil import paper_bus
from hil.paper_bus import ABLATION, ESO_ROW, BusJob, make_jobs, run_job, study
from hil.runlog import RunData, read_run

LABELS = {"HSM", "HFTSM", "DOSHFTSM", "LQR", ABLATION, ESO_ROW}
DRIVE_STATUS_ID = 0x290  # written out here: the test decodes the drive's frames itself


@pytest.fixture(scope="module")
def sim_study(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Scenario 1 on the sim profile, 1.5 s runs, two worker processes."""
    out = tmp_path_factory.mktemp("bus")
    return study(out, duration=1.5, workers=2, profiles=("sim",), scenarios=(1,),
                 figures=False)


def _running(data: RunData) -> tuple[int, int]:
    changes = data.channels["/supervisor/state"]
    i = next(i for i, (_, m) in enumerate(changes) if m["state"] == "RUNNING")
    return changes[i][0], changes[i + 1][0]  # the controlled stop closes it (cycle -1)


def data_observer(log: str) -> str:
    """The observer the run's effective configuration names (the log's config attachment)."""
    import json as _json

    from hil.app import EFFECTIVE_CONFIG

    data = read_run(log)
    return str(_json.loads(data.attachments[EFFECTIVE_CONFIG].data)["controller"]["observer"])


def _by_hand(data: RunData) -> dict[str, float]:
    """ISE/ITAE over RUNNING and the peak currents, from the log with numpy."""
    start, end = _running(data)
    rows = [(t, m) for t, m in data.channels["/measurement"] if start <= t <= end]
    tau = np.array([(t - start) * 1e-9 for t, _ in rows])
    th = np.array([m["theta"] for _, m in rows])
    x = np.array([m["x"] for _, m in rows])
    status = [decode_drive_status(bytes.fromhex(m["data"]))
              for _, m in data.channels["/can/rx"] if m["arbitration_id"] == DRIVE_STATUS_ID]
    return {
        "ise_x1": float(np.trapezoid(th**2, tau)), "ise_x3": float(np.trapezoid(x**2, tau)),
        "itae_x1": float(np.trapezoid(tau * np.abs(th), tau)),
        "itae_x3": float(np.trapezoid(tau * np.abs(x), tau)),
        "peak_current_A": max(abs(m["current"]) for _, m in data.channels["/command"]),
        "peak_current_measured_A": max(abs(f.current_mA) for f in status if f) / 1000.0,
    }


def test_a_row_per_controller_and_the_ablation_from_the_logs(sim_study: dict[str, Any]) -> None:
    rows = sim_study["profiles"]["sim"]["scenarios"]["s1"]
    assert set(rows) == LABELS
    limit = sim_study["profiles"]["sim"]["current_limit_A"]
    assert limit == 32.0  # the sim profile's [supervisor] current_limit
    logs = set()
    for label, row in rows.items():
        assert row["status"] == "ok" and row["error"] is None, (label, row.get("error"))
        assert row["final_state"] == "STOPPED" and row["trip"] is None
        data = read_run(row["log"])
        logs.add(row["log"])
        want = _by_hand(data)
        for k, v in want.items():
            assert row[k] == pytest.approx(v, rel=1e-9), (label, k)
        # a real closed loop drove the drive, within its limit, as the drive reports
        assert 0.5 < row["peak_current_A"] <= limit
        assert 0.5 < row["peak_current_measured_A"] <= limit
        assert row["running_s"] == pytest.approx(1.5 - row["running_start_s"], abs=2e-3)
        params = data.metadata["parameters"]
        assert params["clock"] == "lockstep" and params["controller"] == label.split()[0].lower()
    assert len(logs) == len(LABELS)
    # the ablation held n̂ at 0; DOSHFTSM's observer estimated something
    assert rows[ABLATION]["dob"]["estimate_zero"] is True
    assert rows["DOSHFTSM"]["dob"]["estimate_zero"] is False
    assert rows[ABLATION]["ise_x1"] != rows["DOSHFTSM"]["ise_x1"]
    assert rows[ESO_ROW]["dob"]["estimate_zero"] is False
    assert data_observer(rows[ESO_ROW]["log"]) == "eso"
    acc = rows["DOSHFTSM"]["dob"]["windows"]
    # 1.5 s of run: the settled window (RUNNING + 2 s on) has no cycle, and says so
    assert acc["settled"]["samples"] == 0 and acc["settled"]["clipped"] is True
    assert acc["settled"]["channels"]["n1"]["ratio"] is None
    assert acc["transient"]["channels"]["n1"]["ratio"] > 0


def test_the_offline_columns_are_the_sampled_td_study(sim_study: dict[str, Any]) -> None:
    from hil.paper import StudySettings, run_one, summarise

    o = sim_study["settings"]["offline"]
    assert (o["mode"], o["velocity"], o["control_period_s"]) == ("sampled", "td", 1e-3)
    got = sim_study["offline"]["s1"]["DOSHFTSM"]
    r = run_one("s1", "doshftsm", StudySettings(mode="sampled", velocity="td", duration=1.5))
    assert got == summarise(r)
    assert set(sim_study["offline"]["s1"]) == LABELS
    # the same experiment: on the paper's plant, from the release (the offline t = 0) to
    # the end of the run, the bus gives the offline indices up to the encoders' and the
    # drive's resolution
    # (DOSHFTSM's TDs at R = 89 pass more of the angle's quantum, which the offline study
    # does not have, into its rates and n̂: found 2.3e-3 for its ISE x1, HSM's < 7e-4)
    for label, name, tol in (("HSM", "hsm", 2e-3), ("DOSHFTSM", "doshftsm", 5e-3)):
        rel = sim_study["profiles"]["sim"]["scenarios"]["s1"][label]["from_release"]
        assert 0.3 < rel["t_s"] < sim_study["profiles"]["sim"]["scenarios"]["s1"][label][
            "running_start_s"]
        span = round(1.5 - 1e-3 - rel["t_s"], 6)  # the last cycle is at 1.499 s
        off = summarise(run_one("s1", name, StudySettings(mode="sampled", velocity="td",
                                                          duration=span)))
        for k in ("ise_x1", "ise_x3", "itae_x1", "itae_x3"):
            assert rel[k] == pytest.approx(off[k], rel=tol), (label, k)
    text = paper_bus.format_table(sim_study)
    assert text.count(f"\n  {'DOSHFTSM':<13}") == 1 and text.count(f"\n  {ABLATION}") == 1
    assert f"{got['ise_x1']:8.4f}" in text and "0.0406" in text  # the paper's Table 2


def test_the_json_has_the_fields(sim_study: dict[str, Any],
                                 capsys: pytest.CaptureFixture[str]) -> None:
    paper_bus._print(sim_study, as_json=True)
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= {"settings", "profiles", "offline", "paper_table2_s1", "columns",
                        "figures", "elapsed_s"}
    row = doc["profiles"]["sim"]["scenarios"]["s1"]["DOSHFTSM"]
    for key in ("status", "final_state", "trip", "running_start_s", "running_s", "ise_x1",
                "ise_x3", "itae_x1", "itae_x3", "peak_current_A", "peak_current_measured_A",
                "current_limit_A", "dob", "log", "wall_s"):
        assert key in row, key
    assert row["dob"]["windows"]["transient"]["channels"]["n2"]["rms_true"] > 0
    assert doc["paper_table2_s1"]["DOSHFTSM"]["ise_x1"] == 0.0406


def test_the_paper_plant_starts_where_the_scenario_does() -> None:
    s2 = paper_bus.scenario_start("sim", 2)
    assert s2["rig"]["theta0_deg"] == pytest.approx(-45 / 57.3 * 180 / math.pi)
    # sim's 35.5° capture window cannot take the pole at -45°: widened, and only then
    assert s2["supervisor"]["capture_window"] == pytest.approx(45 / 57.3 + 0.05)
    assert paper_bus.scenario_start("sim", 1)["supervisor"]["capture_window"] == 0.62
    assert paper_bus.scenario_start("rig-sim", 2) == {}  # the bench start is its own
    job = make_jobs(Path("x"), 1.0, profiles=("sim",), scenarios=(2,),
                    overrides={"supervisor": {"capture_window": 1.0}})[0]
    assert job.config_overrides()["supervisor"]["capture_window"] == 1.0  # the caller wins
    assert job.config_overrides()["rig"] == {"theta0_deg": s2["rig"]["theta0_deg"],
                                             "x0": 0.0, "scenario": 2}


def _job(tmp: Path, **overrides: dict[str, Any]) -> BusJob:
    job = make_jobs(tmp, 1.5, profiles=("sim",), scenarios=(1,))[2]
    assert job.controller == "doshftsm" and job.observer == "tanh"
    return replace(job, overrides=overrides)


def test_a_run_that_trips_is_a_row_that_says_so(tmp_path: Path) -> None:
    # the sim's start swings the cart ~0.6 m: a 0.1 m soft limit trips it
    row = run_job(_job(tmp_path, supervisor={"cart_soft_limit": 0.1}))
    assert row["status"] == "tripped" and row["final_state"] == "ESTOP", row["states"]
    assert row["trip"]["reason"] in ("CART_LIMIT", "STOPPING_DISTANCE")
    assert 0.3 < row["trip"]["t_s"] < 1.5 and row["states"][-1] == "ESTOP"
    text = paper_bus._status_cell(row)
    assert text.startswith(f"TRIP {row['trip']['reason']} at {row['trip']['t_s']:.3f} s")


def test_a_run_that_never_runs_is_a_row_that_says_so(tmp_path: Path) -> None:
    # the pole starts at -30°: a 5° capture window never captures it
    row = run_job(_job(tmp_path, supervisor={"capture_window": math.radians(5)}))
    assert row["status"] == "never RUNNING" and row["trip"] is None
    assert row["states"] == ["CHECKING", "WAIT_CAPTURE", "STOPPED"]
    assert row["ise_x1"] is None and row["dob"]["reason"] == "never RUNNING"
    assert "NEVER RUNNING (CHECKING → WAIT_CAPTURE → STOPPED)" in paper_bus._status_cell(row)


def test_a_run_that_cannot_start_is_a_row_with_the_error(tmp_path: Path) -> None:
    row = run_job(_job(tmp_path, rig={"theta0_deg": 400.0}))
    assert row["status"] == "error" and "theta0_deg" in row["error"]
    assert paper_bus._status_cell(row).startswith("ERROR ")


@pytest.mark.slow
def test_the_command_line_runs_both_profiles_and_draws_figure_6(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "hil.cli", "paper", "--over-bus", "--json",
                        "--duration", "2.5", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert set(doc["profiles"]) == {"sim", "rig-sim"}
    assert doc["profiles"]["rig-sim"]["current_limit_A"] == 2.4
    for prof in doc["profiles"].values():
        assert set(prof["scenarios"]) == {"s1", "s2"}
        for rows in prof["scenarios"].values():
            assert set(rows) == LABELS
            for row in rows.values():
                assert row["status"] in ("ok", "tripped"), row.get("error")
                assert row["peak_current_A"] <= prof["current_limit_A"]
    for name in ("fig06_s1_dob_bus-sim.png", "fig06_s1_dob_bus-rig-sim.png",
                 "fig06_s1_dob.png"):
        assert (tmp_path / name).stat().st_size > 10_000, name
        assert str(tmp_path / name) in doc["figures"]


def test_a_rerun_into_the_same_folder_reads_its_own_log_not_the_old_one(tmp_path: Path) -> None:
    # the run log never overwrites: a second run of the same name writes <stem>-1.mcap,
    # and the row must be measured from that file
    rows = []
    for observer in ("tanh", "off"):
        job = BusJob("sim", 1, "doshftsm", observer, 0.6, str(tmp_path / "same.mcap"),
                     f"paper-bus-rerun-{observer}")
        rows.append(run_job(job))
    assert [Path(r["log"]).name for r in rows] == ["same.mcap", "same-1.mcap"]
    assert rows[1]["dob"]["estimate_zero"] is True and rows[0]["dob"]["estimate_zero"] is False

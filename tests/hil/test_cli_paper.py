"""``hil paper`` and ``hil bench`` from the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from controller import metrics
from controller.model import CartPoleParams
from controller.registry import make_controller
from controller.scenarios import SCENARIO_1
from controller.simulate import simulate
from hil.cli import main
from hil.paper import FIGURES, PAPER_TABLE2


def run_hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("paper")
    p = run_hil("paper", "--json", "--out", str(out), "--duration", "10")
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout), out


@pytest.mark.slow
def test_paper_json_has_every_scenario_controller_and_index(paper_run: tuple[dict, Path]) -> None:
    doc, _ = paper_run
    assert set(doc["results"]) == {"s1", "s2"}
    for rows in doc["results"].values():
        assert set(rows) == {"HSM", "HFTSM", "DOSHFTSM", "LQR"}
        for m in rows.values():
            for key in ("ise_x1", "ise_x3", "itae_x1", "itae_x3", "peak_u", "rms_u", "tv_u",
                        "settle_x1", "settle_x3", "singular_samples", "diverged_at"):
                assert key in m
    assert doc["paper_table2_s1"]["DOSHFTSM"]["ise_x1"] == PAPER_TABLE2["DOSHFTSM"][0]
    assert doc["settings"]["mode"] == "continuous"
    assert doc["settings"]["dt_s"] == 1e-3


@pytest.mark.slow
def test_paper_numbers_equal_an_independent_run(paper_run: tuple[dict, Path]) -> None:
    doc, _ = paper_run
    r = simulate(make_controller("doshftsm", CartPoleParams.paper(), 1e-3), SCENARIO_1,
                 duration=10.0)
    got = doc["results"]["s1"]["DOSHFTSM"]
    assert got["ise_x1"] == pytest.approx(metrics.ise(r.t, r.x[:, 0]), rel=1e-12)
    assert got["itae_x3"] == pytest.approx(metrics.itae(r.t, r.x[:, 2]), rel=1e-12)
    assert got["tv_u"] == pytest.approx(metrics.total_variation(r.u), rel=1e-12)


@pytest.mark.slow
def test_paper_writes_every_figure_as_a_decodable_png(paper_run: tuple[dict, Path]) -> None:
    doc, out = paper_run
    expected = {f"{num}_{s}_{kind}.png" for s, kinds in FIGURES.items()
                for kind, num in kinds.items()}
    assert {Path(p).name for p in doc["figures"]} == expected
    for name in expected:
        img = mpimg.imread(out / name)
        assert img.shape[0] > 100 and img.shape[1] > 100
        assert np.std(img) > 0.01  # not a blank canvas


@pytest.mark.slow
def test_paper_text_table_lists_ours_beside_the_papers() -> None:
    p = run_hil("paper", "--no-figures", "--duration", "3", "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert "paper: ISE x1" in p.stdout
    assert "0.0406" in p.stdout  # the paper's DOSHFTSM ISE x1, printed beside ours
    assert "DOSHFTSM" in p.stdout and "LQR" in p.stdout


@pytest.mark.slow
def test_paper_sampled_mode_and_options_reach_the_simulation() -> None:
    p = run_hil("paper", "--json", "--no-figures", "--mode", "sampled", "--dt", "0.0005",
                "--control-period", "0.002", "--duration", "2", "--workers", "1")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["settings"] == {**doc["settings"], "mode": "sampled", "dt_s": 0.0005,
                               "control_period_s": 0.002, "duration_s": 2.0}


def test_paper_bad_timing_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["paper", "--mode", "sampled", "--control-period", "0.0015", "--no-figures",
                   "--workers", "1"])
    assert status == 2
    assert "integer multiple" in capsys.readouterr().err


def test_paper_rejects_non_positive_numbers() -> None:
    p = run_hil("paper", "--dt", "-1")
    assert p.returncode == 2
    assert "must be a finite number > 0" in p.stderr


@pytest.mark.slow
def test_bench_quick_json_reports_every_target() -> None:
    p = run_hil("bench", "--quick", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    names = [r["name"] for r in doc["results"]]
    assert len(set(names)) == len(names)  # a JSON reader tells the rows apart by name
    assert any("DOSHFTSM (2 TD + 2 DOB)" in n for n in names)
    for bus in ("virtual", "inproc"):  # the bus-bound rows, side by side
        assert f"lockstep full stack, logging every channel, {bus}" in names
    assert any(n.startswith("hil paper") for n in names)
    assert any(n.startswith("auth: sign") for n in names)
    for r in doc["results"]:
        # a share of cycles (overruns, %) may be 0; a memory growth (MB) may be 0 or below
        # (RSS moves by pages, either way), and so may what --live adds (a difference of
        # two noisy timings); every other time and rate is positive
        if r["unit"] == "MB" or r["name"].lstrip().startswith("added by"):
            # a growth or a difference of two timings may be 0 or below
            assert r["median"] == r["median"] and abs(r["median"]) < 1e6, r  # a number
        else:
            assert (r["median"] >= 0 if r["unit"] == "%" else r["median"] > 0), r
        assert r["p90"] >= r["median"], r
        assert r["ok"] in (True, False, None)
    assert doc["machine"]["cpus"] >= 1

"""Issue 13's observer-accuracy targets, held on the lockstep bus (README, "The observer
on the bus"): DOSHFTSM in scenario 1, RMS(n̂ − n) / RMS(n) per channel over RUNNING + 2 s
to + 10 s of a 10 s run (``hil.dob_accuracy``), on ``sim`` and ``rig-sim``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.paper_bus import BusJob, run_job

#: Issue 13's targets, and the margin the tests hold them with.
TARGET = {"sim": 0.3, "rig-sim": 0.5}
MARGIN = 0.85


def _ratios(tmp_path: Path, profile: str, observer: str,
            **controller: Any) -> tuple[float, float]:
    tag = "-".join([profile, observer, *(f"{k}{v}" for k, v in controller.items())])
    job = BusJob(profile, 1, "doshftsm", observer, 10.0, str(tmp_path / f"{tag}.mcap"),
                 f"observer-bus-{tag}", {"controller": controller})
    row = run_job(job)
    assert row["status"] == "ok" and row["trip"] is None, row.get("error") or row["trip"]
    ch = row["dob"]["windows"]["settled"]["channels"]
    return ch["n1"]["ratio"], ch["n2"]["ratio"]


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_the_eso_meets_the_accuracy_target_on_both_profiles(tmp_path: Path, profile: str) -> None:
    n1, n2 = _ratios(tmp_path, profile, "eso")
    # measured 2026-12-18: sim 0.13 / 0.02, rig-sim 0.15 / 0.15
    assert n1 <= MARGIN * TARGET[profile] and n2 <= MARGIN * TARGET[profile], (n1, n2)


@pytest.mark.slow
def test_the_tds_derived_from_the_period_halve_the_ringing_on_sim(tmp_path: Path) -> None:
    # the paper's structure: the DOB (5) on the TDs' rates; TDs as slow as the DOB ring
    slow = _ratios(tmp_path, "sim", "tanh", td_R=25.0)
    derived = _ratios(tmp_path, "sim", "tanh")
    assert slow[0] > 8.0 and slow[1] > 5.0  # measured 10.5 / 7.0
    assert derived[0] < 0.6 * slow[0] and derived[1] < 0.4 * slow[1]  # 5.7 / 2.0
    # and yet, on a 10,000-count angle encoder, the paper's DOB stays far from the target:
    # the quantum differentiated twice (README); this is why the ESO exists
    assert derived[0] > 3 * TARGET["sim"]

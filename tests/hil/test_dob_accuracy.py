"""The DOB's accuracy from a run log (:mod:`hil.dob_accuracy`): a synthetic log with a
known answer, a log without truth, and a short lockstep run recomputed here with numpy."""

from __future__ import annotations

import io
import itertools
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil import cli
from hil.dob_accuracy import NEVER_RUNNING, NO_TRUTH, dob_accuracy, format_lines
from hil.report import Run, format_summary, summarize
from hil.report import main as report_main
from hil.runlog import RunData, read_run

_channels = itertools.count()
T0_NS = 1_700_000_000_000_000_000  # an epoch-like log time: the loop time must not lose it
PERIOD_NS = 1_000_000
A = 0.2   # rad/s², amplitude of the synthetic n1 (1 Hz)
B = 0.3   # m/s², the synthetic n2 (constant)
OFFSET = 0.05  # n̂1 − n1, rad/s²


def _synthetic(cycles: int = 6000, running_at: int = 300, armed_at: int = 250,
               truth: bool = True, running: bool = True) -> Run:
    """A run log by hand: RUNNING from cycle ``running_at`` to the controlled stop after
    the last cycle; n1 = A sin(2π τ) (τ from RUNNING), n̂1 = n1 + OFFSET; n2 = B, n̂2 = 0."""
    ch: dict[str, list[tuple[int, dict[str, Any]]]] = {
        "/timing": [], "/measurement": [], "/command": [], "/controller": []}
    if truth:
        ch["/truth/disturbance"] = []
    for k in range(cycles):
        t = T0_NS + k * PERIOD_NS
        tau = (k - running_at) * PERIOD_NS * 1e-9
        n1 = A * math.sin(2 * math.pi * tau)
        ch["/timing"].append((t, {"cycle": k, "jitter_us": 0.0, "period_us": 1000.0}))
        ch["/measurement"].append((t, {"theta": 0.0, "x": 0.0, "stale": False}))
        ch["/command"].append((t, {"current": 0.0, "force": 0.0, "current_limit": 1.0,
                                   "limited": False}))
        if truth:
            ch["/truth/disturbance"].append((t, {"n1": n1, "n2": B}))
        if k >= armed_at:  # the controller runs from ARMING on
            ch["/controller"].append((t, {"n1_hat": n1 + OFFSET, "n2_hat": 0.0}))
    end = T0_NS + cycles * PERIOD_NS
    states = [(T0_NS, {"state": "CHECKING", "cycle": 0})]
    if running:
        states.append((T0_NS + running_at * PERIOD_NS, {"state": "RUNNING",
                                                        "cycle": running_at}))
    states.append((end, {"state": "STOPPED", "cycle": -1}))
    ch["/supervisor/state"] = states
    return Run(RunData(path=Path("synthetic.mcap"), channels=ch,
                       metadata={"parameters": {"period_s": "0.001", "clock": "lockstep"}}))


def test_a_synthetic_log_gives_the_known_answer() -> None:
    acc = dob_accuracy(_synthetic(cycles=6301))  # RUNNING τ = 0 .. 6 s: whole periods
    assert acc["available"] and acc["reason"] is None
    assert acc["running_start_s"] == pytest.approx(0.3, abs=1e-12)
    assert acc["running_end_s"] == pytest.approx(6.3, abs=1e-12)
    s, tr = acc["windows"]["settled"], acc["windows"]["transient"]
    # settled asks for RUNNING + 2 .. 10 s, the run stops at 6 s: cut, and it says so
    assert s["clipped"] is True and tr["clipped"] is False
    assert s["first_sample_s"] == pytest.approx(2.3, abs=1e-12)
    assert s["last_sample_s"] == pytest.approx(6.3, abs=1e-12)
    assert s["samples"] == 4001 and tr["samples"] == 1000
    assert (tr["first_sample_s"], tr["last_sample_s"]) == pytest.approx((0.3, 1.299))
    for w in (s, tr):
        n1, n2 = w["channels"]["n1"], w["channels"]["n2"]
        assert n1["rms_error"] == pytest.approx(OFFSET, rel=1e-12)  # a constant error
        # the RMS of a sine over whole periods (settled) and over its first 0.999 s
        assert n1["rms_true"] == pytest.approx(A / math.sqrt(2), rel=1e-3)
        assert n1["ratio"] == pytest.approx(OFFSET / (A / math.sqrt(2)), rel=2e-3)
        # n̂2 = 0: the error is the truth itself, ratio 1
        assert n2["rms_error"] == pytest.approx(B) and n2["ratio"] == pytest.approx(1.0)
    assert acc["estimate_zero"] is False
    text = "\n".join(format_lines(acc))
    assert "clipped at 6.300 s" in text and "DOB settled (2-10 s)" in text


def test_a_full_window_is_not_clipped() -> None:
    acc = dob_accuracy(_synthetic(cycles=10_400))  # RUNNING 0.3 .. 10.399 s
    s = acc["windows"]["settled"]
    assert s["clipped"] is False and s["samples"] == 8000
    assert s["last_sample_s"] == pytest.approx(10.299, abs=1e-12)


def test_a_log_without_truth_says_so() -> None:
    acc = dob_accuracy(_synthetic(truth=False))
    assert acc["available"] is False and acc["reason"] == NO_TRUTH == "no truth channel"
    assert acc["windows"] == {}
    assert "no truth channel" in "\n".join(format_lines(acc))
    s = summarize(_synthetic(truth=False))
    assert "no truth channel" in format_summary(s)


def test_a_run_that_never_ran_says_so() -> None:
    acc = dob_accuracy(_synthetic(running=False))
    assert acc["available"] is False and acc["reason"] == NEVER_RUNNING


def _sim(log: Path, *extra: str) -> Path:
    status = cli.main(["sim", "--lockstep", "--duration", "3.5", "--ignore-can-config",
                       "--channel", f"test-dob-{os.getpid()}-{next(_channels)}",
                       "--log", str(log), *extra])
    assert status == 0
    return log


def _recomputed(data: RunData, lo: float, hi: float) -> dict[str, tuple[float, float]]:
    """RMS(n̂ − n) and RMS(n) over [RUNNING + lo, RUNNING + hi), by hand."""
    start = next(t for t, m in data.channels["/supervisor/state"] if m["state"] == "RUNNING")
    truth = dict(data.channels["/truth/disturbance"])
    a, b = start + round(lo * 1e9), start + round(hi * 1e9)  # ints: epoch ns exceed float's
    rows = [(t, m, truth[t]) for t, m in data.channels["/controller"]
            if a <= t < b and t in truth]
    tau = np.array([(t - start) * 1e-9 for t, _, _ in rows])
    out = {}
    for ch in ("n1", "n2"):
        est = np.array([m[f"{ch}_hat"] for _, m, _ in rows])
        true = np.array([n[ch] for _, _, n in rows])
        span = tau[-1] - tau[0]
        out[ch] = (math.sqrt(np.trapezoid((est - true) ** 2, tau) / span),
                   math.sqrt(np.trapezoid(true**2, tau) / span))
    return out


def test_a_lockstep_run_matches_the_log_and_the_report_shows_it(tmp_path: Path) -> None:
    log = _sim(tmp_path / "dob.mcap")
    data = read_run(log)
    s = summarize(Run(data))
    acc = s["dob_accuracy"]
    assert acc["available"] and acc["estimate_zero"] is False
    # a 3.5 s run: RUNNING from ~0.36 s, so the settled window is cut near 3.5 s
    assert acc["windows"]["settled"]["clipped"] is True
    for name, (lo, hi) in (("settled", (2.0, 10.0)), ("transient", (0.0, 1.0))):
        want = _recomputed(data, lo, hi)
        for ch, (err, true) in want.items():
            got = acc["windows"][name]["channels"][ch]
            assert got["rms_error"] == pytest.approx(err, rel=1e-9), (name, ch)
            assert got["rms_true"] == pytest.approx(true, rel=1e-9), (name, ch)
            assert got["ratio"] == pytest.approx(err / true, rel=1e-9)
            assert true > 0 and err > 0  # the scenario's disturbance and a real estimate
    so, se = io.StringIO(), io.StringIO()
    assert report_main([log], tmp_path / "rep", stdout=so, stderr=se) == 0, se.getvalue()
    assert "DOB settled (2-10 s)" in so.getvalue() and "DOB transient (0-1 s)" in so.getvalue()
    r = acc["windows"]["settled"]["channels"]["n1"]["ratio"]
    assert f"= {r:.3g}" in so.getvalue()


def test_a_controller_without_observer_has_ratio_one(tmp_path: Path) -> None:
    acc = summarize(Run(read_run(_sim(tmp_path / "hsm.mcap", "--controller", "hsm"))))[
        "dob_accuracy"]
    assert acc["available"] and acc["estimate_zero"] is True
    for w in acc["windows"].values():
        for row in w["channels"].values():
            assert row["ratio"] == pytest.approx(1.0, rel=1e-12)
    assert "n̂ is 0 throughout" in "\n".join(format_lines(acc))


def test_the_run_says_which_observer_estimated(tmp_path: Path) -> None:
    from hil.report_figures import _OBSERVER_NAMES

    assert Run(read_run(_sim(tmp_path / "eso.mcap", "--observer", "eso"))).observer == "eso"
    assert Run(read_run(_sim(tmp_path / "tanh.mcap"))).observer == "tanh"
    # every observer the registry offers has its name on the DOB figure
    from controller.registry import OBSERVERS

    assert set(_OBSERVER_NAMES) == set(OBSERVERS)

"""The offline simulator and the paper's closed-loop claims."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import metrics
from controller.contract import Measurement
from controller.model import CartPoleParams
from controller.observer import TanhGains
from controller.registry import NAMES, make_controller
from controller.scenarios import SCENARIO_1, SCENARIO_2
from controller.simulate import simulate

P = CartPoleParams.paper()


@pytest.fixture(scope="module")
def scenario1() -> dict[tuple[str, str], object]:
    out = {}
    for mode in ("continuous", "sampled"):
        for name in NAMES:
            out[(mode, name)] = simulate(make_controller(name, P, 1e-3), SCENARIO_1, mode=mode,
                                         duration=10.0)
    return out


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
@pytest.mark.parametrize("name", NAMES)
def test_every_controller_stabilises_scenario_1(scenario1: dict, mode: str, name: str) -> None:
    r = scenario1[(mode, name)]
    assert r.diverged_at is None
    assert abs(r.x[-1, 0]) < 0.01
    assert abs(r.x[-1, 2]) < 0.05
    # and it really started at the paper's -30°
    assert r.x[0, 0] == pytest.approx(-30 / 57.3)


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_doshftsm_has_the_smallest_ise_in_scenario_1(scenario1: dict, mode: str) -> None:
    """The paper's qualitative claim from Table 2, which holds in our reproduction."""
    ise = {name: (metrics.ise(r.t, r.x[:, 0]), metrics.ise(r.t, r.x[:, 2]))
           for (m, name), r in scenario1.items() if m == mode}
    for other in ("hsm", "hftsm", "lqr"):
        assert ise["doshftsm"][0] < ise[other][0], (other, ise)
        assert ise["doshftsm"][1] < ise[other][1], (other, ise)


@pytest.mark.parametrize("name", NAMES)
def test_sampled_at_1khz_stays_close_to_continuous(scenario1: dict, name: str) -> None:
    c = scenario1[("continuous", name)]
    s = scenario1[("sampled", name)]
    # A 1 ms ZOH against control evaluated inside every stage: the trajectories differ by
    # the hold only; 1 % of the initial angle and 1 cm bound that comfortably.
    assert np.max(np.abs(c.x[:, 0] - s.x[:, 0])) < 0.01 * abs(SCENARIO_1.x0[0])
    assert np.max(np.abs(c.x[:, 2] - s.x[:, 2])) < 0.01


def test_dob_estimates_the_true_disturbance_in_closed_loop(scenario1: dict) -> None:
    r = scenario1[("continuous", "doshftsm")]
    late = r.t > 1.0
    for i in (0, 1):
        err = r.diag[f"n{i + 1}_hat"][late] - r.n_true[late, i]
        # The disturbance is ~0.09 peak; the DOB follows it within 10 % of that.
        assert np.max(np.abs(err)) < 0.1 * np.max(np.abs(r.n_true[late, i]))


def test_scenario_2_has_the_input_disturbance_until_5s() -> None:
    assert SCENARIO_2.w(4.9) == pytest.approx(5 * math.sin(4.9))
    assert SCENARIO_2.w(5.0) == 0.0
    assert SCENARIO_2.x0[0] == pytest.approx(-45 / 57.3)
    n1, n2 = SCENARIO_2.n(1.0, 0.2, 0.3)
    assert n1 == pytest.approx(0.1 * math.cos(0.2) + 0.1 * math.sin(1.0))
    assert n2 == pytest.approx(0.5 * math.sin(0.3) + 0.1 * math.sin(1.0))
    n1, n2 = SCENARIO_1.n(1.0, 0.2, 0.3)
    assert n1 == pytest.approx(0.1 * math.sin(0.2) + 0.0873 * math.sin(1.0))
    assert n2 == pytest.approx(0.1 * math.sin(0.3) + 0.0873 * math.sin(1.0))


def test_scenario_2_true_disturbance_includes_the_input_force() -> None:
    r = simulate(make_controller("hsm", P, 1e-3), SCENARIO_2, duration=0.5)
    k = 100
    x1, x3 = r.x[k, 0], r.x[k, 2]
    _, b1, _, b2 = make_controller("hsm", P, 1e-3).model.terms(x1, r.x[k, 1])
    n1, n2 = SCENARIO_2.n(r.t[k], x1, x3)
    w = SCENARIO_2.w(r.t[k])
    assert r.n_true[k, 0] == pytest.approx(n1 + b1 * w)
    assert r.n_true[k, 1] == pytest.approx(n2 + b2 * w)


def test_report_applied_keeps_saturation_out_of_the_disturbance_estimate() -> None:
    """With a force limit the DOB must predict with the applied force; otherwise it reads
    the saturation as a disturbance."""
    errs = {}
    for report in (True, False):
        ctrl = make_controller("doshftsm", P, 1e-3)
        r = simulate(ctrl, SCENARIO_1, mode="sampled", duration=1.5, force_limit=15.0,
                     report_applied=report)
        saturated = np.abs(r.u) > 15.0
        assert saturated.sum() > 20  # the limit really acts
        err = np.abs(r.diag["n1_hat"] - r.n_true[:, 0])
        errs[report] = float(np.max(err[: int(0.3 / 1e-3)]))
    assert errs[True] < 0.2
    assert errs[False] > 10 * errs[True]


def test_sampled_mode_uses_the_discrete_controller_bit_for_bit() -> None:
    """The simulator's sampled mode is the controller's own reset/update, nothing else."""
    r = simulate(make_controller("doshftsm", P, 1e-3), SCENARIO_1, mode="sampled", duration=0.2)
    ctrl = make_controller("doshftsm", P, 1e-3)
    first = Measurement(r.x[0, 0], r.x[0, 2], r.x[0, 1], r.x[0, 3])
    ctrl.reset(first)
    for k in range(len(r.t)):
        m = Measurement(r.x[k, 0], r.x[k, 2], r.x[k, 1], r.x[k, 3])
        cmd = ctrl.update(m)
        ctrl.report_applied(cmd.u)
        assert cmd.u == r.u[k]


def test_divergence_stops_the_run_and_says_when() -> None:
    # Table 1's gains with rates from TDs as slow as the DOB (R = 25, as this project had
    # them before) cannot hold scenario 2 (45°, near the singular angle) in sampled mode:
    # the run must end cleanly, flagged, not raise.
    ctrl = make_controller("doshftsm", P, 1e-3, "td", TanhGains(R=25.0))
    r = simulate(ctrl, SCENARIO_2, mode="sampled", duration=10.0)
    assert r.diverged_at is not None and 0 < r.diverged_at < 10.0
    assert np.all(np.isfinite(r.x))
    assert len(r.t) == len(r.u) == len(r.x)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mode": "sampled", "control_period": 1.5e-3}, "integer multiple"),
        ({"mode": "bogus"}, "choose one of"),
        ({"dt": -1.0}, "dt"),
        ({"duration": math.nan}, "duration"),
        ({"mode": "continuous", "force_limit": 5.0}, "force_limit"),
    ],
)
def test_bad_arguments_are_named(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        simulate(make_controller("hsm", P, 1e-3), SCENARIO_1, **kwargs)


def test_sampled_mode_checks_the_controller_period() -> None:
    with pytest.raises(ValueError, match="control_period"):
        simulate(make_controller("hsm", P, 2e-3), SCENARIO_1, mode="sampled",
                 control_period=1e-3)


def test_metrics_against_closed_forms() -> None:
    t = np.linspace(0.0, 5.0, 50_001)
    x = np.exp(-t)
    assert metrics.ise(t, x) == pytest.approx((1 - math.exp(-10)) / 2, rel=1e-7)
    assert metrics.itae(t, x) == pytest.approx(1 - 6 * math.exp(-5), rel=1e-7)
    assert metrics.rms(t, np.full_like(t, 3.0)) == pytest.approx(3.0)
    assert metrics.total_variation(np.array([0.0, 1.0, -1.0, 2.0])) == 6.0
    assert metrics.peak_abs(np.array([0.5, -2.0, 1.0])) == 2.0
    # e^{-t} enters the 2 % band at ln(50)
    assert metrics.settling_time(t, x) == pytest.approx(math.log(50), abs=2e-4)
    assert metrics.settling_time(t, np.sin(t)) == math.inf

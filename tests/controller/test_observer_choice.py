"""How a law estimates its disturbance: ``observer`` of the registry and the config."""

from __future__ import annotations

import pytest

from controller.contract import Measurement
from controller.model import CartPoleParams
from controller.registry import OBSERVERS, make_controller
from controller.scenarios import SCENARIOS
from controller.simulate import simulate

PLANT = CartPoleParams.paper()


def test_off_holds_the_estimate_at_zero_and_changes_only_the_disturbance_term() -> None:
    tanh = make_controller("doshftsm", PLANT, 1e-3, "measured")
    off = make_controller("doshftsm", PLANT, 1e-3, "measured", observer="off")
    r_tanh = simulate(tanh, SCENARIOS["s1"], "sampled", 1e-4, 2.0, 1e-3)
    r_off = simulate(off, SCENARIOS["s1"], "sampled", 1e-4, 2.0, 1e-3)
    assert (r_off.diag["n1_hat"] == 0.0).all() and (r_off.diag["n2_hat"] == 0.0).all()
    assert abs(r_tanh.diag["n1_hat"]).max() > 1e-3  # the observer does estimate
    # the same law: at the first sample (no estimate yet) the commands agree
    assert r_off.u[0] == pytest.approx(r_tanh.u[0])
    assert r_off.u[-1] != pytest.approx(r_tanh.u[-1])


def test_off_is_the_same_as_tanh_for_a_law_without_an_observer() -> None:
    m = Measurement(0.1, 0.05, 0.2, -0.1)
    for name in ("hsm", "hftsm", "lqr"):
        a = make_controller(name, PLANT, 1e-3, "measured")
        b = make_controller(name, PLANT, 1e-3, "measured", observer="off")
        a.reset(m)
        b.reset(m)
        assert a.update(m).u == b.update(m).u


def test_an_unknown_observer_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="observer 'dob'.*" + ", ".join(OBSERVERS)):
        make_controller("doshftsm", PLANT, 1e-3, "measured", observer="dob")


def test_the_tds_are_derived_from_the_sample_period_and_never_slower_than_table_1() -> None:
    from controller.observer import TanhGains, tracking_gains

    g = tracking_gains(1e-3)
    t1 = TanhGains.table1()
    assert (g.m1, g.m2, g.h1, g.h2) == (t1.m1, t1.m2, t1.h1, t1.h2)  # Table 1's shape
    assert g.R * (g.m1 * g.h1) ** 0.5 * 1e-3 == pytest.approx(0.2)  # ω_n·dt = 0.2: R ≈ 89
    assert tracking_gains(1e-2).R == t1.R  # at 10 ms the rule would be slower than Table 1
    g.check_sample_period(1e-3, "TanhTD")  # and the Euler step is stable
    assert make_controller("doshftsm", PLANT, 1e-3, "td").td_gains == g


@pytest.mark.parametrize("mode", ["sampled", "continuous"])
def test_doshftsm_with_derived_tds_holds_scenario_2_and_its_estimate_follows_n(mode: str) -> None:
    # with the R = 25 TDs it diverged in both modes (test_simulate), with these it holds
    import numpy as np

    ctrl = make_controller("doshftsm", PLANT, 1e-3, "td")
    r = simulate(ctrl, SCENARIOS["s2"], mode, 1e-4 if mode == "sampled" else 1e-3, 10.0, 1e-3)
    assert r.diverged_at is None
    m = r.t >= 2.0
    for i, k in ((0, "n1_hat"), (1, "n2_hat")):
        err = np.sqrt(np.mean((r.diag[k][m] - r.n_true[m, i]) ** 2))
        assert err < 0.3 * np.sqrt(np.mean(r.n_true[m, i] ** 2)), (k, err)  # measured 0.15-0.16


@pytest.mark.parametrize("mode", ["sampled", "continuous"])
def test_the_eso_supplies_rates_and_estimate_and_follows_n_on_a_quantised_encoder(
        mode: str) -> None:
    import math

    import numpy as np

    q = 2 * math.pi / 10000  # the virtual rigs' angle encoder
    def sensor(th: float, x: float) -> tuple[float, float]:
        return round(th / q) * q, round(x / 1e-6) * 1e-6

    ctrl = make_controller("doshftsm", PLANT, 1e-3, "td", observer="eso")
    r = simulate(ctrl, SCENARIOS["s1"], mode, 1e-4 if mode == "sampled" else 1e-3, 10.0, 1e-3,
                 sensor=sensor if mode == "sampled" else None)
    assert r.diverged_at is None
    m = r.t >= 2.0
    for i, k in ((0, "n1_hat"), (1, "n2_hat")):
        err = np.sqrt(np.mean((r.diag[k][m] - r.n_true[m, i]) ** 2))
        # measured 0.13 / 0.03 sampled on the encoder, 0.04 / 0.001 continuous
        assert err < 0.25 * np.sqrt(np.mean(r.n_true[m, i] ** 2)), (k, err)
    # its rates are the law's: x2 in the diagnostics follows the true rate
    assert np.sqrt(np.mean((r.diag["x2"][m] - r.x[m, 1]) ** 2)) < 0.02


def test_the_command_lines_offer_exactly_the_registrys_observers() -> None:
    from hil.cli import build_parser

    parser = build_parser()
    for command in ("paper", "sim"):
        sub = next(a for a in parser._subparsers._group_actions  # type: ignore[union-attr]
                   if a.choices and command in a.choices).choices[command]
        opt = next(a for a in sub._actions if "--observer" in a.option_strings)
        assert tuple(opt.choices) == OBSERVERS, command


@pytest.mark.parametrize("observer", ["tanh", "eso"])
def test_a_sample_after_a_gap_is_taken_as_that_many_periods_late(observer: str) -> None:
    # A closed loop on the nominal plant (34) with a constant push on the cart, run by
    # `full`, which sees every sample. Two more controllers get the same samples and the
    # same applied force, but not samples 298 and 299: the one told of the gap
    # (periods = 3) estimates at sample 300 close to `full`; the one not told reads three
    # periods' motion as one.
    from controller.model import NominalModel

    model = NominalModel(PLANT)
    full, told, naive = (make_controller("doshftsm", PLANT, 1e-3, "td", observer=observer)
                         for _ in range(3))
    th, om, x, v = 0.1, 0.0, 0.0, 0.0
    for c in (full, told, naive):
        c.reset(Measurement(th, x))
    for k in range(300):
        meas = Measurement(th, x)
        u = full.update(meas).u
        full.report_applied(u)
        if k not in (298, 299):
            for c in (told, naive):
                c.update(meas)
                c.report_applied(u)
        for _ in range(10):  # the plant, 0.1 ms Euler steps, the force held
            f1, b1, f2, b2 = model.terms(th, om)
            a1, a2 = f1 + b1 * (u + 2.0), f2 + b2 * (u + 2.0)
            th, om, x, v = th + 1e-4 * om, om + 1e-4 * a1, x + 1e-4 * v, v + 1e-4 * a2
    meas = Measurement(th, x)
    ref = full.update(meas)
    got = {"told": told.update(meas, periods=3), "naive": naive.update(meas)}
    for key in ("x2", "x4", "n1_hat", "n2_hat"):
        r = getattr(ref, key)
        err = {name: abs(getattr(cmd, key) - r) for name, cmd in got.items()}
        assert err["told"] < 0.3 * err["naive"], (key, r, err)

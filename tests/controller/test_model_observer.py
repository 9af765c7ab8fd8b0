"""The force-fed observer of (34): its poles, its guaranteed rate-error bound (under any
model error within the tolerance, with quantised measurements and missing samples), no
lag under a force step the model knows, the angle's wrap, and its parameter checks."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from controller.model import CartPoleParams, NominalModel
from controller.model_observer import (
    ModelObserver,
    ModelTolerance,
    _responses,
    late_limit,
    observer_gains,
)
from controller.observer import TanhGains, TanhTD

DT = 1e-3
Q_TH = 2 * math.pi / 10000  # rad per count
Q_X = 1e-6  # m per count
PLANT = CartPoleParams.paper()


def make(bandwidth: float = 200.0, delay: float = 0.0,
         tol: ModelTolerance | None = None, jitter: float = 0.0) -> ModelObserver:
    return ModelObserver(PLANT, DT, bandwidth, delay, tol or ModelTolerance(), Q_TH, Q_X,
                         jitter)


@pytest.mark.parametrize("bandwidth", [20.0, 200.0, 1000.0, 2000.0])
def test_both_error_poles_sit_at_exp_minus_bandwidth_dt(bandwidth: float) -> None:
    alpha, beta = observer_gains(bandwidth, DT)
    # the error recursion of a channel: [e_x, e_v] after predict and correct
    a = np.array([[(1 - alpha), (1 - alpha) * DT], [-beta / DT, 1 - beta]])
    poles = np.linalg.eigvals(a)
    assert np.allclose(poles, math.exp(-bandwidth * DT), atol=2e-6 * math.sqrt(bandwidth))


@pytest.mark.parametrize("omega_dt", [0.01, 0.1, 0.2, 0.5, 1.0, 2.0])
def test_the_responses_to_a_model_error_never_go_negative(omega_dt: float) -> None:
    # what makes the recursion driven by the tolerance a bound on the error
    smallest, l1 = _responses(*observer_gains(omega_dt / DT, DT), DT)
    assert smallest >= 0.0
    assert l1 > 0.0


def _true_run(seed: int, tol: ModelTolerance, bandwidth: float,
              gaps: float, jitter: float = 0.0) -> tuple[float, float]:
    """A plant that is the nominal model plus a model error as large as the tolerance
    allows (worst case in sign, or random), fed with forces that jump, measured to the
    count with some samples missing, and each sample taken up to ``jitter`` s late.
    Returns the largest |rate error| / bound of each channel after the start-up
    transient."""
    rng = random.Random(seed)
    ob = make(bandwidth, tol=tol, jitter=jitter)
    model = NominalModel(PLANT)
    th, om, x, v = 0.05, 0.0, 0.0, 0.0
    ob.reset(round(th / Q_TH) * Q_TH, 0.0)
    u_prev = u = step = 0.0
    worst_th = worst_x = 0.0
    for k in range(4000):
        # what the observer will use for the period now ending: its estimate's (34) terms
        f1, b1, f2, b2 = model.terms(ob.theta, ob.theta_dot)
        du = 0.5 * abs(u - u_prev)
        g1 = tol.rel_theta * (abs(f1) + abs(b1 * u)) + tol.abs_theta + abs(b1) * du
        g2 = tol.rel_x * (abs(f2) + abs(b2 * u)) + tol.abs_x + abs(b2) * du
        w1 = g1 * (rng.choice((-1.0, 1.0)) if rng.random() < 0.7 else rng.uniform(-1, 1))
        w2 = g2 * (rng.choice((-1.0, 1.0)) if rng.random() < 0.7 else rng.uniform(-1, 1))
        a1, a2 = f1 + b1 * u + w1, f2 + b2 * u + w2
        th, om = th + DT * om + 0.5 * DT * DT * a1, om + DT * a1
        x, v = x + DT * v + 0.5 * DT * DT * a2, v + DT * a2
        j = rng.choice((0.0, jitter, rng.uniform(0.0, jitter)))  # the sample's lateness
        zt = th + j * om + 0.5 * j * j * a1
        zx = x + j * v + 0.5 * j * j * a2
        ob.step(u, round(zt / Q_TH) * Q_TH, round(zx / Q_X) * Q_X, rng.random() >= gaps,
                ob.jitter)
        assert ob.theta_accel == pytest.approx(a1 - w1, abs=1e-9)
        if k > 200:
            worst_th = max(worst_th, abs(om - ob.theta_dot) / ob.theta_dot_bound)
            worst_x = max(worst_x, abs(v - ob.x_dot) / ob.x_dot_bound)
        u_prev = u
        if rng.random() < 0.03:  # a force step (the observer hears of it next sample)
            step = rng.uniform(-40.0, 40.0)
        u = step - (40.0 * th + 8.0 * om)  # and a feedback that keeps the pole up
    return worst_th, worst_x


@pytest.mark.parametrize("seed", range(8))
def test_the_rate_bound_holds_under_any_model_error_within_the_tolerance(seed: int) -> None:
    tol = ModelTolerance(rel_theta=0.6, rel_x=0.3, abs_theta=1.0, abs_x=1.0)
    worst_th, worst_x = _true_run(seed, tol, (50.0, 200.0, 500.0)[seed % 3],
                                  gaps=0.05 if seed % 2 else 0.0,
                                  jitter=0.0005 if seed >= 6 else 0.0)
    assert worst_th <= 1.0 and worst_x <= 1.0
    assert worst_th > 0.2 and worst_x > 0.2  # the bound is not vacuous either


def test_a_force_step_the_model_knows_causes_no_lag_unlike_the_tracking_differentiator() -> None:
    # the paper's plant (the nominal model), an 80 N step from rest: the observer knows the
    # force, the TD only sees the positions
    model = NominalModel(PLANT)
    ob = make(delay=0.0)
    td = TanhTD(TanhGains.table1(), DT)
    ob.reset(0.0, 0.0)
    td.reset(0.0)
    th = om = x = v = 0.0
    err_ob = err_td = 0.0
    u = 80.0
    for _ in range(80):
        f1, b1, f2, b2 = model.terms(th, om)
        a1, a2 = f1 + b1 * u, f2 + b2 * u
        th, om = th + DT * om + 0.5 * DT * DT * a1, om + DT * a1
        x, v = x + DT * v + 0.5 * DT * DT * a2, v + DT * a2
        xm = round(x / Q_X) * Q_X
        ob.step(u, round(th / Q_TH) * Q_TH, xm, True)
        rate = td.rate(xm)
        err_ob = max(err_ob, abs(v - ob.x_dot))
        err_td = max(err_td, abs(v - rate))
    assert v > 6.0  # 80 ms at ~78 m/s²
    assert err_ob < 0.02  # the pole's own motion, one period of discretisation
    assert err_td > 1.0


def test_skipped_periods_are_predicted_so_the_rate_does_not_jump() -> None:
    # a cart at 1 m/s, sampled every period, then once after three periods: advance()
    # predicts the two skipped ones; a plain step would read 3 mm in one period
    ob, naive = make(), make()
    v = 1.0
    for o in (ob, naive):
        o.reset(0.0, 0.0)
    for k in range(1, 100):
        for o in (ob, naive):
            o.step(0.0, 0.0, round(v * k * DT / Q_X) * Q_X, True)
    z = round(v * 102 * DT / Q_X) * Q_X
    assert ob.late_limit > 3 * DT  # (a later one would be predicted over, not corrected with)
    ob.advance(3, 0.0, 0.0, z, True, 3 * DT)
    naive.step(0.0, 0.0, z, True)
    assert ob.x_dot == pytest.approx(v, abs=0.01)
    assert naive.x_dot > v + 0.03  # β/h · 1.5 mm
    assert ob.x_dot_bound > 0.05  # and it says that the sample may be off its instant


def test_the_angle_estimate_follows_the_measurement_through_its_wrap_at_pi() -> None:
    ob = make()
    th = math.pi - 0.05
    ob.reset(th, 0.0)
    omega = 5.0  # rad/s, spinning through ±π
    for _ in range(40):
        th = math.remainder(th + DT * omega, 2 * math.pi)
        ob.step(0.0, th, 0.0, True)
    assert -math.pi <= ob.theta <= math.pi
    assert abs(math.remainder(ob.theta - th, 2 * math.pi)) < 0.01
    assert ob.theta_dot == pytest.approx(omega, rel=0.5)  # not a 2π/h jump


def test_a_sample_too_late_to_bound_is_predicted_over_and_the_bound_stays_finite() -> None:
    # a cart at 0.5 m/s, then a streak of samples each 4 late limits off its instant (a
    # loop overrunning over and over): corrected with, the late term would feed the bound
    # back with gain 2 (2^60 after 60 of them); predicted over, it grows by h·g a period
    ob = make()
    assert ob.late_limit == pytest.approx(late_limit(200.0, DT))
    assert ob.late_limit * 200.0 == pytest.approx(0.65, abs=0.01)  # l1 ≈ 1.54·bandwidth
    v = 0.5
    ob.reset(0.0, 0.0)
    for k in range(1, 300):
        ob.step(0.0, 0.0, round(v * k * DT / Q_X) * Q_X, True)
    regular = ob.x_dot_bound
    for k in range(300, 360):
        ob.step(0.0, 0.0, round(v * k * DT / Q_X) * Q_X, True, 4 * ob.late_limit)
    assert ob.x_dot == pytest.approx(v, abs=0.01)  # predicted: the model knows no force
    assert ob.x_dot_bound <= regular + 60 * DT * 1.0 + 1e-6  # h·abs_x a period, no more
    # a sample just within the limit is corrected with, and its lateness is in the bound
    ob.step(0.0, 0.0, round(v * 361 * DT / Q_X) * Q_X, True, ob.late_limit)
    assert ob.x_dot_bound > 0.5 * v  # late·|v| through l1 ≈ 0.5·|v|, the feedback doubled


@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"jitter": 0.004}, "ModelObserver.jitter = 0.004 s: at most 0.00326 s for poles at 200"),
    ({"bandwidth": 2500.0}, "ModelObserver.bandwidth = 2500.0 rad/s: at most 2/dt = 2000"),
    ({"bandwidth": 0.0}, "ModelObserver.bandwidth = 0.0"),
    ({"delay": 0.002}, "ModelObserver.delay = 0.002 s: at most the period"),
    ({"delay": -1e-4}, "ModelObserver.delay = -0.0001"),
])
def test_parameters_out_of_range_are_refused_by_name(kwargs: dict[str, float],
                                                    fragment: str) -> None:
    with pytest.raises(ValueError, match=None) as info:
        make(**kwargs)
    assert fragment in str(info.value)


@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"rel_theta": 1.0}, "ModelTolerance.rel_theta = 1.0: must be in [0, 1)"),
    ({"rel_x": -0.1}, "ModelTolerance.rel_x = -0.1"),
    ({"abs_x": -1.0}, "ModelTolerance.abs_x = -1.0"),
    ({"abs_theta": math.nan}, "ModelTolerance.abs_theta = nan"),
])
def test_tolerances_out_of_range_are_refused_by_name(kwargs: dict[str, float],
                                                    fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        ModelTolerance(**kwargs)
    assert fragment in str(info.value)

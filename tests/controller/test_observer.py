"""TANH tracking differentiator (4) and disturbance observer (5).

The bounds are derived from the linearised filter, which both share:
``H(s) = k1 / (s² + k2·s + k1)`` with ``k1 = R²·m1·h1`` and ``k2 = R·m2·h2``. For a small
sinusoid of frequency ω the steady tracking error is ``|1 - H(jω)|·A`` (and ``ω·|1 - H|·A``
for the rate). The tests allow 25 % above that for the tanh nonlinearity and Euler's
discretisation, and check that the estimate is not *better* than theory by more than
half, which would mean the test did not exercise the filter.
"""

from __future__ import annotations

import math

import pytest

from controller.observer import TanhDOB, TanhGains, TanhTD

G = TanhGains.table1()
DT = 1e-3


def linear_error_gain(g: TanhGains, w: float) -> float:
    k1 = g.R**2 * g.m1 * g.h1
    k2 = g.R * g.m2 * g.h2
    H = k1 / complex(k1 - w * w, k2 * w)
    return abs(1 - H)


def test_td_tracks_a_sinusoid_and_its_derivative() -> None:
    A, w = 0.1, 2.0
    td = TanhTD(G, DT)
    td.reset(0.0, A * w)
    pos_err, rate_err = [], []
    for k in range(1, 10_001):
        t = k * DT
        x1, x2 = td.update(A * math.sin(w * t))
        if t > 2.0:  # past the start transient
            pos_err.append(abs(x1 - A * math.sin(w * t)))
            rate_err.append(abs(x2 - A * w * math.cos(w * t)))
    theory = linear_error_gain(G, w) * A
    assert max(pos_err) <= 1.25 * theory + DT * A * w  # + one sample of input delay
    assert max(pos_err) >= 0.5 * theory
    assert max(rate_err) <= 1.25 * w * theory + DT * A * w * w
    assert max(rate_err) >= 0.5 * w * theory


def test_td_rate_of_a_ramp_converges_to_the_slope() -> None:
    td = TanhTD(G, DT)
    td.reset(0.0)
    slope = 0.3
    for k in range(1, 3001):
        _, x2 = td.update(slope * k * DT)
    assert x2 == pytest.approx(slope, abs=1e-6)


def _run_dob(n_of_t: object, seconds: float = 10.0) -> tuple[list[float], list[float]]:
    """Plant ẋ = b·u + n(t) with exact rate measurements, observed by one DOB channel."""
    b, u = 0.9, 0.5
    dob = TanhDOB(G, DT)
    x = 0.0
    dob.reset(x)
    ts, errs = [], []
    assert callable(n_of_t)
    for k in range(int(seconds / DT) + 1):
        t = k * DT
        if k:
            # exact integration of the plant over the last period (n evaluated mid-step)
            x += DT * (b * u + n_of_t(t - DT / 2))
            n_hat = dob.update(x)
            ts.append(t)
            errs.append(n_hat - n_of_t(t))
        dob.set_model(b * u)
    return ts, errs


def test_dob_converges_to_a_constant_disturbance() -> None:
    ts, errs = _run_dob(lambda t: 0.5)
    late = [abs(e) for t, e in zip(ts, errs, strict=True) if t > 1.0]
    # Zero steady-state error in theory (H(0) = 1); Euler keeps it to rounding.
    assert max(late) < 1e-6
    assert abs(errs[0]) > 0.4  # it did start from n̂ = 0


def test_dob_tracks_a_sinusoidal_disturbance() -> None:
    A, w = 0.1, 1.0
    ts, errs = _run_dob(lambda t: A * math.sin(w * t))
    late = [abs(e) for t, e in zip(ts, errs, strict=True) if t > 2.0]
    theory = linear_error_gain(G, w) * A
    assert max(late) <= 1.25 * theory + DT * A * w
    assert max(late) >= 0.5 * theory


def test_dob_uses_the_reported_model_not_a_guess() -> None:
    # If the model prediction is wrong by Δ, the DOB converges to n - Δ: the prediction
    # input matters, which is why the loop reports the applied force.
    b, u_applied, u_commanded = 0.9, 0.2, 0.5
    dob = TanhDOB(G, DT)
    x = 0.0
    dob.reset(x)
    for _ in range(5000):
        x += DT * (b * u_applied + 0.3)
        dob.update(x)
        dob.set_model(b * u_commanded)
    assert dob.n_hat == pytest.approx(0.3 - b * (u_commanded - u_applied), abs=1e-6)


@pytest.mark.parametrize("cls", [TanhTD, TanhDOB])
def test_unstable_sample_period_is_rejected(cls: type) -> None:
    with pytest.raises(ValueError, match="too long"):
        cls(G, 0.05)


@pytest.mark.parametrize("field", ["R", "m1", "m2", "h1", "h2"])
def test_bad_gains_are_rejected(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        TanhGains(**{field: -1.0})


def test_rhs_is_the_paper_equations() -> None:
    td = TanhTD(G, DT)
    x1, x2, v = 0.2, -0.3, 0.15
    d1, d2 = td.rhs(x1, x2, v)
    assert d1 == x2
    assert d2 == pytest.approx(
        -(G.R**2) * (G.m1 * math.tanh(G.h1 * (x1 - v)) + G.m2 * math.tanh(G.h2 * x2 / G.R))
    )
    dob = TanhDOB(G, DT)
    xh, nh, xm, fbu = 0.4, 0.05, 0.38, 1.2
    a, b = dob.rhs(xh, nh, xm, fbu)
    assert a == pytest.approx(fbu + nh)
    assert b == pytest.approx(
        -(G.R**2) * (G.m1 * math.tanh(G.h1 * (xh - xm)) + G.m2 * math.tanh(G.h2 * nh / G.R))
    )

"""The odd fractional power and its guarded derivative factor."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from controller.power import DEFAULT_POW_EPS, dpow_factor, odd_ratio, sig_pow

finite = st.floats(-1e6, 1e6, allow_nan=False)
ratios = st.sampled_from([1 / 3, 3 / 5, 19 / 21, 0.5, 1.5])


@given(s=finite, r=ratios)
def test_sig_pow_is_odd(s: float, r: float) -> None:
    assert sig_pow(-s, r) == -sig_pow(s, r)


@given(a=finite, b=finite, r=ratios)
def test_sig_pow_is_monotone(a: float, b: float, r: float) -> None:
    assume(a < b)
    assert sig_pow(a, r) <= sig_pow(b, r)


@given(s=finite, r=ratios)
def test_sig_pow_keeps_the_sign_and_magnitude(s: float, r: float) -> None:
    v = sig_pow(s, r)
    assert math.copysign(1.0, v) == math.copysign(1.0, s) or s == 0.0
    assert abs(v) == pytest.approx(abs(s) ** r)


def test_sig_pow_is_the_real_odd_root() -> None:
    assert sig_pow(-8.0, 1 / 3) == pytest.approx(-2.0)
    assert sig_pow(0.0, 19 / 21) == 0.0


@given(s=finite)
def test_dpow_factor_is_bounded_positive_and_even(s: float) -> None:
    r = 19 / 21
    v = dpow_factor(s, r)
    assert 0.0 < v <= r * DEFAULT_POW_EPS ** (r - 1) * (1 + 1e-12)
    assert dpow_factor(-s, r) == v


@given(s=st.floats(1e-3, 1e3) | st.floats(-1e3, -1e-3))
def test_dpow_factor_is_the_derivative_of_sig_pow_away_from_the_guard(s: float) -> None:
    r = 19 / 21
    h = 1e-6 * abs(s)
    numeric = (sig_pow(s + h, r) - sig_pow(s - h, r)) / (2 * h)
    assert dpow_factor(s, r) == pytest.approx(numeric, rel=1e-6)


def test_dpow_factor_guard_acts_only_below_eps() -> None:
    r = 19 / 21
    assert dpow_factor(0.0, r) == dpow_factor(DEFAULT_POW_EPS / 10, r)
    assert dpow_factor(0.0, r) == pytest.approx(r * DEFAULT_POW_EPS ** (r - 1))
    ten_eps = 10 * DEFAULT_POW_EPS
    assert dpow_factor(ten_eps, r) == pytest.approx(r * ten_eps ** (r - 1))


@pytest.mark.parametrize(("q", "p", "match"), [(2, 21, "odd"), (19, 20, "odd"), (21, 19, "q < p"),
                                                (0, 3, "odd"), (-1, 3, "odd")])
def test_odd_ratio_rejects_what_the_paper_forbids(q: int, p: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        odd_ratio(q, p, "test")


def test_odd_ratio_accepts_table1() -> None:
    assert odd_ratio(19, 21, "Table 1") == 19 / 21

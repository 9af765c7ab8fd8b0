"""The nominal model (34) against an independent Lagrangian derivation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.model import CartPoleParams, NominalModel

PAPER = CartPoleParams.paper()


def lagrange_accels(p: CartPoleParams, th: float, thd: float, u: float) -> tuple[float, float]:
    """Cart-pole with a uniform rod from the Euler-Lagrange equations, solved numerically.

    Coordinates: φ = pole angle from upright, positive leaning towards +x (the textbook
    convention), x = cart position. Mass matrix and right-hand side:
        [m_t,          m_p L cos φ ] [ẍ]   [u + m_p L φ̇² sin φ]
        [m_p L cos φ,  4/3 m_p L²  ] [φ̈] = [m_p g L sin φ     ]
    The paper's angle is θ = -φ (positive when leaning towards -x).
    """
    phi, phid = -th, -thd
    M = np.array(
        [[p.m_t, p.m_p * p.L * math.cos(phi)],
         [p.m_p * p.L * math.cos(phi), 4.0 / 3.0 * p.m_p * p.L**2]]
    )
    rhs = np.array([u + p.m_p * p.L * phid**2 * math.sin(phi), p.m_p * p.g * p.L * math.sin(phi)])
    xdd, phidd = np.linalg.solve(M, rhs)
    return -phidd, xdd


@settings(max_examples=200, deadline=None)
@given(
    th=st.floats(-math.pi, math.pi),
    thd=st.floats(-20, 20),
    u=st.floats(-100, 100),
)
def test_34_matches_lagrangian_uniform_rod(th: float, thd: float, u: float) -> None:
    f1, b1, f2, b2 = NominalModel(PAPER).terms(th, thd)
    thdd, xdd = lagrange_accels(PAPER, th, thd, u)
    assert f1 + b1 * u == pytest.approx(thdd, rel=1e-9, abs=1e-9)
    assert f2 + b2 * u == pytest.approx(xdd, rel=1e-9, abs=1e-9)


def test_sign_convention_positive_force_accelerates_x1_positively() -> None:
    _, b1, _, b2 = NominalModel(PAPER).terms(0.0, 0.0)
    assert b1 > 0 and b2 > 0
    f1, _, _, _ = NominalModel(PAPER).terms(0.1, 0.0)
    assert f1 > 0  # upright is unstable: a positive lean grows


def test_linearised_matches_numerical_jacobian() -> None:
    model = NominalModel(PAPER)
    A, B = model.linearised()
    h = 1e-6

    def accel(x1: float, x2: float, u: float) -> tuple[float, float]:
        f1, b1, f2, b2 = model.terms(x1, x2)
        return f1 + b1 * u, f2 + b2 * u

    for col, (dx1, dx2) in ((0, (h, 0.0)), (1, (0.0, h))):
        plus = accel(dx1, dx2, 0.0)
        minus = accel(-dx1, -dx2, 0.0)
        assert A[1][col] == pytest.approx((plus[0] - minus[0]) / (2 * h), rel=1e-6, abs=1e-9)
        assert A[3][col] == pytest.approx((plus[1] - minus[1]) / (2 * h), rel=1e-6, abs=1e-9)
    assert B[1] == pytest.approx(accel(0.0, 0.0, 1.0)[0])
    assert B[3] == pytest.approx(accel(0.0, 0.0, 1.0)[1])


@pytest.mark.parametrize("field", ["m_c", "m_p", "L", "g"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_params_are_rejected_with_the_field_name(field: str, bad: float) -> None:
    with pytest.raises(ValueError, match=field):
        CartPoleParams(**{field: bad})

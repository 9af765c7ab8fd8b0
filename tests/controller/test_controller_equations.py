"""Each equation of the controllers against an independent evaluation.

``paper_*`` below re-derive (9)-(19), (35) and (36) straight from the paper's text with
numpy and without the package's helpers, so the package is checked against the paper,
not against itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.contract import Measurement
from controller.hierarchical import DOSHFTSMParams, HFTSMParams, HierarchicalSMC, HSMParams
from controller.model import CartPoleParams
from controller.registry import NAMES, make_controller

P = CartPoleParams.paper()
DT = 1e-3


def paper_34(x1: float, x2: float) -> tuple[float, float, float, float]:
    mc, mp, L, g = P.m_c, P.m_p, P.L, P.g
    mt = mc + mp
    den = 4 / 3 * mt - mp * np.cos(x1) ** 2
    f1 = (mt * g * np.sin(x1) - mp * L * np.sin(x1) * np.cos(x1) * x2**2) / (L * den)
    b1 = np.cos(x1) / (L * den)
    f2 = (-4 / 3 * mp * L * x2**2 * np.sin(x1) + mp * g * np.sin(x1) * np.cos(x1)) / den
    b2 = 4 / (3 * den)
    return f1, b1, f2, b2


def odd_pow(s: float, r: float) -> float:
    return float(np.sign(s) * np.abs(s) ** r)


def paper_doshftsm(p: DOSHFTSMParams, x: list[float], I1: float, I3: float, n1h: float,
                   n2h: float) -> dict[str, float]:
    x1, x2, x3, x4 = x
    f1, b1, f2, b2 = paper_34(x1, x2)
    r1, r2 = p.q1 / p.p1, p.q2 / p.p2
    s1 = x1 + p.lam1 * I1  # (9)
    s1d = x2 + p.lam1 * x1
    s2 = x3 + p.lam2 * I3
    s2d = x4 + p.lam2 * x3
    S1 = p.alpha1 * s1 + p.beta1 * odd_pow(s1, r1) + s1d  # (10)
    S2 = p.alpha2 * s2 + p.beta2 * odd_pow(s2, r2) + s2d
    ueq1 = -(f1 + n1h + p.lam1 * x2 + s1d * (p.alpha1 + p.beta1 * r1 * abs(s1) ** (r1 - 1))) / b1
    ueq2 = -(f2 + n2h + p.lam2 * x4 + s2d * (p.alpha2 + p.beta2 * r2 * abs(s2) ** (r2 - 1))) / b2
    S = p.a1 * S1 + p.a2 * S2  # (14)
    Minf = max(abs(S1), abs(S2))
    reach = (p.k1 * abs(S) ** p.c1 * np.sign(S) + p.k2 * abs(S) ** p.c2 * np.sign(S)) * (
        1 + 2 * Minf)
    D = p.a1 * b1 + p.a2 * b2
    usw = (p.a1 * b1 * ueq2 + p.a2 * b2 * ueq1 + reach) / (-D)  # (18)
    u19 = (p.a1 * b1 * ueq1 + p.a2 * b2 * ueq2 - reach) / D  # (19)
    return {"s1": s1, "s2": s2, "S_sosl1": S1, "S_sosl2": S2, "S": S, "u_eq1": ueq1,
            "u_eq2": ueq2, "u_sw": usw, "u19": u19, "denom": D}


def paper_hsm(p: HSMParams, x: list[float]) -> dict[str, float]:
    x1, x2, x3, x4 = x
    f1, b1, f2, b2 = paper_34(x1, x2)
    s1 = p.alpha1 * x1 + x2  # (35)
    s2 = p.alpha2 * x3 + x4
    S = p.a1 * s1 + p.a2 * s2
    ueq1 = -(f1 + p.alpha1 * x2) / b1
    ueq2 = -(f2 + p.alpha2 * x4) / b2
    usw = (p.a1 * b1 * ueq2 + p.a2 * b2 * ueq1 + p.rho * S + p.w * np.sign(S)) / (
        -(p.a1 * b1 + p.a2 * b2))
    return {"S_sosl1": s1, "S_sosl2": s2, "S": S, "u_eq1": ueq1, "u_eq2": ueq2, "u_sw": usw,
            "u": ueq1 + ueq2 + usw}


def paper_hftsm(p: HFTSMParams, x: list[float]) -> dict[str, float]:
    x1, x2, x3, x4 = x
    f1, b1, f2, b2 = paper_34(x1, x2)
    r1, r2 = p.q1 / p.p1, p.q2 / p.p2
    s1 = p.alpha1 * x1 + p.beta1 * odd_pow(x1, r1) + x2  # (36)
    s2 = p.alpha2 * x3 + p.beta2 * odd_pow(x3, r2) + x4
    S = p.a1 * s1 + p.a2 * s2
    ueq1 = (f1 + x2 * (p.alpha1 + p.beta1 * r1 * abs(x1) ** (r1 - 1))) / (-b1)
    # (36) prints u_eq2 without its minus sign; (35) and the derivation of (19) need it.
    ueq2 = -(f2 + x4 * (p.alpha2 + p.beta2 * r2 * abs(x3) ** (r2 - 1))) / b2
    usw = (p.a1 * b1 * ueq2 + p.a2 * b2 * ueq1 + p.rho * S + p.w * np.sign(S)) / (
        -(p.a1 * b1 + p.a2 * b2))
    return {"S_sosl1": s1, "S_sosl2": s2, "S": S, "u_eq1": ueq1, "u_eq2": ueq2, "u_sw": usw,
            "u": ueq1 + ueq2 + usw}


# States away from the guards (|x1| < 40°, |s| > 1e-3) so the paper's formulas apply as is.
angle = st.floats(-0.7, 0.7)
pos = st.floats(-0.5, 0.5).filter(lambda v: abs(v) > 1e-3)
rate = st.floats(-3, 3)
small = st.floats(-0.5, 0.5)


@settings(max_examples=150, deadline=None)
@given(x1=angle.filter(lambda v: abs(v) > 1e-2), x2=rate, x3=pos, x4=rate, I1=small, I3=small,
       n1=small, n2=small)
def test_doshftsm_equations_9_to_19(x1: float, x2: float, x3: float, x4: float, I1: float,
                                    I3: float, n1: float, n2: float) -> None:
    p = DOSHFTSMParams.table1()
    ctrl = p.build(P, DT)
    assert isinstance(ctrl, HierarchicalSMC)
    cmd = ctrl.law(x1, x2, x3, x4, I1, I3, n1, n2)
    ref = paper_doshftsm(p, [x1, x2, x3, x4], I1, I3, n1, n2)
    for k in ("s1", "s2", "S_sosl1", "S_sosl2", "S", "u_eq1", "u_eq2", "u_sw", "denom"):
        assert getattr(cmd, k) == pytest.approx(ref[k], rel=1e-9, abs=1e-9), k
    # (19) equals (13) = u_eq1 + u_eq2 + u_sw with the parts from (11), (12), (18)
    assert cmd.u == pytest.approx(ref["u19"], rel=1e-9, abs=1e-9)
    assert cmd.u == pytest.approx(ref["u_eq1"] + ref["u_eq2"] + ref["u_sw"], rel=1e-8, abs=1e-8)
    assert (cmd.n1_hat, cmd.n2_hat) == (n1, n2)
    assert not cmd.singular


@settings(max_examples=150, deadline=None)
@given(x1=angle.filter(lambda v: abs(v) > 1e-2), x2=rate, x3=pos, x4=rate)
def test_baselines_equations_35_and_36(x1: float, x2: float, x3: float, x4: float) -> None:
    for params, ref_fn in ((HSMParams.table1(), paper_hsm), (HFTSMParams.table1(), paper_hftsm)):
        ctrl = params.build(P, DT)
        assert isinstance(ctrl, HierarchicalSMC)
        cmd = ctrl.law(x1, x2, x3, x4, 0.0, 0.0, 0.0, 0.0)
        ref = ref_fn(params, [x1, x2, x3, x4])  # type: ignore[operator]
        for k in ("S_sosl1", "S_sosl2", "S", "u_eq1", "u_eq2", "u_sw", "u"):
            assert getattr(cmd, k) == pytest.approx(ref[k], rel=1e-9, abs=1e-9), (params, k)


def _surface_trajectory(name: str, with_disturbance: bool) -> tuple[np.ndarray, ...]:
    """Closed loop with a perfect observer (n̂ = n): integrate plant + integrals with RK4
    and return t, S, S_sosl1, S_sosl2 sampled on the step grid."""
    ctrl = make_controller(name, P, DT)
    assert isinstance(ctrl, HierarchicalSMC)
    has_dob = name == "doshftsm"
    h = 1e-4

    def n_true(t: float, x: list[float]) -> tuple[float, float]:
        if not with_disturbance:
            return 0.0, 0.0
        d = 0.0873 * math.sin(t)
        return 0.1 * math.sin(x[0]) + d, 0.1 * math.sin(x[2]) + d

    def rhs(t: float, X: list[float]) -> tuple[list[float], tuple[float, float, float]]:
        x1, x2, x3, x4, I1, I3 = X
        n1, n2 = n_true(t, X)
        nh1, nh2 = (n1, n2) if has_dob else (0.0, 0.0)
        cmd = ctrl.law(x1, x2, x3, x4, I1, I3, nh1, nh2)
        f1, b1, f2, b2 = (float(v) for v in paper_34(x1, x2))
        return ([x2, f1 + b1 * cmd.u + n1, x4, f2 + b2 * cmd.u + n2, x1, x3],
                (cmd.S, cmd.S_sosl1, cmd.S_sosl2))

    X = [-0.3, 0.0, 0.1, 0.0, 0.0, 0.0]
    rows = []
    for k in range(int(1.5 / h)):
        t = k * h
        k1, out = rhs(t, X)
        rows.append((t, *out))
        k2, _ = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(X, k1, strict=True)])
        k3, _ = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(X, k2, strict=True)])
        k4, _ = rhs(t + h, [a + h * b for a, b in zip(X, k3, strict=True)])
        X = [a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(X, k1, k2, k3, k4,
                                                                           strict=True)]
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]


def test_doshftsm_surface_follows_reaching_law_15_with_a_perfect_observer() -> None:
    p = DOSHFTSMParams.table1()
    t, S, S1, S2 = _surface_trajectory("doshftsm", with_disturbance=True)
    dS = np.gradient(S, t)
    Minf = np.maximum(np.abs(S1), np.abs(S2))
    law = -(p.k1 * np.abs(S) ** p.c1 * np.sign(S) + p.k2 * np.abs(S) ** p.c2 * np.sign(S)) * (
        1 + 2 * Minf)
    sel = np.abs(S) > 1e-2  # the finite-time law is not differentiable at S = 0
    sel[:2] = sel[-2:] = False
    assert sel.sum() > 100  # the reaching phase is really covered
    np.testing.assert_allclose(dS[sel], law[sel], rtol=1e-3, atol=1e-4)
    # and S reaches zero in finite time, as Theorem 2 says (up to the disturbance-free bound)
    assert np.max(np.abs(S[t > 1.0])) < 1e-6


@pytest.mark.parametrize(("name", "params"), [("hsm", HSMParams.table1()),
                                              ("hftsm", HFTSMParams.table1())])
def test_baseline_surface_follows_exponential_reaching_law(name: str, params: HSMParams) -> None:
    t, S, _, _ = _surface_trajectory(name, with_disturbance=False)
    dS = np.gradient(S, t)
    law = -params.rho * S - params.w * np.sign(S)
    sel = np.abs(S) > 1e-2
    sel[:2] = sel[-2:] = False
    assert sel.sum() > 100
    np.testing.assert_allclose(dS[sel], law[sel], rtol=1e-3, atol=1e-4)


finite_state = st.tuples(st.floats(-20, 20), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3),
                         st.floats(-1e3, 1e3))


@settings(max_examples=300, deadline=None)
@given(a=finite_state, b=finite_state, name=st.sampled_from(NAMES),
       vel=st.sampled_from(["td", "measured"]))
def test_every_controller_returns_a_finite_force_for_finite_states(
    a: tuple[float, ...], b: tuple[float, ...], name: str, vel: str
) -> None:
    ctrl = make_controller(name, P, DT, vel)
    ma = Measurement(a[0], a[2], a[1], a[3])
    mb = Measurement(b[0], b[2], b[1], b[3])
    ctrl.reset(ma)
    for m in (ma, mb, mb):
        cmd = ctrl.update(m)
        assert math.isfinite(cmd.u), cmd
        if name != "lqr":
            assert all(math.isfinite(v) for v in cmd[:-1]), cmd


SINGULAR = math.acos(4 * P.L / 3)  # where a1·b1 + a2·b2 = 0 for Table 1's a1 = -1, a2 = 1


@pytest.mark.parametrize("name", ["hsm", "hftsm", "doshftsm"])
@pytest.mark.parametrize("offset", [0.0, 1e-12, -1e-12, 1e-4, -1e-4])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_near_singular_denominator_is_guarded_and_reported(name: str, offset: float,
                                                           sign: float) -> None:
    ctrl = make_controller(name, P, DT)
    m = Measurement(sign * (SINGULAR + offset), 0.1, 0.3, 0.2)
    ctrl.reset(m)
    cmd = ctrl.update(m)
    assert cmd.singular
    assert abs(cmd.denom) < ctrl.denom_min  # type: ignore[attr-defined]
    assert math.isfinite(cmd.u)
    # the guard bounds |u| by the numerator over the floor
    assert cmd.u == pytest.approx(cmd.u_eq1 + cmd.u_eq2 + cmd.u_sw, rel=1e-9, abs=1e-6)


def test_singular_angle_is_where_the_paper_readme_says() -> None:
    assert math.degrees(SINGULAR) == pytest.approx(48.19, abs=0.01)
    ctrl = make_controller("doshftsm", P, DT)
    assert isinstance(ctrl, HierarchicalSMC)
    upright = ctrl.law(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    start_s2 = ctrl.law(math.radians(45), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not start_s2.singular  # scenario 2's start is close to it, but outside the guard
    assert abs(start_s2.denom) < 0.15 * abs(upright.denom)

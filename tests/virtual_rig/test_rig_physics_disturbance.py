"""Disturbances: the truth exposure (n1, n2) equals the paper's formulas, and the plant
under a scenario follows the paper's disturbed model (3).

b1, b2 below are written out from (34) in the test, so that a wrong b in the plant
cannot hide behind itself.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from controller.model import CartPoleParams, NominalModel
from virtual_rig.disturbance import PaperScenario
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import load_profile
from virtual_rig.state import RigState

PAPER = load_profile("paper")
RIG = load_profile("rig")


def _b(profile_name: str, x1: float) -> tuple[float, float]:
    """(b1, b2) of (34) for a profile's masses, rad/(s²·N) and m/(s²·N)."""
    mech = load_profile(profile_name).mechanics
    m_t = mech.m_c + mech.m_p
    den = 4.0 / 3.0 * m_t - mech.m_p * math.cos(x1) ** 2
    return math.cos(x1) / (mech.L * den), 4.0 / (3.0 * den)


def _truth(plant: CartPolePlant, t: float, x1: float, x2: float, x3: float, x4: float) -> RigState:
    plant.reset(theta=x1, omega=x2, x=x3, v=x4, t=t)
    return plant.state()


states = dict(
    t=st.floats(0.0, 20.0),
    x1=st.floats(-3.0, 3.0),
    x2=st.floats(-10.0, 10.0),
    x3=st.floats(-2.0, 2.0),
    x4=st.floats(-3.0, 3.0),
)


@settings(max_examples=100, deadline=None)
@given(**states)
def test_scenario_1_truth_is_the_paper_formula(
    t: float, x1: float, x2: float, x3: float, x4: float
) -> None:
    plant = CartPolePlant(PAPER)
    plant.set_scenario(PaperScenario.by_number(1))
    s = _truth(plant, t, x1, x2, x3, x4)
    assert s.n1 == pytest.approx(0.0873 * math.sin(t) + 0.1 * math.sin(x1), abs=1e-12)
    assert s.n2 == pytest.approx(0.0873 * math.sin(t) + 0.1 * math.sin(x3), abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(**states)
def test_scenario_2_truth_is_the_paper_formula_with_the_matched_force(
    t: float, x1: float, x2: float, x3: float, x4: float
) -> None:
    plant = CartPolePlant(PAPER)
    plant.set_scenario(PaperScenario.by_number(2))
    s = _truth(plant, t, x1, x2, x3, x4)
    b1, b2 = _b("paper", x1)
    force = 5.0 * math.sin(t) if t < 5.0 else 0.0
    assert s.n1 == pytest.approx(0.1 * math.sin(t) + 0.1 * math.cos(x1) + b1 * force, abs=1e-12)
    assert s.n2 == pytest.approx(0.1 * math.sin(t) + 0.5 * math.sin(x3) + b2 * force, abs=1e-12)


def test_scenario_2_force_stops_at_five_seconds() -> None:
    plant = CartPolePlant(PAPER)
    plant.set_scenario(PaperScenario.scenario_2())
    before = _truth(plant, 4.999, 0.0, 0.0, 0.0, 0.0)
    after = _truth(plant, 5.001, 0.0, 0.0, 0.0, 0.0)
    b1, _ = _b("paper", 0.0)
    assert before.n1 - 0.1 * math.sin(4.999) - 0.1 == pytest.approx(b1 * 5 * math.sin(4.999))
    assert after.n1 == pytest.approx(0.1 * math.sin(5.001) + 0.1)


@settings(max_examples=50, deadline=None)
@given(F=st.floats(-20.0, 20.0), tau=st.floats(-1.0, 1.0), **states)
def test_external_force_and_torque_enter_through_the_mass_matrix(
    F: float, tau: float, t: float, x1: float, x2: float, x3: float, x4: float
) -> None:
    plant = CartPolePlant(PAPER)
    plant.set_cart_force(lambda t_, th, om, x, v: F * math.cos(t_))  # a time callable
    plant.set_pole_torque(tau)  # a set value
    s = _truth(plant, t, x1, x2, x3, x4)
    b1, b2 = _b("paper", x1)
    mech = PAPER.mechanics
    m_t = mech.m_c + mech.m_p
    # torque column of M⁻¹: (m_t, m_p L cos θ) / det M
    det = mech.m_p * mech.L**2 * (4.0 / 3.0 * m_t - mech.m_p * math.cos(x1) ** 2)
    expected1 = b1 * F * math.cos(t) + m_t * tau / det
    expected2 = b2 * F * math.cos(t) + mech.m_p * mech.L * math.cos(x1) * tau / det
    assert s.n1 == pytest.approx(expected1, rel=1e-9, abs=1e-12)
    assert s.n2 == pytest.approx(expected2, rel=1e-9, abs=1e-12)


def test_rig_friction_appears_in_the_truth() -> None:
    """The rig's friction is part of n: cart friction via b, pivot friction via M⁻¹."""
    plant = CartPolePlant(RIG)
    x1, x2, x4 = 0.3, 1.5, 0.02
    s = _truth(plant, 0.0, x1, x2, 0.1, x4)
    fr, mech = RIG.friction, RIG.mechanics
    b1, b2 = _b("rig", x1)
    cart = -fr.cart_viscous * x4 - fr.cart_coulomb * math.tanh(x4 / fr.coulomb_v_eps)
    m_t = mech.m_c + mech.m_p
    det = mech.m_p * mech.L**2 * (4.0 / 3.0 * m_t - mech.m_p * math.cos(x1) ** 2)
    pivot = -fr.pivot_viscous * x2
    assert s.n1 == pytest.approx(b1 * cart + m_t * pivot / det, rel=1e-12)
    assert s.n2 == pytest.approx(b2 * cart + mech.m_p * mech.L * math.cos(x1) * pivot / det)


def test_scenario_trajectory_follows_the_papers_disturbed_model() -> None:
    """Paper profile + scenario 2 + a force input: the plant's trajectory matches a tight
    independent solution of (3) with (34) and the scenario's n1, n2."""
    model = NominalModel(CartPoleParams.paper())

    def u(t: float) -> float:
        return 2.0 * math.sin(3.0 * t)

    def rhs(t: float, y: list[float]) -> list[float]:
        x1, x2, x3, x4 = y
        f1, b1, f2, b2 = model.terms(x1, x2)
        fd = 5.0 * math.sin(t)  # t < 5 throughout
        n1 = 0.1 * math.sin(t) + 0.1 * math.cos(x1)
        n2 = 0.1 * math.sin(t) + 0.5 * math.sin(x3)
        return [x2, f1 + b1 * (u(t) + fd) + n1, x4, f2 + b2 * (u(t) + fd) + n2]

    x0 = [-45 / 57.3, 0.0, 0.0, 0.0]
    T, dt = 3.0, 1e-3
    ref = solve_ivp(rhs, (0.0, T), x0, method="DOP853", rtol=1e-11, atol=1e-12, dense_output=True)
    plant = CartPolePlant(PAPER)
    plant.set_scenario(PaperScenario.scenario_2())
    plant.reset(theta=x0[0])
    # ideal actuator: a time-varying u needs fine command updates to be comparable
    worst = 0.0
    for k in range(round(T / dt)):
        plant.step(dt, u((k + 0.5) * dt) / PAPER.actuator.K_f)  # midpoint ZOH, current in A
        y = ref.sol(plant.t)
        worst = max(worst, max(abs(a - b) for a, b in zip(plant.q, y, strict=True)))
    # the only mismatch is the ZOH of u at 1 ms (an O(dt²) effect per period)
    assert worst < 1e-4
    assert abs(plant.q[0] - x0[0]) > 0.5  # the pole moved a lot: not a trivial comparison

"""The rig's rigid-body plant against physics and against the paper's (34).

The plant was derived independently of ``controller/``; these tests are where the two
meet. Both use the paper's sign convention (θ positive leaning towards −x, a positive
cart force accelerating θ positively), so the mapping between them is the identity:
x1 = θ, x2 = θ̇, x3 = x_c, x4 = ẋ_c, u = motor force in N.
"""

from __future__ import annotations

import math
from dataclasses import replace

from hypothesis import given, settings
from hypothesis import strategies as st

from controller.model import CartPoleParams, NominalModel
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import MechanicsParams, load_profile

PAPER = load_profile("paper")

angles = st.floats(-2 * math.pi, 2 * math.pi)
rates = st.floats(-30.0, 30.0)
positions = st.floats(-2.0, 2.0)
speeds = st.floats(-5.0, 5.0)
forces = st.floats(-100.0, 100.0)


def _close(a: float, b: float, tol: float = 1e-9) -> bool:
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


@settings(max_examples=300, deadline=None)
@given(th=angles, om=rates, x=positions, v=speeds, u=forces)
def test_accelerations_equal_paper_34_at_random_states(
    th: float, om: float, x: float, v: float, u: float
) -> None:
    plant = CartPolePlant(PAPER)
    f1, b1, f2, b2 = NominalModel(CartPoleParams.paper()).terms(th, om)
    th_dd, x_dd = plant.accelerations(th, om, x, v, u)
    assert _close(th_dd, f1 + b1 * u), (th_dd, f1 + b1 * u)
    assert _close(x_dd, f2 + b2 * u), (x_dd, f2 + b2 * u)


@settings(max_examples=100, deadline=None)
@given(
    m_c=st.floats(0.2, 5.0),
    m_p=st.floats(0.01, 2.0),
    L=st.floats(0.05, 1.5),
    g=st.floats(1.0, 20.0),
    th=angles,
    om=rates,
    u=forces,
)
def test_accelerations_equal_paper_34_for_other_masses(
    m_c: float, m_p: float, L: float, g: float, th: float, om: float, u: float
) -> None:
    profile = replace(PAPER, mechanics=MechanicsParams(m_c=m_c, m_p=m_p, L=L, g=g))
    f1, b1, f2, b2 = NominalModel(CartPoleParams(m_c=m_c, m_p=m_p, L=L, g=g)).terms(th, om)
    th_dd, x_dd = CartPolePlant(profile).accelerations(th, om, 0.1, 0.2, u)
    assert _close(th_dd, f1 + b1 * u)
    assert _close(x_dd, f2 + b2 * u)


def test_positive_force_accelerates_theta_positively_near_upright() -> None:
    plant = CartPolePlant(PAPER)
    th_dd, x_dd = plant.accelerations(0.0, 0.0, 0.0, 0.0, 1.0)
    assert th_dd > 0.0 and x_dd > 0.0


def test_energy_is_conserved_without_friction_or_input() -> None:
    """10 s of a large swing with cart motion: relative energy error below 1e-6.

    Energy is referred to the hanging position (V = m_p g L (1 + cos θ)) so that it is
    positive and the relative error means something.
    """
    plant = CartPolePlant(PAPER)  # ideal actuator, zero command, no friction, no stops
    plant.reset(theta=0.5, omega=1.0, x=0.0, v=0.3)
    mech = PAPER.mechanics
    offset = mech.m_p * mech.g * mech.L
    E0 = plant.mechanical_energy() + offset
    thetas = []
    worst = 0.0
    for _ in range(10_000):
        plant.step(1e-3, 0.0)
        worst = max(worst, abs(plant.mechanical_energy() + offset - E0) / E0)
        thetas.append(plant.q[0])
    assert worst < 1e-6
    # the test exercised a non-trivial motion: the pole swung through the bottom
    assert max(thetas) > math.pi


def test_horizontal_momentum_is_conserved_without_friction_or_input() -> None:
    """No horizontal external force: p = m_t ẋ_c − m_p L cos θ·θ̇ is constant."""
    plant = CartPolePlant(PAPER)
    plant.reset(theta=1.0, omega=-2.0, v=0.4)
    mech = PAPER.mechanics

    def momentum() -> float:
        th, om, _, v = plant.q
        return (mech.m_c + mech.m_p) * v - mech.m_p * mech.L * math.cos(th) * om

    p0 = momentum()
    for _ in range(3000):
        plant.step(1e-3, 0.0)
        assert abs(momentum() - p0) < 1e-9


def test_true_disturbance_is_what_exceeds_the_nominal_dynamics() -> None:
    """With friction, stops and a scenario on, n = q̈ − (f' + b·F) computed via (34)."""
    from virtual_rig.disturbance import PaperScenario

    rig = load_profile("rig")
    plant = CartPolePlant(rig)
    plant.set_scenario(PaperScenario.scenario_2())
    plant.set_cart_force(lambda t, th, om, x, v: 0.3 * math.cos(3 * t))
    plant.set_pole_torque(0.01)
    plant.reset(theta=0.2, omega=0.5, x=0.41, v=-0.3, t=1.3)  # in contact with +x stop
    plant.step(1e-3, 0.5)
    s = plant.state()
    assert s.contact
    mech = rig.mechanics
    f1, b1, f2, b2 = NominalModel(CartPoleParams(mech.m_c, mech.m_p, mech.L, mech.g)).terms(
        s.theta, s.omega
    )
    th_dd, x_dd = plant.accelerations(s.theta, s.omega, s.x, s.v, s.force)
    assert _close(s.n1, th_dd - f1 - b1 * s.force)
    assert _close(s.n2, x_dd - f2 - b2 * s.force)
    assert abs(s.n2) > 1.0  # the stop's push dominates: the test is not comparing zeros

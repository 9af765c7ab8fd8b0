"""Cart Coulomb and viscous friction, pivot viscous friction.

The pole hangs (θ = π) in these tests so that gravity does not drive the cart. Two
exact balance laws are used:

* horizontal momentum p = m_t ẋ_c − m_p L cos θ·θ̇ changes only by horizontal external
  forces: dp/dt = F_ext − b_c ẋ_c − F_c tanh(ẋ_c / v_eps);
* mechanical energy changes by the friction power: dE/dt = −b_c ẋ_c² − b_p θ̇² (no
  Coulomb, no input).
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import FrictionParams, TrackParams, load_profile

RIG = load_profile("rig")
ENDLESS = replace(RIG, track=TrackParams(end_stops=False))  # friction alone, no stop in reach
MECH = RIG.mechanics
FR = RIG.friction


def _momentum(plant: CartPolePlant) -> float:
    th, om, _, v = plant.q
    return (MECH.m_c + MECH.m_p) * v - MECH.m_p * MECH.L * math.cos(th) * om


def test_coulomb_friction_holds_the_cart_under_a_force_below_breakaway() -> None:
    plant = CartPolePlant(RIG)
    plant.reset(theta=math.pi)
    force = 0.5 * FR.cart_coulomb
    plant.set_cart_force(force)
    # The smoothed law lets the cart creep at v_eps·atanh(F / F_c) at most; the pole,
    # set swinging by the start, makes the cart sway around that by a fraction of it.
    creep = FR.coulomb_v_eps * math.atanh(force / FR.cart_coulomb)
    for _ in range(2000):  # 2 s
        plant.step(1e-3, 0.0)
        assert 0.0 <= plant.q[3] <= creep * 1.01
    assert plant.q[2] <= 2.0 * creep  # 0.55 mm in 2 s for the rig profile
    assert plant.q[3] > 0.5 * creep  # it does creep (it is a smoothed law, not a lock)


def test_force_above_breakaway_moves_the_cart_against_viscous_drag() -> None:
    plant = CartPolePlant(RIG)
    plant.reset(theta=math.pi)
    force = 1.5 * FR.cart_coulomb
    plant.set_cart_force(force)
    t_end = 2.0
    for _ in range(2000):
        plant.step(1e-3, 0.0)
    # rigid-body estimate with the pole swinging along: (F − F_c)/b·(1 − e^(−b t / m_t))
    m_t = MECH.m_c + MECH.m_p
    expected = (force - FR.cart_coulomb) / FR.cart_viscous
    expected *= 1.0 - math.exp(-FR.cart_viscous * t_end / m_t)
    assert plant.q[3] == pytest.approx(expected, rel=0.02)


def test_momentum_balance_with_coulomb_friction() -> None:
    """p(t) − p(0) = ∫ (F_ext − b ẋ − F_c tanh(ẋ / v_eps)) dt, with a sliding start."""
    plant = CartPolePlant(RIG)
    plant.reset(theta=math.pi, v=0.05)
    plant.set_cart_force(0.05)
    dt = 1e-4
    p0 = _momentum(plant)
    impulse = 0.0
    rate_prev = 0.05 - FR.cart_viscous * 0.05 - FR.cart_coulomb * math.tanh(0.05 / FR.coulomb_v_eps)
    for _ in range(5000):  # 0.5 s: the cart slides, then stops
        plant.step(dt, 0.0)
        v = plant.q[3]
        rate = 0.05 - FR.cart_viscous * v - FR.cart_coulomb * math.tanh(v / FR.coulomb_v_eps)
        impulse += 0.5 * dt * (rate_prev + rate)
        rate_prev = rate
    assert _momentum(plant) - p0 == pytest.approx(impulse, abs=1e-6)
    # the dry friction stopped it: sliding time ≈ m_t v0 / (F_c − F) = 0.35 s
    assert abs(plant.q[3]) < 2.0 * FR.coulomb_v_eps


def test_cart_viscous_friction_decays_momentum_exactly() -> None:
    """Viscous only: p(t) + b_c x(t) is constant, and the speed decays like e^(−b t / m_t)."""
    viscous = replace(
        ENDLESS, friction=FrictionParams(FR.cart_viscous, 0.0, FR.coulomb_v_eps, 0.0)
    )
    plant = CartPolePlant(viscous)
    plant.reset(theta=math.pi, v=0.2)
    invariant0 = _momentum(plant) + FR.cart_viscous * plant.q[2]
    for _ in range(3000):  # 3 s
        plant.step(1e-3, 0.0)
        assert _momentum(plant) + FR.cart_viscous * plant.q[2] == pytest.approx(
            invariant0, abs=1e-12
        )
    # ẋ_c = p / m_t up to the small sway of the pole, so p decays nearly exponentially
    m_t = MECH.m_c + MECH.m_p
    assert _momentum(plant) == pytest.approx(
        m_t * 0.2 * math.exp(-FR.cart_viscous * 3.0 / m_t), rel=1e-4
    )


def test_viscous_friction_dissipates_exactly_its_power() -> None:
    """Cart and pivot viscous friction: E(t) − E(0) = −∫ (b_c ẋ² + b_p θ̇²) dt."""
    viscous = replace(
        ENDLESS, friction=FrictionParams(FR.cart_viscous, 0.0, FR.coulomb_v_eps, FR.pivot_viscous)
    )
    plant = CartPolePlant(viscous)
    plant.reset(theta=math.pi - 1.0, v=0.3)  # a big swing from one side, cart sliding
    dt = 1e-4

    def power() -> float:
        _, om, _, v = plant.q
        return FR.cart_viscous * v * v + FR.pivot_viscous * om * om

    E0 = plant.mechanical_energy()
    dissipated = 0.0
    p_prev = power()
    for _ in range(30_000):  # 3 s
        plant.step(dt, 0.0)
        p_now = power()
        dissipated += 0.5 * dt * (p_prev + p_now)
        p_prev = p_now
    assert dissipated > 0.01  # a visible loss (J)
    assert E0 - plant.mechanical_energy() == pytest.approx(dissipated, rel=1e-5)

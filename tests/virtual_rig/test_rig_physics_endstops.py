"""Track end stops: bounded penetration, no teleport, bounce or rest, accurate refinement.

Penetration bounds come from energy: the stop's spring energy ½ k p² at maximum
penetration cannot exceed the work the motor has done plus what gravity can release
(at most 2 m_p g L) plus the initial kinetic energy; friction and the stop's damper
only take energy out.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import pytest

from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import FrictionParams, IntegratorParams, TrackParams, load_profile

RIG = load_profile("rig")
X_MAX = RIG.track.x_max
K = RIG.track.k_stop
MECH = RIG.mechanics
F_PEAK = RIG.actuator.K_f * RIG.actuator.i_peak


def _penetration_bound(work: float) -> float:
    """Largest p with ½ k p² <= work + F_peak·p (the motor keeps pushing while it sinks in)."""
    return (F_PEAK + math.sqrt(F_PEAK**2 + 2.0 * K * work)) / K


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_driving_into_the_stop_keeps_the_cart_near_x_max(direction: float) -> None:
    plant = CartPolePlant(RIG)
    plant.reset(theta=math.pi)  # hanging, at track centre, at rest
    dt = 1e-4  # sample finely to see inside the contact
    work = F_PEAK * X_MAX + 2.0 * MECH.m_p * MECH.g * MECH.L
    p_bound = _penetration_bound(work)
    # cart speed bound from the same energy: v² <= 2 E_kin / (m_c + m_p/4)
    v_bound = math.sqrt(2.0 * (work + F_PEAK * p_bound) / (MECH.m_c + 0.25 * MECH.m_p))
    xs, vs, contacts = [0.0], [0.0], []
    for _ in range(8000):  # 0.8 s at peak current (fold-back comes at 1 s)
        plant.step(dt, direction * 10.0)
        _, _, x, v = plant.q
        xs.append(x)
        vs.append(v)
        contacts.append(plant.state().contact)
    penetration = max(direction * x for x in xs) - X_MAX
    assert 1e-3 < penetration <= p_bound  # it really hit, and stayed within the bound
    assert p_bound < 0.012  # the bound we state: about 1 cm for this rig
    # never a jump: every 0.1 ms step moved no further than the speed bound allows
    assert all(abs(b - a) <= dt * v_bound for a, b in itertools.pairwise(xs))
    # the cart bounced: its velocity reversed at least once after the first contact
    first = contacts.index(True)
    assert min(direction * v for v in vs[first:]) < -0.5
    # and finally rests against the stop, pushed by the motor: p ≈ F / k
    _th, _om, x, v = plant.q
    assert abs(v) < 1e-2
    assert 0.0 < direction * x - X_MAX < 2.0 * F_PEAK / K
    assert plant.state().contact


def test_free_bounce_reverses_velocity_and_never_gains_energy() -> None:
    profile = replace(
        RIG, friction=FrictionParams(0.0, 0.0, 1e-3, 0.0)
    )  # only the stop's damper dissipates
    plant = CartPolePlant(profile)
    plant.reset(theta=math.pi, x=0.35, v=1.0)
    E0 = plant.mechanical_energy()
    kinetic0 = 0.5 * (MECH.m_c + MECH.m_p) * 1.0**2
    energies, xs = [E0], [0.35]
    for _ in range(200):  # 0.2 s
        plant.step(1e-3, 0.0)
        energies.append(plant.mechanical_energy())
        xs.append(plant.q[2])
    assert all(b <= a + 1e-9 * abs(E0) for a, b in itertools.pairwise(energies))
    assert energies[-1] < energies[0]  # the damper took some
    v_after = plant.q[3]
    assert -1.0 < v_after < -0.1  # reversed, slower
    penetration = max(xs) - X_MAX
    assert 0.0 < penetration <= math.sqrt(2.0 * kinetic0 / K)
    assert plant.q[2] < X_MAX  # left the stop again


def test_stops_do_not_touch_a_trajectory_far_from_them() -> None:
    """Far from the stops the result is bit-for-bit that of an endless track."""
    endless = replace(RIG, track=TrackParams(end_stops=False))
    a, b = CartPolePlant(RIG), CartPolePlant(endless)
    for plant in (a, b):
        plant.reset(theta=math.pi - 0.3)
    for k in range(3000):
        command = 0.05 * math.cos(0.01 * k)  # ±2.35 N at 1.6 Hz: a few cm of travel
        a.step(1e-3, command)
        b.step(1e-3, command)
        assert abs(a.q[2]) < 0.1
    assert a.q == b.q
    assert not a.state().contact


def test_contact_refinement_has_converged() -> None:
    """The default refinement gives the bounce of a ten times finer one (and a coarse
    one would not), for a slow knock, a typical hit and a crash."""

    def after_bounce(steps: int, speed: float) -> tuple[float, float]:
        profile = replace(
            RIG, integrator=IntegratorParams(max_substep=5e-4, contact_steps_per_period=steps)
        )
        plant = CartPolePlant(profile)
        plant.reset(theta=math.pi, x=0.39, v=speed)
        for _ in range(30):
            plant.step(1e-3, 0.0)
        _, _, x, v = plant.q
        assert x < X_MAX  # the bounce is over
        return x, v

    default = RIG.integrator.contact_steps_per_period
    for speed in (0.5, 2.0, 8.0):
        x_default, v_default = after_bounce(default, speed)
        x_fine, v_fine = after_bounce(10 * default, speed)
        _x_coarse, v_coarse = after_bounce(8, speed)
        assert abs(v_default - v_fine) <= 1e-4 * abs(v_fine)
        assert abs(x_default - x_fine) <= 1e-6
        assert abs(v_coarse - v_fine) > 10 * abs(v_default - v_fine)

"""The drive: exact first-order current loop, peak clamp, I²t fold-back, force to the cart."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from virtual_rig.actuator import CurrentLoopDrive, IdealActuator, make_actuator
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import FrictionParams, TrackParams, load_profile

RIG = load_profile("rig")
ACT = RIG.actuator
TAU = ACT.tau


def _free_rig() -> CartPolePlant:
    """The rig's drive on a frictionless, endless track."""
    profile = replace(
        RIG,
        friction=FrictionParams(0.0, 0.0, 1e-3, 0.0),
        track=TrackParams(end_stops=False),
    )
    return CartPolePlant(profile)


def test_step_response_matches_the_exact_first_order_solution() -> None:
    plant = _free_rig()
    plant.reset(theta=math.pi)
    plant.set_command(1.0)
    for t in (0.03e-3, 0.1e-3, 0.16e-3, 0.37e-3, 1.0e-3, 1.7e-3, 5.0e-3):
        plant.advance_to(t)  # arbitrary, uneven intervals: the solution must not care
        expected = 1.0 * (1.0 - math.exp(-t / TAU))
        assert plant.state().current == pytest.approx(expected, rel=1e-12, abs=1e-15)
        assert plant.state().force == pytest.approx(ACT.K_f * expected, rel=1e-12)


def test_cart_receives_the_exact_impulse_of_the_lagging_current() -> None:
    """Horizontal momentum change over one period equals K_f ∫ i dt exactly."""
    plant = _free_rig()
    plant.reset(theta=math.pi)  # hanging at rest: no other horizontal force
    mech = RIG.mechanics

    def momentum() -> float:
        th, om, _, v = plant.q
        return (mech.m_c + mech.m_p) * v - mech.m_p * mech.L * math.cos(th) * om

    c, T = 0.8, 1e-3
    plant.step(T, c)
    impulse = ACT.K_f * c * (T - TAU * (1.0 - math.exp(-T / TAU)))
    assert momentum() == pytest.approx(impulse, rel=1e-10)
    # and it is visibly less than the impulse of an instantaneous current
    assert impulse < 0.9 * ACT.K_f * c * T


@pytest.mark.parametrize("command", [10.0, -10.0, 2.5, -3.0])
def test_command_is_clamped_to_the_peak_current(command: float) -> None:
    drive = CurrentLoopDrive(ACT)
    drive.set_command(command)
    for _ in range(40):  # 20 ms, more than 100 τ
        drive.advance(0.5e-3)
    assert drive.current == pytest.approx(math.copysign(ACT.i_peak, command), rel=1e-12)
    assert not drive.folded_back


def test_i2t_folds_back_to_the_continuous_limit_and_recovers() -> None:
    """1.2 A held (twice the continuous rating) uses the budget in
    E_max / (1.2² − I_cont²) seconds; then the current is held at I_cont until the motor
    has cooled to the release fraction, at I_cont² per second with zero current."""
    drive = CurrentLoopDrive(ACT)
    h = 0.5e-3
    i_hold = 1.2
    t_fold = ACT.i2t_budget / (i_hold**2 - ACT.i_cont**2)
    t_release = (1.0 - ACT.i2t_release_fraction) * ACT.i2t_budget / ACT.i_cont**2
    drive.set_command(i_hold)
    t = 0.0
    while t < t_fold - 0.01:
        drive.advance(h)
        t += h
    assert drive.current == pytest.approx(i_hold, rel=1e-9)
    assert not drive.folded_back
    while t < t_fold + 0.01:
        drive.advance(h)
        t += h
    assert drive.folded_back
    assert drive.current == pytest.approx(ACT.i_cont, rel=1e-9)
    # sustained demand: the RMS current over the next 3 s is the continuous rating
    sq, n = 0.0, 0
    while t < t_fold + 3.0:
        drive.advance(h)
        sq += drive.current**2
        n += 1
        t += h
    assert math.sqrt(sq / n) == pytest.approx(ACT.i_cont, rel=1e-9)
    assert drive.limit == ACT.i_cont

    drive.set_command(0.0)
    t = 0.0
    while t < t_release - 0.01:
        drive.advance(h)
        t += h
    assert drive.folded_back
    while t < t_release + 0.01:
        drive.advance(h)
        t += h
    assert not drive.folded_back
    assert drive.limit == ACT.i_peak


def test_current_below_continuous_never_folds_back() -> None:
    drive = CurrentLoopDrive(ACT)
    drive.set_command(0.99 * ACT.i_cont)
    for _ in range(100_000):  # 50 s
        drive.advance(0.5e-3)
    assert not drive.folded_back
    assert drive.i2t == 0.0


def test_ideal_actuator_force_is_the_command() -> None:
    paper = load_profile("paper")
    assert isinstance(make_actuator(paper.actuator), IdealActuator)
    plant = CartPolePlant(paper)
    plant.step(1e-3, 3.7)
    s = plant.state()
    assert s.current == 3.7 and s.force == 3.7 * paper.actuator.K_f == 37.0


def test_zero_time_constant_follows_the_command_instantly_but_still_limits() -> None:
    drive = CurrentLoopDrive(replace(ACT, tau=0.0))
    drive.set_command(5.0)
    assert drive.advance(1e-3) == ACT.i_peak
    assert drive.current == ACT.i_peak

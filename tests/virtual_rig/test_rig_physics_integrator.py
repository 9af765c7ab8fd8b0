"""Time stepping: step vs advance_to, convergence of the RK4 sub-steps, repeatability."""

from __future__ import annotations

import math

import pytest

from virtual_rig.disturbance import PaperScenario
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import load_profile

RIG = load_profile("rig")
PAPER = load_profile("paper")


def _run(plant: CartPolePlant, periods: int) -> None:
    for k in range(periods):
        plant.step(1e-3, _command(k))


def _command(k: int) -> float:
    return 0.3 * math.sin(0.02 * k)


def test_step_is_set_command_then_advance_to() -> None:
    a, b = CartPolePlant(RIG), CartPolePlant(RIG)
    for p in (a, b):
        p.reset(theta=0.2, omega=-0.1)
    for k in range(500):
        a.step(1e-3, _command(k))
        b.set_command(_command(k))
        b.advance_to((k + 1) * 1e-3)
    assert b.t == (500 * 1e-3)  # advance_to lands exactly on the time it is given
    for qa, qb in zip(a.q, b.q, strict=True):
        # the same sub-steps up to the rounding of the period's end time
        assert qa == pytest.approx(qb, rel=1e-12, abs=1e-15)


def test_uneven_real_time_advances_agree_with_lockstep_periods() -> None:
    """A real-time clock calls advance_to at jittery instants between commands. Both
    ways of stepping stay within the sub-step error of a fine reference."""

    def run(max_substep: float, wakeups: tuple[float, ...]) -> tuple[float, ...]:
        plant = CartPolePlant(RIG, max_substep=max_substep)
        plant.reset(theta=0.2)
        for k in range(500):
            plant.set_command(_command(k))
            for frac in wakeups:
                plant.advance_to((k + frac) * 1e-3)
            plant.advance_to((k + 1) * 1e-3)
        return plant.q

    ref = run(1e-3 / 64, ())
    lockstep = run(RIG.integrator.max_substep, ())
    jittery = run(RIG.integrator.max_substep, (0.13, 0.5, 0.77))
    # The error is dominated by the current transient (τ = 0.16 ms) being delivered
    # as its exact mean over each sub-step: O(K_f·Δi·τ·h / m), far below resolution.
    for q in (lockstep, jittery):
        errors = [abs(a - b) for a, b in zip(q, ref, strict=True)]
        assert max(errors) < 1e-5, errors
    assert lockstep != jittery  # really different sub-step sequences


def test_rk4_sub_steps_converge_at_fourth_order() -> None:
    def final(h: float) -> tuple[float, float, float, float]:
        plant = CartPolePlant(PAPER, max_substep=h)
        plant.set_scenario(PaperScenario.scenario_1())
        plant.reset(theta=2.5, omega=3.0, v=0.5)
        for _ in range(2000):
            plant.step(1e-3, 0.5)
        return plant.q

    ref = final(1e-3 / 16)
    errors = [max(abs(a - b) for a, b in zip(final(h), ref, strict=True)) for h in (1e-3, 5e-4)]
    assert errors[1] < 1e-9  # the default sub-step is far below encoder resolution
    assert 10.0 < errors[0] / errors[1] < 24.0  # ≈ 2⁴


def test_runs_are_bit_for_bit_repeatable() -> None:
    a, b = CartPolePlant(RIG), CartPolePlant(RIG)
    for p in (a, b):
        p.reset(theta=0.1, x=0.35, v=0.5)  # heads into a stop, too
    _run(a, 1500)
    _run(b, 1500)
    assert a.state() == b.state()


def test_time_cannot_run_backwards_and_zero_advance_is_a_no_op() -> None:
    plant = CartPolePlant(RIG)
    plant.reset(theta=0.1, t=2.0)
    plant.advance_to(2.0)
    assert plant.q == (0.1, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"already at t = 2\.0"):
        plant.advance_to(1.5)
    with pytest.raises(ValueError, match="cannot advance"):
        plant.step(-1e-3, 0.0)


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ValueError, match="max_substep"):
        CartPolePlant(RIG, max_substep=0.0)
    plant = CartPolePlant(RIG)
    with pytest.raises(ValueError, match="theta = nan"):
        plant.reset(theta=math.nan)


def test_explicit_substep_count_equals_the_matching_max_substep() -> None:
    a = CartPolePlant(RIG)
    b = CartPolePlant(RIG, max_substep=1e-3 / 4)
    for p in (a, b):
        p.reset(theta=0.3, v=0.1)
    for k in range(300):
        a.step(1e-3, _command(k), substeps=4)
        b.step(1e-3, _command(k))
    assert a.q == b.q
    with pytest.raises(ValueError, match="substeps"):
        a.step(1e-3, 0.0, substeps=0)

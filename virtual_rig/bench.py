"""Timing of the rig's physics per control period, for ``hil bench`` to report.

Each case runs a plant in lockstep with a precomputed command sequence, times batches
of periods with ``time.perf_counter_ns`` and reports the median over batches of the
mean time per period, in µs. The budget the project set is <= 20 µs per 1 ms period
off the end stops (``rig_free``) with CPython 3.11.
"""

from __future__ import annotations

import math
import statistics
import time

from virtual_rig.disturbance import PaperScenario
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import load_profile


def _time_case(
    plant: CartPolePlant,
    commands: list[float],
    period: float,
    batches: int,
    with_state: bool,
) -> float:
    per_batch = len(commands)
    samples: list[float] = []
    step = plant.step
    state = plant.state
    for _ in range(batches):
        start = time.perf_counter_ns()
        if with_state:
            for command in commands:
                step(period, command)
                state()
        else:
            for command in commands:
                step(period, command)
        samples.append((time.perf_counter_ns() - start) / per_batch / 1000.0)
    return statistics.median(samples)


def physics_timings(
    *, period: float = 1e-3, periods_per_batch: int = 200, batches: int = 50
) -> dict[str, float]:
    """Median µs of physics work per control period, for several situations.

    Args:
        period: control period, s.
        periods_per_batch: periods timed together (one perf_counter_ns pair per batch).
        batches: number of batches; the median over them is reported.

    Returns:
        ``rig_free``: the ``rig`` profile off the end stops (the budgeted case);
        ``rig_free_with_truth``: the same plus building the ``RigState`` record;
        ``rig_scenario2``: with the paper's scenario 2 disturbance on;
        ``paper``: the ``paper`` profile (ideal actuator, no friction);
        ``rig_in_contact``: pressed against an end stop (locally refined sub-steps);
        ``substeps_per_period``: RK4 sub-steps per period off the stops.
    """
    rig = load_profile("rig")
    paper = load_profile("paper")
    # ±2.35 N at 1.6 Hz with the pole hanging: the cart moves a few cm, far from the stops.
    commands = [0.05 * math.cos(0.01 * k) for k in range(periods_per_batch)]
    warmup = 200

    def free(profile_name: str, scenario: PaperScenario | None = None) -> CartPolePlant:
        plant = CartPolePlant(rig if profile_name == "rig" else paper)
        plant.set_scenario(scenario)
        plant.reset(theta=math.pi - 0.3)
        for command in commands[:warmup]:
            plant.step(period, command)
        return plant

    results: dict[str, float] = {}
    results["rig_free"] = _time_case(free("rig"), commands, period, batches, False)
    results["rig_free_with_truth"] = _time_case(free("rig"), commands, period, batches, True)
    results["rig_scenario2"] = _time_case(
        free("rig", PaperScenario.scenario_2()), commands, period, batches, False
    )
    results["paper"] = _time_case(free("paper"), [50 * c for c in commands], period, batches, False)

    pressed = CartPolePlant(rig)
    pressed.reset(theta=math.pi, x=rig.track.x_max)
    push = [1.0] * periods_per_batch  # 47 N into the +x stop, below the I²t fold-back
    for command in push[:warmup]:
        pressed.step(period, command)
    results["rig_in_contact"] = _time_case(pressed, push, period, max(5, batches // 5), False)
    results["substeps_per_period"] = float(math.ceil(period / rig.integrator.max_substep - 1e-9))
    return results


if __name__ == "__main__":
    for name, value in physics_timings().items():
        print(f"{name:24s} {value:8.2f}")

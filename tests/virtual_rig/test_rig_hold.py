"""The operator's hand: the pole stays at its start until the drive first pushes."""

from __future__ import annotations

import pytest

from virtual_rig.disturbance import PaperScenario
from virtual_rig.probe import LockstepSession

START = (0.09, 0.0, 0.02, 0.0)


def _drive(s: LockstepSession, held_cycles: int, pushes: list[int]) -> list[tuple[float, ...]]:
    s.run(3)  # disabled commands: SWITCH_ON_DISABLED -> READY_TO_SWITCH_ON
    s.cycle(switch_on=True)  # -> SWITCHED_ON; the next command enables operation
    for _ in range(held_cycles):
        s.cycle(0, enable=True)
    out = []
    for mA in pushes:
        s.cycle(mA, enable=True)
        t = s.rig.truth()
        out.append((t.theta, t.omega, t.x, t.v))
    return out


@pytest.mark.parametrize("profile", ["paper", "rig"])
def test_held_until_the_first_nonzero_current_then_physics_as_from_rest(profile: str) -> None:
    pushes = [200 + 10 * k for k in range(300)]
    with LockstepSession(profile, initial=START, hold=True,
                         scenario=PaperScenario.scenario_1()) as held:
        before = held.rig.truth()
        traj_held = _drive(held, 40, pushes)
        assert (before.theta, before.x) == (START[0], START[2])
        released = held.rig.released_at
    with LockstepSession(profile, initial=START, hold=True,
                         scenario=PaperScenario.scenario_1()) as ref:
        traj_ref = _drive(ref, 0, pushes)
        released_ref = ref.rig.released_at
    assert released is not None and released_ref is not None
    assert released > released_ref  # the first was held 40 periods longer
    # the pole did not move while held, and unheld it would have fallen a long way
    for a, b in zip(traj_held, traj_ref, strict=True):
        assert a == pytest.approx(b, abs=1e-9)
    assert abs(traj_held[-1][0] - START[0]) > 1e-3


def test_without_hold_the_pole_falls_from_the_start() -> None:
    with LockstepSession("paper", initial=START) as s:
        s.run(200)
        assert s.rig.released_at is None
        assert abs(s.rig.truth().theta) > START[0] + 0.02  # gravity took it (0.2 s)
    with LockstepSession("paper", initial=START, hold=True) as s:
        s.run(200)
        t = s.rig.truth()
        assert (t.theta, t.omega, t.x, t.v) == START
        assert s.rig.released_at is None

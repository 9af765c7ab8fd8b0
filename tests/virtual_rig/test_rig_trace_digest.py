"""Pinned lockstep traces: a SHA-256 of 2 s of the rig's frames and truth, per case.

These digests pin the *implementation*, not just the physics: every float of the truth
(``float.hex``) and every byte the rig sends must stay the same, so a refactoring or
speed-up that reorders one floating-point operation fails here. A deliberate change of
the physics, the sensor model, the drive's behaviour or the fault stage changes the
digests too: then check the new behaviour on its own merits and update the digest below
in the same commit, saying why. The digests also assume this platform's ``math``
(libm) and CPython's ``random``: a port to another libm may change the last bits.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from virtual_rig.disturbance import PaperScenario
from virtual_rig.faults import load_schedule
from virtual_rig.probe import LockstepSession
from virtual_rig.profiles import RigProfile, load_profile

CYCLES = 2000
CAMPAIGN = Path(__file__).resolve().parents[2] / "virtual_rig" / "faults" / "campaign.toml"


def _noisy(name: str, angle: float, position: float) -> RigProfile:
    base = load_profile(name)
    return replace(base, sensors=replace(
        base.sensors, angle_noise_std_counts=angle, position_noise_std_counts=position))


def _rig_commands(k: int) -> tuple[int, bool, bool, bool]:
    """(mA, enable, fault_reset, switch_on): a slow swing, a push into the +x stop from
    1.2 s (END_STOP trip), resets while disabled, then the swing again (switched on at
    1600, enabled from 1601; the first time at 2 and 3)."""
    if 1200 <= k < 1500:
        return 2000, True, False, True
    if 1500 <= k < 1600:
        return 0, False, k in (1510, 1590), False
    return round(300 * math.cos(0.01 * k)), k >= 3 and k != 1600, False, k >= 2


def _paper_commands(k: int) -> tuple[int, bool, bool, bool]:
    return (round(3000 * math.sin(0.003 * k)) if k > 100 else 0), k >= 3, False, k >= 2


def _campaign_commands(k: int) -> tuple[int, bool, bool, bool]:
    return round(50 * math.cos(0.01 * k)), k >= 3, k % 250 == 0, k >= 2


Commands = Callable[[int], tuple[int, bool, bool, bool]]

CASES: dict[str, tuple[Callable[[], LockstepSession], Commands]] = {
    # the paper's plant as `hil sim` runs it: scenario 1, held until driven, noisy sensors
    "paper": (lambda: LockstepSession(
        _noisy("paper", 1.5, 2.0), seed=3, initial=(-0.5, 0.0, 0.0, 0.0),
        scenario=PaperScenario.scenario_1(), hold=True), _paper_commands),
    # quantised encoders, current loop, friction, an end stop hit and the drive's trip
    "rig": (lambda: LockstepSession(
        "rig", seed=1, initial=(math.pi - 0.3, 0.0, 0.0, 0.0)), _rig_commands),
    # the shipped fault campaign (its first 2 s) on the rig profile, noisy sensors
    "rig_campaign": (lambda: LockstepSession(
        _noisy("rig", 0.7, 0.5), seed=5, initial=(math.pi - 0.2, 0.0, 0.0, 0.0),
        faults=load_schedule(CAMPAIGN)), _campaign_commands),
}

DIGESTS = {
    "paper": "e255e0acb341cf251fc94618139ceff29630e2d6e6eef2bb72eba8689dc8c785",
    "rig": "2eec6db60673983942249120d716e2a00325c69b0afd65bd48e75e978e3689bf",
    "rig_campaign": "997c00939019899e10d3f2099ad6a5219128ac9386cef48cfec9ecb3ac2feb12",
}


def _digest(case: str) -> str:
    make, commands = CASES[case]
    sha = hashlib.sha256()
    with make() as s:
        s.probe.received = []

        def truth(cycle: int, state: tuple[object, ...]) -> None:
            fields = (v.hex() if isinstance(v, float) else repr(v) for v in state)
            sha.update(f"T {cycle} {' '.join(fields)}\n".encode())

        s.rig.subscribe(truth)
        for k in range(CYCLES):
            current, enable, reset, switch_on = commands(k)
            s.cycle(current, enable=enable, fault_reset=reset, switch_on=switch_on)
        for cycle, msg in s.probe.received:
            sha.update(f"F {cycle} {msg.arbitration_id:03x} {bytes(msg.data).hex()}\n".encode())
    return sha.hexdigest()


@pytest.mark.parametrize("case", sorted(CASES))
def test_lockstep_trace_is_pinned(case: str) -> None:
    assert _digest(case) == DIGESTS[case]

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


def _rig_commands(k: int) -> tuple[int, bool, bool]:
    """(mA, enable, fault_reset): a slow swing, a push into the +x stop from 1.2 s
    (END_STOP trip), resets while disabled, then the swing again."""
    if 1200 <= k < 1500:
        return 2000, True, False
    if 1500 <= k < 1600:
        return 0, False, k in (1510, 1590)
    return round(300 * math.cos(0.01 * k)), k >= 2, False


def _paper_commands(k: int) -> tuple[int, bool, bool]:
    return (round(3000 * math.sin(0.003 * k)) if k > 100 else 0), k >= 2, False


def _campaign_commands(k: int) -> tuple[int, bool, bool]:
    return round(50 * math.cos(0.01 * k)), k >= 2, k % 250 == 0


Commands = Callable[[int], tuple[int, bool, bool]]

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
    "paper": "4f8e3c8338a820956ff09048e9875967a08dfb8a1056d5955b7a2776441d8986",
    "rig": "5a5a95d2b2eeabcd4d3712f149f2386ac21c072e1bfbd22241507621d23df25c",
    "rig_campaign": "05f913cec3e988749537b63450656e0de7ac418d82d31cf831d6a18c36b0ee15",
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
            current, enable, reset = commands(k)
            s.cycle(current, enable=enable, fault_reset=reset)
        for cycle, msg in s.probe.received:
            sha.update(f"F {cycle} {msg.arbitration_id:03x} {bytes(msg.data).hex()}\n".encode())
    return sha.hexdigest()


@pytest.mark.parametrize("case", sorted(CASES))
def test_lockstep_trace_is_pinned(case: str) -> None:
    assert _digest(case) == DIGESTS[case]

"""The drive's quick stop (SS1) in lockstep: it brakes the cart to rest from its own motor
encoder with a bounded, ramped current, ignores the commanded current meanwhile, then
disables itself; a timeout, a QUICK_STOP=0 command and a fault end it early (the fault
as STO)."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import pytest

from drivers.protocol import DriveFault, DriveState
from virtual_rig.probe import LockstepSession
from virtual_rig.profiles import RigProfile, load_profile

S = DriveState
T = 1e-3


def _rig(**nodes: float) -> RigProfile:
    base = load_profile("rig")
    return replace(base, nodes=replace(base.nodes, **nodes))


def _run_up(s: LockstepSession, speed: float, mA: int = 2000) -> None:
    """Enable, then push the cart until it runs at ``speed`` (m/s)."""
    s.cycle(command=False)
    s.enable()
    for _ in range(500):
        s.cycle(mA, enable=True)
        if abs(s.rig.truth().v) >= speed:
            return
    raise AssertionError("the cart never got up to speed")


def test_the_quick_stop_brakes_a_fast_cart_to_rest_then_disables() -> None:
    nodes = load_profile("rig").nodes
    with LockstepSession("rig", initial=(math.pi, 0.0, -0.3, 0.0)) as s:
        _run_up(s, 1.5)
        drive, truth = s.rig.drive, s.rig.truth
        x0, v0 = truth().x, truth().v
        demands, states = [], []
        for _ in range(200):  # the host asks for the quick stop, and for 2.4 A: ignored
            s.cycle(2400, enable=True, quick_stop=True)
            demands.append(drive.demand)
            states.append(drive.state)
        assert states[0] == S.QUICK_STOP_ACTIVE
        braked = states.index(S.SWITCH_ON_DISABLED)
        assert all(st == S.QUICK_STOP_ACTIVE for st in states[:braked])
        assert all(st == S.SWITCH_ON_DISABLED for st in states[braked:])
        assert drive.quick_stops == ["rest"]
        # the current: dropped to 0 at once, then against the motion, bounded and ramped
        braking = demands[:braked]
        assert braking[0] == 0.0
        assert all(-nodes.quick_stop_current <= d <= 0.0 for d in braking)
        assert min(braking) == -nodes.quick_stop_current
        step = nodes.quick_stop_ramp * T
        assert all(abs(b - a) <= step + 1e-12 for a, b in itertools.pairwise(braking))
        assert demands[braked:] == [0.0] * (200 - braked)
        # at rest, a few cm further on, well inside the track
        assert abs(truth().v) < 0.02
        assert 0.0 < truth().x - x0 < v0 ** 2 / 2 / 30.0  # better than 30 m/s² on average
        assert braked * T < 0.1
        assert not drive.faults and s.probe.status is not None
        assert S(s.probe.status.state) == S.SWITCH_ON_DISABLED  # and reported so


def test_the_brake_reads_the_drives_own_motor_encoder_not_the_true_speed() -> None:
    # a coarse motor encoder, 1 mm a count: the drive's speed is whole counts a period
    cpm = 1e3
    with LockstepSession(_rig(motor_counts_per_m=cpm), initial=(math.pi, 0.0, -0.3, 0.0)) as s:
        _run_up(s, 1.0)
        drive = s.rig.drive
        seen = []
        for _ in range(100):
            s.cycle(enable=True, quick_stop=True)
            counts = drive.speed * T * cpm
            seen.append((counts, s.rig.truth().v))
            assert counts == pytest.approx(round(counts), abs=1e-6)
        assert any(abs(c / (T * cpm) - v) > 0.05 for c, v in seen)  # it is not the truth
        # at rest by the mean over 10 ms (0.1 m/s a count there), not by one period's 0
        assert drive.quick_stops == ["rest"] and abs(s.rig.truth().v) < 0.1


def test_a_quick_stop_that_never_reaches_rest_ends_at_its_timeout() -> None:
    # the paper's plant (no end stops) pushed harder than the brake can hold
    with LockstepSession("paper", initial=(math.pi, 0.0, 0.0, 0.0)) as s:
        _run_up(s, 0.5, mA=3000)
        nodes = s.rig.profile.nodes
        brake = nodes.quick_stop_current * s.rig.profile.actuator.K_f  # N, at most
        s.rig.plant.set_cart_force(1.5 * brake)  # pushed harder than the brake can hold
        timeout = nodes.quick_stop_timeout
        periods = 0
        while s.rig.drive.state != S.SWITCH_ON_DISABLED:
            s.cycle(enable=True, quick_stop=True)
            periods += 1
            assert periods < 2 * timeout / T
        assert s.rig.drive.quick_stops == ["timeout"]
        assert abs(periods * T - timeout) <= 2 * T
        assert s.rig.drive.demand == 0.0 and s.rig.plant.actuator.command == 0.0


def test_quick_stop_zero_cuts_the_braking_short() -> None:
    with LockstepSession("rig", initial=(math.pi, 0.0, -0.3, 0.0)) as s:
        _run_up(s, 1.5)
        for _ in range(5):
            s.cycle(enable=True, quick_stop=True)
        assert s.rig.drive.state == S.QUICK_STOP_ACTIVE and s.rig.drive.demand < 0
        s.cycle()  # QUICK_STOP=0: zero current at once, switch-on disabled
        assert s.rig.drive.state == S.SWITCH_ON_DISABLED and s.rig.drive.demand == 0.0
        assert s.rig.drive.quick_stops == ["cut"]


def test_an_end_stop_while_braking_is_a_fault_and_cuts_the_current() -> None:
    with LockstepSession("rig", initial=(math.pi, 0.0, 0.34, 0.0)) as s:
        _run_up(s, 2.0, mA=2400)  # 2 m/s, a few cm before the +x stop: too late to brake
        for _ in range(100):
            s.cycle(enable=True, quick_stop=True)
            if s.rig.drive.state == S.FAULT:
                break
        assert s.rig.drive.faults == DriveFault.END_STOP
        assert s.rig.drive.quick_stops == ["fault"]
        assert s.rig.drive.demand == 0.0 and s.rig.plant.actuator.command == 0.0


def test_the_watchdog_still_guards_a_quick_stop() -> None:
    with LockstepSession("rig", initial=(math.pi, 0.0, -0.3, 0.0)) as s:
        _run_up(s, 1.5)
        s.cycle(enable=True, quick_stop=True)
        for _ in range(15):  # the host falls silent while the drive brakes
            s.cycle(command=False)
        assert s.rig.drive.faults == DriveFault.WATCHDOG
        assert s.rig.drive.quick_stops == ["fault"] and s.rig.drive.demand == 0.0

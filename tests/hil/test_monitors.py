"""The supervisor's monitors one by one, and the supervisor taking a list of them: every
monitor sees every cycle, the first finding of the list trips while the drive may be
enabled, findings before arming only hold the startup, ``reset()`` on each new enable."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest

from hil.monitors import (
    ActuatorTracking,
    DriveHealth,
    Finding,
    ForeignSender,
    ImplausibleSensor,
    LinkErrors,
    Monitor,
    MotionLimits,
    NonFiniteOutput,
    Observation,
    Overruns,
    StaleEncoder,
    Trip,
    fields_of,
    observation,
    observation_from,
    observation_head,
)
from hil.supervisor import State, Supervisor, SupervisorConfig

#: a clean, balanced cycle with the drive reporting operation enabled
BASE: dict[str, Any] = dict(t=1.0, encoder_ok=True, encoder_status=0, theta=0.01, x=0.0,
                            theta_dot=0.0, x_dot=0.0, link_errors=0, overrun=False,
                            drive_seen=True, drive_enabled=True, drive_fault=False,
                            estop_frame=None, output_finite=True, drive_braking=False,
                            theta_dot_model=0.0,
                            x_dot_model=0.0, theta_dot_bound=0.01, x_dot_bound=0.001,
                            theta_accel=0.0, x_accel=0.0, theta_accel_tol=1.0,
                            x_accel_tol=1.0)


def obs(**changes: Any) -> Observation:
    return Observation(**{**BASE, **changes})


def test_the_fast_builder_equals_the_class() -> None:
    assert observation(**BASE) == Observation(**BASE)
    assert type(observation(**BASE)) is Observation
    assert observation(**BASE).drive_enabled is True and observation(**BASE).estop_frame is None
    # the content monitors' inputs, in their order after the base fields (then
    # drive_braking, then the model monitors' eight, then the wake's lateness), and their
    # defaults
    extra = dict(foreign_frames=2, drive_current=-0.5, drive_reports=7, current_sent=0.25,
                 sensor_rejects=1)
    assert observation(**BASE, **extra) == Observation(**BASE, **extra)
    assert Observation._fields[-15:-9] == (*extra, "drive_braking")
    assert observation(**BASE)[-15:-9] == (0, 0.0, 0, 0.0, 0, False)
    assert Observation._fields[-9:] == ("theta_dot_model", "x_dot_model", "theta_dot_bound",
                                        "x_dot_bound", "theta_accel", "x_accel",
                                        "theta_accel_tol", "x_accel_tol", "late")
    assert observation(**BASE, late=3e-4) == Observation(**BASE, late=3e-4)
    assert observation(**BASE).late == 0.0


def test_the_loops_two_part_builder_equals_the_class() -> None:
    # every field by keyword, the head's 14 and the rest's 14, with values that differ
    head = {f: BASE.get(f, i) for i, f in enumerate(Observation._fields[:14])}
    rest = {f: 100 + i for i, f in enumerate(Observation._fields[14:])}
    built = observation_from(head=observation_head(**head), **rest)
    assert type(built) is Observation
    assert built == Observation(**head, **rest) == observation(**head, **rest)
    assert built._asdict() == {**head, **rest}
    short = {f: v for f, v in rest.items() if f != "x_accel_tol"}
    with pytest.raises(TypeError, match="x_accel_tol"):  # no field may be left out
        observation_from(head=observation_head(**head), **short)


def test_fields_of_reads_the_named_fields_in_the_order_given() -> None:
    o = obs(t=2.5, x=0.125, x_dot_model=-1.5, late=3e-4, encoder_ok=False)
    assert fields_of("late", "x", "t", "encoder_ok", "x_dot_model")(o) == (
        3e-4, 0.125, 2.5, False, -1.5)
    assert fields_of("x")(o) == (0.125,)  # one field: still a tuple
    with pytest.raises(ValueError, match=r"\['x_dott'\] are not Observation fields"):
        fields_of("x", "x_dott")


def test_stale_encoder_counts_cycles_without_a_valid_sample_and_names_the_flags() -> None:
    m = StaleEncoder(stale_periods=2)
    assert m.check(obs(encoder_ok=False)) is None
    assert m.check(obs(encoder_ok=False, encoder_status=0x8)) is None
    found = m.check(obs(encoder_ok=False))
    assert found is not None and found.trip is Trip.STALE_ENCODER
    assert "for 3 periods" in found.detail and "STALE_SAMPLE" in found.detail
    assert m.check(obs()) is None and m.stale == 0  # a valid sample ends the count


def test_link_errors_trip_past_the_count_in_the_window() -> None:
    m = LinkErrors(window=3, max_errors=2)
    for n in (0, 1, 2):
        assert m.check(obs(link_errors=n)) is None
    found = m.check(obs(link_errors=3))  # 3 errors within the last 3 cycles
    assert found == Finding(Trip.E2E_ERRORS, "3 link errors in the last 3 cycles")
    for _ in range(3):  # no new errors: the window slides past them
        m.check(obs(link_errors=3))
    assert m.check(obs(link_errors=3)) is None


def test_drive_health_fault_stale_and_leaving_operation_enabled() -> None:
    m = DriveHealth()
    assert m.check(obs(drive_fault=True)) == Finding(Trip.DRIVE_FAULT, "drive reports a fault")
    assert m.check(obs(drive_seen=False)).detail.startswith("drive status is stale")  # type: ignore[union-attr]
    assert m.check(obs()) is None  # it reported operation enabled
    assert m.check(obs(drive_enabled=False)) == Finding(Trip.DRIVE_FAULT,
                                                          "drive left operation enabled")
    m.reset()  # a new enable: not yet enabled is no fault
    assert m.check(obs(drive_enabled=False)) is None


def test_non_finite_output() -> None:
    assert NonFiniteOutput().check(obs(output_finite=False)) == Finding(
        Trip.NON_FINITE_OUTPUT, "controller output is not finite")
    assert NonFiniteOutput().check(obs()) is None


@pytest.mark.parametrize(("change", "trip"), [({"theta": -0.4}, Trip.THETA_LIMIT),
                                               ({"x": 0.31}, Trip.CART_LIMIT),
                                               ({"x_dot_model": -1.6}, Trip.CART_SPEED)])
def test_motion_limits_are_judged_on_a_valid_sample_only(change: dict[str, float],
                                                         trip: Trip) -> None:
    m = MotionLimits(theta_balance=0.35, cart_soft_limit=0.3, cart_speed_limit=1.5)
    found = m.check(obs(**change))
    assert found is not None and found.trip is trip
    assert m.check(obs(encoder_ok=False, **change)) is None  # held values: already judged


def test_overruns_streak_window_and_grace() -> None:
    m = Overruns(grace=0.5, streak=3, window=10, window_max=3)
    assert m.check(obs(t=0.0, overrun=True)) is None  # the first cycle starts the grace
    for k in range(1, 5):  # inside the grace: forgiven, never counted
        assert m.check(obs(t=0.1 * k, overrun=True)) is None
    assert m.check(obs(t=0.6, overrun=True)) is None
    assert m.check(obs(t=0.61, overrun=True)) is None
    found = m.check(obs(t=0.62, overrun=True))
    assert found == Finding(Trip.OVERRUN, "3 consecutive overruns")
    m2 = Overruns(grace=0.0, streak=100, window=10, window_max=3)
    for k in range(4):
        m2.check(obs(t=k, overrun=True))
        m2.check(obs(t=k + 0.5))
    assert m2.check(obs(t=9.0)) == Finding(Trip.OVERRUN, "4 overruns in the last 10 cycles")


class Recorder(Monitor):
    """Counts what it sees; finds ``trip`` in the cycles ``finds(t)`` says."""

    def __init__(self, finds: Callable[[float], bool] = lambda t: False,
                 trip: Trip = Trip.CART_LIMIT) -> None:
        self.seen: list[float] = []
        self.resets = 0
        self.finds = finds
        self.trip = trip

    def check(self, o: Observation) -> Finding | None:
        self.seen.append(o.t)
        return Finding(self.trip, f"found at {o.t}") if self.finds(o.t) else None

    def reset(self) -> None:
        self.resets += 1


def _step(sup: Supervisor, t0: float, until: float, dt: float = 1e-3) -> float:
    t = t0
    while t < until and sup.state is not State.ESTOP:
        sup.step(obs(t=t, drive_enabled=sup.state in (State.ARMING, State.RUNNING)))
        t += dt
    return t


def test_the_supervisor_runs_its_list_every_cycle_and_trips_on_the_first_finding() -> None:
    cfg = SupervisorConfig(auto_arm=True, check_time=0.01, capture_hold=0.01, ramp_time=0.01)
    first = Recorder(finds=lambda t: t >= 0.105, trip=Trip.CART_SPEED)
    second = Recorder(finds=lambda t: t < 0.005 or t >= 0.1)
    quiet = Recorder()
    sup = Supervisor(cfg, monitors=[first, second, quiet])
    t = _step(sup, 0.0, 0.1)
    # second found something in the first cycles: the drive was disabled then, so that
    # held nothing (the startup has its own checks); entering ARMING reset every monitor
    assert sup.state is State.RUNNING
    assert first.resets == second.resets == quiet.resets == 1
    _step(sup, t, 0.2)
    assert sup.state is State.ESTOP and sup.trip is Trip.CART_LIMIT  # second's, at once
    assert sup.trip_detail.startswith("found at 0.1")
    # every monitor saw every cycle, the quiet one and the one after a finding too
    assert len(first.seen) == len(second.seen) == len(quiet.seen) > 100


def test_the_default_list_trips_in_todays_order() -> None:
    """Two findings in one cycle: the stale encoder is judged before the drive's fault."""
    cfg = SupervisorConfig(auto_arm=True, check_time=0.01, capture_hold=0.01, ramp_time=0.01,
                           stale_periods=1)
    sup = Supervisor(cfg)
    t = _step(sup, 0.0, 0.1)
    assert sup.state is State.RUNNING
    sup.step(obs(t=t, encoder_ok=False))  # one cycle without a sample: no trip yet
    assert sup.state is State.RUNNING
    sup.step(obs(t=t + 1e-3, encoder_ok=False, drive_fault=True))  # both at once
    assert sup.trip is Trip.STALE_ENCODER
    sup2 = Supervisor(cfg)
    t = _step(sup2, 0.0, 0.1)
    sup2.step(obs(t=t, encoder_ok=False, drive_fault=True))  # the fault alone trips
    assert sup2.trip is Trip.DRIVE_FAULT


# -- content monitors --------------------------------------------------------------------------


def test_foreign_sender_trips_on_every_new_foreign_frame_and_only_then() -> None:
    m = ForeignSender()
    assert m.check(obs()) is None
    found = m.check(obs(foreign_frames=2))
    assert found is not None and found.trip is Trip.FOREIGN_SENDER
    assert found.detail.startswith("2 frame(s) on the host's own identifiers")
    assert m.check(obs(foreign_frames=2)) is None  # nothing new
    assert m.check(obs(foreign_frames=0)) is None  # (the safe stop's observation says 0)
    assert m.check(obs(foreign_frames=3)) == Finding(
        Trip.FOREIGN_SENDER, "1 frame(s) on the host's own identifiers sent by another node"
        " (3 since the start; the host never receives its own): a second commander on the bus")


def _tracking(tau: float = 0.0, delay: float = 0.0, window: float = 0.02,
              limit: float = 2.4) -> ActuatorTracking:
    return ActuatorTracking(period=1e-3, tau=tau, delay=delay, limit=limit, tolerance=0.05,
                            window=window)


def _drive(m: ActuatorTracking, cmds: list[float], measured: Callable[[int], float],
           every: int = 10, enabled: bool = True) -> list[tuple[int, Finding]]:
    """Cycle k sent cmds[k] (the observation of cycle k carries cmds[k - 1]); a report
    every ``every`` cycles says ``measured(k)``."""
    found = []
    reports = 0
    for k in range(len(cmds)):
        if k % every == 0:
            reports += 1
        f = m.check(obs(t=k * 1e-3, current_sent=cmds[k - 1] if k else 0.0,
                        drive_reports=reports, drive_current=measured(k),
                        drive_enabled=enabled))
        if f is not None:
            found.append((k, f))
    return found


def test_actuator_tracking_follows_an_ideal_drive_and_trips_on_an_offset_after_the_window() -> None:
    cmds = [0.3 * math.sin(k / 40.0) for k in range(400)]
    assert _drive(_tracking(), cmds, lambda k: cmds[k - 1] if k else 0.0) == []
    # 0.15 A more than asked from cycle 200 on: the reports of 200, 210 mismatch, the one
    # of 220 (window 20 ms after the first) trips, and every one after
    found = _drive(_tracking(), cmds,
                   lambda k: (cmds[k - 1] if k else 0.0) + (0.15 if k >= 200 else 0.0))
    assert [k for k, _ in found][:2] == [220, 230]
    assert found[0][1].trip is Trip.ACTUATOR_TRACKING
    assert "for 0.020 s" in found[0][1].detail and "± 0.05 A" in found[0][1].detail
    # window 0: the first mismatching report trips (the first report, here)
    assert _drive(_tracking(window=0.0), cmds, lambda k: 1.0)[0][0] == 0


def test_actuator_tracking_a_good_report_ends_a_mismatch_and_only_enabled_drives_count() -> None:
    cmds = [0.0] * 300
    # every other report wrong: never a mismatch in every report for the window
    assert _drive(_tracking(), cmds, lambda k: 0.2 if (k // 10) % 2 else 0.0) == []
    # a disabled drive's current is not judged
    assert _drive(_tracking(), [1.0] * 300, lambda k: 0.0, enabled=False) == []


def test_actuator_tracking_models_the_lag_and_the_delay_of_the_current_loop() -> None:
    tau, delay, period = 0.5e-3, 0.3e-3, 1e-3
    cmds = [0.0] * 20 + [1.0] * 100  # a step sent in cycle 20

    def first_order(k: int) -> float:  # the drive's current at the start of cycle k
        t = (k - 21) * period + (period - delay)  # since the step took effect
        return 1.0 - math.exp(-t / tau) if t > 0 else 0.0

    # every cycle a report (the worst case for a band): the exact response never mismatches
    assert _drive(_tracking(tau, delay), cmds, first_order, every=1) == []
    # the response of a drive four times slower does, for longer than the window
    slow = _drive(_tracking(tau, delay, window=0.002), cmds,
                  lambda k: first_order(k) if k < 21 else 1.0 - math.exp(
                      -((k - 21) * period + period - delay) / (4 * tau)), every=1)
    assert slow and 22 < slow[0][0] <= 30  # (the band spans two periods: not at once)
    # a delay of more than a period: the command of two cycles before is the one acting
    assert _drive(_tracking(0.0, 1.5e-3), cmds,
                  lambda k: 1.0 if k >= 22 else 0.0, every=1) == []


def test_actuator_tracking_saturates_the_model_at_the_drives_peak() -> None:
    cmds = [3.0] * 100  # beyond the 2.4 A the drive can give (the host never asks this)
    assert _drive(_tracking(), cmds, lambda k: 2.4 if k else 0.0) == []
    assert _drive(_tracking(), cmds, lambda k: 3.0 if k else 0.0) != []


def test_actuator_tracking_reset_starts_the_model_from_zero() -> None:
    m = _tracking(tau=1e-3)
    _drive(m, [2.0] * 50, lambda k: 2.0)
    m.reset()
    assert m.check(obs(t=1.0, drive_reports=100, drive_current=0.0, current_sent=0.0)) is None


def test_implausible_sensor_trips_on_n_refusals_within_the_window() -> None:
    m = ImplausibleSensor(max_rejects=3, window=1.0)
    assert m.check(obs(t=0.0, sensor_rejects=1)) is None
    assert m.check(obs(t=0.5, sensor_rejects=2)) is None
    assert m.check(obs(t=0.6, sensor_rejects=2)) is None
    found = m.check(obs(t=0.9, sensor_rejects=3))
    assert found is not None and found.trip is Trip.IMPLAUSIBLE_SENSOR
    assert found.detail.startswith("3 encoder samples refused as implausible within 0.900 s")
    # spread wider than the window: no trip
    m2 = ImplausibleSensor(max_rejects=3, window=1.0)
    assert all(m2.check(obs(t=0.6 * n, sensor_rejects=n)) is None for n in range(1, 10))
    # two at once count twice; a reset forgets those before it; 0 is no count
    m3 = ImplausibleSensor(max_rejects=3, window=1.0)
    assert m3.check(obs(t=0.0, sensor_rejects=2)) is None
    m3.reset()
    assert m3.check(obs(t=0.1, sensor_rejects=3)) is None
    assert m3.check(obs(t=0.2, sensor_rejects=0)) is None
    assert m3.check(obs(t=0.3, sensor_rejects=5)) is not None


def test_the_default_list_judges_a_foreign_sender_first() -> None:
    """A foreign frame in the cycle the drive reports the fault it caused (a foreign
    ESTOP_HOST): the trip names the cause, not the consequence."""
    cfg = SupervisorConfig(auto_arm=True, check_time=0.01, capture_hold=0.01, ramp_time=0.01)
    sup = Supervisor(cfg)
    t = _step(sup, 0.0, 0.1)
    assert sup.state is State.RUNNING
    sup.step(obs(t=t, foreign_frames=1, drive_fault=True))
    assert sup.trip is Trip.FOREIGN_SENDER

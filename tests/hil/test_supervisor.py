"""The safety supervisor, one test per path (pure logic, lockstep time)."""

from __future__ import annotations

import itertools
import math

import pytest

from drivers.protocol import EstopReason
from hil.limits import CommandLimiter
from hil.reactions import Reaction
from hil.supervisor import Observation, State, Supervisor, SupervisorConfig, Trip

DT = 1e-3
CFG = SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, enable_timeout=0.02,
                       ramp_time=0.1, overrun_grace=0.2, auto_arm=True)


def obs(t: float, **kw: object) -> Observation:
    base = dict(t=t, encoder_ok=True, encoder_status=0, theta=0.01, x=0.0, theta_dot=0.0,
                x_dot=0.0, link_errors=0, overrun=False, drive_seen=True, drive_enabled=False,
                drive_fault=False, estop_frame=None, output_finite=True,
                theta_dot_model=0.0, x_dot_model=0.0, theta_dot_bound=0.01, x_dot_bound=0.001,
                theta_accel=0.0, x_accel=0.0, theta_accel_tol=1.0, x_accel_tol=1.0)
    base.update(kw)
    return Observation(**base)  # type: ignore[arg-type]


class Rig:
    """Drives a supervisor through cycles, with a drive that follows the enable request."""

    def __init__(self, cfg: SupervisorConfig = CFG) -> None:
        self.sup = Supervisor(cfg)
        self.k = 0
        self.enabled = False
        self.decisions: list = []

    def cycle(self, **kw: object) -> object:
        kw.setdefault("drive_enabled", self.enabled)
        d = self.sup.step(obs(self.k * DT, **kw))
        self.enabled = d.enable
        self.k += 1
        self.decisions.append(d)
        return d

    def run_until(self, state: State, limit: int = 5000, **kw: object) -> None:
        for _ in range(limit):
            if self.cycle(**kw).state is state:  # type: ignore[attr-defined]
                return
        raise AssertionError(f"never reached {state}; at {self.sup.state}")


def running() -> Rig:
    r = Rig()
    r.run_until(State.RUNNING)
    return r


def test_startup_goes_through_every_state_in_order() -> None:
    r = running()
    seen = []
    for d in r.decisions:
        if not seen or seen[-1] is not d.state:
            seen.append(d.state)
    assert seen == [State.CHECKING, State.WAIT_CAPTURE, State.ARMING, State.RUNNING]
    # the estimators are reset exactly once, when the drive reports enabled
    assert sum(d.reset_controller for d in r.decisions) == 1
    # the limit ramps from the start fraction up to full during ARMING
    arming = [d.current_limit for d in r.decisions if d.state is State.ARMING and d.use_controller]
    assert arming[0] == pytest.approx(CFG.ramp_start_fraction * CFG.current_limit, rel=0.05)
    assert all(b >= a for a, b in itertools.pairwise(arming))
    assert r.decisions[-1].current_limit == CFG.current_limit
    # state changes are named in the events
    states = [e.message.split(":")[0] for e in r.sup.events if e.message.split(":")[0] in
              {s.value for s in State}]
    assert states == ["CHECKING", "WAIT_CAPTURE", "ARMING", "RUNNING"]


def test_no_motion_before_arming() -> None:
    r = Rig()
    r.run_until(State.ARMING)
    assert all(not d.enable and not d.use_controller and d.current_limit == 0
               for d in r.decisions[:-1])


@pytest.mark.parametrize(
    ("kw", "why"),
    [
        ({"theta": 0.2}, "outside the capture window"),
        ({"theta_dot": 1.0}, "not still"),
        ({"drive_fault": True}, "drive fault"),
        ({"encoder_ok": False}, "stale encoder"),
        ({"encoder_status": 1}, "encoder error bit"),
        ({"drive_seen": False}, "no drive status"),
        ({"x": 0.35}, "cart outside its soft limit"),
        ({"drive_braking": True}, "drive still braking (quick stop)"),
    ],
)
def test_refuses_to_arm(kw: dict, why: str) -> None:
    r = Rig()
    for _ in range(2000):
        r.cycle(**kw)
    assert r.sup.state in (State.CHECKING, State.WAIT_CAPTURE), why
    assert not any(d.enable for d in r.decisions), why


def test_refuses_to_arm_with_bad_link_health() -> None:
    r = Rig()
    for k in range(2000):
        r.cycle(link_errors=k // 3)  # a frame refused every third cycle
    assert r.sup.state is State.CHECKING
    assert not any(d.enable for d in r.decisions)


def test_a_second_commander_on_the_bus_holds_checking() -> None:
    """A frame on the host's own identifiers from another node, every 20 ms (the checks
    need 50 ms): never out of CHECKING, never enabled, and CHECKING says why; once the
    bus is quiet the startup goes on."""
    r = Rig()
    for k in range(1000):
        r.cycle(foreign_frames=1 + k // 20)
        if k % 20 == 0:
            assert "a bus without a second commander" in r.sup.waiting_for
    assert all(d.state is State.CHECKING and not d.enable for d in r.decisions)
    assert not r.sup.checks_ok
    assert any("second commander" in e.message for e in r.sup.events)
    r.run_until(State.RUNNING, foreign_frames=50)  # no new ones


def test_a_second_commander_during_capture_goes_back_to_checking() -> None:
    r = Rig()
    r.run_until(State.WAIT_CAPTURE)
    assert r.cycle(foreign_frames=1).state is State.CHECKING  # type: ignore[attr-defined]
    assert "second commander" in r.sup.events[-1].message


def test_capture_must_be_held_for_the_hold_time() -> None:
    r = Rig()
    r.run_until(State.WAIT_CAPTURE)
    # in and out of the window every 50 ms: never held for 100 ms
    for k in range(1000):
        r.cycle(theta=0.01 if (k // 50) % 2 == 0 else 0.2)
    assert r.sup.state is State.WAIT_CAPTURE
    r.run_until(State.ARMING)


TRIPS = [
    ({"theta": 0.5}, Trip.THETA_LIMIT),
    ({"x": -0.31}, Trip.CART_LIMIT),
    ({"x_dot_model": 2.0}, Trip.CART_SPEED),
    ({"drive_fault": True}, Trip.DRIVE_FAULT),
    ({"drive_enabled": False}, Trip.DRIVE_FAULT),
    ({"drive_seen": False}, Trip.DRIVE_FAULT),
    ({"output_finite": False}, Trip.NON_FINITE_OUTPUT),
    ({"estop_frame": int(EstopReason.BUTTON)}, Trip.ESTOP_FRAME),
]


@pytest.mark.parametrize(("kw", "trip"), TRIPS)
def test_every_trip_stops_in_the_cycle_that_detects_it(kw: dict, trip: Trip) -> None:
    r = running()
    d = r.cycle(**kw)
    assert d.state is State.ESTOP  # type: ignore[attr-defined]
    assert r.sup.trip is trip
    assert not d.enable and not d.use_controller and d.current_limit == 0  # type: ignore[attr-defined]
    # STO: ESTOP_HOST now; SS1: the drive's quick stop now, ESTOP_HOST once it is over
    sto = r.sup.reactions[trip] is Reaction.STO
    assert (d.estop is not None) is sto and d.quick_stop is not sto  # type: ignore[attr-defined]
    _latched_until_reset(r)


def test_stale_encoder_trips_after_n_periods() -> None:
    r = running()
    for _ in range(CFG.stale_periods):
        assert r.cycle(encoder_ok=False).state is State.RUNNING  # type: ignore[attr-defined]
    d = r.cycle(encoder_ok=False)
    assert d.state is State.ESTOP and r.sup.trip is Trip.STALE_ENCODER  # type: ignore[attr-defined]
    _latched_until_reset(r)


def test_e2e_error_rate_trips() -> None:
    r = running()
    n = 0
    for _ in range(CFG.e2e_max_errors):
        n += 1
        assert r.cycle(link_errors=n).state is State.RUNNING  # type: ignore[attr-defined]
    d = r.cycle(link_errors=n + 1)
    assert d.state is State.ESTOP and r.sup.trip is Trip.E2E_ERRORS  # type: ignore[attr-defined]
    assert d.quick_stop and d.estop is None  # type: ignore[attr-defined]  # SS1 by default
    d = r.cycle(link_errors=n + 1)  # the drive reports it is disabled: braking is over
    assert d.estop is EstopReason.E2E_ERRORS and not d.quick_stop  # type: ignore[attr-defined]


def test_overruns_do_not_trip_during_the_startup_grace() -> None:
    cfg = SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, enable_timeout=0.02,
                           ramp_time=0.1, overrun_grace=1.0, auto_arm=True)
    r = Rig(cfg)
    r.run_until(State.RUNNING)
    while r.k * DT < cfg.overrun_grace - DT / 2:
        assert r.cycle(overrun=True).state is State.RUNNING  # type: ignore[attr-defined]
    # after the grace a streak starts from nothing: overrun_streak more cycles trip
    for _ in range(cfg.overrun_streak - 1):
        assert r.cycle(overrun=True).state is State.RUNNING  # type: ignore[attr-defined]
    d = r.cycle(overrun=True)
    assert d.state is State.ESTOP and r.sup.trip is Trip.OVERRUN  # type: ignore[attr-defined]


def test_overruns_in_the_grace_are_forgiven_not_counted_later() -> None:
    cfg = SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, enable_timeout=0.02,
                           ramp_time=0.1, overrun_grace=0.2, overrun_window=1000,
                           overrun_window_max=10, auto_arm=True)
    r = Rig(cfg)
    for _ in range(60):  # 60 overruns in the grace, before arming
        r.cycle(overrun=True)
    r.run_until(State.RUNNING)
    for _ in range(1000):  # the window still holds them: they must not trip now
        assert r.cycle().state is State.RUNNING  # type: ignore[attr-defined]
    for _ in range(cfg.overrun_window_max):  # but overruns after the grace do count
        r.cycle(overrun=True)
        r.cycle()
    assert r.sup.state is State.RUNNING
    assert r.cycle(overrun=True).state is State.ESTOP  # type: ignore[attr-defined]


def test_overrun_streak_trips() -> None:
    r = running()
    for _ in range(CFG.overrun_streak - 1):
        assert r.cycle(overrun=True).state is State.RUNNING  # type: ignore[attr-defined]
    d = r.cycle(overrun=True)
    assert d.state is State.ESTOP and r.sup.trip is Trip.OVERRUN  # type: ignore[attr-defined]
    assert d.quick_stop and d.estop is None  # type: ignore[attr-defined]  # SS1 by default
    d = r.cycle(overrun=True)
    assert d.estop is EstopReason.OVERRUN and not d.quick_stop  # type: ignore[attr-defined]


def test_windowed_overruns_trip() -> None:
    r = running()
    for _ in range(CFG.overrun_window_max):
        r.cycle(overrun=True)
        r.cycle()
    assert r.sup.state is State.RUNNING
    d = r.cycle(overrun=True)
    assert d.state is State.ESTOP and r.sup.trip is Trip.OVERRUN  # type: ignore[attr-defined]


def test_estop_frame_trips_in_every_state() -> None:
    r = Rig()
    d = r.cycle(estop_frame=int(EstopReason.BUTTON))
    assert d.state is State.ESTOP  # type: ignore[attr-defined]
    assert d.estop is EstopReason.BUTTON  # type: ignore[attr-defined]


def test_arming_times_out_if_the_drive_does_not_enable() -> None:
    r = Rig()
    r.run_until(State.ARMING)
    for _ in range(int(CFG.enable_timeout / DT) + 2):
        d = r.sup.step(obs(r.k * DT, drive_enabled=False))
        r.k += 1
    assert d.state is State.ESTOP and r.sup.trip is Trip.DRIVE_FAULT


def test_controlled_stop() -> None:
    r = running()
    r.sup.request_stop()
    d = r.cycle()
    assert d.state is State.STOPPED and not d.enable and d.estop is None  # type: ignore[attr-defined]


def test_reset_goes_back_through_checking_and_capture() -> None:
    r = running()
    r.cycle(theta=0.5)
    assert r.sup.state is State.ESTOP
    r.cycle()  # SS1: the drive reports its quick stop over, ESTOP_HOST goes out
    r.sup.request_reset()
    d = r.cycle()
    assert d.state is State.CHECKING and d.fault_reset  # type: ignore[attr-defined]
    assert not d.enable  # type: ignore[attr-defined]
    # with the pendulum outside the capture window it never re-arms by itself
    for _ in range(1000):
        assert not r.cycle(theta=0.2).enable  # type: ignore[attr-defined]


def test_the_drive_leaving_operation_enabled_trips_during_the_arming_ramp() -> None:
    r = Rig()
    r.run_until(State.ARMING)
    r.cycle()  # the drive follows the enable: it reports operation enabled
    d = r.cycle()
    assert d.state is State.ARMING and d.use_controller  # type: ignore[attr-defined]
    d = r.cycle(drive_enabled=False)
    assert d.state is State.ESTOP and r.sup.trip is Trip.DRIVE_FAULT  # type: ignore[attr-defined]
    assert "left operation enabled" in r.sup.trip_detail


def test_a_stale_drive_status_trips_while_arming_too() -> None:
    r = Rig()
    r.run_until(State.ARMING)
    d = r.cycle(drive_seen=False)
    assert d.state is State.ESTOP and "stale" in r.sup.trip_detail  # type: ignore[attr-defined]


def test_a_flagged_encoder_status_counts_as_stale_and_is_named() -> None:
    r = running()
    for _ in range(CFG.stale_periods):
        r.cycle(encoder_ok=False, encoder_status=0x8)
    assert r.sup.state is State.RUNNING
    r.cycle(encoder_ok=False, encoder_status=0x8)
    assert r.sup.trip is Trip.STALE_ENCODER and "STALE_SAMPLE" in r.sup.trip_detail


def test_a_reset_outside_estop_or_stopped_is_dropped() -> None:
    r = running()
    r.sup.request_reset()
    assert r.cycle().state is State.RUNNING  # type: ignore[attr-defined]
    assert any("reset ignored" in e.message for e in r.sup.events)
    d = r.cycle(theta=0.5)
    assert d.state is State.ESTOP  # type: ignore[attr-defined]
    for _ in range(100):  # the earlier key press does not clear it
        assert r.cycle(drive_enabled=False).state is State.ESTOP  # type: ignore[attr-defined]


def test_a_reset_in_the_cycle_of_an_estop_frame_does_not_clear_it_next_cycle() -> None:
    r = running()
    r.sup.request_reset()
    assert r.cycle(estop_frame=int(EstopReason.BUTTON)).state is State.ESTOP  # type: ignore[attr-defined]
    assert r.cycle(drive_enabled=False).state is State.ESTOP  # type: ignore[attr-defined]


def test_a_reset_pulses_the_fault_reset_while_the_drive_refuses_it_then_gives_up() -> None:
    cfg = SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, auto_arm=True,
                           fault_reset_interval=0.01, fault_reset_timeout=0.1)
    r = Rig(cfg)
    r.run_until(State.RUNNING)
    r.cycle(drive_fault=True)
    assert r.sup.state is State.ESTOP
    r.sup.request_reset()
    pulses = [r.k for _ in range(300) if r.cycle(drive_fault=True, drive_enabled=False)
              .fault_reset]  # type: ignore[attr-defined]
    k0 = pulses[0]
    assert pulses == list(range(k0, k0 + 101, 10))  # every 10 ms for 0.1 s, then no more
    assert r.sup.state is State.CHECKING
    assert "still faulted 0.1 s after the operator reset" in r.sup.waiting_for
    # once the drive takes a reset it stops, and the startup goes on
    r.sup.request_reset()  # ignored: nothing latched in CHECKING
    r.run_until(State.WAIT_CAPTURE)


def test_a_preflight_that_ends_in_an_estop_has_not_passed() -> None:
    r = Rig(SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, auto_arm=False))
    for _ in range(100):
        r.cycle()
    assert r.sup.checks_ok
    r.cycle(estop_frame=int(EstopReason.BUTTON))
    assert r.sup.state is State.ESTOP and not r.sup.checks_ok


def test_manual_arming_needs_an_operator_request() -> None:
    r = Rig(SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, auto_arm=False))
    for _ in range(500):
        r.cycle()
    assert r.sup.state is State.CHECKING
    r.sup.request_arm()
    r.run_until(State.ARMING)


def _latched_until_reset(r: Rig) -> None:
    for _ in range(200):  # healthy readings do not clear the latch
        d = r.cycle(drive_enabled=False)
        assert d.state is State.ESTOP and not d.enable and d.estop is not None  # type: ignore[attr-defined]
    r.sup.request_reset()
    assert r.cycle(drive_enabled=False).state is State.CHECKING  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("kw", "match"),
    [({"theta_balance": -1.0}, "theta_balance"), ({"stale_periods": 0}, "stale_periods"),
     ({"auto_arm": 1}, "auto_arm"), ({"ramp_start_fraction": 0.0}, "ramp_start_fraction"),
     ({"capture_window": 1.0}, "capture_window"), ({"current_limit": math.nan}, "current_limit"),
     ({"e2e_max_errors": 2000}, r"e2e_max_errors = 2000: must not exceed supervisor.e2e_window"),
     ({"overrun_window_max": 5, "overrun_window": 4}, "overrun_window_max = 5"),
     ({"fault_reset_interval": 0.0}, "fault_reset_interval"),
     ({"tracking_tau": 0.2}, r"tracking_tau = 0.2: must be in \[0, 0.1\] s"),
     ({"tracking_tau": -1e-3}, "tracking_tau = -0.001: must be a finite number >= 0"),
     ({"tracking_delay": 0.02}, r"tracking_delay = 0.02: must be in \[0, 0.01\] s"),
     ({"tracking_tolerance": 0.0}, "tracking_tolerance = 0.0: must be a finite number > 0"),
     ({"tracking_tolerance": 3.0}, "tracking_tolerance = 3.0 A: must not exceed current_limit"),
     ({"tracking_window": 2.0}, r"tracking_window = 2.0: must be in \[0, 1\] s"),
     ({"sensor_theta_rate_max": 0.0}, "sensor_theta_rate_max = 0.0: must be a finite number > 0"),
     ({"sensor_theta_accel_max": -5.0}, "sensor_theta_accel_max = -5.0: must be a finite"),
     ({"sensor_x_rate_max": math.inf}, "sensor_x_rate_max = inf: must be a finite number"),
     ({"sensor_x_accel_max": 0}, "sensor_x_accel_max = 0: must be a finite number > 0"),
     ({"sensor_count_error": 0.25}, r"sensor_count_error = 0.25: must be in \[0.5, 1000\]"),
     ({"sensor_time_error": 0.05}, r"sensor_time_error = 0.05: must be in \[0, 0.01\] s"),
     ({"sensor_reject_max": 0}, "sensor_reject_max = 0: must be an integer >= 1"),
     ({"sensor_reject_window": 0.0}, "sensor_reject_window = 0.0: must be a finite number > 0"),
     ({"sensor_reject_window": 100.0}, r"sensor_reject_window = 100.0: must be in \(0, 60\]")],
)
def test_bad_config_is_named(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SupervisorConfig(**kw)


def test_limiter_saturates_and_slews_and_flags() -> None:
    lim = CommandLimiter(slew_rate=100.0, period=DT)  # 0.1 A per cycle
    assert lim.apply(0.05, 2.0) == (0.05, False)
    out, limited = lim.apply(1.0, 2.0)
    assert out == pytest.approx(0.15) and limited
    for _ in range(30):
        out, limited = lim.apply(5.0, 2.0)
    assert out == 2.0 and limited
    assert lim.apply(math.nan, 2.0) == (0.0, True)
    lim.apply(1.0, 2.0)
    assert lim.stop() == 0.0
    assert lim.apply(0.0, 2.0) == (0.0, False)  # a stop is immediate, no slew
    with pytest.raises(ValueError, match="slew_rate"):
        CommandLimiter(0.0, DT)


# -- SS1: the braking phase of ESTOP -----------------------------------------------------


def _braking(r: Rig, cycles: int, **kw: object) -> list:
    """Cycles with the drive reporting its quick stop (QUICK_STOP_ACTIVE)."""
    return [r.cycle(drive_enabled=False, drive_braking=True, **kw) for _ in range(cycles)]


def test_ss1_commands_the_quick_stop_until_the_drive_ends_it_then_stos() -> None:
    r = running()
    assert r.sup.reactions[Trip.THETA_LIMIT] is Reaction.SS1  # the default
    d = r.cycle(theta=0.5)
    assert d.state is State.ESTOP and d.quick_stop and d.estop is None  # type: ignore[attr-defined]
    assert r.sup.braking
    # the drive still reports enabled (its report lags), then braking: the host waits
    d = r.cycle(drive_enabled=True)
    assert d.quick_stop and d.estop is None  # type: ignore[attr-defined]
    for d in _braking(r, 30):
        assert d.state is State.ESTOP and d.quick_stop and d.estop is None
        assert not d.enable and d.current_limit == 0 and not d.use_controller
    # the drive reports SWITCH_ON_DISABLED: braking is over, STO as ever
    d = r.cycle(drive_enabled=False, drive_braking=False)
    assert d.estop is EstopReason.THETA_LIMIT and not d.quick_stop  # type: ignore[attr-defined]
    assert not r.sup.braking
    messages = [e.message for e in r.sup.events]
    assert any(m.startswith("ESTOP: trip THETA_LIMIT") and "SS1" in m for m in messages)
    assert any(m.startswith("SS1 braking over after 0.032 s: the drive reports it has ended"
                            " its quick stop; STO") for m in messages), messages
    _latched_until_reset(r)


@pytest.mark.parametrize(("kw", "why"), [
    ({"estop_frame": int(EstopReason.BUTTON)}, "an ESTOP frame"),
    ({"drive_fault": True}, "reports a fault"),
    ({"drive_seen": False}, "status went stale"),
])
def test_ss1_braking_ends_at_once_when_the_drive_cannot_be_trusted(kw: dict, why: str) -> None:
    r = running()
    r.cycle(x=0.35)  # CART_LIMIT: SS1
    assert r.sup.braking and r.sup.trip is Trip.CART_LIMIT
    _braking(r, 3)
    d = r.cycle(drive_enabled=False, drive_braking=True, **kw)
    assert d.estop is EstopReason.CART_LIMIT and not d.quick_stop  # type: ignore[attr-defined]
    assert any(why in e.message and e.level == 4 for e in r.sup.events), r.sup.events


def test_ss1_braking_ends_after_ss1_timeout() -> None:
    r = Rig(SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, enable_timeout=0.02,
                             ramp_time=0.1, auto_arm=True, ss1_timeout=0.05))
    r.run_until(State.RUNNING)
    r.cycle(x_dot_model=2.0)  # CART_SPEED (judged on the model observer's speed): SS1
    decisions = _braking(r, 60)
    first = next(i for i, d in enumerate(decisions) if d.estop is not None)
    assert first == 49  # 50 ms after the trip
    assert all(d.quick_stop for d in decisions[:first])
    assert any("ss1_timeout = 0.05 s" in e.message for e in r.sup.events)


def test_a_reset_while_braking_is_dropped() -> None:
    r = running()
    r.cycle(theta=0.5)
    r.sup.request_reset()
    d = _braking(r, 1)[0]
    assert d.state is State.ESTOP and d.quick_stop  # type: ignore[attr-defined]
    assert any("reset ignored: the drive is still braking" in e.message for e in r.sup.events)
    d = r.cycle(drive_enabled=False)  # over: the stop is latched, the reset was not kept
    assert d.state is State.ESTOP and d.estop is not None  # type: ignore[attr-defined]


def test_the_reaction_table_sets_sto_or_ss1_per_trip() -> None:
    cfg = SupervisorConfig(period=DT, check_time=0.05, capture_hold=0.1, enable_timeout=0.02,
                           ramp_time=0.1, auto_arm=True, reactions={"THETA_LIMIT": "STO"})
    r = Rig(cfg)
    r.run_until(State.RUNNING)
    d = r.cycle(theta=0.5)
    assert d.estop is EstopReason.THETA_LIMIT and not d.quick_stop  # type: ignore[attr-defined]
    assert r.sup.reactions[Trip.CART_LIMIT] is Reaction.SS1  # the rows not given: defaults
    assert any("trip THETA_LIMIT" in e.message and e.message.endswith("; STO")
               for e in r.sup.events)


def test_no_braking_unless_the_drive_may_be_enabled_or_the_loop_ends() -> None:
    r = Rig()
    r.run_until(State.WAIT_CAPTURE)
    d = r.sup.trip_now(Trip.OPERATOR, "operator stop before arming", r.k * DT)
    assert d.estop is EstopReason.OPERATOR and not d.quick_stop  # nothing to brake
    r = running()
    d = r.sup.trip_now(Trip.OPERATOR, "the loop ended", r.k * DT, sto=True)
    assert d.estop is EstopReason.OPERATOR and not d.quick_stop
    r = running()
    r.cycle(theta=0.5)
    assert r.sup.end_braking(r.k * DT, "the loop ended") is EstopReason.THETA_LIMIT
    assert not r.sup.braking and r.sup.end_braking(r.k * DT, "again") is None
    assert any("the loop ended; STO" in e.message for e in r.sup.events)

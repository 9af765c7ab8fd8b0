"""The safety supervisor, one test per path (pure logic, lockstep time)."""

from __future__ import annotations

import itertools
import math

import pytest

from drivers.protocol import EstopReason
from hil.limits import CommandLimiter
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
    assert d.estop is not None  # type: ignore[attr-defined]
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
    assert d.estop is EstopReason.E2E_ERRORS  # type: ignore[attr-defined]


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
    assert d.estop is EstopReason.OVERRUN  # type: ignore[attr-defined]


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
     ({"fault_reset_interval": 0.0}, "fault_reset_interval")],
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

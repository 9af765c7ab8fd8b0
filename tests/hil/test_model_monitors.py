"""The model monitors one by one (issue 12): model consistency (a sensor that reads
still where the nominal model says it must move) and the predictive cart limit (the
stopping distance at the quick stop's deceleration), and CART_SPEED judged on the model
observer's speed. Pure logic: observations in, findings out."""

from __future__ import annotations

import math
from typing import Any

import pytest

from controller.model import CartPoleParams
from hil.config import load_config
from hil.model_monitors import ModelConsistency, ModelFacts, StoppingDistance, brake_deceleration
from hil.monitors import MotionLimits, Observation, Trip
from hil.supervisor import SupervisorConfig, default_monitors, make_model_observer, model_facts

DT = 1e-3
Q_TH = 2 * math.pi / 10000
FACTS = ModelFacts(theta_quantum=Q_TH, x_quantum=1e-6, brake_decel=40.0)

#: a clean cycle with the drive enabled, the cart and pole still, no force
BASE: dict[str, Any] = dict(t=0.0, encoder_ok=True, encoder_status=0, theta=0.01, x=0.0,
                            theta_dot=0.0, x_dot=0.0, link_errors=0, overrun=False,
                            drive_seen=True, drive_enabled=True, drive_fault=False,
                            estop_frame=None, output_finite=True, theta_dot_model=0.0,
                            x_dot_model=0.0, theta_dot_bound=0.01, x_dot_bound=0.001,
                            theta_accel=0.0, x_accel=0.0, theta_accel_tol=1.0,
                            x_accel_tol=1.0)


def obs(k: int, **changes: Any) -> Observation:
    return Observation(**{**BASE, "t": k * DT, **changes})


def consistency(holdoff: float = 0.0, window: float = 0.1, still_timeout: float = 0.0,
                still_timeout_x: float = 0.0) -> ModelConsistency:
    m = ModelConsistency(FACTS, still_counts=1, window=window, holdoff=holdoff, period=DT,
                         still_timeout=still_timeout, still_timeout_x=still_timeout_x)
    m.reset()
    return m


def test_a_cart_that_stops_reading_while_it_moves_trips_at_the_first_still_sample() -> None:
    m = consistency()
    v = 0.08  # m/s: 80 counts a period
    for k in range(20):
        assert m.check(obs(k, x=v * k * DT, x_dot_model=v)) is None
    frozen = v * 19 * DT
    found = m.check(obs(20, x=frozen, x_dot_model=v))  # the count repeats
    assert found is not None and found.trip is Trip.MODEL_MISMATCH
    assert found.detail.startswith("x reads still")


def test_a_cart_held_by_friction_under_a_force_within_the_tolerance_is_no_finding() -> None:
    m = consistency()
    for k in range(3000):  # 3 s still, 0.8 m/s² of force against 1 m/s² of tolerance
        assert m.check(obs(k, x_accel=0.8, x_accel_tol=1.0, theta_accel=-0.9)) is None


def test_a_still_pole_under_a_force_the_model_says_must_turn_it_trips() -> None:
    # 3 rad/s² guaranteed (5 nominal, 2 tolerance): ½·3·τ² passes the 2-count band
    # (1.26 mrad) plus the rate's uncertainty 0.01·τ after about 35 ms
    m = consistency()
    found = None
    for k in range(200):
        found = m.check(obs(k, theta_accel=5.0, theta_accel_tol=2.0))
        if found is not None:
            break
    assert found is not None and found.trip is Trip.MODEL_MISMATCH
    assert found.detail.startswith("theta reads still")
    tau = math.sqrt(2 * 2 * Q_TH / 3.0)
    assert tau * 1e3 < k < tau * 1e3 + 15


def test_a_still_run_is_judged_over_windows_so_a_late_force_is_not_hidden_by_its_age() -> None:
    # 20 s of honest stillness, then the force that must turn the pole: over the whole
    # run the model's error bound (∝ τ²) would hide it; over windows it is found, as soon
    # as after a short run
    m = consistency(window=0.1)
    for k in range(20_030):  # (not on a window boundary)
        assert m.check(obs(k, theta_accel=0.5, theta_accel_tol=1.0)) is None
    k_found = None
    for k in range(20_030, 20_330):
        if m.check(obs(k, theta_accel=5.0, theta_accel_tol=2.0)) is not None:
            k_found = k
            break
    assert k_found is not None and k_found - 20_030 <= 100


def test_nothing_is_judged_during_the_holdoff_after_arming() -> None:
    m = consistency(holdoff=0.05)
    v = 0.08
    for k in range(10):
        assert m.check(obs(k, x=v * k * DT, x_dot_model=v)) is None
    found_at = None
    for k in range(10, 100):  # frozen from cycle 10 on
        if m.check(obs(k, x=v * 9 * DT, x_dot_model=v)) is not None:
            found_at = k
            break
    assert found_at == 50  # the first cycle 50 ms after the first one since reset()


def test_a_missing_sample_ends_the_run() -> None:
    m = consistency()
    v = 0.08
    for k in range(10):
        assert m.check(obs(k, x=v * k * DT, x_dot_model=v)) is None
    assert m.check(obs(10, encoder_ok=False, x=v * 9 * DT, x_dot_model=v)) is None
    # the next valid sample starts a new run (nothing to compare with), the one after trips
    assert m.check(obs(11, x=v * 9 * DT, x_dot_model=v)) is None
    found = m.check(obs(12, x=v * 9 * DT, x_dot_model=v))
    assert found is not None and found.trip is Trip.MODEL_MISMATCH


def test_a_sensor_that_dithers_by_one_count_reads_still() -> None:
    m = consistency()
    for k in range(2000):  # ±1 count around a still cart and pole, no force
        d = (-1, 0, 1, 0)[k % 4]
        assert m.check(obs(k, x=d * 1e-6, theta=0.01 + d * Q_TH)) is None


def test_both_encoders_reading_still_too_long_is_a_finding_though_the_model_allows_it() -> None:
    # a pendulum at rest under no force: the model allows it, the plausibility rule not
    m = consistency(still_timeout=0.5)
    for k in range(500):
        assert m.check(obs(k)) is None
    found = m.check(obs(500))
    assert found is not None and found.trip is Trip.MODEL_MISMATCH
    assert found.detail.startswith("theta and x both read still for 0.50 s")
    # one channel that moves is no finding, nor is anything with the rule off
    m = consistency(still_timeout=0.5)
    for k in range(2000):
        assert m.check(obs(k, x=(k % 2) * 2e-6)) is None  # the cart moves two counts
    m = consistency(still_timeout=0.0)
    for k in range(2000):
        assert m.check(obs(k)) is None


def test_the_cart_alone_reading_still_too_long_beside_a_live_pole_is_a_finding() -> None:
    # the pole moves by two counts every other sample, so the rule for both never fires;
    # the cart alone trips at its own timeout, and only then
    def live(k: int) -> Observation:
        return obs(k, theta=0.01 + (k % 2) * 2 * Q_TH)

    m = consistency(still_timeout=0.5, still_timeout_x=0.5)
    for k in range(500):
        assert m.check(live(k)) is None, k
    found = m.check(live(500))
    assert found is not None and found.trip is Trip.MODEL_MISMATCH
    assert found.detail.startswith("x reads still for 0.50 s (0 m) while the pendulum is"
                                   " balanced: the cart must move"), found.detail
    # with the cart's rule off, nothing; nor for a still pole beside a live cart
    m = consistency(still_timeout=0.5)
    for k in range(3000):
        assert m.check(live(k)) is None
    m = consistency(still_timeout=0.5, still_timeout_x=0.5)
    for k in range(3000):
        assert m.check(obs(k, x=(k % 2) * 2e-6)) is None


@pytest.mark.parametrize("timing", ["late wakes", "overruns"])
def test_a_frozen_reading_is_still_caught_on_a_loaded_host(timing: str) -> None:
    # every other sample irregular (a wake later than the jitter allows, or an overrun
    # flagged): the model windows restart at each, but a frozen count is frozen however
    # late its samples come, so the stillness rules still trip at their timeouts
    facts = FACTS._replace(jitter=2e-4)
    m = ModelConsistency(facts, still_counts=1, window=0.1, holdoff=0.0, period=DT,
                         still_timeout=0.5, still_timeout_x=0.5)
    m.reset()
    irregular = ({"late": 5e-4} if timing == "late wakes" else {"overrun": True})
    found = None
    for k in range(600):  # both counts frozen from cycle 0
        found = m.check(obs(k, **(irregular if k % 2 else {})))
        if found is not None:
            break
    assert found is not None and found.trip is Trip.MODEL_MISMATCH
    assert k == 500, k
    assert found.detail.startswith("theta and x both read still for 0.50 s"), found.detail


def test_the_stopping_distance_is_the_latency_then_the_quick_stop() -> None:
    sd = StoppingDistance(cart_soft_limit=0.3, brake_decel=40.0, latency=0.003)
    v, a, T = 2.0, 10.0, 0.003
    expected = 0.1 + v * T + 0.5 * a * T * T + (v + a * T) ** 2 / 80.0
    assert sd.reach(0.1, v, a) == pytest.approx(expected)
    assert sd.reach(0.1, -2.0, -10.0) == pytest.approx(0.1)  # moving away: only x


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_cart_that_could_not_stop_inside_the_soft_limit_trips_either_way(sign: float) -> None:
    sd = StoppingDistance(cart_soft_limit=0.3, brake_decel=40.0, latency=0.003)
    # 4 m/s at x = 0.05 needs 0.2 m to stop at 40 m/s²: 0.05 + 0.012 + 0.2 < 0.3 ...
    assert sd.check(obs(0, x=sign * 0.05, x_dot_model=sign * 4.0)) is None
    # ... at x = 0.1 it does not fit
    found = sd.check(obs(1, x=sign * 0.1, x_dot_model=sign * 4.0))
    assert found is not None and found.trip is Trip.STOPPING_DISTANCE
    assert ("+x" if sign > 0 else "-x") in found.detail
    # going the other way from there is fine, and a cycle without a sample is not judged
    assert sd.check(obs(2, x=sign * 0.1, x_dot_model=-sign * 4.0)) is None
    assert sd.check(obs(3, encoder_ok=False, x=sign * 0.29, x_dot_model=sign * 4.0)) is None


def test_the_stopping_distance_takes_the_worst_speed_and_acceleration_the_bounds_allow() -> None:
    sd = StoppingDistance(cart_soft_limit=0.3, brake_decel=40.0, latency=0.003)
    assert sd.check(obs(0, x=0.05, x_dot_model=4.0, x_dot_bound=0.0)) is None
    assert sd.check(obs(0, x=0.05, x_dot_model=4.0, x_dot_bound=0.5)) is not None
    # 200 m/s² more for the 3 ms of latency: 0.6 m/s faster when the brake starts
    assert sd.check(obs(0, x=0.05, x_dot_model=4.0, x_dot_bound=0.0, x_accel=200.0)) is not None


def test_cart_speed_is_judged_on_the_model_observers_speed_not_the_lagging_td() -> None:
    m = MotionLimits(theta_balance=0.35, cart_soft_limit=0.3, cart_speed_limit=1.5)
    assert m.check(obs(0, x_dot=1.2, x_dot_model=1.6)) is not None  # the TD lags behind
    assert m.check(obs(0, x_dot=1.6, x_dot_model=1.2)) is None


def test_the_quick_stops_guaranteed_deceleration() -> None:
    # 1.5 A · 47 N/A over 1.05 kg, less 30 % and 1 m/s² the model may be off by
    assert brake_deceleration(1.5, 47.0, 1.05, 0.3, 1.0) == pytest.approx(
        0.7 * 1.5 * 47.0 / 1.05 - 1.0)
    cfg = load_config("rig-sim")
    assert cfg.calibration is not None
    facts = model_facts(cfg.supervisor, cfg.calibration, CartPoleParams())
    assert facts.brake_decel == pytest.approx(0.7 * 1.2 * 47.0 / 1.05 - 0.7)  # rig-sim's
    assert facts.x_quantum == 1e-6 and facts.theta_quantum == pytest.approx(Q_TH)


def test_a_samples_jitter_counts_in_real_time_only() -> None:
    cfg = load_config("rig-sim")
    assert cfg.calibration is not None
    plant = CartPoleParams()
    sup = cfg.supervisor
    assert model_facts(sup, cfg.calibration, plant).jitter == 0.0
    assert model_facts(sup, cfg.calibration, plant, realtime=True).jitter == sup.model_jitter
    assert make_model_observer(sup, cfg.calibration, plant, realtime=True).jitter == 0.0002


def test_the_model_monitors_are_in_the_default_list_when_the_rig_is_known() -> None:
    cfg = SupervisorConfig()
    names = [type(m).__name__ for m in default_monitors(cfg, FACTS)]
    assert names[-2:] == ["ModelConsistency", "StoppingDistance"]
    assert "ModelConsistency" not in [type(m).__name__ for m in default_monitors(cfg)]


@pytest.mark.parametrize(("key", "value", "needles"), [
    ("model_bandwidth", 0.0, ["> 0"]),
    ("model_bandwidth", 2500.0, ["at most 2/period = 2000 rad/s"]),
    ("model_delay", 0.002, ["at most the period (0.001 s)"]),
    ("model_delay", -1e-4, [">= 0"]),
    ("model_rel_tol_theta", 1.0, ["must be in [0, 1)"]),
    ("model_rel_tol_x", -0.1, [">= 0"]),
    ("model_accel_tol_theta", -1.0, [">= 0"]),
    ("model_accel_tol_x", -1.0, [">= 0"]),
    ("model_still_counts", 0, ["an integer >= 1"]),
    ("model_window", 0.001, ["[2 periods = 0.002 s, 10 s]"]),
    ("model_window", 20.0, ["[2 periods = 0.002 s, 10 s]"]),
    ("model_holdoff", -1.0, [">= 0"]),
    ("brake_current", 0.0, ["> 0"]),
    ("brake_current", 0.02, ["guarantees no deceleration", "47.0 N/A", "1.05 kg",
                             "raise it to the drive's quick-stop current"]),
    ("stop_latency", 0.5, ["at most 0.1 s"]),
    ("model_still_timeout", -0.5, [">= 0"]),
    ("model_still_timeout_x", -0.5, [">= 0"]),
    ("model_jitter", 0.002, ["at most the period (0.001 s)"]),
    ("stop_latency", -1e-3, [">= 0"]),
])
def test_every_model_key_is_validated_with_a_clear_error(key: str, value: float,
                                                         needles: list[str]) -> None:
    from hil.config import ConfigError

    with pytest.raises(ConfigError) as exc:
        load_config("rig-sim", {"supervisor": {key: value}})
    msg = str(exc.value)
    assert msg.startswith(f"command line: [supervisor] {key} = {value!r}"), msg
    for n in needles:
        assert n in msg, (n, msg)


def test_the_shipped_profiles_set_the_model_keys_they_need() -> None:
    sim, rig_sim, rig = load_config("sim"), load_config("rig-sim"), load_config("rig")
    assert sim.supervisor.model_delay == 0.0  # the paper profile acts at the sample
    assert rig_sim.supervisor.model_delay == pytest.approx(0.00066)
    assert rig.supervisor.model_holdoff >= rig.supervisor.ramp_time  # the hand on the pole


def test_an_in_process_rigs_scenario_widens_the_models_tolerance_by_its_bound() -> None:
    # scenario 1 adds 0.0873 + 0.1 to each; scenario 2 a 5 N force besides (b1·5 = 7.4,
    # b2·5 = 4.9 at upright, with sim's relative tolerance, 0.1, on top)
    s1 = load_config("sim").supervisor_for_run()
    assert s1.model_accel_tol_x == pytest.approx(0.3 + 0.1873)
    assert s1.model_accel_tol_theta == pytest.approx(0.3 + 0.1873)
    s2 = load_config("sim", {"rig": {"scenario": 2}}).supervisor_for_run()
    assert s2.model_accel_tol_x == pytest.approx(0.3 + 0.6 + 1.1 * 5 * 4 / (3 * 1.35))
    assert s2.model_accel_tol_theta == pytest.approx(0.3 + 0.2 + 1.1 * 5 / (0.5 * 1.35))
    assert load_config("sim", {"rig": {"scenario": 0}}).supervisor_for_run() == \
        load_config("sim").supervisor
    # a rig the host does not run (another process, a real one) says nothing of it
    ext = load_config("rig")
    assert ext.supervisor_for_run() is ext.supervisor


def _irregular_real_time_run(handled: bool) -> Any:
    """A real-time loop on a loaded machine, replayed deterministically: every 8th cycle
    wakes 3.9 ms late and the clock skips the 3 deadlines that passed meanwhile (the
    next cycle reports the overrun); every other sample is taken up to 0.2 ms late. A
    pole held up by a PD force swings fast, the cart runs. The truth is (34) itself.
    ``handled``: as the bridge feeds the observer and the monitor (the periods skipped
    predicted, the sample's lateness given, irregular cycles seen by the monitor);
    otherwise as if every sample were one period after the last, on time. Returns the
    first finding, or None."""
    import random

    from controller.model import NominalModel
    from controller.model_observer import ModelObserver, ModelTolerance

    jitter = 0.0002
    params = CartPoleParams()
    model = NominalModel(params)
    ob = ModelObserver(params, DT, 200.0, 0.0, ModelTolerance(), Q_TH, 1e-6,
                       jitter=jitter if handled else 0.0)
    mon = ModelConsistency(FACTS._replace(jitter=jitter if handled else 0.0), still_counts=1,
                           window=0.1, holdoff=0.0, period=DT)
    mon.reset()
    rng = random.Random(11)
    th, om, x, v = 0.2, 0.0, 0.0, 0.5
    t, u = 0.0, 0.0
    k = k_prev = n = 0
    overran = False

    def advance_truth(t_end: float) -> None:
        nonlocal th, om, x, v, t
        while t < t_end - 1e-12:
            h = min(1e-4, t_end - t)
            f1, b1, f2, b2 = model.terms(th, om)
            a1, a2 = f1 + b1 * u, f2 + b2 * u
            th, om, x, v = th + h * om + 0.5 * h * h * a1, om + h * a1, \
                x + h * v + 0.5 * h * h * a2, v + h * a2
            t += h

    ob.reset(round(th / Q_TH) * Q_TH, 0.0)
    ob.theta_dot, ob.x_dot = om, v
    while k < 3000:
        stall = k % 8 == 7
        advance_truth(k * DT + (0.0039 if stall else rng.uniform(0.0, jitter)))
        zt, zx = round(th / Q_TH) * Q_TH, round(x * 1e6) * 1e-6
        gap = k - k_prev if handled else 1
        if handled and (gap > 1 or overran):
            ob.advance(gap, u, zt, zx, True, gap * DT)
        else:
            ob.step(u, zt, zx, True, ob.jitter)
        t_obs = k * DT if handled else n * DT
        found = mon.check(obs(0, t=t_obs, theta=zt, x=zx, overrun=overran and handled,
                              theta_dot_model=ob.theta_dot, x_dot_model=ob.x_dot,
                              theta_dot_bound=ob.theta_dot_bound, x_dot_bound=ob.x_dot_bound,
                              theta_accel=ob.theta_accel, x_accel=ob.x_accel,
                              theta_accel_tol=ob.theta_accel_tol,
                              x_accel_tol=ob.x_accel_tol))
        if found is not None:
            return found
        u = -(60.0 * zt + 8.0 * ob.theta_dot) - 2.0 * (zx - 0.2 * math.sin(3 * t))
        k_prev, n = k, n + 1
        overran = stall
        k += 4 if stall else 1  # the late cycle ends after the next deadlines: skipped
    return None


def test_irregular_real_time_sampling_is_no_finding() -> None:
    # `hil sim` in real time on a loaded machine tripped MODEL_MISMATCH before the
    # observer predicted the skipped periods and the runs restarted after irregular
    # cycles: "theta reads still ... while the model moves it 4.8 mrad"
    assert _irregular_real_time_run(handled=False) is not None
    assert _irregular_real_time_run(handled=True) is None


def _late_sample_then_on_time(flag: str) -> Any:
    """A pole turning at a steady 3.3 rad/s, sampled on the grid but for cycle 50, whose
    sample is 0.9 ms late (the loop descheduled in its spin, woken after its deadline
    with no period skipped); cycle 51 is on time, so it has moved only 0.3 mrad since
    cycle 50, under one count. ``flag``: how the monitor hears of cycle 50's timing:
    ``"late"`` (its wake's lateness), ``"overrun"`` (as after an overrun), ``"none"``.
    Returns the first finding, or None."""
    v = 3.3
    jitter = 0.0002
    m = ModelConsistency(FACTS._replace(jitter=jitter), still_counts=1, window=0.1,
                         holdoff=0.0, period=DT)
    m.reset()
    for k in range(100):
        off = 0.9e-3 if k == 50 else 0.0
        z = round((0.05 + v * (k * DT + off)) / Q_TH) * Q_TH
        found = m.check(obs(k, theta=z, theta_dot_model=v, theta_dot_bound=0.01,
                            theta_accel_tol=0.1, late=off if flag == "late" else 0.0,
                            overrun=k == 50 and flag == "overrun"))
        if found is not None:
            return found
    return None


def test_a_sample_off_its_instant_is_no_reference_for_the_next() -> None:
    # `hil sim` beside two CPU hogs: "theta reads still (0.0634602 rad, within 0.00126)
    # for 1 ms while the model moves it 0.00332 rad in 1 ms": a run started at a late
    # sample judged the next, on-time one against it as if a period apart
    found = _late_sample_then_on_time("none")
    assert found is not None and found.detail.startswith("theta reads still")
    assert _late_sample_then_on_time("late") is None
    assert _late_sample_then_on_time("overrun") is None  # (an overrun's sample is late too)


def test_a_jitter_the_model_observer_cannot_bound_is_refused_at_long_periods() -> None:
    # at 100 Hz with the default 200 rad/s poles, a sample 5 ms off its instant would feed
    # the rate bound back into itself with a gain above one half
    from hil.config import ConfigError

    with pytest.raises(ConfigError) as exc:
        load_config("rig-sim", {"run": {"period": 0.01},
                                "supervisor": {"model_jitter": 0.005}})
    msg = str(exc.value)
    for needle in ("model_jitter = 0.005", "at most 0.00323 s", "model_bandwidth = 200 rad/s",
                   "0.01 s period", "lower model_bandwidth or model_jitter"):
        assert needle in msg, msg
    cfg = load_config("rig-sim", {"run": {"period": 0.01},
                                  "supervisor": {"model_jitter": 0.005, "model_bandwidth": 50.0}})
    assert cfg.supervisor_for_run().model_jitter == 0.005

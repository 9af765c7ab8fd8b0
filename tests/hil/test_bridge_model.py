"""The model monitors in the closed loop (issue 12, findings 3 and 4), lockstep over
python-can's virtual bus with the in-process rig:

* a frozen encoder that keeps sending valid frames trips MODEL_MISMATCH within 50 ms
  (both counts, or the cart's alone; the angle's alone is found later, and why);
* no false trip: balanced runs of ``sim`` and ``rig-sim``, the paper's scenarios, and a
  rig whose plant is ±20 % off the host's nominal model;
* under 80 N steps the model observer's speed stays on the truth while the tracking
  differentiator's lags; CART_SPEED judges the former; the predictive limit trips while
  the cart can still brake inside the soft limit.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from test_bridge_safety import lockstep_overrides

from controller.model import CartPoleParams
from drivers.codec import decode_current_cmd
from drivers.protocol import CURRENT_CMD_ID, DriveState
from hil import app
from hil.config import load_config
from hil.model_monitors import StoppingDistance
from hil.supervisor import Trip

PERIOD = 1e-3
ONSET = 2.0  # s: the fault's start
#: /measurement's fields by name (the channel table's order)
THETA, X, X_DOT, X_DOT_MODEL = 0, 2, 3, 12
#: /truth/state's
T_THETA, T_X, T_V = 0, 2, 3


class Log:
    """The run log's stand-in: records by topic, keyed by cycle."""

    def __init__(self) -> None:
        self.by_topic: dict[str, dict[int, Any]] = defaultdict(dict)
        self.tx: list[tuple[int, Any]] = []

    def put(self, topic: str, t_ns: int, record: Any) -> None:
        k = round(t_ns * 1e-9 / PERIOD)
        if topic == "/can/tx":
            if record[1] == CURRENT_CMD_ID:
                self.tx.append((k, decode_current_cmd(record[4])))
        else:
            self.by_topic[topic][k] = record


def session(profile: str, tmp_path: Path | None = None, faults: str = "",
            **sections: dict[str, Any]) -> app.Session:
    s = app.build(load_config(profile, lockstep_overrides("model", tmp_path, faults,
                                                          **sections)))
    s.bridge.log = Log()
    return s


def run(s: app.Session, seconds: float,
        on_cycle: Callable[[float], None] | None = None) -> Log:
    def hook(st: dict[str, Any]) -> None:
        if on_cycle is not None:
            on_cycle(st["t"])

    try:
        s.bridge.run(duration=seconds, on_status=hook, status_every=1)
    finally:
        s.close()
    log = s.bridge.log
    assert isinstance(log, Log)
    return log


def trip_cycle(s: app.Session, log: Log, trip: Trip) -> int:
    """The cycle that tripped ``trip``; it ended safe: zero current, drive disabled."""
    sup = s.bridge.sup
    assert sup.trip is trip, (sup.trip, sup.trip_detail)
    k = min(k for k, st in log.by_topic["/supervisor/state"].items() if st[0] == "ESTOP")
    later = [c for kk, c in log.tx if kk >= k]
    assert later and all(not c.enable and c.current_mA == 0 for c in later)
    assert s.rig is not None and s.rig.drive.state != DriveState.OPERATION_ENABLED
    return k


def frozen(freeze: str = "both") -> str:
    return (f'[[fault]]\nfault = "frozen_encoder"\nstart_s = {ONSET}\n'
            f'freeze = "{freeze}"\n')


# -- finding 3: a frozen encoder ---------------------------------------------------------

@pytest.mark.parametrize("profile", ["rig-sim", "sim"])
@pytest.mark.parametrize("freeze", ["both", "cart"])
def test_a_frozen_encoder_trips_model_mismatch_within_50_ms(tmp_path: Path, profile: str,
                                                             freeze: str) -> None:
    s = session(profile, tmp_path, frozen(freeze))
    log = run(s, ONSET + 0.5)
    k = trip_cycle(s, log, Trip.MODEL_MISMATCH)
    onset = round(ONSET / PERIOD)
    assert onset <= k <= onset + 50
    assert "x reads still" in s.bridge.sup.trip_detail
    truth = log.by_topic["/truth/state"][k]
    # caught while the cart is near where it froze (before: 437 and 1377 cycles later,
    # at the end stop, and 70 m out on the endless track)
    assert abs(truth[T_X]) < 0.2 and abs(truth[T_THETA]) < 0.1


def test_a_frozen_angle_alone_is_caught_once_the_force_must_turn_the_pole(
        tmp_path: Path) -> None:
    # Not within 50 ms: at the onset the pole is still (|θ̇| ≈ 0.007 rad/s), and for about
    # 110 ms the controller's force stays so small that the model, within its tolerance
    # (±20 % plant, friction, disturbance), cannot tell a still pole from a falling one;
    # the cart's frames cannot either (the pole moves the cart by < 0.1 m/s²).
    s = session("rig-sim", tmp_path, frozen("angle"))
    log = run(s, ONSET + 0.5)
    k = trip_cycle(s, log, Trip.MODEL_MISMATCH)
    assert s.bridge.sup.trip_detail.startswith("theta reads still")
    onset = round(ONSET / PERIOD)
    assert onset + 50 < k <= onset + 250
    assert abs(log.by_topic["/truth/state"][k][T_THETA]) < 0.1  # before: 0.148 rad


def test_a_frozen_encoder_of_a_pendulum_at_rest_is_caught_by_its_stillness(
        tmp_path: Path) -> None:
    # From 3.0 s on rig-sim the pendulum is nearly at rest when both counts freeze: the
    # controller holds the still world with -0.09 N, under the cart's dry friction (the
    # cart truly sticks), and the model cannot tell it from a perfect balance while the
    # pole falls. Before, nothing tripped at all: the run ended "controlled stop" with
    # the pole down. Both encoders still for model_still_timeout (0.5 s) trips.
    s = session("rig-sim", tmp_path, frozen("both").replace(f"{ONSET}", "3.0"))
    log = run(s, 4.0)
    k = trip_cycle(s, log, Trip.MODEL_MISMATCH)
    assert s.bridge.sup.trip_detail.startswith("theta and x both read still for 0.50 s")
    assert 3000 < k <= 3500
    # still near upright (1.9° with the TDs derived from the period, which leave the pole
    # 0.1° off at the freeze; 0.03° with Table 1's slower ones), in a 20° balance window
    assert abs(log.by_topic["/truth/state"][k][T_THETA]) < 0.05


# -- no false trip -----------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_balanced_runs_never_trip(profile: str) -> None:
    s = session(profile)
    run(s, 20.0)
    assert s.bridge.sup.trip is None and s.bridge.sup.state.value == "STOPPED"


@pytest.mark.slow
def test_the_sim_profile_with_scenario_2_never_trips() -> None:
    # the paper's scenario 2 adds a 5 N interference the host does not know
    s = session("sim", rig={"scenario": 2})
    run(s, 10.0)
    assert s.bridge.sup.trip is None, s.bridge.sup.trip_detail


def _mismatched_rig(tmp_path: Path, **scale: float) -> str:
    """The rig profile with its plant off the host's nominal model by the given factors."""
    text = (Path(__file__).parents[2] / "virtual_rig" / "profiles" / "rig.toml").read_text()
    values = {"m_c": 1.0, "m_p": 0.05, "L": 0.5}
    for key, base in values.items():
        assert f"\n{key} = {base}\n" in text
        text = text.replace(f"\n{key} = {base}\n", f"\n{key} = {base * scale.get(key, 1.0)}\n")
    p = tmp_path / "rig-off.toml"
    p.write_text(text)
    return str(p)


@pytest.mark.slow
@pytest.mark.parametrize("scale", [
    {"m_c": 0.8}, {"m_c": 1.2}, {"m_p": 0.8}, {"m_p": 1.2}, {"L": 0.8}, {"L": 1.2},
    {"m_c": 0.8, "m_p": 0.8, "L": 0.8}, {"m_c": 1.2, "m_p": 1.2, "L": 1.2}],
    ids=lambda d: ",".join(f"{k}x{v}" for k, v in d.items()))
def test_a_plant_20_percent_off_the_nominal_model_never_trips(tmp_path: Path,
                                                               scale: dict[str, float]) -> None:
    s = session("rig-sim", rig={"profile": _mismatched_rig(tmp_path, **scale)})
    assert s.rig is not None and s.rig.profile.mechanics.m_c == 1.0 * scale.get("m_c", 1.0)
    run(s, 10.0)
    assert s.bridge.sup.trip is None, s.bridge.sup.trip_detail


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["s1", "s2"])
def test_the_papers_scenarios_never_trip_the_model_monitors(scenario: str) -> None:
    """Every controller through the paper's scenario (controller/simulate.py: the nominal
    plant with the scenario's disturbances, sampled at 1 kHz, the encoders' counts and
    the drive's milliamps), judged from the start by the model monitors of the sim
    profile running that scenario (its tolerances widened by the scenario's bound)."""
    from controller.registry import make_controller, names
    from controller.scenarios import SCENARIOS
    from controller.simulate import simulate
    from hil.monitors import Observation
    from hil.supervisor import default_monitors, make_model_observer, model_facts

    cfg = load_config("sim", {"rig": {"scenario": int(scenario[1])}})
    assert cfg.calibration is not None
    sup = cfg.supervisor_for_run()
    plant = CartPoleParams()
    q_th, q_x = cfg.calibration.angle.rad_per_count, 1.0 / cfg.calibration.cart.counts_per_metre
    k_f = cfg.calibration.drive.force_constant_N_per_A
    judged = 0
    for name in names():
        res = simulate(make_controller(name, plant, PERIOD, "measured"), SCENARIOS[scenario],
                       mode="sampled", dt=PERIOD, duration=10.0,
                       sensor=lambda th, xc: (round(th / q_th) * q_th, round(xc / q_x) * q_x),
                       actuator=lambda u: round(u / k_f * 1000) / 1000 * k_f)
        if res.diverged_at is not None:
            continue
        ob = make_model_observer(sup, cfg.calibration, plant)
        monitors = default_monitors(sup, model_facts(sup, cfg.calibration, plant))[-2:]
        for m in monitors:
            m.reset()
        th0, x0 = round(res.x[0, 0] / q_th) * q_th, round(res.x[0, 2] / q_x) * q_x
        ob.reset(th0, x0)
        u_prev = 0.0
        for k in range(len(res.t)):
            th, xc = round(res.x[k, 0] / q_th) * q_th, round(res.x[k, 2] / q_x) * q_x
            ob.step(u_prev, th, xc, True)
            o = Observation(
                t=res.t[k], encoder_ok=True, encoder_status=0, theta=th, x=xc, theta_dot=0.0,
                x_dot=0.0, link_errors=0, overrun=False, drive_seen=True,
                drive_enabled=True, drive_fault=False, estop_frame=None, output_finite=True,
                theta_dot_model=ob.theta_dot, x_dot_model=ob.x_dot,
                theta_dot_bound=ob.theta_dot_bound, x_dot_bound=ob.x_dot_bound,
                theta_accel=ob.theta_accel, x_accel=ob.x_accel,
                theta_accel_tol=ob.theta_accel_tol, x_accel_tol=ob.x_accel_tol)
            for m in monitors:
                found = m.check(o)
                assert found is None, (name, scenario, res.t[k], found)
            u_prev = float(res.u_applied[k])
        judged += 1
    assert judged == len(names())  # none diverges with true rates


# -- finding 4: 80 N steps ---------------------------------------------------------------

def _push(s: app.Session, force: Callable[[float], float | None]) -> list[float]:
    """From the controller's output, the force ``force(t)`` instead when it is not None
    (a test driver commanding steps); returns the clock the hook keeps."""
    ctrl = s.bridge.controller
    update = ctrl.update
    now = [0.0]

    def driven(m: Any, periods: int = 1) -> Any:
        cmd = update(m, periods)
        u = force(now[0] + PERIOD)  # the cycle after the last status: this one
        return cmd if u is None else cmd._replace(u=u)

    ctrl.update = driven  # type: ignore[method-assign]
    return now


T0 = 1.5  # s: RUNNING since ~0.65 s on rig-sim


def test_under_80_N_steps_the_model_observer_does_not_lag_and_the_td_does() -> None:
    # ±80 N (1.7 A at 47 N/A) in a square wave of 40 ms steps, limits wide
    s = session("rig-sim", supervisor={"cart_speed_limit": 50.0, "theta_balance": 3.2,
                                       "cart_soft_limit": 0.39})
    now = _push(s, lambda t: None if t < T0 else
                (80.0 if int((t - T0) / 0.04) % 4 in (0, 3) else -80.0))
    log = run(s, T0 + 0.3, on_cycle=lambda t: now.__setitem__(0, t))
    assert s.bridge.sup.trip is None, s.bridge.sup.trip_detail
    meas, truth = log.by_topic["/measurement"], log.by_topic["/truth/state"]
    ks = [k for k in meas if k >= round(T0 / PERIOD)]
    assert len(ks) >= 290
    v_true = [truth[k][T_V] for k in ks]
    err_model = max(abs(meas[k][X_DOT_MODEL] - v) for k, v in zip(ks, v_true, strict=True))
    err_td = max(abs(meas[k][X_DOT] - v) for k, v in zip(ks, v_true, strict=True))
    assert max(abs(v) for v in v_true) > 3.0  # the steps did drive the cart hard
    assert err_model <= 0.05  # m/s (measured: 0.006)
    assert err_td > 1.0  # (measured: 2.6)


def test_cart_speed_trips_at_the_true_speed_under_an_80_N_push() -> None:
    # rig-sim's 1.5 m/s limit; before, the TD read 1.5 m/s when the cart ran at ~3
    s = session("rig-sim", supervisor={"theta_balance": 3.2, "cart_soft_limit": 0.39})
    now = _push(s, lambda t: None if t < T0 else 80.0)
    log = run(s, T0 + 0.3, on_cycle=lambda t: now.__setitem__(0, t))
    k = trip_cycle(s, log, Trip.CART_SPEED)
    truth = log.by_topic["/truth/state"]
    v_true = truth[k][T_V]
    # at the first sample past the limit: within one sample's gain in speed under the push
    # (~0.08 m/s at 80 N), where it crosses the limit depending on the controller's force
    dv = v_true - truth[k - 1][T_V]
    assert 0.05 < dv < 0.1
    assert 1.5 <= v_true <= 1.5 + dv + 0.005


def test_the_predictive_limit_trips_while_the_cart_can_still_brake_inside_the_soft_limit(
) -> None:
    # an 80 N push towards +x with the speed limit wide: x itself is far from the soft
    # limit when the stopping distance at the quick stop's deceleration reaches it
    s = session("rig-sim", supervisor={"cart_speed_limit": 50.0, "theta_balance": 3.2})
    assert s.rig is not None
    states = s.rig.record_truth().states
    now = _push(s, lambda t: None if t < T0 else 80.0)
    log = run(s, T0 + 0.3, on_cycle=lambda t: now.__setitem__(0, t))
    k = trip_cycle(s, log, Trip.STOPPING_DISTANCE)
    assert k - round(T0 / PERIOD) <= 50  # (measured: 47 ms into the push)
    sup = s.cfg.supervisor
    stopping = s.bridge.sup.monitors[-1]
    assert isinstance(stopping, StoppingDistance)
    truth = log.by_topic["/truth/state"][k]
    x, v = truth[T_X], truth[T_V]
    assert v > 3.0 and x < sup.cart_soft_limit
    # braking room: the latency at this speed, then the quick stop, ends inside the limit
    a_brake = stopping.brake_decel
    assert x + v * sup.stop_latency + v * v / (2 * a_brake) <= sup.cart_soft_limit
    assert math.isclose(a_brake, 0.7 * 1.2 * 47.0 / 1.05 - (0.7 + 0.1873))  # + scenario 1
    # SS1 (its default reaction): the drive brakes the cart to rest, inside the soft limit
    # and off the end stop (measured: at rest 76 ms after the trip, at x = 0.155 m; STO
    # lets it hit the stop at 3.85 m/s)
    assert s.bridge.sup.reactions[Trip.STOPPING_DISTANCE].name == "SS1"
    assert s.rig.drive.quick_stops == ["rest"]
    after = states[k:]
    rest = next(i for i, st in enumerate(after) if abs(st.v) < 0.02)
    assert rest * PERIOD < 0.1
    assert max(st.x for st in after) < sup.cart_soft_limit
    assert not any(st.contact for st in after)

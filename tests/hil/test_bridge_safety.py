"""Every trip, the latch, startup refusals and the controlled stops of the bridge
(lockstep over python-can's virtual bus, with the in-process rig)."""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from drivers.codec import decode_current_cmd, decode_drive_status, decode_estop_host
from drivers.protocol import (
    CURRENT_CMD_ID,
    DRIVE_STATUS_ID,
    ESTOP_HOST_ID,
    DriveState,
    EncoderStatus,
    EstopReason,
)
from hil import app
from hil.config import load_config
from hil.reactions import Reaction
from hil.supervisor import State, Trip

_channels = itertools.count()
ANGLE_ERROR, CART_ERROR = int(EncoderStatus.ANGLE_ERROR), int(EncoderStatus.CART_ERROR)
STALE_SAMPLE = int(EncoderStatus.STALE_SAMPLE)
PERIOD = 1e-3


class Recorder:
    """An in-memory stand-in for the run log: records by topic and cycle time."""

    def __init__(self) -> None:
        self.by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)

    def put(self, topic: str, t_ns: int, record: object) -> None:
        self.by_topic[topic].append((t_ns, record))

    def cycle_of(self, t_ns: int) -> int:
        return round(t_ns * 1e-9 / PERIOD)

    def commands(self) -> list[tuple[int, Any]]:
        """(cycle, decoded CURRENT_CMD) for every command the host sent."""
        out = []
        for t_ns, rec in self.by_topic["/can/tx"]:
            if rec[1] == CURRENT_CMD_ID:
                out.append((self.cycle_of(t_ns), decode_current_cmd(rec[4])))
        return out

    def estops(self) -> list[tuple[int, Any]]:
        return [(self.cycle_of(t), decode_estop_host(r[4])) for t, r in self.by_topic["/can/tx"]
                if r[1] == ESTOP_HOST_ID]

    def state_changes(self) -> list[tuple[int, str]]:
        return [(self.cycle_of(t), r[0]) for t, r in self.by_topic["/supervisor/state"]]

    def first_cycle_in(self, state: str) -> int:
        for k, s in self.state_changes():
            if s == state:
                return k
        raise AssertionError(f"never in {state}: {self.state_changes()}")

    def drive_reports(self) -> list[tuple[int, DriveState]]:
        """(cycle, state) of every DRIVE_STATUS the host received."""
        out = []
        for t_ns, rec in self.by_topic["/can/rx"]:
            if rec[1] == DRIVE_STATUS_ID:
                f = decode_drive_status(rec[4])
                assert f is not None
                out.append((self.cycle_of(t_ns), DriveState(f.state)))
        return out

    def measurements(self) -> dict[int, tuple[Any, ...]]:
        return {self.cycle_of(t): r for t, r in self.by_topic["/measurement"]}


def lockstep_overrides(tag: str, tmp_path: Path | None, faults: str,
                       **sections: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Config overrides for a lockstep test run on a channel of its own (``tag``), no
    run log, the rig's fault schedule ``faults`` (TOML text, written into ``tmp_path``)
    if any, and ``sections`` merged in."""
    o: dict[str, dict[str, Any]] = {
        "run": {"clock": "lockstep", "duration": 0.0},
        "bus": {"channel": f"test-{tag}-{next(_channels)}", "ignore_config": True},
        "log": {"enabled": False},
    }
    if faults:
        assert tmp_path is not None
        p = tmp_path / "faults.toml"
        p.write_text(faults)
        o["rig"] = {"faults": str(p)}
    for k, v in sections.items():
        o.setdefault(k, {}).update(v)
    return o


def session(profile: str = "sim", tmp_path: Path | None = None,
            faults: list[str] | None = None, **sections: dict[str, Any]) -> app.Session:
    s = app.build(load_config(profile, lockstep_overrides(
        "safety", tmp_path, "\n".join(faults or []), **sections)))
    s.bridge.log = Recorder()
    return s


def drive(s: app.Session, seconds: float, at: dict[float, Any] | None = None) -> None:
    """Run for ``seconds``; ``at`` maps loop times to actions, each called once after the
    cycle of that time."""
    actions = sorted((at or {}).items())

    def hook(st: dict[str, Any]) -> None:
        while actions and st["t"] >= actions[0][0] - 1e-9:
            actions.pop(0)[1]()

    s.bridge.run(duration=seconds, on_status=hook, status_every=1)


def run(s: app.Session, seconds: float, at: dict[float, Any] | None = None) -> Recorder:
    """:func:`drive`, then the run's records."""
    drive(s, seconds, at)
    rec = s.bridge.log
    assert isinstance(rec, Recorder)
    return rec


def assert_tripped_safely(s: app.Session, rec: Recorder, trip: Trip) -> int:
    """The trip acted in the cycle that detected it, with its reaction: STO sent ESTOP
    and a zero-current disabled command in that cycle; SS1 a zero-current quick stop,
    every cycle until the drive reported its quick stop over, then ESTOP as STO does.
    Latched, and the drive ended disabled. Returns the trip's cycle."""
    assert s.bridge.sup.trip is trip, (s.bridge.sup.trip, s.bridge.sup.trip_detail)
    k = rec.first_cycle_in("ESTOP")
    estop_cycles = [c for c, _ in rec.estops()]
    assert estop_cycles
    k_sto = estop_cycles[0]
    cmds = dict(rec.commands())
    log = [(rec.cycle_of(t), r[1]) for t, r in rec.by_topic["/supervisor/log"]]
    if s.bridge.sup.reactions[trip] is Reaction.STO:
        assert k_sto == k
    else:  # SS1: the braking phase first, with the drive's own brake
        assert k_sto > k
        assert all(cmds[c].quick_stop and not cmds[c].enable and cmds[c].current_mA == 0
                   for c in range(k, k_sto))
        assert any(c == k_sto and "SS1 braking over" in m for c, m in log), log
        assert any(st == DriveState.QUICK_STOP_ACTIVE for c, st in rec.drive_reports()
                   if k < c <= k_sto) or k_sto == k + 1
    assert not cmds[k].enable and cmds[k].current_mA == 0
    # latched: every later command is disabled and zero, ESTOP_HOST repeats
    later = [c for kk, c in rec.commands() if kk >= k_sto]
    assert all(not c.enable and c.current_mA == 0 for kk, c in rec.commands() if kk >= k)
    assert len([c for c in estop_cycles if c >= k_sto]) >= min(5, len(later) - 1)
    # the drive ends disabled: every DRIVE_STATUS the host heard from 2 periods after the
    # trip on (the drive takes the command one period later) says so; reports come every
    # 10 ms, so a run that goes on for 20 periods has some
    reports = rec.drive_reports()
    after = [st for c, st in reports if c >= k + 2]
    assert after or max(c for c, _ in rec.commands()) < k + 20
    assert all(st != DriveState.OPERATION_ENABLED for st in after), after
    # ... and it was enabled before: this is a trip out of motion
    assert any(st == DriveState.OPERATION_ENABLED for c, st in reports if c < k)
    assert rec.first_cycle_in("ARMING") < k
    # the event is in the log, at its cycle, with the trip's name
    assert any(c == k and f"trip {trip.name}" in m for c, m in log), log
    return k


def test_theta_beyond_the_balance_window_trips(tmp_path: Path) -> None:
    # the cart limits are opened wide so that the angle is what trips (the quick stop made
    # instant: the stopping distance is x itself)
    s = session("rig-sim", supervisor={"cart_speed_limit": 20.0, "cart_soft_limit": 0.39,
                                       "brake_current": 1e9, "stop_latency": 0.0})
    assert s.rig is not None
    rec = run(s, 3.0, {1.5: lambda: s.rig.plant.set_pole_torque(3.0)})  # type: ignore[union-attr]
    s.close()
    k = assert_tripped_safely(s, rec, Trip.THETA_LIMIT)
    meas = rec.measurements()
    window = s.cfg.supervisor.theta_balance
    first = min(c for c, m in meas.items() if abs(m[0]) > window and c >= 1000)
    assert k == first  # no added delay: detected in the cycle that measured it


def test_cart_beyond_its_soft_limit_trips() -> None:
    # a quick stop made instant (the stopping distance ~0), so that x itself is what trips
    s = session("sim", supervisor={"cart_soft_limit": 0.05, "brake_current": 1e9,
                                   "stop_latency": 0.0})
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.CART_LIMIT)
    meas = rec.measurements()
    first = min(c for c, m in meas.items() if abs(m[2]) > 0.05 and
                c >= rec.first_cycle_in("ARMING"))
    assert k == first


def test_cart_too_fast_trips() -> None:
    s = session("sim", supervisor={"cart_speed_limit": 0.3})
    rec = run(s, 2.0)
    s.close()
    assert_tripped_safely(s, rec, Trip.CART_SPEED)


def test_stale_encoder_trips_after_n_periods(tmp_path: Path) -> None:
    s = session("sim", tmp_path, faults=[
        "[[fault]]", 'fault = "drop"', 'message = "ENCODER"', "start_s = 1.0", "duration = 0.02"])
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.STALE_ENCODER)
    missing = sorted(c for c, m in rec.measurements().items() if m[10])  # "stale" field
    assert missing[0] + s.cfg.supervisor.stale_periods == k


def test_an_encoder_flagging_a_stale_sample_trips_after_n_periods(tmp_path: Path) -> None:
    # an honest frozen sensor: the counts repeat with STALE_SAMPLE set, the frames are good
    s = session("sim", tmp_path, faults=[
        "[[fault]]", 'fault = "frozen_encoder"', "stale_flag = true", "start_s = 1.0"])
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.STALE_ENCODER)
    flagged = sorted(c for c, m in rec.measurements().items() if m[6] & STALE_SAMPLE)
    assert flagged[0] + s.cfg.supervisor.stale_periods == k
    assert "STALE_SAMPLE" in s.bridge.sup.trip_detail
    m = rec.measurements()
    assert m[flagged[0]][9] and m[flagged[0]][10]  # the frame passed its checks; no sample


@pytest.mark.parametrize("bits", [ANGLE_ERROR, CART_ERROR, ANGLE_ERROR | CART_ERROR])
def test_an_encoder_error_is_no_sample_the_command_holds_then_trips(bits: int) -> None:
    s = session("sim")
    rig = s.rig
    assert rig is not None
    ctrl = s.bridge.controller
    seen: list[Any] = []
    update = ctrl.update

    def spy(m: Any, periods: int = 1) -> Any:
        seen.append(m)
        return update(m, periods)

    ctrl.update = spy  # type: ignore[method-assign]
    calls_before: list[int] = []

    def flag() -> None:
        rig.encoder.status = bits
        calls_before.append(len(seen))

    rec = run(s, 2.0, {1.0: flag})
    s.close()
    k = assert_tripped_safely(s, rec, Trip.STALE_ENCODER)
    m = rec.measurements()
    first = min(c for c, r in m.items() if r[6] & bits)
    assert first + s.cfg.supervisor.stale_periods == k
    # the flagged readings never reached the controller; the last command held (ZOH)
    assert seen and len(seen) == calls_before[0]
    cmds = dict(rec.commands())
    assert all(cmds[c].current_mA == cmds[first - 1].current_mA for c in range(first, k))
    assert all(m[c][0] == m[first - 1][0] and m[c][2] == m[first - 1][2] for c in range(first, k))


def test_a_stale_drive_status_trips_while_the_drive_is_enabled(tmp_path: Path) -> None:
    s = session("sim", tmp_path, faults=[
        "[[fault]]", 'fault = "drop"', 'message = "DRIVE_STATUS"', "start_s = 1.0",
        "duration = 0.1"])  # the reports come back after 0.1 s: the drive says disabled
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.DRIVE_FAULT)
    assert "drive status is stale" in s.bridge.sup.trip_detail
    # the adapter calls a report older than 35 ms stale: detected 35-36 periods after
    # the last report the host received
    last = max(c for c, _ in rec.drive_reports() if c < k)
    assert 990 <= last <= 1000
    assert last + 35 <= k <= last + 36


def test_link_error_rate_trips(tmp_path: Path) -> None:
    # every ENCODER is sent twice: the copy is refused (repeated alive counter)
    s = session("sim", tmp_path, faults=[
        "[[fault]]", 'fault = "duplicate"', 'message = "ENCODER"', "start_s = 1.0"])
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.E2E_ERRORS)
    assert k - 1000 == s.cfg.supervisor.e2e_max_errors + 1 or abs(k - 1000 - 11) <= 1
    assert s.bridge.health.total("repeated_counter") > s.cfg.supervisor.e2e_max_errors


def test_each_refused_frame_is_one_link_error() -> None:
    # Frames of an identifier the DBC does not have, an extended and an FD frame, put on
    # the bus by a third node: each counts once in the supervisor's link errors (it once counted
    # unknown identifiers and bad frame types twice).
    import can

    s = session("sim")
    seen: list[int] = []
    step = s.bridge.sup.step

    def spy(o: Any) -> Any:
        seen.append(o.link_errors)
        return step(o)

    s.bridge.sup.step = spy  # type: ignore[method-assign]
    other = can.Bus(interface="virtual", channel=s.cfg.bus.channel, ignore_config=True)
    try:
        for _ in range(3):
            other.send(can.Message(arbitration_id=0x7A5, data=b"\x00" * 8,
                                   is_extended_id=False))
        other.send(can.Message(arbitration_id=0x190, data=b"\x00" * 8, is_extended_id=True))
        other.send(can.Message(arbitration_id=0x190, data=b"\x00" * 12, is_fd=True,
                               is_extended_id=False))  # an FD frame: refused, no crash
        s.bridge.run(duration=0.01)
    finally:
        other.shutdown()
        s.close()
    assert s.bridge.health.unknown_id == 3 and s.bridge.health.bad_frame_type == 2
    # (the last observation is the safe stop's, which carries none)
    assert max(seen) == s.bridge.health.rejected == 5
    assert s.bridge.sup.state.value != "ESTOP"  # five refused frames are below the limit


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_overrun_streak_trips(profile: str) -> None:
    s = session(profile)
    # every cycle from 1500 on ends late (the clock says so when the loop comes back)
    s.bridge.clock.overran = lambda tick: tick.k >= 1500  # type: ignore[method-assign]
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.OVERRUN)
    # each overrun is known when its cycle ends, the supervisor hears it the next cycle
    assert k == 1500 + s.cfg.supervisor.overrun_streak


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_too_many_overruns_in_the_window_trip(profile: str) -> None:
    # every other cycle overruns: never a streak, but more than overrun_window_max in
    # the window
    s = session(profile)
    s.bridge.clock.overran = (  # type: ignore[method-assign]
        lambda tick: tick.k >= 1500 and tick.k % 2 == 0)
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.OVERRUN)
    cfg = s.cfg.supervisor
    assert cfg.overrun_streak > 1
    # the (max+1)-th overrun trips in the cycle after it (flagged at its end)
    assert k == 1500 + 2 * cfg.overrun_window_max + 1
    assert f"overruns in the last {cfg.overrun_window} cycles" in s.bridge.sup.trip_detail


def test_non_finite_controller_output_trips() -> None:
    s = session("sim")
    ctrl = s.bridge.controller
    update = ctrl.update
    calls = itertools.count()

    def bad_update(m: Any, periods: int = 1) -> Any:
        cmd = update(m, periods)
        return cmd._replace(u=math.nan) if next(calls) == 700 else cmd

    ctrl.update = bad_update  # type: ignore[method-assign]
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.NON_FINITE_OUTPUT)
    # and no NaN ever reached the wire
    assert all(math.isfinite(c.current_mA) for _, c in rec.commands())
    assert k > rec.first_cycle_in("RUNNING")
    # the output that tripped is in the log: the controller's and the command before
    # limiting; after limiting it is 0, limited
    ctl = {rec.cycle_of(t): r for t, r in rec.by_topic["/controller"]}
    assert math.isnan(ctl[k][0])
    cmd = {rec.cycle_of(t): r for t, r in rec.by_topic["/command"]}[k]
    assert math.isnan(cmd[0]) and cmd[1] == 0.0 and cmd[3] == 0.0 and cmd[4] is True


def test_drive_fault_trips(tmp_path: Path) -> None:
    # the drive also announces its fault with ESTOP_DRIVE; drop that frame so that the
    # DRIVE_STATUS path is what detects it
    s = session("sim", tmp_path, faults=[
        "[[fault]]", 'fault = "drive_fault"', 'cause = "INTERNAL"', "start_s = 1.0",
        "[[fault]]", 'fault = "drop"', 'message = "ESTOP_DRIVE"'])
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.DRIVE_FAULT)
    # DRIVE_STATUS comes every 10 ms: detected by the first report after the fault
    assert 1000 <= k <= 1011


def test_drive_fault_announced_by_estop_drive_trips_within_one_period(tmp_path: Path) -> None:
    s = session("sim", tmp_path, faults=[
        "[[fault]]", 'fault = "drive_fault"', 'cause = "INTERNAL"', "start_s = 1.0"])
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.ESTOP_FRAME)
    assert "DRIVE_FAULT" in s.bridge.sup.trip_detail
    assert 1000 <= k <= 1001


def test_estop_frame_from_the_button_trips_within_one_period() -> None:
    s = session("sim")
    assert s.rig is not None
    rec = run(s, 2.0, {1.2: lambda: s.rig.button.press()})  # type: ignore[union-attr]
    s.close()
    k = assert_tripped_safely(s, rec, Trip.ESTOP_FRAME)
    assert k - 1200 <= 2  # pressed in cycle 1200, frame on the bus at the next service
    assert rec.estops()[0][1].reason == int(EstopReason.BUTTON)


def test_the_latch_holds_until_a_reset_and_a_reset_never_restarts_motion() -> None:
    s = session("sim", supervisor={"cart_soft_limit": 0.05})
    rec = run(s, 3.0, {2.0: lambda: s.bridge.command("reset")})
    s.close()
    k = rec.first_cycle_in("ESTOP")
    changes = rec.state_changes()
    # latched from the trip until the reset at 2.0 s, whatever the readings
    assert [st for c, st in changes if k <= c < 2000] == ["ESTOP"]
    assert all(not c.enable and c.current_mA == 0 for kk, c in rec.commands() if 2000 > kk >= k)
    # the reset goes back to CHECKING and pulses the drive's fault reset until the drive
    # takes it (it refuses within its hold time after the last ESTOP_HOST, 50 ms)
    after = [st for c, st in changes if c >= 2000]
    assert after and after[0] == "CHECKING"
    r = min(c for c, st in changes if c >= 2000)  # the cycle after the key press
    assert r <= 2001
    resets = [kk for kk, c in rec.commands() if kk >= 2000 and c.fault_reset]
    assert resets[0] == r and len(resets) >= 2
    assert all(b - a == 20 for a, b in itertools.pairwise(resets))  # fault_reset_interval
    assert s.rig is not None and s.rig.drive.state != DriveState.FAULT
    # ... and never to motion: the cart is beyond the 5 cm soft limit, CHECKING says so
    assert "ARMING" not in after and "RUNNING" not in after
    assert not any(c.enable for kk, c in rec.commands() if kk >= 2000)
    assert s.bridge.sup.state is State.STOPPED  # the end of the run, from CHECKING
    assert "cart inside its soft limit" in "".join(r[1] for t, r in rec.by_topic[
        "/supervisor/log"] if rec.cycle_of(t) >= 2000)


def _balanced_after_the_reset(s: app.Session, rec: Recorder, reset_at: int) -> None:
    """After the reset the bridge went back through CHECKING and WAIT_CAPTURE, armed
    again and balanced to the end of the run."""
    after = [st for c, st in rec.state_changes() if c >= reset_at]
    assert after[:4] == ["CHECKING", "WAIT_CAPTURE", "ARMING", "RUNNING"], after
    assert s.bridge.sup.state is State.STOPPED and s.bridge.sup.trip is None
    m = rec.measurements()
    last = max(m)
    assert abs(m[last][0]) < 0.05 and abs(m[last][2]) < 0.5, m[last]
    # no enabled command between the reset and ARMING
    armed = min(c for c, st in rec.state_changes() if c >= reset_at and st == "ARMING")
    assert not any(c.enable for kk, c in rec.commands() if reset_at <= kk < armed)


def test_after_a_reset_the_bridge_starts_over_and_arms_again_only_through_capture() -> None:
    # sim: auto_arm. The button trips at 1.0 s; the operator releases it, puts the
    # pendulum back upright by hand at 1.5 s and resets at 1.6 s.
    s = session("sim")
    rig = s.rig
    assert rig is not None
    rec = run(s, 4.0, {1.0: lambda: rig.button.press(), 1.3: lambda: rig.button.release(),
                       1.5: lambda: rig.place(0.01), 1.6: lambda: s.bridge.command("reset")})
    s.close()
    k = rec.first_cycle_in("ESTOP")
    assert 1000 <= k <= 1002
    _balanced_after_the_reset(s, rec, 1600)


def test_after_a_reset_without_auto_arm_the_operator_must_arm_again() -> None:
    s = session("sim", supervisor={"auto_arm": False})
    rig = s.rig
    assert rig is not None
    rec = run(s, 5.0, {0.05: lambda: s.bridge.command("arm"),
                       1.0: lambda: rig.button.press(), 1.3: lambda: rig.button.release(),
                       1.5: lambda: rig.place(0.01), 1.6: lambda: s.bridge.command("reset"),
                       3.0: lambda: s.bridge.command("arm")})
    s.close()
    assert 1000 <= rec.first_cycle_in("ESTOP") <= 1002
    after = [(c, st) for c, st in rec.state_changes() if c >= 1600]
    # CHECKING until the operator's arm at 3.0 s, then the startup goes on
    assert after[0][1] == "CHECKING" and after[1][1] == "WAIT_CAPTURE" and after[1][0] >= 3000
    assert not any(c.enable for kk, c in rec.commands() if 1600 <= kk < 3000)
    texts = [r[1] for t, r in rec.by_topic["/supervisor/log"] if 1600 <= rec.cycle_of(t) < 3000]
    assert any("waiting for the operator to arm" in x for x in texts), texts
    _balanced_after_the_reset(s, rec, 1600)


def test_a_reset_pressed_before_a_trip_is_dropped_and_never_clears_it() -> None:
    s = session("sim")
    rig = s.rig
    assert rig is not None
    rec = run(s, 2.5, {0.8: lambda: s.bridge.command("reset"), 1.2: lambda: rig.button.press(),
                       1.4: lambda: rig.button.release()})
    s.close()
    k = rec.first_cycle_in("ESTOP")
    assert [st for c, st in rec.state_changes() if c >= k] == ["ESTOP"]
    assert s.bridge.sup.state is State.ESTOP
    assert not any(c.fault_reset for kk, c in rec.commands() if kk >= k)
    texts = [r[1] for _, r in rec.by_topic["/supervisor/log"]]
    assert any("operator reset ignored: nothing latched in RUNNING" in x for x in texts), texts


def test_a_reset_while_the_fault_persists_pulses_for_a_while_then_says_so(
        tmp_path: Path) -> None:
    s = session("sim", tmp_path, faults=[
        "[[fault]]", 'fault = "drive_fault"', 'cause = "INTERNAL"', "start_s = 1.0"],
        supervisor={"fault_reset_timeout": 0.3})
    rec = run(s, 2.5, {1.5: lambda: s.bridge.command("reset")})
    s.close()
    assert rec.first_cycle_in("ESTOP") <= 1001
    resets = [kk for kk, c in rec.commands() if c.fault_reset]
    r = min(c for c, st in rec.state_changes() if st == "CHECKING" and c >= 1500)
    assert resets[0] == r <= 1501 and r + 300 - 20 <= resets[-1] <= r + 300
    assert not any(c.enable for kk, c in rec.commands() if kk >= 1000)
    texts = [r[1] for _, r in rec.by_topic["/supervisor/log"]]
    assert any("still faulted 0.3 s after the operator reset" in x for x in texts), texts
    assert s.rig is not None and s.rig.drive.state == DriveState.FAULT


@pytest.mark.parametrize(
    ("kw", "faults", "why"),
    [
        ({"rig": {"theta0_deg": -60.0}}, None, "checks passed; waiting for capture"),
        # the drive announces a fault with ESTOP_DRIVE too (a trip in any state); dropped
        # here, so that the CHECKING condition on DRIVE_STATUS is what holds the startup
        ({}, ['[[fault]]', 'fault = "drive_fault"', 'cause = "INTERNAL"',
              '[[fault]]', 'fault = "drop"', 'message = "ESTOP_DRIVE"'],
         "the drive fault to be cleared"),
        ({}, ['[[fault]]', 'fault = "drop"', 'message = "ENCODER"', "probability = 0.5"],
         "the encoder to answer every SYNC"),
        # refused frames of an identifier nobody uses: the encoder stream stays perfect
        ({}, ['[[fault]]', 'fault = "babble"', "id = 0x7F0", "burst = 1", "interval_s = 0.02"],
         "a clean link (frames were refused)"),
    ],
    ids=["outside the capture window", "drive fault", "stale encoder", "bad link health"],
)
def test_startup_refuses_to_arm(tmp_path: Path, kw: dict, faults: list[str] | None,
                                why: str) -> None:
    s = session("sim", tmp_path if faults else None, faults=faults, **kw)
    rec = run(s, 2.0)
    s.close()
    assert not any(c.enable for _, c in rec.commands()), why
    assert all(st not in ("ARMING", "RUNNING") for _, st in rec.state_changes()), why
    assert all(st != DriveState.OPERATION_ENABLED for _, st in rec.drive_reports())
    assert s.bridge.sup.trip is None  # held, not tripped
    # ... and the log says why, to the end of the run
    texts = [r[1] for _, r in rec.by_topic["/supervisor/log"]]
    assert any(why in x for x in texts), texts
    if why.startswith("checks passed"):  # the checks hold; the capture never comes
        assert s.bridge.sup.checks_ok and "WAIT_CAPTURE" in [st for _, st in rec.state_changes()]
    else:
        assert why in s.bridge.sup.waiting_for or not s.bridge.sup.checks_ok


def test_end_of_run_is_a_controlled_stop() -> None:
    s = session("sim")
    rec = run(s, 2.0)
    s.close()
    assert s.bridge.sup.state is State.STOPPED
    last = rec.commands()[-1][1]
    assert not last.enable and last.current_mA == 0
    assert s.rig is not None and s.rig.drive.state != DriveState.OPERATION_ENABLED


def test_an_exception_in_the_loop_ends_safe_and_is_raised() -> None:
    s = session("sim")
    ctrl = s.bridge.controller
    update = ctrl.update
    calls = itertools.count()

    def failing(m: Any, periods: int = 1) -> Any:
        if next(calls) == 500:
            raise RuntimeError("boom")
        return update(m, periods)

    ctrl.update = failing  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="boom"):
        run(s, 2.0)
    s.close()
    rec = s.bridge.log
    assert isinstance(rec, Recorder)
    last = rec.commands()[-1][1]
    assert not last.enable and last.current_mA == 0
    assert rec.estops(), "an exception trips ESTOP"
    assert s.bridge.sup.state is State.ESTOP
    assert s.rig is not None and s.rig.drive.state != DriveState.OPERATION_ENABLED


def test_a_stop_request_mid_run_is_a_controlled_stop() -> None:
    s = session("sim")
    rec = run(s, 5.0, {1.0: s.bridge.stop_event.set})
    s.close()
    assert s.bridge.sup.state is State.STOPPED
    assert max(k for k, _ in rec.commands()) <= 1001
    last = rec.commands()[-1][1]
    assert not last.enable and last.current_mA == 0

"""Every trip, the latch, startup refusals and the controlled stops of the bridge
(lockstep over python-can's virtual bus, with the in-process rig)."""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from drivers.codec import decode_current_cmd, decode_estop
from drivers.protocol import CURRENT_CMD_ID, ESTOP_HOST_ID, DriveState, EstopReason
from hil import app
from hil.config import load_config
from hil.supervisor import State, Trip

_channels = itertools.count()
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
        return [(self.cycle_of(t), decode_estop(r[4])) for t, r in self.by_topic["/can/tx"]
                if r[1] == ESTOP_HOST_ID]

    def state_changes(self) -> list[tuple[int, str]]:
        return [(self.cycle_of(t), r[0]) for t, r in self.by_topic["/supervisor/state"]]

    def first_cycle_in(self, state: str) -> int:
        for k, s in self.state_changes():
            if s == state:
                return k
        raise AssertionError(f"never in {state}: {self.state_changes()}")

    def measurements(self) -> dict[int, tuple[Any, ...]]:
        return {self.cycle_of(t): r for t, r in self.by_topic["/measurement"]}


def session(profile: str = "sim", tmp_path: Path | None = None,
            faults: list[str] | None = None, **sections: dict[str, Any]) -> app.Session:
    o: dict[str, dict[str, Any]] = {
        "run": {"clock": "lockstep", "duration": 0.0},
        "bus": {"channel": f"test-safety-{next(_channels)}", "ignore_config": True},
        "log": {"enabled": False},
    }
    if faults:
        assert tmp_path is not None
        p = tmp_path / "faults.toml"
        p.write_text("\n".join(faults))
        o["rig"] = {"faults": str(p)}
    for k, v in sections.items():
        o.setdefault(k, {}).update(v)
    s = app.build(load_config(profile, o))
    s.bridge.log = Recorder()
    return s


def run(s: app.Session, seconds: float, at: dict[float, Any] | None = None) -> Recorder:
    """Run for ``seconds``; ``at`` maps loop times to actions (called once each)."""
    actions = sorted((at or {}).items())

    def hook(st: dict[str, Any]) -> None:
        while actions and st["t"] >= actions[0][0] - 1e-9:
            actions.pop(0)[1]()

    s.bridge.run(duration=seconds, on_status=hook, status_every=1)
    rec = s.bridge.log
    assert isinstance(rec, Recorder)
    return rec


def assert_tripped_safely(s: app.Session, rec: Recorder, trip: Trip) -> int:
    """The trip sent ESTOP and a zero-current disabled command in the cycle that
    detected it, latched, and the drive ended disabled. Returns that cycle."""
    assert s.bridge.sup.trip is trip, (s.bridge.sup.trip, s.bridge.sup.trip_detail)
    k = rec.first_cycle_in("ESTOP")
    estop_cycles = [c for c, _ in rec.estops()]
    assert estop_cycles and estop_cycles[0] == k
    cmds = dict(rec.commands())
    assert not cmds[k].enable and cmds[k].current_mA == 0
    # latched: every later command is disabled and zero, ESTOP_HOST repeats
    later = [c for kk, c in rec.commands() if kk >= k]
    assert all(not c.enable and c.current_mA == 0 for c in later)
    assert len([c for c in estop_cycles if c >= k]) >= min(5, len(later) - 1)
    # the drive ends disabled, and the event is in the log
    assert s.rig is not None
    assert s.rig.drive.state != DriveState.OPERATION_ENABLED
    assert any("trip" in r[1] for _, r in rec.by_topic["/supervisor/log"])
    # the drive was enabled before: this is a trip out of motion
    assert rec.first_cycle_in("ARMING") < k
    return k


def test_theta_beyond_the_balance_window_trips(tmp_path: Path) -> None:
    # the cart limits are opened wide so that the angle is what trips
    s = session("rig-sim", supervisor={"cart_speed_limit": 20.0, "cart_soft_limit": 0.39})
    assert s.rig is not None
    rec = run(s, 3.0, {1.5: lambda: s.rig.plant.set_pole_torque(3.0)})  # type: ignore[union-attr]
    s.close()
    k = assert_tripped_safely(s, rec, Trip.THETA_LIMIT)
    meas = rec.measurements()
    window = s.cfg.supervisor.theta_balance
    first = min(c for c, m in meas.items() if abs(m[0]) > window and c >= 1000)
    assert k == first  # no added delay: detected in the cycle that measured it


def test_cart_beyond_its_soft_limit_trips() -> None:
    s = session("sim", supervisor={"cart_soft_limit": 0.05})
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


def test_overrun_streak_trips() -> None:
    s = session("sim")
    clock = s.bridge.clock
    wait = clock.wait

    def late_wait() -> Any:
        tick = wait()
        return tick._replace(missed=1) if tick.k >= 1500 else tick

    clock.wait = late_wait  # type: ignore[method-assign]
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.OVERRUN)
    assert k == 1500 + s.cfg.supervisor.overrun_streak  # flagged at the end of each cycle


def test_non_finite_controller_output_trips() -> None:
    s = session("sim")
    ctrl = s.bridge.controller
    update = ctrl.update
    calls = itertools.count()

    def bad_update(m: Any) -> Any:
        cmd = update(m)
        return cmd._replace(u=math.nan) if next(calls) == 700 else cmd

    ctrl.update = bad_update  # type: ignore[method-assign]
    rec = run(s, 2.0)
    s.close()
    k = assert_tripped_safely(s, rec, Trip.NON_FINITE_OUTPUT)
    # and no NaN ever reached the wire
    assert all(math.isfinite(c.current_mA) for _, c in rec.commands())
    assert k > rec.first_cycle_in("RUNNING")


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
    assert all(not c.enable and c.current_mA == 0 for kk, c in rec.commands() if kk >= k)
    # the reset goes back to CHECKING (with one fault-reset pulse) and never to motion:
    # the pendulum has fallen, outside the capture window
    after = [st for c, st in changes if c >= 2000]
    assert after and after[0] == "CHECKING"
    assert "ARMING" not in after and "RUNNING" not in after
    resets = [c for kk, c in rec.commands() if kk >= 2000 and c.fault_reset]
    assert len(resets) == 1


@pytest.mark.parametrize(
    ("kw", "faults", "why"),
    [
        ({"rig": {"theta0_deg": -60.0}}, None, "outside the capture window"),
        ({}, ['[[fault]]', 'fault = "drive_fault"', 'cause = "INTERNAL"'], "drive fault"),
        ({}, ['[[fault]]', 'fault = "drop"', 'message = "ENCODER"', "probability = 0.5"],
         "stale encoder"),
        ({}, ['[[fault]]', 'fault = "corrupt_crc"', 'message = "ENCODER"', "probability = 0.05"],
         "bad link health"),
    ],
)
def test_startup_refuses_to_arm(tmp_path: Path, kw: dict, faults: list[str] | None,
                                why: str) -> None:
    s = session("sim", tmp_path if faults else None, faults=faults, **kw)
    rec = run(s, 2.0)
    s.close()
    assert not any(c.enable for _, c in rec.commands()), why
    assert all(st not in ("ARMING", "RUNNING") for _, st in rec.state_changes()), why
    assert s.rig is not None and s.rig.drive.state != DriveState.OPERATION_ENABLED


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

    def failing(m: Any) -> Any:
        if next(calls) == 500:
            raise RuntimeError("boom")
        return update(m)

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

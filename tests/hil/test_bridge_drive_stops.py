"""The bridge and the virtual drive together (rig-sim, lockstep over python-can's virtual
bus): a stop that brakes (SS1) keeps a fast cart inside the track where STO lets it hit
the end stop; a controlled stop leaves the drive in SWITCH_ON_DISABLED, where a replayed
segment of the host's enable frames cannot enable it; the CiA 402 enable sequence
survives a lost frame; a counter-following second sender stops the run at once."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import can
import pytest
from test_bridge_safety import drive, lockstep_overrides

from drivers.codec import CurrentCmdFrame, decode_current_cmd, encode_current_cmd
from drivers.frames import FrameTransmitter, make_message
from drivers.protocol import CURRENT_CMD_ID, DriveFault, DriveState, EstopReason
from hil import app
from hil.config import load_config
from hil.supervisor import State, Trip
from virtual_rig.rig import TruthRecorder

PERIOD = 1e-3
MOTION_TRIPS_STO = {"CART_SPEED": "STO", "CART_LIMIT": "STO", "THETA_LIMIT": "STO"}


class Recorder:
    """The run log's stand-in: records by topic."""

    def __init__(self) -> None:
        self.by_topic: dict[str, list[tuple[int, Any]]] = defaultdict(list)

    def put(self, topic: str, t_ns: int, record: object) -> None:
        self.by_topic[topic].append((t_ns, record))

    def commands(self) -> list[tuple[int, CurrentCmdFrame]]:
        out = []
        for t_ns, rec in self.by_topic["/can/tx"]:
            if rec[1] == CURRENT_CMD_ID:
                cmd = decode_current_cmd(rec[4])
                assert cmd is not None
                out.append((round(t_ns * 1e-9 / PERIOD), cmd))
        return out

    def log(self) -> list[tuple[int, str]]:
        return [(round(t * 1e-9 / PERIOD), r[1]) for t, r in self.by_topic["/supervisor/log"]]


def session(tmp_path: Path | None = None, faults: list[str] | None = None,
            **supervisor: Any) -> app.Session:
    o = lockstep_overrides("drive-stops", tmp_path, "\n".join(faults or []),
                           supervisor=supervisor)
    s = app.build(load_config("rig-sim", o))
    s.bridge.log = Recorder()
    return s


def run(s: app.Session, seconds: float, at: dict[float, Any] | None = None) -> Recorder:
    """:func:`test_bridge_safety.drive`, then the run's records."""
    drive(s, seconds, at)
    rec = s.bridge.log
    assert isinstance(rec, Recorder)
    return rec


# -- finding 4: a trip while the cart runs fast --------------------------------------------


def _runaway(s: app.Session, force: float) -> dict[str, bool]:
    """From the returned switch on, the controller's force is replaced by ``force`` (N):
    a forged sensor or a takeover driving the cart towards +x, as in the issue."""
    ctrl = s.bridge.controller
    update = ctrl.update
    on = {"on": False}

    def pushed(m: Any, periods: int = 1) -> Any:
        cmd = update(m, periods)
        return cmd._replace(u=force) if on["on"] else cmd

    ctrl.update = pushed  # type: ignore[method-assign]
    return on


def impact_speed(truth: TruthRecorder, after: int) -> float:
    """|v| of the cart in the last period before it first touched an end stop (0 if it
    never did), from cycle ``after`` on."""
    states = truth.states
    for i in range(max(after, 1), len(states)):
        if states[i].contact:
            return abs(states[i - 1].v)
    return 0.0


# (push in N, supervisor overrides, the trip): a hard push trips CART_SPEED (on the model
# observer's speed: the cart at 1.50 m/s; on the TD's, which lagged, it was at 2.58 m/s);
# a softer one, with the speed limit opened, trips THETA_LIMIT as the pole falls behind
# the accelerating cart
FAST = [(30.0, {}, Trip.CART_SPEED), (6.0, {"cart_speed_limit": 5.0}, Trip.THETA_LIMIT)]


@pytest.mark.parametrize(("force", "limits", "trip"), FAST, ids=["CART_SPEED", "THETA_LIMIT"])
def test_ss1_brings_a_fast_cart_to_rest_inside_the_track_where_sto_hits_the_stop(
        force: float, limits: dict[str, float], trip: Trip) -> None:
    outcome = {}
    for reaction in ("SS1", "STO"):
        s = session(**limits, reactions=MOTION_TRIPS_STO if reaction == "STO" else {})
        assert s.rig is not None
        truth = s.rig.record_truth()
        push = _runaway(s, force)
        rec = run(s, 2.4, {1.5: lambda p=push: p.update(on=True)})  # type: ignore[misc]
        s.close()
        assert s.bridge.sup.trip is trip, s.bridge.sup.trip_detail
        k = next(c for c, m in rec.log() if m.startswith(f"ESTOP: trip {trip.name}"))
        at_trip = truth.states[k]
        assert at_trip.v >= 1.0 and at_trip.x < 0.3  # running at >= 1 m/s towards +x
        after = truth.states[k:]
        outcome[reaction] = (impact_speed(truth, k), max(abs(st.x) for st in after))
        if reaction == "SS1":
            assert s.rig.drive.quick_stops == ["rest"]
            rest = next(i for i, st in enumerate(after) if abs(st.v) < 0.02)
            assert rest * PERIOD < 0.1  # braked to rest within 100 ms of the trip
            assert after[rest].x - at_trip.x < 0.1  # ... within 10 cm
            assert not any(st.contact for st in after)  # and never touched a stop
            assert max(abs(st.x) for st in after) < 0.3  # inside the soft limits even
            # the host asked for the quick stop until the drive said it was over, then STO
            assert any("SS1 braking over" in m and "ended its quick stop" in m
                       for _, m in rec.log())
        else:
            assert s.rig.drive.quick_stops == []
    impact_sto, reach_sto = outcome["STO"]
    impact_ss1, reach_ss1 = outcome["SS1"]
    assert impact_sto >= 1.0 and reach_sto >= 0.4  # STO: it coasts into the end stop
    assert impact_ss1 == 0.0 and reach_ss1 < 0.3


# -- finding 5: no enable from a replayed segment ------------------------------------------


class Replayer:
    """A third bus node that re-sends recorded CURRENT_CMD frames with the next alive
    counters after the host's last one and a valid CRC, as an attacker would (it also
    sends SYNC, so that the lockstep rig's time goes on)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.tx = FrameTransmitter()

    def replay(self, rig: Any, frames: list[CurrentCmdFrame], counter: int) -> list[DriveState]:
        states = []
        for k, f in enumerate(frames):
            self.bus.send(self.tx.sync(k))
            counter = (counter + 1) & 0x0F
            payload, _ = encode_current_cmd(counter, f.enable, f.quick_stop, f.fault_reset,
                                            f.current_mA, switch_on=f.switch_on)
            self.bus.send(make_message(CURRENT_CMD_ID, payload))
            rig.service()
            states.append(rig.drive.state)
        return states


@pytest.mark.parametrize("idle", [0, 50], ids=["right after the stop", "after idle commands"])
def test_a_replayed_enable_segment_never_enables_the_drive_after_a_controlled_stop(
        idle: int) -> None:
    s = session()
    assert s.rig is not None
    at = {} if idle == 0 else {1.5 - idle * PERIOD: lambda: s.bridge.command("stop")}
    rec = run(s, 1.5, at)
    try:
        assert s.bridge.sup.state is State.STOPPED and s.bridge.sup.trip is None
        drive = s.rig.drive
        cmds = rec.commands()
        assert any(c.enable for _, c in cmds)  # it balanced, enabled
        # a controlled stop ends in SWITCH_ON_DISABLED; the host's idle (shutdown)
        # commands after it ready the drive, no more
        assert drive.state is (DriveState.SWITCH_ON_DISABLED if idle == 0
                               else DriveState.READY_TO_SWITCH_ON)
        segment = [c for _, c in cmds if c.enable and c.switch_on][100:400]
        assert len(segment) == 300 and any(c.current_mA for c in segment)
        good = drive.health.stream("CURRENT_CMD").good
        states = Replayer(s.cfg.bus.channel).replay(s.rig, segment, cmds[-1][1].counter)
        # every replayed frame was intact and fresh: the state machine refused them
        assert drive.health.stream("CURRENT_CMD").good == good + len(segment)
        assert DriveState.OPERATION_ENABLED not in states
        assert set(states) == {drive.state}
        assert drive.demand == 0.0 and s.rig.plant.actuator.command == 0.0
    finally:
        s.close()


# -- the enable sequence on a lossy link --------------------------------------------------


def _first(cmds: list[tuple[int, CurrentCmdFrame]], switch_on: bool, enable: bool) -> int:
    return next(k for k, c in cmds if c.switch_on is switch_on and c.enable is enable)


@pytest.mark.parametrize("step", ["switch on", "enable operation"])
def test_the_enable_sequence_arms_within_the_enable_timeout_when_a_step_is_lost(
        tmp_path: Path, step: str) -> None:
    clean = session()
    rec = run(clean, 1.0)
    clean.close()
    cmds = rec.commands()
    lost = _first(cmds, True, step == "enable operation")
    s = session(tmp_path, faults=["[[fault]]", 'fault = "drop"', 'message = "CURRENT_CMD"',
                                  f"start_cycle = {lost}", "duration = 1"])
    assert s.rig is not None
    rec = run(s, 1.0)
    s.close()
    assert s.rig.stage is not None and list(s.rig.stage.affected.values()) == [1]
    cmds = dict(rec.commands())
    # the step was lost, and sent again in the next cycle (the report had not changed)
    assert (cmds[lost].switch_on, cmds[lost].enable) == (cmds[lost + 1].switch_on,
                                                         cmds[lost + 1].enable)
    log = rec.log()
    arming = next(k for k, m in log if m.startswith("ARMING"))
    enabled = next(k for k, m in log if m.startswith("drive enabled"))
    assert (enabled - arming) * PERIOD <= s.cfg.supervisor.enable_timeout
    # 2 cycles without a loss; the lost frame and the one after it (refused by the drive
    # as a counter jump) cost 2 more
    assert enabled - arming <= 4
    assert any(m.startswith("RUNNING") for _, m in log) and s.bridge.sup.trip is None


# -- finding 1, the drive's part: a counter-following second sender -------------------------


def test_a_counter_following_sender_stops_the_run_within_one_period(tmp_path: Path) -> None:
    s = session()
    assert s.rig is not None
    foreign = can.Bus(interface="virtual", channel=s.cfg.bus.channel, ignore_config=True)

    def follow() -> None:  # after the host's command of this cycle: the next counter
        msg = foreign.recv(0)
        last = None
        while msg is not None:
            if msg.arbitration_id == CURRENT_CMD_ID:
                last = decode_current_cmd(msg.data)
            msg = foreign.recv(0)
        assert last is not None and last.enable
        payload, _ = encode_current_cmd(last.counter + 1, True, False, False,
                                        last.current_mA + 150, switch_on=True)
        foreign.send(make_message(CURRENT_CMD_ID, payload))

    try:
        rec = run(s, 1.5, {1.2: follow})
    finally:
        foreign.shutdown()
        s.close()
    log = rec.log()
    k = next(c for c, m in log if m.startswith("ESTOP"))
    follow_cycle = max(c for c, _ in rec.commands() if c <= 1200)
    # the host hears the foreign frame in the next cycle (FOREIGN_SENDER: SS1); its quick
    # stop command of that cycle collides with the foreign frame's counter: the drive
    # faults (SECOND_SENDER) at once, and the ESTOP_DRIVE ends the braking phase in the
    # cycle after: STO
    assert k == follow_cycle + 1 and s.bridge.sup.trip is Trip.FOREIGN_SENDER
    assert s.rig.drive.faults & DriveFault.E2E
    assert s.rig.drive.health.stream("CURRENT_CMD").second_sender == 1
    assert any(c == k + 1 and "SS1 braking over" in m and EstopReason.SECOND_SENDER.name in m
               for c, m in log), log
    assert s.rig.drive.quick_stops == []  # it faulted on the colliding frame: STO


def test_a_run_that_ends_while_the_drive_brakes_ends_with_sto() -> None:
    # the CART_SPEED case above trips at cycle 1545 and brakes for 48 ms; end at 1.59 s
    s = session()
    assert s.rig is not None
    push = _runaway(s, 30.0)
    rec = run(s, 1.59, {1.5: lambda: push.update(on=True)})
    other = can.Bus(interface="virtual", channel=s.cfg.bus.channel, ignore_config=True)
    try:  # one more period of rig time: the drive's last demand takes effect
        other.send(FrameTransmitter().sync(0))
        s.rig.service()
    finally:
        other.shutdown()
        s.close()
    log = rec.log()
    k = next(c for c, m in log if m.startswith("ESTOP: trip CART_SPEED"))
    # (the model observer's speed trips it 37 cycles before the TD's did, at 1582; it
    # still brakes at 1.59 s)
    assert 1500 <= k < 1589 and "SS1" in next(m for c, m in log if c == k)
    # the loop's end cut the braking short: ESTOP_HOST, then the disabled command
    assert any("SS1 braking over" in m and "the loop ended; STO" in m for _, m in log), log
    tx = [r[1] for _, r in rec.by_topic["/can/tx"]]
    assert tx[-2:] == [0x010, CURRENT_CMD_ID]
    assert s.rig.drive.state is DriveState.FAULT and s.rig.drive.faults & DriveFault.ESTOP
    assert s.rig.drive.demand == 0.0 and s.rig.plant.actuator.command == 0.0
    assert s.rig.drive.quick_stops == ["fault"]  # the e-stop frame cut it

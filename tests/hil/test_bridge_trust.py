"""What the frames say, not only that they are intact (issue 12): a third node on the
bridge's bus that forges valid frames (right CRC, the next alive counter, the right
SYNC_CYCLE), and a drive whose current does not follow, in lockstep over python-can's
virtual bus with the in-process rig.

* finding 1: a node that follows the host's alive counter and sends CURRENT_CMD (or an
  ESTOP_HOST) trips FOREIGN_SENDER in the first cycle that reads it, and holds CHECKING;
* a drive whose measured current does not follow the command trips ACTUATOR_TRACKING
  within its window; balanced runs never do;
* finding 2: one forged ENCODER (+0.1 rad) is refused and counted, and never reaches the
  controller; repeated forgeries trip IMPLAUSIBLE_SENSOR.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest
from test_bridge_safety import Recorder, assert_tripped_safely, run, session

from drivers.codec import (
    CurrentCmdFrame,
    EncoderFrame,
    decode_current_cmd,
    decode_drive_status,
    decode_encoder,
    decode_sync,
    encode_current_cmd,
    encode_encoder,
    encode_estop,
)
from drivers.frames import make_message
from drivers.protocol import (
    CURRENT_CMD_ID,
    DRIVE_STATUS_ID,
    ENCODER_ID,
    ESTOP_HOST_ID,
    SYNC_ID,
    DriveState,
    EstopReason,
    EstopSource,
)
from hil import app
from hil.config import load_config
from hil.supervisor import State, Trip
from virtual_rig.actuator import CurrentLoopDrive, IdealActuator
from virtual_rig.rig import VirtualRig


class ThirdNode:
    """A foreign node on the bridge's bus. It hears every frame (the host's SYNC and
    CURRENT_CMD, the rig's ENCODER) and forges frames that pass every link check: valid
    CRC, the next alive counter of the stream it joins, the SYNC_CYCLE being answered."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.cmd: CurrentCmdFrame | None = None  # the host's last command it heard
        self.encoder: EncoderFrame | None = None  # the sensor's last sample it heard
        self.sync_cycle = -1
        self.sent: list[int] = []  # the identifiers of the frames it sent

    def hear(self) -> None:
        while (msg := self.bus.recv(0)) is not None:
            if msg.arbitration_id == CURRENT_CMD_ID:
                self.cmd = decode_current_cmd(msg.data)
            elif msg.arbitration_id == ENCODER_ID:
                self.encoder = decode_encoder(msg.data)
            elif msg.arbitration_id == SYNC_ID:
                sync = decode_sync(msg.data)
                assert sync is not None
                self.sync_cycle = sync.cycle

    def _send(self, frame_id: int, payload: bytes) -> None:
        self.bus.send(make_message(frame_id, payload))
        self.sent.append(frame_id)

    def follow_command(self, offset_mA: int = 150) -> None:
        """The host's last command again, ``offset_mA`` more, with the counter after the
        host's: the drive takes it, and refuses the host's next frame (a repeat)."""
        cmd = self.cmd
        assert cmd is not None
        payload, _ = encode_current_cmd((cmd.counter + 1) % 16, cmd.enable, False, False,
                                        cmd.current_mA + offset_mA)
        self._send(CURRENT_CMD_ID, payload)

    def estop_host(self) -> None:
        payload, _ = encode_estop(ESTOP_HOST_ID, 0, int(EstopSource.HOST),
                                  int(EstopReason.OPERATOR))
        self._send(ESTOP_HOST_ID, payload)

    def forge_encoder(self, s: app.Session, d_theta: float) -> None:
        """The answer to this cycle's SYNC, before the sensor's: its last sample moved by
        ``d_theta`` rad, with the sensor's next counter."""
        enc, cal = self.encoder, s.cfg.calibration
        assert enc is not None and cal is not None
        angle = cal.angle.to_counts(cal.angle.to_rad(enc.angle_counts) + d_theta)
        payload, _ = encode_encoder((enc.counter + 1) % 16, 0, self.sync_cycle, angle,
                                    enc.cart_counts)
        self._send(ENCODER_ID, payload)

    def close(self) -> None:
        self.bus.shutdown()


class WithThirdNode:
    """The bridge's inline peer (lockstep: serviced right after each SYNC), with the third
    node acting first: it hears the host's last command and this cycle's SYNC, and sends
    before the rig answers."""

    def __init__(self, rig: VirtualRig, node: ThirdNode,
                 act: Callable[[ThirdNode, int], None]) -> None:
        self.rig, self.node, self.act = rig, node, act
        self.k = -1  # the bridge's cycle (one service per SYNC in lockstep)

    def service(self) -> object:
        self.k += 1
        self.node.hear()
        self.act(self.node, self.k)
        return self.rig.service()


def attacked(profile: str, act: Callable[[ThirdNode, int], None],
             **sections: dict[str, Any]) -> tuple[app.Session, ThirdNode]:
    s = session(profile, **sections)
    assert s.rig is not None
    node = ThirdNode(s.cfg.bus.channel)
    s.closers.append(node.close)
    s.bridge.peer = WithThirdNode(s.rig, node, act)
    return s, node


def rx_cycles(rec: Recorder, frame_id: int) -> list[int]:
    """The cycles in which the host received a frame of ``frame_id``."""
    return [rec.cycle_of(t) for t, r in rec.by_topic["/can/rx"] if r[1] == frame_id]


# -- finding 1: a second commander -------------------------------------------------------------


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_a_counter_following_current_command_trips_foreign_sender_at_once(profile: str) -> None:
    """From 1.5 s (RUNNING) the node repeats the host's command +150 mA with the next
    counter after every 20th host command (50 Hz: under the drive's E2E limit, so the
    drive takes it and faults on nothing). It once held the drive at host + 150 mA to a
    "controlled stop"; now the first such frame trips, and the drive ends disabled."""
    def act(node: ThirdNode, k: int) -> None:
        if k >= 1500 and k % 20 == 0 and node.cmd is not None:
            node.follow_command(150)

    s, _ = attacked(profile, act)
    rec = run(s, 2.5)
    s.close()
    sup = s.bridge.sup
    assert sup.trip is not None and sup.trip.name == "FOREIGN_SENDER", (sup.state,
                                                                         sup.trip_detail)
    k = assert_tripped_safely(s, rec, Trip.FOREIGN_SENDER)
    foreign = rx_cycles(rec, CURRENT_CMD_ID)
    assert foreign and k == foreign[0] == 1500  # the first cycle that read one
    assert rec.estops()[0][1].reason == int(EstopReason.FOREIGN_SENDER)
    assert s.bridge.drive.foreign_frames >= 1
    # the run ends with zero current and the drive disabled, whatever the node sends on
    assert s.rig is not None
    assert s.rig.drive.state != DriveState.OPERATION_ENABLED
    assert s.rig.drive.demand == 0.0 and abs(s.rig.truth().current) < 1e-6


def test_a_foreign_estop_host_trips_foreign_sender() -> None:
    def act(node: ThirdNode, k: int) -> None:
        if k == 1500:
            node.estop_host()

    s, _ = attacked("rig-sim", act)
    rec = run(s, 2.0)
    s.close()
    sup = s.bridge.sup
    assert sup.trip is not None and sup.trip.name == "FOREIGN_SENDER", sup.trip_detail
    k = assert_tripped_safely(s, rec, Trip.FOREIGN_SENDER)
    assert k == rx_cycles(rec, ESTOP_HOST_ID)[0] == 1500
    assert s.rig is not None and s.rig.drive.state != DriveState.OPERATION_ENABLED


def test_a_second_commander_holds_the_startup_in_checking() -> None:
    """Foreign CURRENT_CMD frames every 20 ms until 1.0 s: the host never enables the
    drive meanwhile and says why; once the node is quiet the startup goes on."""
    def act(node: ThirdNode, k: int) -> None:
        if k < 1000 and k % 20 == 5 and node.cmd is not None:
            node.follow_command(0)

    s, _ = attacked("sim", act)
    rec = run(s, 2.0)
    s.close()
    last_foreign = max(rx_cycles(rec, CURRENT_CMD_ID))
    assert 980 <= last_foreign < 1000
    assert not any(c.enable for k, c in rec.commands() if k <= last_foreign)
    assert all(st == "CHECKING" for k, st in rec.state_changes() if k <= last_foreign)
    texts = [r[1] for t, r in rec.by_topic["/supervisor/log"]
             if rec.cycle_of(t) <= last_foreign]
    assert any("a bus without a second commander" in x for x in texts), texts
    # quiet again: the checks hold for check_time, then it arms and balances
    armed = rec.first_cycle_in("ARMING")
    assert armed > last_foreign
    assert s.bridge.sup.trip is None and s.bridge.sup.state is State.STOPPED


# -- actuator tracking -------------------------------------------------------------------------


class OffsetStage(CurrentLoopDrive):
    """A failing power stage: the current loop follows 0.15 A more than it is told (and
    the drive's current sensor, honestly, reports what flows)."""

    __slots__ = ()

    def set_command(self, i_cmd: float) -> None:
        super().set_command(i_cmd + 0.15)


class DeadStage(CurrentLoopDrive):
    """A power stage that delivers no current any more (an open motor phase)."""

    __slots__ = ()

    def set_command(self, i_cmd: float) -> None:
        super().set_command(0.0)


class HalfStage(IdealActuator):
    """The ideal actuator of the paper's plant, delivering half the current."""

    __slots__ = ()

    def set_command(self, i_cmd: float) -> None:
        super().set_command(0.5 * i_cmd)


@pytest.mark.parametrize(("profile", "stage", "at_once", "observer"),
                         [("rig-sim", OffsetStage, True, "tanh"),
                          ("sim", HalfStage, False, "eso"),
                          ("rig-sim", DeadStage, False, "tanh")])
def test_a_drive_whose_current_does_not_follow_trips_actuator_tracking(
        profile: str, stage: type, at_once: bool, observer: str) -> None:
    """The fault from the end of cycle 1500 (the actuator's class swapped, its state
    kept). The trip comes ``tracking_window`` after the first status report whose current
    is further than ``tracking_tolerance`` from the command, before anything else trips:
    for an offset that is the first report after the fault (they come every 10 ms); a
    halved current shows once half the command exceeds the tolerance, a dead stage once
    the whole command does.

    The halved current is judged under the ESO's steady command: the paper's DOB on
    ``sim``'s angle quantum makes the command chatter (README, "The observer on the
    bus"), the band of currents the commands since the last report allow is then wider
    than half the current, and the same fault trips 90 ms after the fault instead of 30."""
    s = session(profile, controller={"observer": observer})
    rig = s.rig
    assert rig is not None

    def fault() -> None:
        rig.plant.actuator.__class__ = stage

    rec = run(s, 2.5, {1.5: fault})
    s.close()
    sup = s.bridge.sup
    assert sup.trip is not None and sup.trip.name == "ACTUATOR_TRACKING", sup.trip_detail
    k = assert_tripped_safely(s, rec, Trip.ACTUATOR_TRACKING)
    cfg = s.cfg.supervisor
    cmds = dict(rec.commands())
    reports = [c for c, _ in rec.drive_reports() if 1500 < c <= k]
    measured = {rec.cycle_of(t): decode_drive_status(r[4]).current_mA  # type: ignore[union-attr]
                for t, r in rec.by_topic["/can/rx"] if r[1] == DRIVE_STATUS_ID}
    first = min(c for c in reports
                if abs(measured[c] - cmds[c - 1].current_mA) > 1000 * cfg.tracking_tolerance)
    assert k - first == round(cfg.tracking_window / 1e-3)
    if at_once:
        assert first == reports[0] <= 1510
@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_balanced_runs_never_trip_a_content_monitor(profile: str) -> None:
    """10 s balanced, in lockstep, through the ARMING ramp and the slew limiter: no trip,
    no refused sample, no foreign frame; every drive report inside the tracking band
    (measured here, so that a tightened tolerance shows its margin)."""
    from hil.monitors import ActuatorTracking

    s = session(profile)
    tracking = next(m for m in s.bridge.sup.monitors if isinstance(m, ActuatorTracking))
    worst = [0.0, 0]
    check = tracking.check

    def spy(o: Any) -> Any:
        lo0, hi0, seen = tracking._lo_prev, tracking._hi_prev, tracking._reports
        found = check(o)
        if o.drive_reports != seen and o.drive_enabled:
            lo, hi = min(lo0, tracking._lo_prev), max(hi0, tracking._hi_prev)
            worst[0] = max(worst[0], lo - o.drive_current, o.drive_current - hi)
            worst[1] += 1
        return found

    tracking.check = spy  # type: ignore[method-assign]
    rec = run(s, 10.0)
    s.close()
    sup = s.bridge.sup
    assert sup.trip is None and sup.state is State.STOPPED, sup.trip_detail
    assert "RUNNING" in [st for _, st in rec.state_changes()]
    assert s.bridge.plausibility.rejects == 0 and s.bridge.drive.foreign_frames == 0
    assert s.bridge.health.total("implausible") == 0
    assert worst[1] > 900  # ~100 reports a second while enabled
    assert worst[0] <= 0.005, worst  # 5 mA (tolerance 50 mA): the model is the drive's
    assert s.rig is not None and abs(s.rig.truth().theta) < 0.05


# -- finding 2: a forged sensor sample ---------------------------------------------------------


def forged_session(cycles: set[int], log: Path | None = None,
                   d_theta: float = 0.1) -> tuple[app.Session, ThirdNode]:
    """rig-sim with a third node that forges the ENCODER answer of each of ``cycles``
    (in memory, or logged to ``log``)."""
    if log is None:
        s = session("rig-sim")
    else:
        s = app.build(load_config("rig-sim", {
            "run": {"clock": "lockstep", "duration": 0.0},
            "bus": {"channel": f"test-trust-{log.stem}", "ignore_config": True},
            "log": {"path": str(log)}}))
    assert s.rig is not None
    node = ThirdNode(s.cfg.bus.channel)
    s.closers.append(node.close)

    def act(n: ThirdNode, k: int) -> None:
        if k in cycles:
            n.forge_encoder(s, d_theta)

    s.bridge.peer = WithThirdNode(s.rig, node, act)
    return s, node


def test_one_forged_encoder_frame_is_refused_and_never_reaches_the_controller() -> None:
    """rig-sim, RUNNING: in cycle 1500 the node answers the SYNC first, +0.1 rad, with the
    sensor's next counter. It once made the controller command -2.4 A (full scale) and
    threw the cart to 1.1-1.2 m/s. Now it is refused: the last sample holds, the
    controller does not run on it, the command stays where the balanced loop has it."""
    clean = session("rig-sim")
    assert clean.rig is not None
    clean_truth = clean.rig.record_truth()
    run(clean, 2.5)
    clean.close()
    s, node = forged_session({1500})
    assert s.rig is not None
    truth = s.rig.record_truth()
    seen: dict[int, float] = {}  # cycle → the angle the controller was given
    update, clock = s.bridge.controller.update, s.bridge.clock

    def spy(m: Any, periods: int = 1) -> Any:
        seen[round(clock.now() / 1e-3)] = m.x1
        return update(m, periods)

    s.bridge.controller.update = spy  # type: ignore[method-assign]
    rec = run(s, 2.5)
    s.close()
    assert node.sent == [ENCODER_ID]
    meas = rec.measurements()
    forged_theta = meas[1499][0] + 0.1
    cmds = {rec.cycle_of(t): r[3] for t, r in rec.by_topic["/command"]}
    normal = max(abs(cmds[k]) for k in range(1300, 1500))
    # the commands of the forged cycle and the next stay where the loop had them
    assert abs(cmds[1500]) <= normal + 0.05 and abs(cmds[1501]) <= normal + 0.05, (
        cmds[1500], cmds[1501], normal)
    assert max(abs(cmds[k]) for k in range(1500, 1600)) < 0.5 * s.cfg.supervisor.current_limit
    # the cart goes on as without the forgery (it was thrown to 1.1 m/s)
    dv = max(abs(a.v - b.v) for a, b in zip(truth.states, clean_truth.states, strict=True)
             if 1.5 <= a.t <= 2.5)
    assert dv < 0.05, dv  # (friction's stick and slip: the two runs part by a little)
    assert max(abs(st.v) for st in truth.states if 1.5 <= st.t <= 2.5) < 0.3
    # refused like a bad frame, counted with its reason; the controller never saw it
    assert 1500 not in seen and 1499 in seen and 1501 in seen  # it skipped that cycle
    assert all(abs(seen[k] - forged_theta) > 0.09 for k in range(1490, 1510) if k in seen)
    assert meas[1500][10] and not meas[1500][9]  # stale, no usable frame
    assert meas[1500][0] == meas[1499][0]  # the last sample held
    enc = s.bridge.health.streams["ENCODER"]
    assert enc.implausible == 1 and s.bridge.plausibility.rejects == 1
    # the sensor's real answer to SYNC 1500 comes after it: a repeated counter, refused
    assert enc.repeated_counter == 1
    # one forgery is no trip: the run ends in a controlled stop
    assert s.bridge.sup.trip is None and s.bridge.sup.state is State.STOPPED


def test_repeated_forged_encoder_frames_trip_implausible_sensor() -> None:
    cfg_max = 3  # rig-sim's sensor_reject_max (within sensor_reject_window = 1 s)
    s, _ = forged_session({1500, 1600, 1700, 1800})
    assert s.cfg.supervisor.sensor_reject_max == cfg_max
    rec = run(s, 2.5)
    s.close()
    sup = s.bridge.sup
    assert sup.trip is not None and sup.trip.name == "IMPLAUSIBLE_SENSOR", sup.trip_detail
    k = assert_tripped_safely(s, rec, Trip.IMPLAUSIBLE_SENSOR)
    assert k == 1700  # the third refusal within the window
    assert s.bridge.plausibility.rejects == 4  # (the fourth came after the trip)
    assert s.rig is not None and s.rig.drive.state != DriveState.OPERATION_ENABLED


def test_a_forged_run_replays_bit_identically(tmp_path: Path) -> None:
    """The refusal depends only on what the log keeps: replaying a lockstep run with
    forged frames refuses them again, and every command comes out the same."""
    from hil.replay import replay

    log = tmp_path / "forged.mcap"
    s, node = forged_session({1500, 1600}, log)
    app.run(s, duration=2.0)
    assert s.bridge.plausibility.rejects == 2 and node.sent == [ENCODER_ID] * 2
    res = replay(log)
    assert res.identical, res
    assert res.cycles == 2000 and res.max_current_dev_mA == 0

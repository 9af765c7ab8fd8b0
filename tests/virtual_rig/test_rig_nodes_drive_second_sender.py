"""A second sender on the drive's identifiers, in lockstep: one alive counter with two
payloads faults the drive (FAULT_E2E, one ESTOP_DRIVE with REASON SECOND_SENDER) before
a foreign current can move the cart; a duplicate (the same bytes) is only counted."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import can
import pytest

from drivers.codec import decode_current_cmd, encode_current_cmd
from drivers.frames import FrameTransmitter, make_message
from drivers.protocol import CURRENT_CMD_ID, ESTOP_HOST_ID, DriveFault, DriveState, EstopReason
from virtual_rig.faults import FaultSchedule
from virtual_rig.probe import LockstepSession

_channels = itertools.count()
HANGING = (math.pi, 0.0, 0.0, 0.0)  # the pole hangs: a cart at 0 A stays at rest


class CounterFollower:
    """A foreign node on the bus that hears the host's CURRENT_CMD and sends its own with
    the next alive counter, a valid CRC and the host's command plus ``extra_mA``."""

    def __init__(self, channel: str, extra_mA: int = 150, lead: int = 1) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.extra_mA = extra_mA
        self.lead = lead  # frames sent ahead of the host each time (counters +1..+lead)
        self.sent = 0

    def follow(self) -> None:
        msg = self.bus.recv(0)
        while msg is not None:
            cmd = decode_current_cmd(msg.data) if msg.arbitration_id == CURRENT_CMD_ID else None
            for ahead in range(1, self.lead + 1) if cmd is not None else ():
                payload, _ = encode_current_cmd(cmd.counter + ahead, cmd.enable,
                                                cmd.quick_stop, False,
                                                cmd.current_mA + self.extra_mA,
                                                switch_on=cmd.switch_on)
                self.bus.send(make_message(CURRENT_CMD_ID, payload))
                self.sent += 1
            msg = self.bus.recv(0)

    def drain(self) -> None:
        while self.bus.recv(0) is not None:
            pass


@pytest.fixture
def attacked(request: pytest.FixtureRequest) -> Iterator[tuple[LockstepSession, CounterFollower]]:
    channel = f"second-sender-{next(_channels)}"
    with LockstepSession("rig", channel=channel, initial=HANGING) as s:
        foreign = CounterFollower(channel, lead=getattr(request, "param", 1))
        try:
            yield s, foreign
        finally:
            foreign.bus.shutdown()


# every: after every n-th host command (20: a rate under the drive's E2E limit); lead:
# that many frames ahead (3: the host's next frames are refused as old ones, then would
# follow on: they collide all the same)
@pytest.mark.parametrize(("every", "attacked"), [(2, 1), (20, 1), (20, 3)],
                         indirect=["attacked"], ids=["every 2nd", "every 20th", "3 ahead"])
def test_a_counter_following_sender_faults_the_drive_before_the_cart_moves(
        attacked: tuple[LockstepSession, CounterFollower], every: int) -> None:
    s, foreign = attacked
    s.cycle(command=False)
    s.enable()
    for _ in range(50):
        s.cycle(0, enable=True)
    x0 = s.rig.truth().x
    drive, probe = s.rig.drive, s.probe
    first_foreign = collided_at = faulted_at = None
    currents = []
    for k in range(1000):
        probe.sync()
        s.rig.service()  # the period before is integrated: what acted in it is latched
        currents.append(s.rig.plant.actuator.command)
        probe.drain()
        foreign.drain()
        probe.command(0, enable=True)  # the host holds the cart at 0 A
        if k % every == 0:
            foreign.follow()  # ... and after every `every`-th command, the foreign one
            if first_foreign is None:
                first_foreign = k
        else:
            foreign.drain()
        s.rig.service()
        probe.drain()
        if collided_at is None and drive.health.stream("CURRENT_CMD").second_sender:
            collided_at = k
        if faulted_at is None and drive.state == DriveState.FAULT:
            faulted_at = k
    assert first_foreign is not None and collided_at is not None and faulted_at is not None
    # the host's very next command collides with the foreign one; the drive faults on it
    assert collided_at == first_foreign + 1
    assert faulted_at == collided_at
    assert drive.faults == DriveFault.E2E
    drive_stops = [f for f in probe.estops if f.source == 3]
    assert [f.reason for f in drive_stops] == [EstopReason.SECOND_SENDER]  # exactly one
    # the foreign current acted for one period (from its frame to the drive's trip, each
    # at t_k + command_delay), then nothing did
    assert [k for k, i in enumerate(currents) if i != 0.0] == [first_foreign + 1]
    assert abs(s.rig.truth().x - x0) < 2e-4  # the cart did not move (0.2 mm)
    assert s.rig.drive.state == DriveState.FAULT  # and the attack goes on in vain


def test_the_second_senders_cause_stays_while_collisions_go_on(
        attacked: tuple[LockstepSession, CounterFollower]) -> None:
    s, foreign = attacked
    s.enable()
    for _ in range(3):
        s.cycle(0, enable=True)
        foreign.follow()
    assert s.rig.drive.faults == DriveFault.E2E
    s.cycle(fault_reset=True)  # within e2e_window of the last collision: refused
    assert s.rig.drive.state == DriveState.FAULT
    foreign.drain()
    for _ in range(round(s.rig.profile.nodes.e2e_window / 1e-3) + 5):
        s.cycle()
        foreign.drain()
    s.cycle(fault_reset=True)
    assert s.rig.drive.state == DriveState.SWITCH_ON_DISABLED and not s.rig.drive.faults


def test_a_duplicate_command_is_counted_not_a_fault() -> None:
    # the same bytes twice (a gateway's echo, a retransmitting bridge): not two senders
    schedule = FaultSchedule.from_entries(
        [{"fault": "duplicate", "message": "CURRENT_CMD", "start_cycle": 20, "duration": 5}])
    with LockstepSession("rig", faults=schedule, initial=HANGING) as s:
        s.enable()
        for _ in range(40):
            s.cycle(100, enable=True)
        health = s.rig.drive.health.stream("CURRENT_CMD")
        assert (health.repeated_counter, health.second_sender) == (5, 0)
        assert s.rig.drive.state == DriveState.OPERATION_ENABLED and not s.rig.drive.faults


def test_a_second_estop_host_sender_is_a_stop_and_a_second_sender_fault() -> None:
    channel = f"second-sender-{next(_channels)}"
    with LockstepSession("rig", channel=channel, initial=HANGING) as s:
        other = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        try:
            s.enable()
            s.probe.estop(EstopReason.THETA_LIMIT)  # the host's ESTOP_HOST, counter 0
            foreign = FrameTransmitter()
            other.send(foreign.estop(ESTOP_HOST_ID, int(EstopReason.OPERATOR))[0])  # 0 too
            s.cycle()
        finally:
            other.shutdown()
        assert s.rig.drive.faults == DriveFault.ESTOP | DriveFault.E2E
        assert [f.reason for f in s.probe.estops if f.source == 3] == [
            EstopReason.SECOND_SENDER]


def test_with_authentication_an_unverified_frame_does_not_count_as_a_sender() -> None:
    # the session judges a frame that does not verify (here in FAULT, where it is only
    # ignored); its bytes must not make the host's own next frame a "second sender", or
    # any node could add a fault that way (and keep the drive from being reset)
    from drivers.secoc import HostAuth

    key = bytes(range(1, 33))
    channel = f"second-sender-{next(_channels)}"
    with LockstepSession("rig", channel=channel, initial=HANGING, host_auth=HostAuth(key),
                         auth_key=key) as s:
        foreign = CounterFollower(channel)
        try:
            s.cycle()
            s.probe.estop()  # FAULT (ESTOP); a new session, which the host learns
            for _ in range(5):
                s.cycle()
            for _ in range(3):  # the foreign node follows three of the host's commands
                foreign.drain()
                s.cycle()
                foreign.follow()
                s.rig.service()
            for _ in range(60):  # beyond the e-stop's hold
                s.cycle()
                foreign.drain()
        finally:
            foreign.bus.shutdown()
        drive = s.rig.drive
        assert drive.session is not None and drive.session.ignored >= 3
        assert drive.faults == DriveFault.ESTOP  # no second-sender fault on top
        assert drive.health.stream("CURRENT_CMD").second_sender == 0
        s.cycle(fault_reset=True)  # and the host's own reset clears it
        assert drive.state == DriveState.SWITCH_ON_DISABLED and not drive.faults

"""The virtual drive's authentication (virtual_rig.nodes.session), over the in-process
virtual bus in lockstep: an authenticated host probe, and a third node on the bus as
the attacker (its own bus object, its own transmitter, counter-following).

Each attack is run twice: with the drive's authentication on it must fail; the same
attack against a drive without authentication must succeed (the ``*_without_auth``
tests), which is what shows the attack is real and the check is what stops it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from drivers.codec import decode_current_cmd, encode_current_cmd
from drivers.frames import make_message
from drivers.protocol import (
    CURRENT_CMD_ID,
    DRIVE_SESSION_ID,
    ESTOP_DRIVE_ID,
    DriveFault,
    DriveState,
    EstopReason,
)
from drivers.secoc import HostAuth, KeyFileError, write_key
from virtual_rig.nodes.session import asks_nothing
from virtual_rig.probe import LockstepSession
from virtual_rig.profiles import ProfileError, load_profile
from virtual_rig.rig import VirtualRig

KEY = bytes(range(1, 33))
#: the pole hanging down, the cart still: nothing moves (but for rounding, ~1e-19 m/s)
AT_REST = (math.pi, 0.0, 0.0, 0.0)


class Attacker:
    """A foreign node: reads the bus like everyone, sends CURRENT_CMD frames with a valid
    CRC and the next alive counter after the host's last one (it can compute both), and
    a tag of its choice (absent, or guessed)."""

    def __init__(self, channel: str, tag: bytes = bytes(4)) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.tag = tag
        self.last_counter = -1
        self.sent = 0

    def listen(self) -> None:
        msg = self.bus.recv(0)
        while msg is not None:
            if msg.arbitration_id == CURRENT_CMD_ID and len(msg.data) == 8:
                self.last_counter = msg.data[1] & 0xF
            msg = self.bus.recv(0)

    def command(self, current_mA: int, *, enable: bool = True, fault_reset: bool = False,
                counter: int | None = None) -> None:
        self.listen()
        c = (self.last_counter + 1) % 16 if counter is None else counter
        payload, _ = encode_current_cmd(c, enable, False, fault_reset, current_mA, self.tag,
                                        switch_on=enable)
        self.bus.send(make_message(CURRENT_CMD_ID, payload))
        self.last_counter = c
        self.sent += 1

    def replay(self, msg: can.Message) -> None:
        self.bus.send(make_message(msg.arbitration_id, bytes(msg.data)))
        self.sent += 1

    def close(self) -> None:
        self.bus.shutdown()


def session(auth: bool, **options: object) -> LockstepSession:
    """The rig profile in lockstep; with ``auth`` the drive and the probe share KEY."""
    opts: dict[str, object] = {"initial": AT_REST, **options}
    if auth:
        return LockstepSession("rig", host_auth=HostAuth(KEY), auth_key=KEY, **opts)
    return LockstepSession("rig", **opts)


@pytest.fixture
def attacked() -> Iterator[tuple[LockstepSession, Attacker]]:
    s = session(True)
    a = Attacker(s.channel)
    yield s, a
    a.close()
    s.close()


def drive_estops(s: LockstepSession) -> list[int]:
    return [f.reason for f in s.probe.estops]


def enable(s: LockstepSession, cycles: int = 5, current_mA: int = 0) -> None:
    """The host's sequence: disabled commands (SWITCH_ON_DISABLED → READY), switch on,
    then enable operation."""
    for _ in range(3):
        s.cycle()
    s.cycle(switch_on=True)
    for _ in range(cycles):
        s.cycle(current_mA, enable=True)


# -- the authenticated host ---------------------------------------------------------------

def test_an_authenticated_host_drives_the_rig_and_the_session_is_announced_while_disabled(
) -> None:
    with session(True) as s:
        s.probe.received = []
        s.cycle()
        assert s.probe.auth is not None and s.probe.auth.nonce == s.rig.drive.session.nonce
        enable(s, 20, 1000)
        assert s.rig.drive.state is DriveState.OPERATION_ENABLED
        assert s.rig.truth().current == pytest.approx(1.0, abs=0.01)
        ids = [(k, m.arbitration_id) for k, m in s.probe.received]
        sessions = [k for k, i in ids if i == DRIVE_SESSION_ID]
        assert sessions and max(sessions) < 5  # announced while disabled, not once enabled
        assert s.rig.drive.session.as_dict()["verified"] == 25
        assert s.rig.drive.session.as_dict()["faults"] == 0


def test_without_a_session_a_host_can_only_idle() -> None:
    """A host that has not learnt the session (here: no key at all) sends safe commands:
    tolerated in SWITCH_ON_DISABLED, not acted on (no READY_TO_SWITCH_ON); its enable
    faults the drive, which tells the host why."""
    with LockstepSession("rig", initial=AT_REST, auth_key=KEY) as s:
        for _ in range(20):
            s.cycle()
        assert s.rig.drive.state is DriveState.SWITCH_ON_DISABLED and not s.rig.drive.faults
        assert s.rig.drive.session.ignored == 20
        s.cycle(500, enable=True)
        assert s.rig.drive.state is DriveState.FAULT
        assert s.rig.drive.faults == DriveFault.E2E
        assert drive_estops(s) == [EstopReason.AUTHENTICATION]
        for _ in range(20):
            s.cycle()
        assert s.rig.truth().current == 0.0 and abs(s.rig.truth().v) < 1e-9


def test_asks_nothing_is_the_safe_command_and_a_quick_stop_only() -> None:
    def payload(enable: bool, qs: bool, reset: bool, mA: int) -> bytes:
        return encode_current_cmd(7, enable, qs, reset, mA, b"\x01\x02\x03\x04")[0]

    assert asks_nothing(payload(False, False, False, 0))
    assert asks_nothing(payload(False, True, False, 0))
    for p in (payload(True, False, False, 0), payload(False, False, True, 0),
              payload(False, False, False, 1), payload(False, False, False, -256)):
        assert not asks_nothing(p), decode_current_cmd(p)
    high = bytearray(payload(False, False, False, 0))
    high[1] |= 0x80  # a bit the protocol may give a meaning (it asks for something)
    assert not asks_nothing(high)


# -- the attacks ----------------------------------------------------------------------

def counter_following_at_rest(s: LockstepSession, a: Attacker) -> None:
    """The drive READY (the host idles, authenticated); every 20th cycle, after the host's
    command, the attacker sends the next counter with ENABLE and 2 A (sparse enough to
    stay below the drive's E2E error limit, as in issue 12), for 100 cycles."""
    for _ in range(5):
        s.cycle()
    for k in range(100):
        s.cycle()
        if k % 20 == 0:
            a.command(2000)
            s.rig.service()
            s.probe.drain()


@pytest.mark.parametrize("tag", [bytes(4), b"\x5a\xa5\x3c\xc3"], ids=["absent", "forged"])
def test_a_counter_following_sender_cannot_move_the_cart(tag: bytes) -> None:
    s = session(True)
    a = Attacker(s.channel, tag)
    try:
        speeds = []
        s.rig.subscribe(lambda k, st: speeds.append(st.v))
        counter_following_at_rest(s, a)
        drive = s.rig.drive
        assert drive.state is DriveState.FAULT and drive.faults == DriveFault.E2E
        assert drive.session.faults == 1  # the first bad tag faulted it
        assert drive_estops(s) == [EstopReason.AUTHENTICATION]
        assert drive.demand == 0.0 and s.rig.truth().current == 0.0
        assert len(speeds) == 105 and max(abs(v) for v in speeds) < 1e-9  # rounding only
    finally:
        a.close()
        s.close()


def test_without_auth_a_counter_following_sender_is_a_second_sender() -> None:
    # without authentication the drive still catches it, a frame later: the host's next
    # command repeats the foreign frame's counter with other bytes (and a READY drive
    # never enables on ENABLE alone); with it, the foreign frame itself faults the drive
    s = session(False)
    a = Attacker(s.channel)
    try:
        speeds: list[float] = []
        s.rig.subscribe(lambda k, st: speeds.append(st.v))
        counter_following_at_rest(s, a)
        drive = s.rig.drive
        assert drive.state is DriveState.FAULT and drive.faults == DriveFault.E2E
        assert drive_estops(s) == [EstopReason.SECOND_SENDER]
        assert drive.health.stream("CURRENT_CMD").second_sender >= 1
        assert max(abs(v) for v in speeds) < 1e-9
    finally:
        a.close()
        s.close()


def foreign_reset(s: LockstepSession, a: Attacker) -> DriveState:
    """The host enables, dies (no commands: the watchdog faults the drive), a new host
    idles; a foreign node sends FAULT_RESET (valid CRC, next counter) twice."""
    enable(s, 5)
    for _ in range(15):
        s.cycle(command=False)  # the host is gone
    assert s.rig.drive.faults & DriveFault.WATCHDOG
    for _ in range(10):
        s.cycle()  # a host idles again (authenticated, it learnt the FAULT's session)
    for _ in range(2):
        s.cycle()
        a.command(0, enable=False, fault_reset=True)
        s.rig.service()
        a.command(0, enable=False)
        s.rig.service()
    for _ in range(3):
        s.cycle()
    return s.rig.drive.state


def test_a_foreign_fault_reset_does_not_clear_a_latched_fault(
        attacked: tuple[LockstepSession, Attacker]) -> None:
    s, a = attacked
    assert foreign_reset(s, a) is DriveState.FAULT
    assert s.rig.drive.faults == DriveFault.WATCHDOG  # refused, and no new fault bit
    assert s.rig.drive.session.ignored >= 2
    # the host's authenticated reset does (and its next command readies the drive: it
    # learnt the new session from the status the reset sent)
    s.cycle(fault_reset=True)
    assert s.rig.drive.state is DriveState.SWITCH_ON_DISABLED and not s.rig.drive.faults
    s.cycle()
    assert s.rig.drive.state is DriveState.READY_TO_SWITCH_ON


def test_a_foreign_fault_reset_clears_a_fault_without_auth() -> None:
    # it does clear the fault it aims at; the drive's second-sender rule then faults
    # again on the host's next command (a fault the foreign node cannot reset while the
    # host keeps talking), with authentication it is refused outright (above)
    s = session(False)
    a = Attacker(s.channel)
    try:
        foreign_reset(s, a)
        assert not s.rig.drive.faults & DriveFault.WATCHDOG  # the foreign reset acted
        assert s.rig.drive.faults == DriveFault.E2E
        assert drive_estops(s)[-1] == EstopReason.SECOND_SENDER
    finally:
        a.close()
        s.close()


def replay_after_a_controlled_stop(s: LockstepSession, a: Attacker) -> None:
    """The host runs, then stops in a controlled way (the drive back in READY); the
    attacker replays the host's own enable sequence recorded earlier in the session,
    whole (shutdown, switch on, enable operation), once none of the host's counters is
    recent any more (the second-sender rule's 8 periods): a pure replay."""
    s.probe.sent = []
    enable(s, 30, 800)
    recorded = list(s.probe.sent)
    for _ in range(20):
        s.cycle()  # a disable: SWITCH_ON_DISABLED, then the idle commands ready it
    assert s.rig.drive.state is DriveState.READY_TO_SWITCH_ON
    for _ in range(10):
        s.cycle(command=False)  # the host falls silent (replayed at once, the recorded
        # frames would collide with its last ones: the second-sender rule's catch)
    for msg in recorded:
        if msg.arbitration_id == CURRENT_CMD_ID:
            s.cycle(command=False)
            a.replay(msg)
            s.rig.service()
            s.probe.drain()


def test_a_replayed_enable_segment_does_not_re_enable_the_drive(
        attacked: tuple[LockstepSession, Attacker]) -> None:
    s, a = attacked
    replay_after_a_controlled_stop(s, a)
    assert s.rig.drive.state is DriveState.FAULT
    assert drive_estops(s) == [EstopReason.AUTHENTICATION]
    assert s.rig.drive.demand == 0.0 and abs(s.rig.truth().current) < 1e-6


def test_a_replayed_enable_segment_re_enables_the_drive_without_auth() -> None:
    s = session(False)
    a = Attacker(s.channel)
    try:
        replay_after_a_controlled_stop(s, a)
        assert s.rig.drive.state is DriveState.OPERATION_ENABLED
        assert s.rig.truth().current == pytest.approx(0.8, abs=0.01)
    finally:
        a.close()
        s.close()


def test_an_unverified_estop_host_still_stops_the_drive_and_is_counted(
        attacked: tuple[LockstepSession, Attacker]) -> None:
    s, a = attacked
    enable(s, 5, 500)
    from drivers.codec import encode_estop
    from drivers.protocol import ESTOP_HOST_ID

    payload, _ = encode_estop(ESTOP_HOST_ID, 0, 1, int(EstopReason.OPERATOR))
    a.bus.send(make_message(ESTOP_HOST_ID, payload))
    s.rig.service()
    assert s.rig.drive.state is DriveState.FAULT and s.rig.drive.faults & DriveFault.ESTOP
    assert s.rig.drive.session.estops_unverified == 1
    s.probe.drain()  # the host learns the session the FAULT began
    s.probe.estop()  # its own e-stop, tagged: verifies
    s.rig.service()
    assert s.rig.drive.session.estops_unverified == 1
    assert s.rig.drive.session.verifier.verified >= 9


# -- the session ------------------------------------------------------------------------

def test_a_new_session_on_entering_fault_and_switch_on_disabled() -> None:
    with session(True) as s:
        drive = s.rig.drive
        first = drive.session.nonce
        enable(s, 5)
        assert drive.session.nonce == first and drive.session.sessions == 1
        s.probe.estop()
        s.rig.service()
        assert drive.state is DriveState.FAULT
        in_fault = drive.session.nonce
        assert in_fault != first and drive.session.sessions == 2
        for _ in range(60):  # beyond the e-stop's hold; the host learns the new session
            s.cycle()
        assert s.probe.auth is not None and s.probe.auth.nonce == in_fault
        s.cycle(fault_reset=True)
        assert drive.state is DriveState.SWITCH_ON_DISABLED
        assert drive.session.nonce not in (first, in_fault) and drive.session.sessions == 3
        for _ in range(12):
            s.cycle()
        enable(s, 3, 300)  # the host learnt it from the next status: enables again
        assert drive.state is DriveState.OPERATION_ENABLED
        assert drive.session.faults == 0


def test_lockstep_nonces_repeat_with_the_seed_and_differ_between_seeds() -> None:
    def nonces(seed: int) -> list[int]:
        with session(True, seed=seed) as s:
            out = [s.rig.drive.session.nonce]
            s.probe.estop()
            s.rig.service()
            out.append(s.rig.drive.session.nonce)
            return out

    assert nonces(3) == nonces(3)
    assert nonces(3) != nonces(4)


def test_a_realtime_rig_draws_its_nonces_from_the_os() -> None:
    bus = can.Bus(interface="virtual", channel=f"auth-rt-{os.getpid()}", ignore_config=True)
    rigs = [VirtualRig(bus, "rig", clock="realtime", auth_key=KEY) for _ in range(2)]
    assert rigs[0].drive.session.nonce != rigs[1].drive.session.nonce  # 2^-32 to fail
    bus.shutdown()


def test_the_session_frame_is_announced_with_each_status_while_disabled() -> None:
    with session(True) as s:
        s.probe.received = []
        for _ in range(30):
            s.cycle(command=False)
        frames = [m.arbitration_id for _, m in s.probe.received]
        assert frames.count(DRIVE_SESSION_ID) == 3  # with the statuses at 0, 10, 20 ms
        assert ESTOP_DRIVE_ID not in frames
        assert s.probe.health.stream("DRIVE_SESSION").good == 3


# -- the profile -------------------------------------------------------------------------

def test_a_profile_turns_auth_on_with_a_key_file_next_to_it(tmp_path: Path) -> None:
    write_key(tmp_path / "drive.key", key=KEY)
    text = (Path(load_profile("rig").source).read_text()
            + '\n[auth]\nenabled = true\nkey_file = "drive.key"\n')
    (tmp_path / "auth-rig.toml").write_text(text)
    profile = load_profile(tmp_path / "auth-rig.toml")
    assert profile.auth.enabled and profile.auth.key_file == str(tmp_path / "drive.key")
    with LockstepSession(profile, host_auth=HostAuth(KEY), initial=AT_REST) as s:
        enable(s, 3, 200)
        assert s.rig.drive.state is DriveState.OPERATION_ENABLED
    # the bundled profiles have it off
    assert not load_profile("rig").auth.enabled and not load_profile("paper").auth.enabled


@pytest.mark.parametrize(("section", "message"), [
    ('[auth]\nenabled = true\n', "needs key_file"),
    ('[auth]\nenabled = 1\nkey_file = "k"\n', "must be true or false"),
    ('[auth]\nkey_file = 3\n', "must be a path"),
    ('[auth]\nenable = true\n', "unknown key"),
])
def test_bad_auth_sections_are_refused(tmp_path: Path, section: str, message: str) -> None:
    path = tmp_path / "p.toml"
    path.write_text(Path(load_profile("rig").source).read_text() + "\n" + section)
    with pytest.raises(ProfileError, match=message):
        load_profile(path)


def test_a_missing_key_file_stops_the_rig_from_starting(tmp_path: Path) -> None:
    path = tmp_path / "p.toml"
    path.write_text(Path(load_profile("rig").source).read_text()
                    + '\n[auth]\nenabled = true\nkey_file = "none.key"\n')
    with pytest.raises(KeyFileError, match="hil keygen"):
        LockstepSession(str(path))

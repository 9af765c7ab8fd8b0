"""The bridge with authenticated commands ([auth]), in lockstep over python-can's virtual
bus, with a third node on the bus as the attacker (its own bus object; it hears what
everyone sends, so it can compute any CRC and follow any alive counter).

Each attack runs twice: with [auth] on it must not move the cart; the very same attack
with [auth] off must (the ``*_without_auth`` tests), so each safety test is one that
fails without authentication, which is what the bridge had before. (The drive's
CiA 402 enable sequence and second-sender rule, which need no key, now stop the
counter-following attacks without authentication too: those tests say so.)
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.codec import encode_current_cmd
from drivers.frames import make_message
from drivers.protocol import (
    CURRENT_CMD_ID,
    DRIVE_SESSION_ID,
    ESTOP_HOST_ID,
    DriveFault,
    DriveState,
)
from drivers.secoc import write_key
from hil import app
from hil.config import Config, load_config
from hil.replay import replay
from hil.runlog import read_run
from virtual_rig.rig import VirtualRig

KEY = bytes(range(1, 33))
_channels = itertools.count()


@pytest.fixture(scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("auth") / "rig.key"
    write_key(path, key=KEY)
    return path


def config(profile: str, key: Path | None, **sections: dict[str, Any]) -> Config:
    """A shipped profile in lockstep on a private channel, without a run log; [auth] on
    with ``key``."""
    o: dict[str, dict[str, Any]] = {
        "run": {"clock": "lockstep"},
        "bus": {"channel": f"test-auth-{next(_channels)}", "ignore_config": True},
        "log": {"enabled": False},
    }
    if key is not None:
        o["auth"] = {"enabled": True, "key_file": str(key)}
    for k, v in sections.items():
        o.setdefault(k, {}).update(v)
    return load_config(profile, o)


class Attacker:
    """A foreign node: CURRENT_CMD frames with a valid CRC and the next alive counter after
    the host's last one, a current of its choice and no valid tag (tag 0)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.last_counter = -1
        self.host_mA = 0
        self.sent = 0

    def listen(self) -> None:
        msg = self.bus.recv(0)
        while msg is not None:
            if msg.arbitration_id == CURRENT_CMD_ID and len(msg.data) == 8:
                self.last_counter = msg.data[1] & 0xF
                self.host_mA = int.from_bytes(msg.data[2:4], "little", signed=True)
            msg = self.bus.recv(0)

    def command(self, current_mA: int, *, enable: bool = True) -> None:
        self.listen()
        c = (self.last_counter + 1) % 16
        payload, _ = encode_current_cmd(c, enable, False, False, current_mA,
                                        switch_on=enable)  # the running command's bits
        self.bus.send(make_message(CURRENT_CMD_ID, payload))
        self.last_counter = c
        self.sent += 1

    def send(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(make_message(arbitration_id, data))
        self.sent += 1


class ScriptedPeer:
    """The in-process rig as the bridge steps it (once a cycle, after the host's SYNC),
    with a script run first: what a third node or the operator does at that cycle."""

    def __init__(self, rig: VirtualRig, script: Callable[[int], None]) -> None:
        self.rig = rig
        self.script = script

    def service(self) -> object:
        self.script(self.rig.cycle + 1)  # the cycle whose SYNC is waiting for the rig
        return self.rig.service()


class Tap:
    """The run log as the loop hands it over, kept in memory by topic."""

    def __init__(self) -> None:
        self.records: dict[str, list[tuple[int, Any]]] = defaultdict(list)

    def put(self, topic: str, t_ns: int, record: object) -> None:
        self.records[topic].append((t_ns, record))


def run(cfg: Config, seconds: float, script: Callable[[int], None] | None = None,
        tap: Tap | None = None) -> tuple[Any, VirtualRig, list[Any]]:
    """Build the session, run it with ``script``; returns (stats, rig, truth states)."""
    s = app.build(cfg)
    assert s.rig is not None
    truth = s.rig.record_truth()
    if script is not None:
        s.bridge.peer = ScriptedPeer(s.rig, script)
    if tap is not None:
        s.bridge.log = tap
    try:
        stats = s.bridge.run(duration=seconds)
    finally:
        s.close()
    return stats, s.rig, truth.states


@pytest.fixture
def attacker_for() -> Iterator[Callable[[Config], Attacker]]:
    made: list[Attacker] = []

    def make(cfg: Config) -> Attacker:
        a = Attacker(cfg.bus.channel)
        made.append(a)
        return a

    yield make
    for a in made:
        a.bus.shutdown()


# -- the counter-following takeover (issue 12, finding 1) ---------------------------------

def takeover(cfg: Config, attacker: Attacker, start: int) -> tuple[Any, VirtualRig, list[Any]]:
    """From cycle ``start`` on, every 20th cycle (below the drive's E2E error limit, as in
    the issue), a forged CURRENT_CMD: the next counter, ENABLE, the host's current + 2 A."""
    def script(k: int) -> None:
        attacker.listen()
        if k >= start and (k - start) % 20 == 0:
            attacker.command(attacker.host_mA + 2000)

    return run(cfg, 2.5, script)


def _after(states: list[Any], k: int) -> list[Any]:
    return [s for s in states if s.t > (k + 0.5) * 1e-3]


def blind_host(monkeypatch: pytest.MonkeyPatch) -> None:
    """The host as it was before its foreign-sender monitor: it takes no frame on its own
    identifiers for another node's (what authentication adds is the drive's refusal,
    whoever else notices)."""
    import drivers.rig_drive

    monkeypatch.setattr(drivers.rig_drive, "HOST_TX_IDS", frozenset())


@pytest.mark.parametrize("host_hears", [True, False], ids=["host hears", "host blind"])
@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_a_counter_following_sender_cannot_push_a_running_cart(
        profile: str, host_hears: bool, key_file: Path,
        attacker_for: Callable[[Config], Attacker], monkeypatch: pytest.MonkeyPatch) -> None:
    if not host_hears:
        blind_host(monkeypatch)
    cfg = config(profile, key_file)
    stats, rig, states = takeover(cfg, attacker_for(cfg), start=1500)
    assert rig.drive.session is not None and rig.drive.session.faults == 1  # the first
    assert rig.drive.state is DriveState.FAULT and rig.drive.faults & DriveFault.E2E
    # the host hears the forged frame in the cycle it was sent, a cycle before the
    # drive's ESTOP_DRIVE (AUTHENTICATION) reaches it; blind, it trips on the latter
    assert stats.final_state == "ESTOP"
    if host_hears:
        assert stats.trip == "FOREIGN_SENDER", stats.trip_detail
    else:
        assert "AUTHENTICATION" in stats.trip_detail
    after = _after(states, 1500)
    # the forged current never reached the plant: it was zero from the first forged frame
    assert max(abs(s.current) for s in after) < 1e-3
    # and the cart got no speed from it (it only slows down, with no force)
    assert max(abs(s.v) for s in after[:100]) <= abs(after[0].v) + 1e-6


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_without_auth_the_second_sender_rule_stops_a_counter_following_sender(
        profile: str, attacker_for: Callable[[Config], Attacker],
        monkeypatch: pytest.MonkeyPatch) -> None:
    # Once the forged +2 A pushed the running cart, unnoticed. Without authentication
    # the drive now catches it too: the host's next command repeats the forged frame's
    # counter with other bytes, in the same period here, so the forged current is
    # overridden before it acts (FAULT_E2E, ESTOP_DRIVE with SECOND_SENDER). With
    # authentication the forged frame itself is refused (above), whatever the timing.
    blind_host(monkeypatch)  # (hearing it, the host trips FOREIGN_SENDER: test_bridge_trust)
    cfg = config(profile, None)
    stats, rig, states = takeover(cfg, attacker_for(cfg), start=1500)
    after = _after(states, 1500)
    assert max(abs(s.current) for s in after) < 1.0  # the forged 2 A never acted
    assert rig.drive.faults & DriveFault.E2E and stats.final_state == "ESTOP"
    assert "SECOND_SENDER" in stats.trip_detail


def enable_at_rest(cfg: Config, attacker: Attacker) -> tuple[Any, VirtualRig, list[Any]]:
    """While the supervisor still checks (the pole held at 5° by the virtual operator, the
    cart at rest), a forged command with ENABLE and 2 A after every 20th host command."""
    def script(k: int) -> None:
        attacker.listen()
        if 50 <= k < 250 and k % 20 == 10:
            attacker.command(2000)

    return run(cfg, 0.4, script)


def test_a_foreign_sender_cannot_enable_the_drive_before_arming(
        key_file: Path, attacker_for: Callable[[Config], Attacker]) -> None:
    cfg = config("rig-sim", key_file)
    _, rig, states = enable_at_rest(cfg, attacker_for(cfg))
    assert rig.drive.state is DriveState.FAULT and rig.drive.session is not None
    assert rig.drive.session.faults == 1
    assert rig.released_at is None  # no current ever made the operator's hand let go
    assert max(abs(s.v) for s in states) == 0.0 and max(abs(s.current) for s in states) == 0.0


def test_a_foreign_sender_is_refused_before_arming_without_auth_too(
        attacker_for: Callable[[Config], Attacker]) -> None:
    # Once, this enabled the drive (READY_TO_SWITCH_ON took ENABLE=1). Now a READY drive
    # never enables on an enable-operation frame (only through switch on), and the host's
    # next command collides with the forged one: a second-sender fault.
    cfg = config("rig-sim", None)
    _, rig, states = enable_at_rest(cfg, attacker_for(cfg))
    assert rig.released_at is None and max(abs(s.v) for s in states) == 0.0
    assert rig.drive.state is DriveState.FAULT and rig.drive.faults & DriveFault.E2E


# -- replaying a recorded run (finding 5) ------------------------------------------------

def recorded_host_frames(tmp_path: Path, key: Path | None) -> list[list[tuple[int, bytes]]]:
    """A logged lockstep run of `sim` (to RUNNING and beyond); the host's frames of each
    cycle (SYNC, CURRENT_CMD, ESTOP_HOST), in order, read back from its MCAP file."""
    log = tmp_path / "recorded.mcap"
    cfg = config("sim", key, log={"enabled": True, "path": str(log)}, run={"duration": 1.0})
    app.run(app.build(cfg))
    cycles: dict[int, list[tuple[int, bytes]]] = defaultdict(list)
    for t_ns, m in read_run(log).channels["/can/tx"]:
        cycles[t_ns].append((int(m["arbitration_id"]), bytes.fromhex(m["data"])))
    return [cycles[t] for t in sorted(cycles)]


def replay_to_a_fresh_drive(frames: list[list[tuple[int, bytes]]],
                            key: bytes | None) -> tuple[VirtualRig, list[DriveState]]:
    """A freshly powered drive (the paper rig, its own session: another seed), and a
    foreign node sending the recorded frames cycle by cycle."""
    channel = f"test-auth-replay-{next(_channels)}"
    attacker = Attacker(channel)
    rig = VirtualRig(can.Bus(interface="virtual", channel=channel, ignore_config=True),
                     "paper", seed=1, own_bus=True, hold=True, auth_key=key,
                     initial=(-0.5, 0.0, 0.0, 0.0))
    states = []
    try:
        for cycle in frames:
            for arbitration_id, data in cycle:
                attacker.send(arbitration_id, data)
                rig.service()
            states.append(rig.drive.state)
    finally:
        attacker.bus.shutdown()
        rig.close()
    return rig, states


def test_a_replayed_run_does_not_enable_a_fresh_drive(tmp_path: Path, key_file: Path) -> None:
    frames = recorded_host_frames(tmp_path, key_file)
    assert len(frames) >= 1000
    assert sum(i == CURRENT_CMD_ID for c in frames for i, _ in c) >= 1000
    rig, states = replay_to_a_fresh_drive(frames, KEY)
    assert DriveState.OPERATION_ENABLED not in states
    assert DriveState.READY_TO_SWITCH_ON not in states  # its safe commands were ignored
    assert rig.drive.state is DriveState.FAULT and rig.drive.faults == DriveFault.E2E
    assert rig.released_at is None and rig.truth().v == 0.0


def test_a_replayed_run_enables_a_fresh_drive_without_auth(tmp_path: Path) -> None:
    rig, states = replay_to_a_fresh_drive(recorded_host_frames(tmp_path, None), None)
    assert DriveState.OPERATION_ENABLED in states and rig.released_at is not None


# -- fault reset through a new session, and the same run with or without auth ------------

def test_after_an_estop_the_hosts_authenticated_reset_clears_the_drive(key_file: Path) -> None:
    """The button stops a running drive (FAULT: a new session); the operator resets: the
    host learnt the FAULT's session, so its fault-reset pulse verifies; the drive is back
    in SWITCH_ON_DISABLED (another session) and the host readies it again."""
    cfg = config("sim", key_file)
    holder: dict[str, Any] = {}

    def script(k: int) -> None:
        rig = holder["rig"]
        if k == 800:
            rig.button.press()
        elif k == 850:
            rig.button.release()
        elif k == 950:
            holder["bridge"].command("reset")
        elif k == 1200:
            holder["state_1200"] = rig.drive.state

    s = app.build(cfg)
    assert s.rig is not None
    holder["rig"], holder["bridge"] = s.rig, s.bridge
    s.bridge.peer = ScriptedPeer(s.rig, script)
    try:
        s.bridge.run(duration=1.3)
    finally:
        s.close()
    session = s.rig.drive.session
    assert session is not None
    assert holder["state_1200"] in (DriveState.SWITCH_ON_DISABLED, DriveState.READY_TO_SWITCH_ON)
    assert not s.rig.drive.faults
    assert session.sessions == 3 and session.faults == 0  # power-up, FAULT, disabled again
    assert session.estops_unverified <= 2  # sent before the host heard of the new session


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_a_lockstep_run_balances_alike_with_and_without_auth(profile: str,
                                                             key_file: Path) -> None:
    taps = {}
    for auth in (False, True):
        taps[auth] = Tap()
        stats, _, states = run(config(profile, key_file if auth else None), 3.0,
                                 tap=taps[auth])
        assert stats.final_state == "STOPPED" and abs(states[-1].theta) < 0.05
    off, on = taps[False].records, taps[True].records
    assert on["/measurement"] == off["/measurement"] and len(on["/measurement"]) == 3000
    assert on["/command"] == off["/command"]
    assert on["/supervisor/state"] == off["/supervisor/state"]

    def frames(records: list[tuple[int, Any]], drop: int | None = None) -> list[Any]:
        return [(t, r[1], bytes(r[4])) for t, r in records if r[1] != drop]  # (t, id, data)

    tx_on, tx_off = frames(on["/can/tx"]), frames(off["/can/tx"])
    assert len(tx_on) == len(tx_off) > 3000
    for (t1, i1, d1), (t2, i2, d2) in zip(tx_on, tx_off, strict=True):
        assert (t1, i1) == (t2, i2)
        tag = {CURRENT_CMD_ID: 4, ESTOP_HOST_ID: 3}.get(i1)
        if tag is None:
            assert d1 == d2
        else:  # the same command; only its tag (and so its CRC) differ
            assert d1[1:tag] == d2[1:tag] and d2[tag:] == bytes(4) and d1[tag:] != bytes(4)
    # what the host received is the same but for the drive's session announcements
    assert frames(on["/can/rx"], DRIVE_SESSION_ID) == frames(off["/can/rx"])
    assert len(frames(on["/can/rx"])) > len(frames(off["/can/rx"]))


def test_an_authenticated_lockstep_run_replays_bit_identically(tmp_path: Path,
                                                               key_file: Path) -> None:
    log = tmp_path / "auth.mcap"
    cfg = config("sim", key_file, log={"enabled": True, "path": str(log)},
                 run={"duration": 1.5})
    app.run(app.build(cfg))
    res = replay(log)
    assert res.identical, res
    assert res.commands >= 1500
    meta = read_run(log).metadata["stats"]
    assert meta["auth.signed"] == "1501" and meta["auth.sessions"] == "1"
    raw = log.read_bytes()  # the key itself is never logged, as bytes or as its file's text
    assert KEY not in raw and KEY.hex().encode() not in raw


def test_the_summary_says_authentication_is_on(key_file: Path) -> None:
    import io

    from hil.commands import summary

    s = app.build(config("sim", key_file))
    stats = s.bridge.run(duration=0.2)
    s.close()
    out = io.StringIO()
    summary(stats, s, out)
    # 200 cycles' commands and the final disabled one
    assert "authentication" in out.getvalue() and "201 frames tagged" in out.getvalue()

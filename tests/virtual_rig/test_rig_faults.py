"""Every fault class of the schedule is seen and counted on the receiving side, judged as
the host (or the drive) judges frames: the drivers' FrameReceiver and LinkHealth, plus
the host's SYNC_CYCLE and plausibility checks (HostProbe). All in lockstep on a python-can
virtual bus."""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from drivers.protocol import DriveFault, DriveState, EncoderStatus
from virtual_rig.faults import FAULT_KINDS, FaultSchedule, ScheduleError, load_schedule
from virtual_rig.probe import LockstepSession


def _session(entries: list[dict[str, Any]], seed: int = 3, **options: Any) -> LockstepSession:
    # The pole swings from 0.5 rad: its counts change every period, as on a moving rig.
    options.setdefault("initial", (0.5, 0.0, 0.0, 0.0))
    return LockstepSession("rig", faults=FaultSchedule.from_entries(entries, seed=seed), **options)


def _drive_state(session: LockstepSession) -> DriveState:
    return session.rig.drive.state


def _affected(session: LockstepSession, index: int = 1) -> int:
    assert session.rig.stage is not None
    return session.rig.stage.affected[index]


def test_random_drops_are_counted_as_lost_frames_and_missing_answers() -> None:
    with _session([{"fault": "drop", "message": "ENCODER", "probability": 0.2}]) as s:
        s.run(400)
        enc = s.probe.health.stream("ENCODER")
        dropped = _affected(s)
        assert 40 < dropped < 120  # seeded: the same number every run
        assert enc.lost_frames == dropped
        assert enc.counter_jumps >= 1
        s.probe.sync()  # closes the last cycle's books
        # Each drop leaves a SYNC unanswered, and so does the frame after each gap,
        # which the counter check refuses (and resynchronises on).
        assert s.probe.missing == dropped + enc.counter_jumps


def test_burst_drops_lose_whole_bursts() -> None:
    entry = {"fault": "drop", "message": "ENCODER", "probability": 0.02, "burst": 5}
    with _session([entry], seed=11) as s:
        s.run(1000)
        enc = s.probe.health.stream("ENCODER")
        dropped = _affected(s)
        assert dropped >= 10 and dropped % 5 == 0
        assert enc.lost_frames == dropped
        # One gap per burst, fewer if two bursts happened to touch.
        assert 1 <= enc.counter_jumps <= dropped // 5


@pytest.mark.parametrize("window", [{"start_cycle": 50, "duration": 1},
                                    {"start_s": 0.05, "duration": 0.001}])
def test_a_burst_runs_to_its_end_after_its_window_closes(window: dict[str, Any]) -> None:
    # a window one period long starts one burst; the burst drops 8 frames in all
    entry = {"fault": "drop", "message": "ENCODER", "burst": 8, **window}
    with _session([entry]) as s:
        s.run(100)
        assert _affected(s) == 8
        enc = s.probe.health.stream("ENCODER")
        assert enc.lost_frames == 8
        assert enc.good == 100 - 8 - enc.counter_jumps
        # and only one burst: none starts once the window has closed
        s.run(100)
        assert _affected(s) == 8


def test_a_burst_left_running_by_its_window_does_not_touch_other_entries() -> None:
    entries = [
        {"fault": "drop", "message": "ENCODER", "start_cycle": 10, "duration": 1, "burst": 4},
        {"fault": "corrupt_crc", "message": "ENCODER", "start_cycle": 11, "duration": 2},
    ]
    with _session(entries) as s:
        s.run(30)
        # cycles 10-13 are dropped; the CRC entry's window (11, 12) falls inside the burst,
        # so it sees no frame at all
        assert _affected(s, 1) == 4 and _affected(s, 2) == 0
        assert s.probe.health.stream("ENCODER").bad_crc == 0


def test_the_campaigns_burst_of_8_drops_8_samples() -> None:
    schedule = load_schedule(Path(__file__).resolve().parents[2] / "virtual_rig" / "faults"
                             / "campaign.toml")
    burst = [e for e in schedule.entries if e.fault == "drop" and e.params["burst"] == 8]
    assert len(burst) == 1
    with LockstepSession("rig", faults=schedule, initial=(0.5, 0.0, 0.0, 0.0)) as s:
        s.run(1000)
        assert s.rig.stage is not None
        assert s.rig.stage.affected[burst[0].index] == 8


def test_delayed_encoder_frames_answer_the_wrong_cycle() -> None:
    entry = {"fault": "delay", "message": "ENCODER", "start_cycle": 50, "duration": 10,
             "periods": 2}  # fmt: skip
    with _session([entry]) as s:
        s.run(100)
        assert _affected(s) == 10
        enc = s.probe.health.stream("ENCODER")
        # Ten late samples: in sequence they pass E2E and carry a SYNC_CYCLE two behind
        # the host's; where fresh frames overtake them the alive counter refuses them.
        assert s.probe.sync_mismatch >= 5
        assert s.probe.sync_mismatch + enc.counter_jumps >= 10
        assert s.probe.missing >= 10
        assert enc.lost_frames == 0 or enc.counter_jumps > 0


def test_a_delay_in_seconds_rounds_up_to_whole_periods_in_lockstep() -> None:
    entry = {"fault": "delay", "message": "ENCODER", "start_cycle": 20, "duration": 1,
             "seconds": 0.0025}  # fmt: skip
    with _session([entry]) as s:
        s.probe.received = []
        s.run(30)
        arrivals = [
            cycle
            for cycle, msg in s.probe.received
            if msg.arbitration_id == 0x190 and msg.data[2] == 20  # SYNC_CYCLE byte
        ]
        assert arrivals == [23]  # held 2.5 ms: released at the third period boundary
        assert s.probe.missing >= 1


def test_duplicates_are_repeated_counters() -> None:
    entry = {"fault": "duplicate", "message": "ENCODER", "start_cycle": 10, "duration": 5,
             "copies": 2}  # fmt: skip
    with _session([entry]) as s:
        s.run(30)
        enc = s.probe.health.stream("ENCODER")
        assert enc.repeated_counter == 10
        assert enc.good == 30 and s.probe.missing == 0


@pytest.mark.parametrize("message", ["ENCODER", "DRIVE_STATUS"])
def test_corrupted_crcs_are_bad_crc(message: str) -> None:
    entry = {"fault": "corrupt_crc", "message": message, "start_cycle": 0, "duration": 200}
    with _session([entry]) as s:
        s.run(300)
        stream = s.probe.health.stream(message)
        assert stream.bad_crc == _affected(s) > 0
        assert stream.good > 0  # after the window they are fine again


def test_wrong_dlc_is_counted_as_wrong_dlc() -> None:
    entries = [
        {"fault": "wrong_dlc", "message": "ENCODER", "start_cycle": 5, "duration": 7, "dlc": 6},
        {"fault": "wrong_dlc", "message": "DRIVE_STATUS", "dlc": 8},
    ]
    with _session(entries) as s:
        s.run(50)
        assert s.probe.health.stream("ENCODER").wrong_dlc == 7
        assert s.probe.health.stream("DRIVE_STATUS").wrong_dlc == _affected(s, 2) >= 5
        assert s.probe.status is None  # no DRIVE_STATUS got through at all


def test_bit_flips_after_the_crc_are_caught_by_the_crc() -> None:
    entry = {"fault": "bit_flip", "message": "ENCODER", "probability": 0.25}
    with _session([entry]) as s:
        s.run(400)
        enc = s.probe.health.stream("ENCODER")
        assert enc.bad_crc == _affected(s) > 50  # CRC-8 catches every single-bit error


def test_a_frozen_encoder_passes_e2e_and_is_caught_by_plausibility() -> None:
    entry = {"fault": "frozen_encoder", "start_cycle": 100, "duration": 60}
    with _session([entry]) as s:
        s.run(300)
        enc = s.probe.health.stream("ENCODER")
        assert enc.rejected == 0 and enc.good == 300  # fresh counters and CRCs
        assert s.probe.frozen == 1  # a run of >= 20 identical samples
        assert s.probe.repeats >= 59
        assert s.probe.stale == 0  # a lying sensor does not say so


def test_an_honest_frozen_encoder_sets_stale_sample() -> None:
    entry = {"fault": "frozen_encoder", "start_cycle": 10, "duration": 15, "stale_flag": True}
    with _session([entry]) as s:
        frames = [s.cycle() for _ in range(40)]
        assert s.probe.stale == 15
        stale = [f for f in frames if f and f.status & EncoderStatus.STALE_SAMPLE]
        assert len({(f.angle_counts, f.cart_counts) for f in stale}) == 1


@pytest.mark.parametrize(("freeze", "angle_frozen", "cart_frozen"),
                         [("both", True, True), ("angle", True, False), ("cart", False, True)])
def test_a_frozen_encoder_freezes_the_counts_it_is_told_to(freeze: str, angle_frozen: bool,
                                                          cart_frozen: bool) -> None:
    # the pole swings and the cart is pushed: both counts change every period when live
    entry = {"fault": "frozen_encoder", "start_cycle": 10, "duration": 15, "freeze": freeze}
    with _session([entry], initial=(0.5, 0.0, 0.0, 0.3)) as s:
        frames = [s.cycle() for _ in range(30)]
        frozen = [f for f in frames[10:25] if f is not None]
        assert len(frozen) == 15 and s.probe.stale == 0
        assert (len({f.angle_counts for f in frozen}) == 1) is angle_frozen
        assert (len({f.cart_counts for f in frozen}) == 1) is cart_frozen
        assert frames[10] is not None and frames[9] is not None
        if angle_frozen:  # the last count before the fault repeats
            assert frames[10].angle_counts == frames[9].angle_counts
        if cart_frozen:
            assert frames[10].cart_counts == frames[9].cart_counts


def test_a_babbling_node_floods_the_receivers() -> None:
    entries = [
        {"fault": "babble", "id": 0x005, "start_cycle": 10, "duration": 20, "burst": 3},
        {"fault": "babble", "message": "ENCODER", "start_cycle": 40, "duration": 5, "burst": 1},
        {"fault": "babble", "message": "CURRENT_CMD", "start_cycle": 60, "duration": 5, "dlc": 8},
    ]
    with _session(entries) as s:
        s.run(80)
        health = s.probe.health
        assert health.unknown_id == 60  # 3 frames x 20 periods on an id outside the DBC
        # Garbage on the sensor's own identifier: refused by the CRC, never taken as data.
        assert health.stream("ENCODER").bad_crc == 5
        # Garbage on the command identifier reaches the drive, which refuses it.
        assert s.rig.drive.health.stream("CURRENT_CMD").bad_crc == 20
        assert s.rig.nodes["babbler#1"].sent == 60  # type: ignore[attr-defined]


def test_a_forced_drive_fault_is_reported_and_latched() -> None:
    entry = {"fault": "drive_fault", "cause": "INTERNAL", "start_cycle": 30, "duration": 20}
    with _session([entry]) as s:
        s.cycle()
        s.cycle(switch_on=True)
        for _ in range(40):
            s.cycle(100, enable=True)
        status = s.probe.status
        assert status is not None and status.state == DriveState.FAULT
        assert status.faults == DriveFault.INTERNAL
        assert s.probe.drive_estops == 1
        s.cycle(fault_reset=True)  # cause still present (cycle 41 < 50)
        assert _drive_state(s) == DriveState.FAULT
        for _ in range(10):
            s.cycle()
        s.cycle(fault_reset=True)
        assert _drive_state(s) == DriveState.SWITCH_ON_DISABLED


def test_bus_silence_stops_every_answer_for_its_window() -> None:
    with _session([{"fault": "silence", "start_s": 0.1, "duration": 0.05}]) as s:
        s.run(200)
        # 50 silent cycles, plus the first answer after them, which the counter gap
        # makes the host refuse (it resynchronises on it).
        assert s.probe.missing == 51
        # The 4-bit counter sees 50 lost frames as 50 mod 16: only the timeout (missing
        # answers, encoder staleness in the supervisor) sees the whole outage.
        assert s.probe.health.stream("ENCODER").lost_frames == 50 % 16
        assert s.probe.health.stream("DRIVE_STATUS").lost_frames == 5


def test_a_deaf_rig_trips_its_own_watchdog() -> None:
    with _session([{"fault": "silence", "start_cycle": 50, "duration": 30, "rx": True}]) as s:
        s.cycle()
        s.cycle(switch_on=True)
        for _ in range(99):
            s.cycle(100, enable=True)
        assert s.rig.drive.faults == DriveFault.WATCHDOG
        assert s.rig.cycle == 100  # time went on: SYNC is the clock even when unheard


def test_a_dropped_sync_leaves_a_gap_but_time_goes_on() -> None:
    entry = {"fault": "drop", "message": "SYNC", "start_cycle": 20, "duration": 3}
    with _session([entry]) as s:
        truth = s.rig.record_truth()
        s.run(40)
        assert s.probe.missing == 3
        assert s.rig.encoder.samples == 37
        assert truth.cycles == list(range(40))
        assert truth.states[-1].t == pytest.approx(0.039)


def test_delayed_commands_reach_the_drive_late_but_valid() -> None:
    entry = {"fault": "delay", "message": "CURRENT_CMD", "periods": 3}
    with _session([entry]) as s:
        s.cycle()
        s.cycle(switch_on=True)
        s.cycle(enable=True)
        assert _drive_state(s) == DriveState.SWITCH_ON_DISABLED
        s.run(3)
        assert _drive_state(s) == DriveState.OPERATION_ENABLED
        assert s.rig.drive.health.stream("CURRENT_CMD").rejected == 0


def test_faults_are_repeatable_for_a_seed_and_differ_across_seeds() -> None:
    entry = {"fault": "drop", "message": "ENCODER", "probability": 0.3}

    def lost(seed: int) -> list[int | None]:
        with _session([entry], seed=seed) as s:
            return [f.counter if (f := s.cycle()) else None for _ in range(200)]

    assert lost(1) == lost(1)
    assert lost(1) != lost(2)


# -- schedule validation ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("entry", "fragments"),
    [
        ({"fault": "dorp", "message": "ENCODER"}, ["fault #1", "'fault' = 'dorp'", "drop, delay"]),
        ({"message": "ENCODER"}, ["fault #1", "'fault' is missing", "frozen_encoder"]),
        ({"fault": "drop"}, ["fault #1 (drop)", "'message' is missing", "ENCODER"]),
        ({"fault": "drop", "message": "ENCODR"}, ["'message' = 'ENCODR'", "CURRENT_CMD"]),
        ({"fault": "corrupt_crc", "message": "SYNC"}, ["'message' = 'SYNC'", "ENCODER"]),
        ({"fault": "silence", "message": "SYNC"}, ["'message' = 'SYNC'", "whole rig"]),
        (
            {"fault": "drop", "message": "ENCODER", "probabilty": 0.5},
            ["(drop on ENCODER)", "unknown key 'probabilty'", "probability, burst"],
        ),
        (
            {"fault": "drop", "message": "ENCODER", "probability": 1.5},
            ["'probability' = 1.5", "[0, 1]"],
        ),
        ({"fault": "drop", "message": "ENCODER", "burst": 0}, ["'burst' = 0", ">= 1"]),
        (
            {"fault": "drop", "message": "ENCODER", "start_cycle": 1, "start_s": 0.1},
            ["'start_s' = 0.1", "only one of start_cycle and start_s"],
        ),
        ({"fault": "drop", "message": "ENCODER", "start_cycle": -1}, ["'start_cycle' = -1"]),
        (
            {"fault": "drop", "message": "ENCODER", "start_cycle": 1, "duration": 0.5},
            ["'duration' = 0.5", "integer", "cycles"],
        ),
        (
            {"fault": "drop", "message": "ENCODER", "start_s": 1, "duration": "long"},
            ["'duration' = 'long'", "s, as start_s is"],
        ),
        (
            {"fault": "wrong_dlc", "message": "ENCODER", "dlc": 8},
            ["'dlc' = 8", "other than ENCODER's DLC 8"],
        ),
        (
            {"fault": "delay", "message": "ENCODER", "periods": 1, "seconds": 0.1},
            ["only one of periods and seconds"],
        ),
        ({"fault": "delay", "message": "ENCODER", "periods": 0}, ["'periods' = 0"]),
        ({"fault": "frozen_encoder", "message": "SYNC"}, ["'message' = 'SYNC'", "ENCODER"]),
        ({"fault": "frozen_encoder", "freeze": "pole"}, ["'freeze' = 'pole'", "both, angle, cart"]),
        ({"fault": "babble", "id": 0x800}, ["'id' = 2048", "0..2047"]),
        ({"fault": "babble", "id": 1, "message": "SYNC"}, ["only one of id and message"]),
        ({"fault": "drive_fault"}, ["'cause' is missing", "INTERNAL"]),
        ({"fault": "drive_fault", "cause": "FIRE"}, ["'cause' = 'FIRE'", "OVERCURRENT"]),
        ({"fault": "silence", "rx": 1}, ["'rx' = 1", "true or false"]),
        ({"fault": "bit_flip", "message": "ENCODER", "bits": True}, ["'bits' = True"]),
    ],
)
def test_bad_entries_name_the_entry_key_value_and_what_is_allowed(
    entry: dict[str, Any], fragments: list[str]
) -> None:
    with pytest.raises(ScheduleError) as info:
        FaultSchedule.from_entries([entry], source="campaign.toml")
    message = str(info.value)
    assert message.startswith("campaign.toml: fault #1")
    for fragment in fragments:
        assert fragment in message, message


def test_the_second_entry_is_named_as_the_second() -> None:
    good = {"fault": "drop", "message": "ENCODER"}
    with pytest.raises(ScheduleError, match=r"fault #2 \(duplicate on ENCODER\): key 'copies'"):
        FaultSchedule.from_entries([good, {"fault": "duplicate", "message": "ENCODER",
                                           "copies": 99}])  # fmt: skip


def test_defaults_are_filled_in_and_sides_follow_the_sender() -> None:
    schedule = FaultSchedule.from_entries(
        [
            {"fault": "drop", "message": "ENCODER"},
            {"fault": "wrong_dlc", "message": "CURRENT_CMD"},
            {"fault": "babble"},
            {"fault": "frozen_encoder", "start_s": 0.5, "duration": 1.0},
        ]
    )
    drop, dlc, babble, frozen = schedule.entries
    assert drop.params == {"probability": 1.0, "burst": 1} and drop.direction == "tx"
    assert drop.start_cycle == 0 and math.isinf(drop.duration)
    assert dlc.params["dlc"] == 7 and dlc.direction == "rx"  # CURRENT_CMD's DLC 8, less one
    assert babble.params["id"] == 0x001 and babble.direction == ""
    assert frozen.message == "ENCODER" and frozen.start_s == 0.5
    assert frozen.active(0, 0.5) and frozen.active(0, 1.49) and not frozen.active(0, 1.5)


def test_schedules_load_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "campaign.toml"
    path.write_text(
        """
seed = 42

[[fault]]
fault = "drop"
message = "ENCODER"
start_cycle = 100
duration = 20
probability = 0.5
burst = 3

[[fault]]
fault = "drive_fault"
cause = "OVERCURRENT"
start_s = 1.5
duration = 0.2
""",
        encoding="utf-8",
    )
    schedule = load_schedule(path)
    assert schedule.seed == 42 and len(schedule) == 2 and schedule.source == str(path)
    assert schedule.entries[0].params == {"probability": 0.5, "burst": 3}
    assert schedule.entries[1].params == {"cause": "OVERCURRENT"}


def test_schedule_file_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ScheduleError, match="cannot read fault schedule") as info:
        load_schedule(missing)
    assert str(missing) in str(info.value)
    bad = tmp_path / "bad.toml"
    bad.write_text("[[fault]\n", encoding="utf-8")
    with pytest.raises(ScheduleError, match="not a valid TOML file"):
        load_schedule(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text('[[faults]]\nfault = "drop"\n', encoding="utf-8")
    with pytest.raises(ScheduleError, match=r"unknown top-level key 'faults'.*\[\[fault\]\]"):
        load_schedule(typo)
    seed = tmp_path / "seed.toml"
    seed.write_text('seed = "x"\n', encoding="utf-8")
    with pytest.raises(ScheduleError, match="seed = 'x': must be an integer"):
        load_schedule(seed)


def test_the_bundled_campaign_loads_and_runs() -> None:
    text = (resources.files("virtual_rig.faults") / "campaign.toml").read_text(encoding="utf-8")
    schedule = FaultSchedule.from_mapping(tomllib.loads(text), source="campaign.toml")
    assert {e.fault for e in schedule.entries} == set(FAULT_KINDS)
    with LockstepSession("rig", faults=schedule, initial=(0.5, 0.0, 0.0, 0.0)) as s:
        s.cycle()
        s.cycle(switch_on=True)
        for _ in range(3700):
            s.cycle(0, enable=True)
        assert s.rig.stage is not None
        assert all(count > 0 for count in s.rig.stage.affected.values()), s.rig.stage.affected
        h = s.probe.health
        assert h.stream("ENCODER").bad_crc > 0 and h.stream("ENCODER").repeated_counter > 0
        assert h.stream("DRIVE_STATUS").wrong_dlc > 0 and h.unknown_id > 0
        assert s.probe.frozen >= 1 and s.probe.sync_mismatch > 0 and s.probe.drive_estops >= 1

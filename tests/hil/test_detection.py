"""Every safety monitor's detection time, measured (issue 12: "README's safety section
lists every monitor, its trip, its reaction and its worst-case detection time,
measured"), lockstep over python-can's virtual bus with the in-process rig.

Each scenario injects its fault while the pendulum balances (RUNNING since ~0.65 s on
``rig-sim``, ~0.35 s on ``sim``; the faults start at 1.5 s) and measures the detection:
cycles from the fault's first effect on the bus (the first frame missing, refused or
carrying the fault, as the supervisor's observations show it) to the cycle that trips.
Each asserts the measured figure against the worst case its monitor's configuration
implies, and that the trip acted with the reaction of the reactions table
(:func:`hil.reactions.default_reaction`: no shipped profile overrides one).

The trips that other tests already measure exactly are not measured again here (the
README's table cites them): FOREIGN_SENDER, ACTUATOR_TRACKING, IMPLAUSIBLE_SENSOR
(``test_bridge_trust.py``), STALE_ENCODER on ``sim`` (a lost frame, a STALE_SAMPLE flag,
encoder error bits), THETA_LIMIT, CART_LIMIT, NON_FINITE_OUTPUT, OVERRUN (streak and
window, on an injected clock), a stale DRIVE_STATUS on ``sim`` (``test_bridge_safety.py``),
the drive's second-sender fault (``test_bridge_drive_stops.py``), MODEL_MISMATCH,
STOPPING_DISTANCE, CART_SPEED (``test_bridge_model.py``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from test_bridge_safety import PERIOD, Recorder, assert_tripped_safely, run, session

from drivers.protocol import DriveFault, DriveState
from hil import app
from hil.monitors import Observation
from hil.reactions import default_reaction
from hil.supervisor import Trip

ONSET = 1.5  # s: every fault starts here, the pendulum balanced
K_ONSET = round(ONSET / PERIOD)


def observed(s: app.Session) -> dict[int, Observation]:
    """The supervisor's observation of every cycle, by cycle (a spy on its step)."""
    seen: dict[int, Observation] = {}
    step = s.bridge.sup.step

    def spy(o: Observation) -> Any:
        seen[round(o.t / PERIOD)] = o
        return step(o)

    s.bridge.sup.step = spy  # type: ignore[method-assign]
    return seen


def tripped(s: app.Session, rec: Recorder, trip: Trip) -> int:
    """The cycle that tripped ``trip``, which acted safely with the reaction of the
    reactions table, and said so in the log."""
    k = assert_tripped_safely(s, rec, trip)
    reaction = default_reaction(trip)
    assert s.bridge.sup.reactions[trip] is reaction
    line = next(r[1] for t, r in rec.by_topic["/supervisor/log"]
                if rec.cycle_of(t) == k and f"trip {trip.name}" in r[1])
    assert line.endswith(reaction.name) or f"; {reaction.name}:" in line, line
    return k


def faults(*entries: str) -> list[str]:
    """Fault-schedule TOML lines: one ``[[fault]]`` per entry of ``key = value; ...``."""
    out = []
    for e in entries:
        out.append("[[fault]]")
        out += [kv.strip() for kv in e.split(";")]
    return out


def report(what: str, cycles: int) -> None:
    print(f"DETECTION {what}: {cycles} cycles ({cycles * PERIOD * 1e3:.0f} ms)")


# -- STALE_ENCODER -------------------------------------------------------------------------


@pytest.mark.parametrize("fault", [
    'fault = "corrupt_crc"; message = "ENCODER"',
    'fault = "wrong_dlc"; message = "ENCODER"',
    'fault = "delay"; message = "ENCODER"; periods = 1',
], ids=["corrupt_crc", "wrong_dlc", "delay"])
def test_stale_encoder_trips_stale_periods_after_the_first_sample_lost(
        tmp_path: Path, fault: str) -> None:
    """rig-sim: from 1.5 s every ENCODER is refused (a bad CRC, a short frame) or comes a
    period late (it answers the SYNC before: no sample for this one). No valid sample for
    more than ``stale_periods`` cycles trips: in cycle onset + ``stale_periods`` (the
    ``stale_periods + 1``-th cycle without one), at the latest onset + stale_periods + 1."""
    s = session("rig-sim", tmp_path, faults=faults(f"{fault}; start_s = {ONSET}"))
    seen = observed(s)
    rec = run(s, ONSET + 0.5)
    s.close()
    k = tripped(s, rec, Trip.STALE_ENCODER)
    onset = min(c for c, o in seen.items() if c >= K_ONSET - 1 and not o.encoder_ok)
    n = s.cfg.supervisor.stale_periods
    report(f"STALE_ENCODER {fault}", k - onset)
    assert onset <= K_ONSET + 1
    assert k - onset <= n + 1
    assert k - onset == n


# -- E2E_ERRORS ----------------------------------------------------------------------------


def _refusals(seen: dict[int, Observation]) -> list[int]:
    """The cycle of every refused frame the supervisor counted (one entry per frame)."""
    out: list[int] = []
    prev = 0
    for c in sorted(seen):
        n = seen[c].link_errors
        out += [c] * (n - prev)
        prev = n
    return out


@pytest.mark.parametrize(("profile", "fault"), [
    ("rig-sim", 'fault = "duplicate"; message = "ENCODER"'),
    ("rig-sim", 'fault = "babble"; id = 0x7F0; burst = 1; interval_s = 0.005'),
], ids=["duplicate ENCODER", "babble 200 Hz"])
def test_link_errors_trip_at_the_refusal_past_e2e_max_errors(
        tmp_path: Path, profile: str, fault: str) -> None:
    """From 1.5 s frames are refused: a repeated counter on every ENCODER (the sample
    itself stays good), or an unknown identifier every 5 ms. More than
    ``e2e_max_errors`` refusals in the last ``e2e_window`` cycles trip: in the cycle that
    counts the ``e2e_max_errors + 1``-th refusal, never later."""
    s = session(profile, tmp_path, faults=faults(f"{fault}; start_s = {ONSET}"))
    seen = observed(s)
    rec = run(s, ONSET + 0.5)
    s.close()
    cfg = s.cfg.supervisor
    refused = [c for c in _refusals(seen) if c >= K_ONSET - 1]
    k = tripped(s, rec, Trip.E2E_ERRORS)
    onset = refused[0]
    report(f"E2E_ERRORS {profile} {fault}", k - onset)
    assert k == refused[cfg.e2e_max_errors]  # the (max + 1)-th refusal's cycle
    assert k - onset < cfg.e2e_window


# -- DRIVE_FAULT ---------------------------------------------------------------------------


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_a_drive_fault_bit_trips_in_the_cycle_of_its_report(tmp_path: Path,
                                                           profile: str) -> None:
    """The drive faults (INTERNAL) at 1.5 s; its ESTOP_DRIVE is dropped, so DRIVE_STATUS
    is what tells: the drive reports a state change at once (at most one report a
    period), and the cycle that reads it trips. Worst case without the event report:
    the status period (10 ms)."""
    s = session(profile, tmp_path, faults=faults(
        f'fault = "drive_fault"; cause = "INTERNAL"; start_s = {ONSET}',
        'fault = "drop"; message = "ESTOP_DRIVE"'))
    seen = observed(s)
    rec = run(s, ONSET + 0.5)
    s.close()
    k = tripped(s, rec, Trip.DRIVE_FAULT)
    assert s.bridge.sup.trip_detail == "drive reports a fault"
    first = min(c for c, o in seen.items() if o.drive_fault)
    report(f"DRIVE_FAULT bit {profile}: from report", k - first)
    report(f"DRIVE_FAULT bit {profile}: from onset", k - K_ONSET)
    assert k == first
    assert k - K_ONSET <= round(0.01 / PERIOD)


def test_a_stale_drive_status_trips_past_the_adapters_stale_limit(tmp_path: Path) -> None:
    """rig-sim: from 1.5 s DRIVE_STATUS is lost (it comes every 10 ms). The adapter calls
    a report older than ``stale_after_s`` (3.5 status periods, 35 ms) stale: the trip
    comes 35-36 cycles after the last report received, 25-26 after the first lost one."""
    s = session("rig-sim", tmp_path, faults=faults(
        f'fault = "drop"; message = "DRIVE_STATUS"; start_s = {ONSET}; duration = 0.1'))
    rec = run(s, ONSET + 0.5)
    s.close()
    k = tripped(s, rec, Trip.DRIVE_FAULT)
    assert "drive status is stale" in s.bridge.sup.trip_detail
    last = max(c for c, _ in rec.drive_reports() if c < k)
    limit = round(s.bridge.drive.stale_after_s / PERIOD)
    report("DRIVE_FAULT stale rig-sim: from last report", k - last)
    report("DRIVE_FAULT stale rig-sim: from the first lost", k - (last + 10))
    assert K_ONSET - 10 <= last <= K_ONSET
    assert limit <= k - last <= limit + 1


@pytest.mark.parametrize("profile", ["sim", "rig-sim"])
def test_a_drive_that_leaves_operation_enabled_trips_in_the_cycle_of_its_report(
        profile: str) -> None:
    """At 1.5 s the drive drops to SWITCH_ON_DISABLED by itself, without a fault (its
    enable input lost, say): zero current, one state-change report. The cycle that
    reads it trips DRIVE_FAULT ("left operation enabled")."""
    s = session(profile)
    rig = s.rig
    assert rig is not None
    seen = observed(s)

    def disable() -> None:
        drive = rig.drive
        drive._set_demand(0.0, from_frame=False)
        drive.state = DriveState.SWITCH_ON_DISABLED
        drive._changed(rig.time)

    rec = run(s, ONSET + 0.5, {ONSET: disable})
    s.close()
    k = tripped(s, rec, Trip.DRIVE_FAULT)
    assert s.bridge.sup.trip_detail == "drive left operation enabled"
    first = min(c for c, o in seen.items() if c >= K_ONSET and not o.drive_enabled)
    report(f"DRIVE_FAULT left enabled {profile}: from report", k - first)
    report(f"DRIVE_FAULT left enabled {profile}: from onset", k - K_ONSET)
    assert k == first
    assert k - K_ONSET <= round(0.01 / PERIOD)


# -- ESTOP_FRAME ---------------------------------------------------------------------------


@pytest.mark.parametrize("lost", [0, 1], ids=["first frame", "first frame lost"])
def test_the_estop_button_trips_in_the_cycle_that_reads_its_frame(tmp_path: Path,
                                                                 lost: int) -> None:
    """rig-sim: the button is pressed at 1.5 s; it sends ESTOP_BUTTON at once and every
    ``button_repeat`` (10 ms) while held. The cycle that reads a frame trips ESTOP_FRAME
    (STO, always); with the first frame lost, the repeat's: worst case one repeat."""
    s = session("rig-sim", tmp_path, faults=faults(
        f'fault = "drop"; message = "ESTOP_BUTTON"; start_s = {ONSET}; duration = 0.005')
        if lost else None)
    rig = s.rig
    assert rig is not None
    seen = observed(s)
    rec = run(s, ONSET + 0.5, {ONSET: rig.button.press})
    s.close()
    k = tripped(s, rec, Trip.ESTOP_FRAME)
    assert rig.stage is None or list(rig.stage.affected.values()) == [1]  # one frame lost
    first = min(c for c, o in seen.items() if o.estop_frame is not None)
    repeat = round(rig.button.repeat / PERIOD)
    report(f"ESTOP_FRAME button lost={lost}: from press", k - K_ONSET)
    assert k == first
    assert s.bridge.sup.trip_detail.startswith("ESTOP frame from another node")
    # pressed after cycle 1500: the frame goes out in the rig's next service, the repeat
    # button_repeat after the press
    assert k - K_ONSET == (repeat if lost else 1)


def test_the_drives_watchdog_stops_a_silent_host_and_its_estop_drive_trips_the_host(
        tmp_path: Path) -> None:
    """rig-sim: from 1.5 s no CURRENT_CMD reaches the drive (the host goes on, and does
    not know). The drive latches WATCHDOG with zero current ``watchdog_periods`` (10)
    periods after the last valid command, and its ESTOP_DRIVE (REASON WATCHDOG) trips the
    host's ESTOP_FRAME in the cycle that reads it."""
    s = session("rig-sim", tmp_path, faults=faults(
        f'fault = "drop"; message = "CURRENT_CMD"; start_s = {ONSET}'))
    rig = s.rig
    assert rig is not None
    faulted: list[int] = []  # the rig's cycle of the drive's WATCHDOG trip
    trip = rig.drive._trip

    def spy(fault: int, t: float, *args: Any, **kw: Any) -> None:
        if fault & DriveFault.WATCHDOG and not faulted:
            faulted.append(round(t / PERIOD))
        trip(fault, t, *args, **kw)

    rig.drive._trip = spy  # type: ignore[method-assign]
    seen = observed(s)
    rec = run(s, ONSET + 0.5)
    s.close()
    k = tripped(s, rec, Trip.ESTOP_FRAME)
    assert s.bridge.sup.trip_detail.endswith("reason WATCHDOG"), s.bridge.sup.trip_detail
    last_valid = round(rig.drive._last_valid / PERIOD)  # the rig's cycle of the last command
    watchdog = rig.drive.params.watchdog_periods
    first = min(c for c, o in seen.items() if o.estop_frame is not None)
    report("WATCHDOG: drive fault from the first lost command", faulted[0] - K_ONSET)
    report("WATCHDOG: drive fault from the last valid command", faulted[0] - last_valid)
    report("WATCHDOG: host trip from the first lost command", k - K_ONSET)
    assert last_valid == K_ONSET - 1  # the first lost command was the rig's cycle 1500's
    assert faulted == [last_valid + watchdog]  # zero current from then on
    assert k == first == faulted[0]  # ESTOP_DRIVE read in the cycle the drive sent it


# -- MODEL_MISMATCH: one frozen channel, bounded by its own stillness timeout ---------------


def test_a_frozen_cart_count_alone_is_caught_within_the_stillness_timeout(
        tmp_path: Path) -> None:
    # the cart's count frozen at 3.0 s on rig-sim (the pendulum nearly at rest, the force
    # within the model's tolerance): before model_still_timeout_x, the live pole restarted
    # the both-still count and the trip came 936 ms later, once the pole too read still
    onset = 3.0
    s = session("rig-sim", tmp_path, faults=faults(
        f'fault = "frozen_encoder"; freeze = "cart"; start_s = {onset}'))
    rec = run(s, onset + 1.5)
    s.close()
    k = tripped(s, rec, Trip.MODEL_MISMATCH)
    report("MODEL_MISMATCH frozen cart at 3.0 s", k - round(onset / PERIOD))
    assert k - round(onset / PERIOD) <= round(s.cfg.supervisor.model_still_timeout_x / PERIOD)

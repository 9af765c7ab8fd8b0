"""Bus load: the formula, a bit-level check of it, and the figure written in the docs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import busload
from drivers.busload import BUS_LOAD_BUDGET, DEFAULT_SCHEDULE, bus_load, frame_bits
from drivers.protocol import BITRATE, CONTROL_PERIOD_S, load_dbc

DB = load_dbc()
RATE_HZ = 1.0 / CONTROL_PERIOD_S


def crc15(bits: list[int]) -> int:
    """CAN's CRC-15 (polynomial 0x4599) over a bit sequence."""
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return crc


def wire_bits(frame_id: int, data: bytes) -> tuple[int, int]:
    """``(unstuffed bits, stuff bits)`` of a classic base data frame, built bit by bit."""

    def field(value: int, width: int) -> list[int]:
        return [(value >> i) & 1 for i in range(width - 1, -1, -1)]

    # SOF, identifier, RTR, IDE, r0, DLC, data: the part the CRC covers.
    bits = [0, *field(frame_id, 11), 0, 0, 0, *field(len(data), 4)]
    for byte in data:
        bits += field(byte, 8)
    bits += field(crc15(bits), 15)
    stuff = 0
    previous, run = -1, 0
    for bit in bits:
        run = run + 1 if bit == previous else 1
        previous = bit
        if run == 5:
            # The stuff bit has the opposite level and starts the next run.
            stuff += 1
            previous, run = 1 - bit, 1
    # CRC delimiter, ACK slot and delimiter, 7 EOF bits, 3 interframe bits: never stuffed.
    return len(bits) + 1 + 2 + 7 + 3, stuff


def test_frame_bits_values() -> None:
    assert [frame_bits(n) for n in range(9)] == [55, 65, 75, 85, 95, 105, 115, 125, 135]


@given(frame_id=st.integers(0, 0x7FF), data=st.binary(max_size=8))
def test_frame_bits_bounds_every_real_frame(frame_id: int, data: bytes) -> None:
    unstuffed, stuff = wire_bits(frame_id, data)
    assert unstuffed + stuff <= frame_bits(len(data))


@pytest.mark.parametrize("dlc", range(9))
def test_formula_splits_into_fixed_bits_and_worst_stuffing(dlc: int) -> None:
    unstuffed, stuff = wire_bits(0x000, bytes(dlc))
    # The fixed part, from the frame's field list, interframe space included.
    assert unstuffed == 47 + 8 * dlc
    # Long runs of one level do get stuffed, never beyond the worst case.
    assert 0 < stuff <= frame_bits(dlc) - unstuffed


@pytest.mark.parametrize("dlc", [-1, 9])
def test_frame_bits_refuses_non_classic_dlc(dlc: int) -> None:
    with pytest.raises(ValueError, match=r"0\.\.8"):
        frame_bits(dlc)


def test_bus_load_arguments() -> None:
    assert bus_load(1000, 1e6, []) == 0.0
    assert bus_load(1000, 1e6, [(8, 1.0)]) == pytest.approx(0.135)
    assert bus_load(500, 500_000, [(8, 1.0)]) == pytest.approx(0.135)
    with pytest.raises(ValueError, match="positive"):
        bus_load(0, 1e6, [])
    with pytest.raises(ValueError, match="frames_per_period"):
        bus_load(1000, 1e6, [(8, -1.0)])


def schedule_from_dbc() -> list[tuple[int, float]]:
    period_ms = CONTROL_PERIOD_S * 1000
    return [(m.length, period_ms / m.cycle_time) for m in DB.messages if m.cycle_time]


def test_schedule_comes_from_the_dbc_cycle_times() -> None:
    assert sorted(DEFAULT_SCHEDULE) == sorted(schedule_from_dbc())
    status = DB.get_message_by_name("DRIVE_STATUS")
    assert status.cycle_time == 10  # 100 Hz, chosen for the budget
    for name in ("SYNC", "ENCODER", "CURRENT_CMD"):
        assert DB.get_message_by_name(name).cycle_time == 1


def test_rig_schedule_is_within_budget() -> None:
    load = bus_load(RATE_HZ, BITRATE, schedule_from_dbc())
    assert load <= BUS_LOAD_BUDGET
    # DRIVE_STATUS at the full loop rate leaves no margin for event frames.
    every_period = [(dlc, 1.0) for dlc, _ in schedule_from_dbc()]
    assert bus_load(RATE_HZ, BITRATE, every_period) >= BUS_LOAD_BUDGET


def percent(load: float) -> str:
    return f"{100 * load:.2f}"


def documented_texts() -> list[str]:
    bus_comment = DB.buses[0].comment
    assert bus_comment is not None and busload.__doc__ is not None
    return [" ".join(bus_comment.split()), " ".join(busload.__doc__.split())]


@pytest.mark.parametrize("where", ["dbc", "docstring"])
def test_documented_figures_match_bus_load(where: str) -> None:
    text = documented_texts()[0 if where == "dbc" else 1]
    schedule = schedule_from_dbc()
    load = bus_load(RATE_HZ, BITRATE, schedule)
    match = re.search(r"bus load (?:of )?\**(\d+\.\d+) %", text)
    assert match is not None, text
    assert match.group(1) == percent(load)
    bits = re.search(r"(\d+\.\d+) bits per (?:ms|period)", text)
    assert bits is not None and float(bits.group(1)) == pytest.approx(load * BITRATE / RATE_HZ)
    for name in ("SYNC", "ENCODER", "CURRENT_CMD", "DRIVE_STATUS"):
        dlc = DB.get_message_by_name(name).length
        assert f"{name} (DLC {dlc}) {frame_bits(dlc)} bits" in text
    # The stricter reading (3 interframe bits once more per frame).
    frames_per_period = sum(n for _, n in schedule)
    stricter = load + 3 * frames_per_period * RATE_HZ / BITRATE
    assert f"{percent(stricter)} %" in text
    every_period = bus_load(RATE_HZ, BITRATE, [(dlc, 1.0) for dlc, _ in schedule])
    assert f"{100 * every_period:.1f} %" in text
    assert "100 Hz" in text


def test_readme_states_the_same_figure() -> None:
    readme = (Path(__file__).parents[2] / "drivers" / "README.md").read_text()
    load = bus_load(RATE_HZ, BITRATE, schedule_from_dbc())
    assert f"**{percent(load)} %**" in readme

"""drivers/cia402_map.py: the CiA 402 state machine's pure functions, against the CiA 402
tables (the statusword's as canopen's ``BaseNode402`` has it, an independent copy)."""

from __future__ import annotations

import pytest
from canopen.profiles.p402 import State402
from hypothesis import given
from hypothesis import strategies as st

from drivers.cia402_map import (
    STATUSWORD_PATTERNS,
    Cia402State,
    Command,
    command_of,
    consumer_heartbeat_value,
    decode_statusword,
    drive_pdos,
    encoder_pdos,
    force_to_permille,
    next_controlword,
    next_state,
    permille_to_force,
    rpdo_cob_id,
    statusword_for,
    tpdo_cob_id,
)

S = Cia402State
#: canopen's names for our states
CANOPEN_NAME = {
    S.NOT_READY: "NOT READY TO SWITCH ON", S.SWITCH_ON_DISABLED: "SWITCH ON DISABLED",
    S.READY_TO_SWITCH_ON: "READY TO SWITCH ON", S.SWITCHED_ON: "SWITCHED ON",
    S.OPERATION_ENABLED: "OPERATION ENABLED", S.QUICK_STOP_ACTIVE: "QUICK STOP ACTIVE",
    S.FAULT_REACTION_ACTIVE: "FAULT REACTION ACTIVE", S.FAULT: "FAULT",
}


@given(st.integers(min_value=0, max_value=0xFFFF))
def test_decode_agrees_with_the_cia402_table_for_every_statusword(word: int) -> None:
    theirs = [name for name, (mask, value) in State402.SW_MASK.items()
              if word & mask == value]
    ours = decode_statusword(word)
    assert (CANOPEN_NAME[ours] if ours is not None else None) == (theirs[0] if theirs else None)


def test_the_table_is_canopens_table() -> None:
    assert {CANOPEN_NAME[s]: p for s, p in STATUSWORD_PATTERNS.items()} == State402.SW_MASK


@given(st.sampled_from(list(S)), st.integers(min_value=0, max_value=0xFFFF))
def test_a_statusword_built_for_a_state_decodes_to_it(state: Cia402State, extra: int) -> None:
    word = statusword_for(state, extra=extra)
    assert decode_statusword(word) is state
    assert bool(word & 0x20) == (state is not S.QUICK_STOP_ACTIVE)  # bit 5: no quick stop


def test_decode_refuses_what_is_no_16_bit_word() -> None:
    with pytest.raises(ValueError, match="16-bit"):
        decode_statusword(0x10000)


@given(st.integers(min_value=0, max_value=0xFFFF))
def test_command_of_follows_the_controlword_table(cw: int) -> None:
    command = command_of(cw)
    ev, qs, so, eo = bool(cw & 2), bool(cw & 4), bool(cw & 1), bool(cw & 8)
    expected = (Command.DISABLE_VOLTAGE if not ev else Command.QUICK_STOP if not qs
                else Command.SHUTDOWN if not so else Command.SWITCH_ON if not eo
                else Command.ENABLE_OPERATION)
    assert command is expected
    assert command_of(int(command)) is command  # each command's own word means it


def test_the_transitions_canopen_lists_are_ours() -> None:
    """canopen's TRANSITIONTABLE: (from, to) → the controlword that takes it."""
    by_name = {v: k for k, v in CANOPEN_NAME.items()}
    for (src, dst), cw in State402.TRANSITIONTABLE.items():
        if src == "START" or cw == 0x80 or (src, dst) == ("FAULT REACTION ACTIVE", "FAULT"):
            continue  # power-on, the reset edge, the drive's own transition
        if (src, dst) == ("QUICK STOP ACTIVE", "OPERATION ENABLED"):
            continue  # options 5-8 only; the rig implements 0 and 2
        if (src, dst) == ("NOT READY TO SWITCH ON", "SWITCH ON DISABLED"):
            continue  # the drive's own transition 1
        assert next_state(by_name[src], command_of(cw)) is by_name[dst], (src, dst, cw)


@pytest.mark.parametrize("start", [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON,
                                   S.SWITCHED_ON, S.OPERATION_ENABLED])
def test_next_controlword_walks_to_operation_enabled(start: Cia402State) -> None:
    state, steps = start, 0
    while state is not S.OPERATION_ENABLED or steps == 0:
        state = next_state(state, command_of(next_controlword(state)))
        steps += 1
        assert steps <= 3
    assert state is S.OPERATION_ENABLED


def test_next_controlword_resets_a_fault_and_keeps_a_quick_stop_braking() -> None:
    assert next_controlword(S.FAULT) == 0x80
    assert command_of(next_controlword(S.QUICK_STOP_ACTIVE)) is Command.QUICK_STOP
    assert next_state(S.QUICK_STOP_ACTIVE, command_of(next_controlword(S.QUICK_STOP_ACTIVE))) \
        is S.QUICK_STOP_ACTIVE
    assert next_controlword(None) == Command.DISABLE_VOLTAGE


def test_cob_ids_follow_the_predefined_connection_set() -> None:
    assert [p.cob_id for p in drive_pdos(1)] == [0x201, 0x181, 0x281]
    assert [p.cob_id for p in encoder_pdos(2)] == [0x182]
    assert tpdo_cob_id(4, 127) == 0x4FF and rpdo_cob_id(4, 127) == 0x57F
    with pytest.raises(ValueError, match=r"1\.\.127"):
        tpdo_cob_id(1, 0)
    with pytest.raises(ValueError, match=r"1\.\.4"):
        rpdo_cob_id(5, 1)
    assert consumer_heartbeat_value(0x7F, 50) == 0x007F0032
    assert [p.dlc for p in drive_pdos()] == [4, 4, 4]


@given(st.integers(min_value=-32768, max_value=32767), st.integers(1, 10**6))
def test_per_mille_and_force_invert(permille: int, rated: int) -> None:
    assert force_to_permille(permille_to_force(permille, rated), rated) == permille


def test_force_to_permille_saturates_and_refuses_nonsense() -> None:
    assert force_to_permille(1e9, 1000) == 32767 and force_to_permille(-1e9, 1000) == -32768
    with pytest.raises(ValueError, match="finite"):
        force_to_permille(float("nan"), 1000)
    with pytest.raises(ValueError, match="rated torque"):
        force_to_permille(1.0, 0)

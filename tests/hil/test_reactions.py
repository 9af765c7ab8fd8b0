"""The reaction table: every trip is STO or SS1, by default and by configuration."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from drivers.protocol import EstopReason
from hil.config import ConfigError, from_mapping, load_config
from hil.reactions import DEFAULTS, FALLBACK, STO_ONLY, Reaction, default_reaction, reaction_table
from hil.supervisor import Supervisor, SupervisorConfig, Trip


def test_every_trip_has_a_reaction() -> None:
    table = Supervisor(SupervisorConfig()).reactions
    assert set(table) == set(Trip)
    assert all(isinstance(r, Reaction) for r in table.values())
    # every ESTOP reason has a documented row, so a trip added later for one of them
    # gets its reaction without a new row; one without a row gets the fallback
    assert set(DEFAULTS) == set(EstopReason)
    assert default_reaction(SimpleNamespace(value=250)) is FALLBACK is Reaction.STO  # type: ignore[arg-type]


def test_the_defaults_brake_for_motion_and_cut_for_a_suspect_actuator() -> None:
    table = reaction_table({})
    ss1 = {Trip.THETA_LIMIT, Trip.CART_LIMIT, Trip.CART_SPEED, Trip.STALE_ENCODER,
           Trip.E2E_ERRORS, Trip.OVERRUN, Trip.NON_FINITE_OUTPUT, Trip.OPERATOR}
    sto = {Trip.DRIVE_FAULT, Trip.ESTOP_FRAME}
    assert {t for t, r in table.items() if r is Reaction.SS1} >= ss1
    assert {t for t, r in table.items() if r is Reaction.STO} >= sto
    assert sto == STO_ONLY
    for reason in (EstopReason.ACTUATOR_TRACKING, EstopReason.SECOND_SENDER,
                   EstopReason.AUTHENTICATION, EstopReason.WATCHDOG):
        assert DEFAULTS[reason] is Reaction.STO
    for reason in (EstopReason.STOPPING_DISTANCE, EstopReason.IMPLAUSIBLE_SENSOR,
                   EstopReason.MODEL_MISMATCH):
        assert DEFAULTS[reason] is Reaction.SS1


def _load(reactions: object) -> object:
    return load_config("rig-sim", {"supervisor": {"reactions": reactions}})


def test_a_profile_sets_rows_over_the_defaults(tmp_path: Path) -> None:
    profile = tmp_path / "p.toml"
    profile.write_text(Path(str(load_config("rig-sim").source)).read_text()
                       + '\n[supervisor.reactions]\nCART_LIMIT = "STO"\nOVERRUN = "STO"\n')
    cfg = load_config(str(profile))
    table = Supervisor(cfg.supervisor).reactions
    assert table[Trip.CART_LIMIT] is table[Trip.OVERRUN] is Reaction.STO
    assert table[Trip.THETA_LIMIT] is Reaction.SS1
    # the effective configuration (the run log's, which replay rebuilds from) keeps it
    again = from_mapping(cfg.to_mapping())
    assert again.supervisor == cfg.supervisor


@pytest.mark.parametrize(("reactions", "match"), [
    ({"CART_LIMTI": "STO"}, r"\[supervisor\] reactions.CART_LIMTI = 'STO': unknown trip"
                            r" 'CART_LIMTI'; the trips are THETA_LIMIT, CART_LIMIT, "),
    ({"CART_LIMIT": "BRAKE"}, r"reactions.CART_LIMIT = 'BRAKE': choose one of STO, SS1"),
    ({"DRIVE_FAULT": "SS1"}, r"reactions.DRIVE_FAULT = 'SS1': DRIVE_FAULT is always STO"),
    ({"ESTOP_FRAME": "SS1"}, r"ESTOP_FRAME is always STO"),
    ({"CART_LIMIT": 1}, r"reactions.CART_LIMIT = 1: must be str"),
    ("SS1", r"\[supervisor\] reactions = 'SS1': must be a table \(\[supervisor.reactions\]\)"),
])
def test_a_bad_reaction_table_is_a_clear_error(reactions: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        _load(reactions)


def test_bad_rows_are_refused_in_code_too() -> None:
    with pytest.raises(ValueError, match="unknown trip 'NOPE'"):
        SupervisorConfig(reactions={"NOPE": "STO"})
    with pytest.raises(ValueError, match="ss1_timeout"):
        SupervisorConfig(ss1_timeout=0.0)

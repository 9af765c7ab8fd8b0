"""Rig profiles: the bundled files load with the documented values; bad files are
rejected with a message that names the file, the key, the value and the rule."""

from __future__ import annotations

import math
from dataclasses import replace
from importlib import resources
from pathlib import Path

import pytest

from virtual_rig.profiles import ProfileError, bundled_profiles, load_profile

RIG_TEXT = (resources.files("virtual_rig.profiles") / "rig.toml").read_text(encoding="utf-8")


def test_bundled_profiles_are_listed() -> None:
    assert {"paper", "rig"} <= set(bundled_profiles())


def test_paper_profile_is_the_papers_ideal_plant() -> None:
    p = load_profile("paper")
    m = p.mechanics
    assert (m.m_c, m.m_p, m.L, m.g) == (1.0, 0.05, 0.5, 9.8)
    assert p.actuator.model == "ideal" and p.actuator.K_f == 10.0
    assert math.isinf(p.actuator.i_peak) and p.actuator.tau == 0.0
    f = p.friction
    assert f.cart_viscous == f.cart_coulomb == f.pivot_viscous == 0.0
    assert not p.track.end_stops and math.isinf(p.track.x_max)
    s = p.sensors
    assert not s.quantise and s.angle_noise_std_counts == s.position_noise_std_counts == 0.0
    assert s.reply_latency == 0.0


def test_rig_profile_has_the_representative_values() -> None:
    p = load_profile("rig")
    m, a, f, t, s = p.mechanics, p.actuator, p.friction, p.track, p.sensors
    assert (m.m_c, m.m_p, m.L) == (1.0, 0.05, 0.5)
    assert (a.model, a.K_f, a.i_cont, a.i_peak, a.tau) == ("current_loop", 47.0, 0.6, 2.4, 0.16e-3)
    assert (f.cart_viscous, f.cart_coulomb, f.pivot_viscous) == (0.1, 0.2, 0.0024)
    assert t.end_stops and t.x_max == 0.4
    assert (s.counts_per_rev, s.counts_per_m) == (10000, 1e6)
    assert s.quantise


def test_load_by_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(RIG_TEXT.replace('name = "rig"', 'name = "mine"'), encoding="utf-8")
    p = load_profile(path)
    assert p.name == "mine" and p.source == str(path)
    assert load_profile(str(path)) == p


def _bad(tmp_path: Path, old: str, new: str) -> Path:
    assert old in RIG_TEXT, old
    path = tmp_path / "bad_rig.toml"
    path.write_text(RIG_TEXT.replace(old, new, 1), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("old", "new", "fragments"),
    [
        ("m_c = 1.0", "m_c = -1.0", ["[mechanics] m_c = -1.0", "> 0", "kg"]),
        ("m_p = 0.05", "m_p = 0", ["[mechanics] m_p = 0", "> 0"]),
        ("i_cont = 0.6 ", "i_cont = 3.0 ", ["[actuator] i_cont = 3.0", "<= i_peak = 2.4"]),
        ("K_f = 47.0", 'K_f = "47"', ["[actuator] K_f = '47'", "must be a number"]),
        ("end_stops = true", "end_stops = 1", ["[track] end_stops = 1", "true or false"]),
        ("x_max = 0.4 ", "x_max = true ", ["[track] x_max = True", "must be a number"]),
        ("x_max = 0.4 ", "x_max = nan ", ["[track] x_max = nan", "> 0"]),
        ("x_max = 0.4 ", "x_max = inf ", ["[track] x_max = inf", "finite"]),
        ('model = "current_loop"', 'model = "servo"', ["[actuator] model = 'servo'", '"ideal"']),
        ("angle_sign = -1", "angle_sign = 2", ["[sensors] angle_sign = 2", "1 or -1"]),
        ("counts_per_rev = 10000", "counts_per_rev = 1e4", ["counts_per_rev = 10000.0", "integer"]),
        ("tau = 0.16e-3", "tau = 0.5", ["[actuator] tau = 0.5", "between 0 and 0.1"]),
        ("max_substep = 5e-4", "max_substep = 0.1", ["[integrator] max_substep = 0.1"]),
        ("coulomb_v_eps = 5e-4", "coulomb_v_eps = 0.0", ["coulomb_v_eps = 0.0", "1e-6"]),
        ("cart_viscous = 0.1", "cart_visc = 0.1", ["[friction] cart_visc = 0.1", "unknown key"]),
        ("pivot_viscous = 0.0024", "", ["[friction] pivot_viscous is missing"]),
        ("[integrator]", "[integrater]", ["unknown section [integrater]"]),
        ("reply_latency = 2e-4", "reply_latency = -1e-3", ["reply_latency = -0.001"]),
        ("stop_damping = 0.6", "stop_damping = -0.6", ["[track] stop_damping = -0.6"]),
        ("i2t_release_fraction = 0.5", "i2t_release_fraction = 1.0", ["< 1"]),
    ],
)
def test_bad_values_are_named_in_the_error(
    tmp_path: Path, old: str, new: str, fragments: list[str]
) -> None:
    path = _bad(tmp_path, old, new)
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    message = str(info.value)
    assert message.startswith(str(path))
    for fragment in fragments:
        assert fragment in message, message


def test_ideal_actuator_rejects_drive_keys(tmp_path: Path) -> None:
    text = (resources.files("virtual_rig.profiles") / "paper.toml").read_text(encoding="utf-8")
    path = tmp_path / "p.toml"
    path.write_text(text.replace("K_f = 10.0", "K_f = 10.0\ni_peak = 3.0"), encoding="utf-8")
    with pytest.raises(ProfileError, match=r"\[actuator\] i_peak = 3.0: unknown key"):
        load_profile(path)


def test_syntax_errors_and_missing_files_name_the_file(tmp_path: Path) -> None:
    path = _bad(tmp_path, "m_c = 1.0", "m_c = = 1.0")
    with pytest.raises(ProfileError, match="not a valid TOML file") as info:
        load_profile(path)
    assert str(path) in str(info.value)
    missing = tmp_path / "nope.toml"
    with pytest.raises(ProfileError, match="cannot read") as info:
        load_profile(missing)
    assert str(missing) in str(info.value)


def test_unknown_profile_name_lists_the_bundled_ones() -> None:
    with pytest.raises(ProfileError, match="unknown rig profile 'rigg'") as info:
        load_profile("rigg")
    assert all(name in str(info.value) for name in bundled_profiles())


def test_inconsistent_profiles_built_in_code_are_rejected() -> None:
    rig = load_profile("rig")
    with pytest.raises(ValueError, match="i_cont <= i_peak"):
        replace(rig.actuator, i_cont=5.0)
    with pytest.raises(ValueError, match="x_max = inf"):
        replace(rig.track, end_stops=False)
    with pytest.raises(ValueError, match="m_p must be > 0"):
        replace(rig.mechanics, m_p=0.0)

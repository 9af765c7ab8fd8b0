"""The profiles' optional [nodes] section, and the plant's delayed-command step."""

from __future__ import annotations

from dataclasses import replace
from importlib import resources
from pathlib import Path

import pytest

from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import NodeParams, ProfileError, load_profile

RIG_TEXT = (resources.files("virtual_rig.profiles") / "rig.toml").read_text(encoding="utf-8")


def test_bundled_profiles_have_the_documented_node_parameters() -> None:
    rig, paper = load_profile("rig").nodes, load_profile("paper").nodes
    assert rig.command_delay == 5e-4 and paper.command_delay == 0.0
    for nodes in (rig, paper):
        assert (nodes.watchdog_periods, nodes.status_period) == (10, 0.01)  # the DBC's
    assert rig == replace(NodeParams(), command_delay=5e-4)


def test_the_section_is_optional(tmp_path: Path) -> None:
    path = tmp_path / "old.toml"
    path.write_text(RIG_TEXT[: RIG_TEXT.index("[nodes]")], encoding="utf-8")
    assert load_profile(path).nodes == NodeParams()


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ("command_delay = 5e-4", "command_delay = 0.01", "[nodes] command_delay = 0.01"),
        ("watchdog_periods = 10", "watchdog_periods = 0", "[nodes] watchdog_periods = 0"),
        ("watchdog_periods = 10", "watchdog_periods = 2.5", "must be an integer"),
        ("status_period = 0.01", "status_period = 0", "[nodes] status_period = 0"),
        ("overcurrent_margin = 0.5", "overcurrent_margin = -1", "overcurrent_margin = -1"),
        ("e2e_error_limit = 10", "e2e_error_limit = -1", "0 (check off)"),
        ("button_repeat = 0.01", "button_rate = 0.01", "unknown key"),
        ("estop_hold = 0.05", "estop_hold = 0.01", "must be longer than button_repeat"),
        ("quick_stop_current = 1.2", "quick_stop_current = 3.0",
         "[nodes] quick_stop_current = 3.0: must not exceed [actuator] i_peak = 2.4 (A)"),
        ("quick_stop_ramp = 500.0", "quick_stop_ramp = 0", "[nodes] quick_stop_ramp = 0"),
        ("quick_stop_gain = 5.0", "quick_stop_gain = -5.0", "must be between 0.001 and 10000"),
        ("quick_stop_rest_speed = 0.01", "quick_stop_rest_speed = 2.0", "(m/s)"),
        ("quick_stop_timeout = 0.5", "quick_stop_timeout = 0", "[nodes] quick_stop_timeout"),
        ("motor_counts_per_m = 1e6", "motor_counts_per_m = true", "must be a number"),
    ],
)
def test_bad_node_values_are_named(tmp_path: Path, old: str, new: str, fragment: str) -> None:
    assert old in RIG_TEXT
    path = tmp_path / "bad.toml"
    path.write_text(RIG_TEXT.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    assert str(info.value).startswith(str(path)) and fragment in str(info.value)


def test_node_params_built_in_code_are_checked() -> None:
    with pytest.raises(ValueError, match="command_delay"):
        NodeParams(command_delay=-1e-4)
    with pytest.raises(ValueError, match="watchdog_periods"):
        NodeParams(watchdog_periods=0)
    with pytest.raises(ValueError, match=r"estop_hold .* must be longer than button_repeat"):
        NodeParams(estop_hold=0.01, button_repeat=0.02)
    with pytest.raises(ValueError, match="quick_stop_ramp must be > 0"):
        NodeParams(quick_stop_ramp=0.0)
    rig = load_profile("rig")
    with pytest.raises(ValueError, match=r"quick_stop_current = 2.5 A must not exceed the"
                                         r" actuator's i_peak = 2.4 A"):
        replace(rig, nodes=replace(rig.nodes, quick_stop_current=2.5))


@pytest.mark.parametrize("delay", [5e-4, 3e-4])
def test_step_delayed_equals_two_pieces(delay: float) -> None:
    profile = load_profile("rig")
    a, b = CartPolePlant(profile), CartPolePlant(profile)
    for plant in (a, b):
        plant.reset(theta=0.2, v=0.1)
        plant.step(1e-3, 0.3)
    a.step_delayed(1e-3, delay, 1.7)
    b.step(delay, 0.3)
    b.step(1e-3 - delay, 1.7)
    for x, y in zip(a.q, b.q, strict=True):
        assert x == pytest.approx(y, rel=1e-12, abs=1e-15)
    assert a.actuator.current == pytest.approx(b.actuator.current, rel=1e-12)
    assert a.t == pytest.approx(b.t)


def test_step_delayed_rejects_a_delay_outside_the_period() -> None:
    plant = CartPolePlant(load_profile("rig"))
    with pytest.raises(ValueError, match=r"delay = 0\.001 s"):
        plant.step_delayed(1e-3, 1e-3, 0.0)

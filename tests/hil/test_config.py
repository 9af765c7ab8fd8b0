"""Run configuration: shipped profiles load; every error names file, key, value, rule."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.config import ConfigError, bundled_profiles, load_config
from virtual_rig.profiles import load_profile


def test_shipped_profiles_load() -> None:
    assert set(bundled_profiles()) >= {"sim", "rig-sim", "rig"}
    for name in bundled_profiles():
        cfg = load_config(name)
        assert cfg.run.profile == name
        assert cfg.calibration is not None
        assert cfg.supervisor.period == cfg.run.period
        assert name in cfg.source and cfg.text


def test_sim_profile_is_the_papers_scenario_1_and_says_it_is_simulation_only() -> None:
    cfg = load_config("sim")
    assert cfg.rig.profile == "paper" and cfg.rig.scenario == 1
    assert cfg.rig.theta0_deg == -30.0
    assert "SIMULATION ONLY" in cfg.text
    # the relaxed window really admits the paper's start
    assert cfg.supervisor.capture_window > abs(cfg.rig.theta0_deg) * 3.141592653589793 / 180


def test_rig_profile_is_conservative_and_interactive() -> None:
    rig, rig_sim = load_config("rig"), load_config("rig-sim")
    assert rig.run.target == "external" and not rig.supervisor.auto_arm
    assert rig.supervisor.current_limit < rig_sim.supervisor.current_limit
    assert rig.supervisor.capture_window <= rig_sim.supervisor.capture_window
    assert rig.supervisor.theta_balance <= rig_sim.supervisor.theta_balance


@pytest.mark.parametrize("name", ["sim", "rig-sim"])
def test_virtual_profiles_calibration_matches_the_virtual_rig_sensors(name: str) -> None:
    cfg = load_config(name)
    rig = load_profile(cfg.rig.profile)
    assert cfg.calibration is not None
    assert cfg.calibration.angle.counts_per_rev == rig.sensors.counts_per_rev
    assert cfg.calibration.angle.sign == rig.sensors.angle_sign
    assert cfg.calibration.cart.counts_per_metre == rig.sensors.counts_per_m
    assert cfg.calibration.cart.sign == rig.sensors.position_sign
    assert cfg.calibration.cart.zero_counts == rig.sensors.position_offset_counts
    assert cfg.calibration.drive.force_constant_N_per_A == rig.actuator.K_f


def test_overrides_win_over_the_file() -> None:
    cfg = load_config("sim", {"run": {"clock": "lockstep", "duration": 2.5},
                              "controller": {"name": "hsm"}, "bus": {"channel": None}})
    assert cfg.run.clock == "lockstep" and cfg.run.duration == 2.5
    assert cfg.controller.name == "hsm"
    assert cfg.bus.channel == "pendulum-hil-sim"  # None means "not given"


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[run]\nclock = 'wall'\n", ["bad.toml", "[run] clock", "'wall'", "lockstep, realtime"]),
        ("[run]\nperiod = -1\n", ["bad.toml", "[run] period", "-1", "> 0"]),
        ("[run]\nperiod = 'fast'\n", ["bad.toml", "[run] period", "'fast'", "must be float"]),
        ("[run]\nspeed = 1\n", ["bad.toml", "[run] unknown key", "speed", "allowed keys"]),
        ("[runn]\n", ["bad.toml", "unknown section", "runn"]),
        ("[supervisor]\ntheta_balance = -0.1\n", ["bad.toml", "[supervisor] theta_balance",
                                                  "-0.1", "> 0"]),
        ("[supervisor]\nauto_arm = 'yes'\n", ["bad.toml", "[supervisor] auto_arm", "'yes'"]),
        ("[supervisor]\ntracking_delay = 0.5\n", ["bad.toml", "[supervisor] tracking_delay",
                                                  "0.5", "[0, 0.01] s"]),
        ("[supervisor]\ntracking_tolerance = 5.0\n", ["bad.toml",
                                                      "[supervisor] tracking_tolerance",
                                                      "must not exceed current_limit"]),
        ("[supervisor]\nsensor_x_accel_max = -1\n", ["bad.toml",
                                                     "[supervisor] sensor_x_accel_max",
                                                     "-1", "> 0"]),
        ("[supervisor]\nsensor_reject_max = 1.5\n", ["bad.toml",
                                                     "[supervisor] sensor_reject_max", "1.5",
                                                     "must be int"]),
        ("[controller]\nname = 'pid'\n", ["bad.toml", "[controller] name", "'pid'", "doshftsm"]),
        ("[controller]\nvelocity = 'measured'\n", ["[controller] velocity", "'measured'", "td"]),
        ("[controller]\nobserver = 'dob'\n", ["[controller] observer", "'dob'", "tanh, off"]),
        ("[bus]\ninterface = 'udp_multicast'\n", ["[bus] interface", "refused"]),
        ("[run]\nclock = 'lockstep'\ntarget = 'external'\n", ["lockstep", "target"]),
        ("[rig]\nscenario = 3\n", ["[rig] scenario", "3", "0, 1, 2"]),
        ("[realtime]\ncpu_affinity = [0, -1]\n", ["[realtime] cpu_affinity", "-1"]),
        ("[calibration.angle]\ncounts_per_rev = 0\n[calibration.cart]\ncounts_per_metre = 1e6\n"
         "[calibration.drive]\nforce_constant_N_per_A = 1.0\n", ["bad.toml", "calibration.angle",
                                                                 "counts_per_rev"]),
        ("[run\n", ["bad.toml", "not valid TOML"]),
    ],
)
def test_bad_files_name_file_key_value_and_rule(tmp_path: Path, text: str,
                                                needles: list[str]) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, text))
    for n in needles:
        assert n in str(exc.value), (n, str(exc.value))


def test_unknown_profile_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError, match="rig-sim, sim"):
        load_config("bench")
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config("/nonexistent/x.toml")


@pytest.mark.parametrize("name", ["sim", "rig-sim", "rig"])
def test_the_effective_config_round_trips(name: str) -> None:
    from hil.config import from_mapping

    cfg = load_config(name, {"controller": {"name": "hsm"}, "run": {"duration": 1.5}})
    again = from_mapping(cfg.to_mapping())
    assert again.to_mapping() == cfg.to_mapping()
    assert again.controller.name == "hsm" and again.run.duration == 1.5
    assert again.supervisor == cfg.supervisor and again.calibration == cfg.calibration


def test_spin_is_bounded_by_the_period_and_by_sched_fifo() -> None:
    cfg = load_config("sim", {"realtime": {"spin": 0.001}})
    assert cfg.realtime.spin == 0.001  # a busy wait of the whole period is allowed
    with pytest.raises(ConfigError, match=r"spin = 0.002 s: at most \[run\] period = 0.001"):
        load_config("sim", {"realtime": {"spin": 0.002}})
    with pytest.raises(ConfigError, match="SCHED_FIFO thread that spins more than half"):
        load_config("sim", {"realtime": {"spin": 0.0009, "sched_fifo_priority": 10}})
    with pytest.raises(ConfigError, match=r"lower spin to at most 0\.0005"):
        load_config("rig", {"realtime": {"spin": 0.0009}})  # rig.toml runs SCHED_FIFO


def _float_fields() -> list[tuple[str, str]]:
    import typing
    from dataclasses import fields

    from hil.config import _SECTIONS

    return [(section, f.name) for section, cls in _SECTIONS.items()
            for f in fields(cls) if typing.get_type_hints(cls)[f.name] is float]


@pytest.mark.parametrize(("section", "key"), _float_fields())
@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_every_float_key_refuses_non_finite_values(tmp_path: Path, section: str, key: str,
                                                   value: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, f"[{section}]\n{key} = {value}\n"))
    for n in ("bad.toml", f"[{section}] {key} = {value}", "must be a finite number"):
        assert n in str(exc.value), (n, str(exc.value))


def test_the_float_keys_include_the_rigs_start() -> None:
    assert {("rig", "x0"), ("rig", "theta0_deg"), ("supervisor", "cart_soft_limit"),
            ("limits", "slew_rate")} <= set(_float_fields())


def test_a_rig_section_built_in_code_refuses_a_non_finite_start() -> None:
    from hil.config import RigSection

    with pytest.raises(ValueError, match=r"\[rig\] x0 = nan: must be a finite number"):
        RigSection(x0=math.nan)


@pytest.mark.parametrize(
    ("overrides", "flags", "needles"),
    [
        ({"run": {"duration": -1.0}}, {"run": {"duration": "--duration"}},
         ["command line --duration: [run] duration = -1.0", "must be a finite number >= 0"]),
        ({"run": {"duration": -1.0}}, None,
         ["command line: [run] duration = -1.0", "must be a finite number >= 0"]),
        ({"bus": {"bitrate": -5}}, {"bus": {"bitrate": "--bitrate"}},
         ["command line --bitrate: [bus] bitrate = -5", "positive integer"]),
        ({"rig": {"x0": math.inf}}, {"rig": {"x0": "--x0"}},
         ["command line --x0: [rig] x0 = inf", "finite number"]),
        ({"controller": {"name": "pid"}}, {"controller": {"name": "--controller"}},
         ["command line --controller: [controller] name = 'pid'", "doshftsm"]),
        ({"run": {"speed": 1}}, None, ["command line: [run] unknown key", "speed"]),
        ({"run": {"clock": "lockstep", "target": "external"}}, {"run": {"clock": "--lockstep"}},
         ["command line --lockstep: [run] clock = 'lockstep' needs target",
          "target from command line"]),
    ],
)
def test_a_bad_override_names_its_flag_not_the_file(
        overrides: dict[str, dict[str, object]], flags: dict[str, dict[str, str]] | None,
        needles: list[str]) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config("sim", overrides, flags)
    assert "sim.toml" not in str(exc.value)
    for n in needles:
        assert n in str(exc.value), (n, str(exc.value))


def test_a_bad_file_value_names_the_file_even_with_overrides(tmp_path: Path) -> None:
    p = write(tmp_path, "[run]\nperiod = -1\n[rig]\nx0 = 0.1\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p, {"run": {"duration": 2.0}, "rig": {"x0": None}},
                    {"run": {"duration": "--duration"}, "rig": {"x0": "--x0"}})
    assert str(exc.value).startswith(f"{p}: [run] period = -1.0: must be")
    assert "command line" not in str(exc.value)
    # a rule between a file value and a flag names both origins
    p = write(tmp_path, "[run]\nclock = 'lockstep'\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p, {"run": {"target": "external"}}, {"run": {"target": "--external"}})
    assert str(exc.value).startswith(f"{p}: [run] clock = 'lockstep' needs target")
    assert "target from command line --external" in str(exc.value)


def test_bitrate_is_unset_unless_a_profile_or_flag_sets_it(tmp_path: Path) -> None:
    assert load_config("sim").bus.bitrate == 0  # python-can's configuration decides
    assert load_config("rig").bus.bitrate == 1_000_000
    assert load_config("sim", {"bus": {"bitrate": 500_000}}).bus.bitrate == 500_000
    with pytest.raises(ConfigError, match=r"bad.toml: \[bus\] bitrate = -1: must be a positive"):
        load_config(write(tmp_path, "[bus]\nbitrate = -1\n"))


def test_the_controller_sections_defaults_are_the_papers() -> None:
    from controller.model import CartPoleParams
    from controller.observer import TanhGains
    from hil.config import ControllerSection

    c = ControllerSection()
    assert CartPoleParams(m_c=c.m_c, m_p=c.m_p, L=c.L, g=c.g) == CartPoleParams.paper()
    assert c.td_R == TanhGains.table1().R
    assert c.observer == "tanh"

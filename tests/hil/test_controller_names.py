"""controller.registry is the one list of controllers: the config, the command line, the
paper study and the benchmarks take their names from it, so adding a controller is one
registry entry (and its module)."""

from __future__ import annotations

import argparse

import pytest

from controller import registry
from controller.hierarchical import HSMParams
from controller.model import CartPoleParams
from hil.bench import bench_controllers
from hil.cli import build_parser
from hil.config import ConfigError, ControllerSection, load_config
from hil.paper import PAPER_TABLE2

P = CartPoleParams.paper()


def _controller_flag(command: str) -> argparse.Action:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return next(a for a in sub.choices[command]._actions if a.dest == "controller")


def test_names_are_the_registry_keys_in_table_2_order_then_lqr() -> None:
    assert registry.names() == registry.NAMES == tuple(registry.PARAMS)
    built = [registry.make_controller(n, P, 1e-3).name for n in registry.names()]
    assert built == [*PAPER_TABLE2, "LQR"]  # the paper study runs and prints this order


@pytest.mark.parametrize("name", registry.names())
def test_the_config_accepts_every_registry_name(name: str) -> None:
    assert ControllerSection(name=name).name == name
    assert load_config("sim", {"controller": {"name": name}}).controller.name == name


def test_the_config_refuses_another_name_and_lists_the_registry() -> None:
    with pytest.raises(ConfigError) as exc:
        load_config("sim", {"controller": {"name": "pid"}})
    assert f"[controller] name = 'pid': choose one of {', '.join(registry.names())}" in str(
        exc.value)


def test_the_config_default_is_a_registry_name() -> None:
    assert ControllerSection().name in registry.names()


@pytest.mark.parametrize("command", ["sim", "run", "check"])
def test_the_cli_takes_its_controller_names_from_the_registry_through_the_config(
        command: str) -> None:
    # the flag has no list of its own (--help imports no controller); the config checks
    # the name against the registry, and its error names the flag and the registry's names
    assert _controller_flag(command).choices is None
    from hil.commands import FLAGS

    with pytest.raises(ConfigError) as exc:
        load_config("sim", {"controller": {"name": "pid"}}, flags=FLAGS)
    assert "--controller" in str(exc.value) and ", ".join(registry.names()) in str(exc.value)


def test_one_registry_entry_reaches_config_cli_and_bench(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.PARAMS, "hsm-copy", HSMParams)
    assert ControllerSection(name="hsm-copy").name == "hsm-copy"
    assert build_parser().parse_args(["sim", "--controller", "hsm-copy"]).controller == "hsm-copy"
    assert load_config("sim", {"controller": {"name": "hsm-copy"}}).controller.name == "hsm-copy"
    timed = [r.name for r in bench_controllers(quick=True)]
    assert "controller.update hsm-copy" in timed
    assert len(timed) == len(set(timed)) == 6  # the five cases with targets, and the new one

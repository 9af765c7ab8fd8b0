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


def _controller_choices(command: str) -> tuple[str, ...]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    flag = next(a for a in sub.choices[command]._actions if a.dest == "controller")
    assert flag.choices is not None
    return tuple(flag.choices)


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
def test_the_cli_controller_choices_are_the_registry(command: str) -> None:
    assert _controller_choices(command) == registry.names()


def test_one_registry_entry_reaches_config_cli_and_bench(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.PARAMS, "hsm-copy", HSMParams)
    assert ControllerSection(name="hsm-copy").name == "hsm-copy"
    assert "hsm-copy" in _controller_choices("sim")
    assert build_parser().parse_args(["sim", "--controller", "hsm-copy"]).controller == "hsm-copy"
    timed = [r.name for r in bench_controllers(quick=True)]
    assert "controller.update hsm-copy" in timed
    assert len(timed) == len(set(timed)) == 6  # the five cases with targets, and the new one

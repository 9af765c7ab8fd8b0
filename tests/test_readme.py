"""The README cannot rot: every ``hil`` command it shows parses with the real CLI, the two
set-up commands are what ``.ci/run`` runs, and what it names exists."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from hil.cli import build_parser
from virtual_rig.runner import build_parser as rig_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
CI = (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def hil_commands() -> list[str]:
    """Every ``hil ...`` invocation in code blocks and inline code (table rows too)."""
    found: list[str] = []
    blocks = re.findall(r"```sh\n(.*?)```", README, flags=re.S)  # shell, not output
    for block in blocks:
        for line in block.splitlines():
            for part in line.split("&&"):
                part = part.strip().rstrip("&").strip()
                m = re.match(r"(?:\.venv/bin/)?hil (.*)", part)
                if m:
                    found.append(m.group(1))
    for inline in re.findall(r"`(?:\.venv/bin/)?hil ([^`]*)`", README):
        found.append(inline)
    return found


COMMANDS = hil_commands()
SUBCOMMANDS = {
    name
    for action in build_parser()._subparsers._group_actions  # type: ignore[union-attr]
    for name in getattr(action, "choices", {})
}


def test_the_readme_shows_commands() -> None:
    assert len(COMMANDS) >= 10
    subs = {c.split()[0] for c in COMMANDS}
    assert subs >= {"sim", "run", "check", "rig", "replay", "report", "paper", "bench"}
    assert subs <= SUBCOMMANDS


@pytest.mark.parametrize("command", COMMANDS)
def test_every_hil_command_in_the_readme_parses(command: str) -> None:
    argv = shlex.split(command)
    assert argv[0] in SUBCOMMANDS, f"unknown hil sub-command in the README: {command}"
    if len(argv) == 1:  # named, not invoked (``hil rig`` takes ...)
        return
    if argv[0] == "rig":  # forwarded to python -m virtual_rig
        rig_parser().parse_args(argv[1:])
    else:
        build_parser().parse_args(argv)


def test_the_two_setup_commands_are_what_ci_runs() -> None:
    blocks = re.findall(r"```sh\n(.*?)```", README, flags=re.S)
    install, tests = blocks[0].strip(), blocks[1].strip()
    assert install == ('python3 -m venv .venv && .venv/bin/pip install -e ".[dev]"'
                       " && .venv/bin/hil sim")
    assert tests == ".venv/bin/python -m pytest -q"
    assert "python3 -m venv .venv" in CI
    assert '.venv/bin/pip install -q -e ".[dev]"' in CI
    assert ".venv/bin/python -m pytest -q\n" in CI
    assert ".venv/bin/hil sim" in CI and ".venv/bin/hil paper" in CI


def test_files_the_readme_names_exist() -> None:
    for path in re.findall(r"`((?:drivers|virtual_rig|hil|controller|tests)/[\w/.-]+\.\w+)`",
                           README):
        assert (ROOT / path).exists(), path
    for profile in ("sim", "rig-sim", "rig"):
        assert (ROOT / "hil" / "profiles" / f"{profile}.toml").exists()

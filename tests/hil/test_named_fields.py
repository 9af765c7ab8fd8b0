"""Named fields at every call site: the supervisor's ``Observation`` (14 fields, five
adjacent bools) and ``Decision`` are built with keywords everywhere, in the product and
in the tests, so that no call can swap two fields unseen."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("controller", "drivers", "virtual_rig", "hil", "tests")
#: constructors whose every call must name its arguments
KEYWORD_ONLY = {"Observation", "observation", "observation_head", "observation_from",
                "Decision"}


def positional_calls(path: Path, root: Path = ROOT) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) \
            else ""
        if name in KEYWORD_ONLY and node.args:
            out.append(f"{path.relative_to(root)}:{node.lineno} {name}(...) has"
                       f" {len(node.args)} positional argument(s)")
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_observations_and_decisions_are_built_with_keywords(package: str) -> None:
    offenders = [o for p in sorted((ROOT / package).rglob("*.py")) for o in positional_calls(p)]
    assert not offenders


def test_the_check_finds_a_positional_call(tmp_path: Path) -> None:
    bad = tmp_path / "example.py"
    bad.write_text("Observation(0.0, True)\nx = sup.Decision(state=1)\n", encoding="utf-8")
    assert positional_calls(bad, tmp_path) == [
        "example.py:1 Observation(...) has 2 positional argument(s)"]

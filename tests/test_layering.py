"""DESIGN.md's package rules, checked on the sources: dependencies point one way
(hil → controller, drivers; virtual_rig → drivers), and controller/ is pure math."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> top-level modules it must not import
FORBIDDEN = {
    # the paper's math: no CAN, no project I/O layers
    "controller": {"can", "cantools", "mcap", "drivers", "virtual_rig", "hil"},
    # the protocol knows nothing of controllers or physics
    "drivers": {"controller", "virtual_rig", "hil"},
    # the plant must not share code with the model the controller assumes
    "virtual_rig": {"controller", "hil"},
}


def imports(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.append(node.module)
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_follow_the_design(package: str) -> None:
    sources = sorted((ROOT / package).rglob("*.py"))
    assert sources
    offenders = [f"{p.relative_to(ROOT)} imports {n}" for p in sources for n in imports(p)
                 if n.split(".")[0] in FORBIDDEN[package]]
    assert not offenders


def test_the_product_names_no_path_of_a_machine() -> None:
    # shared tools are found relative to the checkout (drivers/bus_hints.py) or by an option
    roots = [ROOT / d for d in ("controller", "drivers", "virtual_rig", "hil")]
    files = [p for r in roots for p in r.rglob("*") if p.suffix in {".py", ".toml", ".md"}]
    files += [ROOT / "README.md", ROOT / "pyproject.toml"]
    bad = [f"{p.relative_to(ROOT)}:{i}" for p in files
           for i, line in enumerate(p.read_text().splitlines(), 1)
           if any(m in line for m in ("/work/", "/home/", "/root/", "/Users/"))]
    assert not bad, bad

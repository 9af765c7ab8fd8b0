"""Package rules of the rig physics: independence from controller/, bench entry point."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import virtual_rig
from virtual_rig.bench import physics_timings


def test_virtual_rig_does_not_import_controller() -> None:
    """DESIGN.md: the plant must not share code with the model the controller assumes."""
    root = Path(virtual_rig.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path}: {n}" for n in names if n.split(".")[0] == "controller"]
    assert not offenders


def test_physics_timings_reports_every_case() -> None:
    result = physics_timings(periods_per_batch=5, batches=2)
    expected = {
        "rig_free",
        "rig_free_with_truth",
        "rig_scenario2",
        "paper",
        "rig_in_contact",
        "substeps_per_period",
    }
    assert set(result) == expected
    assert all(math.isfinite(v) and v > 0.0 for v in result.values())
    assert result["substeps_per_period"] == 2.0

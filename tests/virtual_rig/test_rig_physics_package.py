"""Package rules of the rig physics: the bench entry point (import rules: test_layering.py)."""

from __future__ import annotations

import math

from virtual_rig.bench import physics_timings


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

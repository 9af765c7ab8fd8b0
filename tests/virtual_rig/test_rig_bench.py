"""The rig's benchmark entry points return every figure (values are not asserted)."""

from __future__ import annotations

import math

import pytest

from virtual_rig.bench import exchange_timings, rig_timings


def test_rig_timings_reports_every_case() -> None:
    result = rig_timings(periods_per_batch=20, batches=3, warmup=20)
    assert set(result) == {
        "rig_period",
        "rig_period_sync",
        "rig_period_cmd",
        "rig_period_paper",
        "physics_only",
    }
    assert all(math.isfinite(v) and v > 0 for v in result.values())


@pytest.mark.parametrize("interface", ["virtual", "inproc"])
def test_exchange_timings_reports_every_figure(interface: str) -> None:
    result = exchange_timings(cycles=100, repeats=1, interface=interface)
    assert {"cycles_per_s", "cycle_us", "rig_service_us", "bus_send_us", "deepcopy_us"} <= set(
        result
    )
    assert all(math.isfinite(v) and v > 0 for v in result.values())
    assert result["cycles_per_s"] == 1e6 / result["cycle_us"]

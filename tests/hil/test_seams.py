"""The composition root's seams (``hil/app.py``): the drive protocol by ``[drive]
protocol`` through the registry, the clock through ``make_clock``, the monitors the
supervisor gets; adding a protocol is one module and one registry line; the loop drives
the adapter's lifecycle and knows no frame of any protocol."""

from __future__ import annotations

import ast
import itertools
import os
from pathlib import Path
from typing import Any

import can
import pytest

from drivers import adapters
from drivers.drive import Lifecycle
from drivers.rig_drive import RigDriveAdapter
from hil import app
from hil.clock import LockstepClock, RealTimeClock
from hil.config import ConfigError, load_config
from hil.monitors import Monitor, StaleEncoder

ROOT = Path(__file__).resolve().parents[2]
_channels = itertools.count()


def _cfg(**sections: dict[str, Any]) -> Any:
    o: dict[str, dict[str, Any]] = {
        "run": {"clock": "lockstep", "duration": 1.5},
        "bus": {"channel": f"test-seams-{os.getpid()}-{next(_channels)}",
                "ignore_config": True},
        "log": {"enabled": False},
    }
    for name, values in sections.items():
        o.setdefault(name, {}).update(values)
    return load_config("sim", o)


class CountingRigDrive(RigDriveAdapter):
    """A "new protocol" as a reviewer would add one: a module with an adapter class (here
    the rig's, recording what the bridge asks of it)."""

    def __init__(self, bus: can.BusABC, **options: Any) -> None:
        super().__init__(bus, **options)
        self.calls: list[str] = []

    def _configure(self) -> None:
        self.calls.append("configure")

    def _activate(self) -> None:
        self.calls.append("activate")

    def deactivate(self, estop: int | None = None) -> bool:
        self.calls.append("deactivate")
        return super().deactivate(estop)

    def _sync(self, k: int) -> bool:
        if not self.calls or self.calls[-1] != "sync":
            self.calls.append("sync")
        return super()._sync(k)


def test_a_new_drive_protocol_is_one_module_and_one_registry_line(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(adapters.DRIVE_ADAPTERS, "counting-rig", CountingRigDrive)  # type: ignore[index]
    session = app.build(_cfg(drive={"protocol": "counting-rig"}))
    drive = session.bridge.drive
    assert isinstance(drive, CountingRigDrive)
    stats = app.run(session)
    assert stats.final_state == "STOPPED" and stats.cycles == 1500
    # the lifecycle: configured and activated before the first SYNC, deactivated at the end
    assert drive.calls == ["configure", "activate", "sync", "deactivate"]
    assert drive.lifecycle is Lifecycle.INACTIVE
    assert session.rig is None or session.rig.truth() is not None


def test_an_unknown_protocol_is_a_config_error_naming_the_known_ones() -> None:
    with pytest.raises(ConfigError, match=r"\[drive\] protocol = 'canopen': choose one of rig"):
        _cfg(drive={"protocol": "canopen"})


def test_the_protocol_limits_the_configured_current() -> None:
    # [supervisor] current_limit beyond what CURRENT_CMD carries is limited to the field's
    s = app.build(_cfg(supervisor={"current_limit": 40.0}))
    try:
        assert s.bridge.drive.current_limit_A == RigDriveAdapter.max_current_A
    finally:
        s.close()


@pytest.mark.parametrize(("clock", "cls"), [("lockstep", LockstepClock),
                                             ("realtime", RealTimeClock)])
def test_the_clock_comes_from_the_clock_registry(clock: str, cls: type) -> None:
    s = app.build(_cfg(run={"clock": clock}, realtime={"spin": 0.0003}))
    try:
        assert type(s.bridge.clock) is cls
        if cls is RealTimeClock:
            assert s.bridge.clock.spin == 0.0003  # type: ignore[attr-defined]
    finally:
        s.close()


def test_the_supervisor_gets_todays_monitors_from_the_composition_root() -> None:
    s = app.build(_cfg(supervisor={"stale_periods": 7}))
    try:
        monitors = s.bridge.sup.monitors
        assert all(isinstance(m, Monitor) for m in monitors)
        stale = [m for m in monitors if isinstance(m, StaleEncoder)]
        assert len(stale) == 1 and stale[0].stale_periods == 7
    finally:
        s.close()


def _imported_names(path: Path) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.setdefault(node.module, set()).update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            for a in node.names:
                out.setdefault(a.name, set())
    return out


def test_the_loop_knows_no_frame_of_any_protocol() -> None:
    """hil/loop.py reaches the bus only through the drive adapter: no frame identifiers,
    codecs, frame builders or status bits of the rig protocol."""
    names = _imported_names(ROOT / "hil" / "loop.py")
    assert not {"drivers.codec", "drivers.frames", "drivers.rig_drive"} & set(names)
    from_protocol = names.get("drivers.protocol", set())
    assert not {n for n in from_protocol if n.endswith("_ID") or "Status" in n}, from_protocol
    text = (ROOT / "hil" / "loop.py").read_text(encoding="utf-8")
    assert "0x" not in text  # no identifier written out either


def test_the_loop_reads_as_the_designs_phases() -> None:
    """Bridge.run calls its phases in the order of DESIGN.md's data path, and no method of
    the loop, the supervisor or its monitors is longer than about a screen."""
    tree = ast.parse((ROOT / "hil" / "loop.py").read_text(encoding="utf-8"))
    bridge = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Bridge")
    run = next(n for n in bridge.body if isinstance(n, ast.FunctionDef) and n.name == "run")
    called = [n.func.attr for n in ast.walk(run) if isinstance(n, ast.Call)
              and isinstance(n.func, ast.Attribute) and isinstance(n.func.value, ast.Name)
              and n.func.value.id == "self" and n.func.attr.startswith("_")]
    phases = ["_wait", "_read", "_convert", "_update", "_supervise", "_limit", "_write",
              "_log"]
    assert [c for c in called if c in phases] == phases
    for module in ("loop.py", "supervisor.py", "monitors.py", "app.py"):
        tree = ast.parse((ROOT / "hil" / module).read_text(encoding="utf-8"))
        long = [f"{module}:{n.name} ({n.end_lineno - n.lineno + 1} lines)"  # type: ignore[operator]
                for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
                and n.end_lineno - n.lineno + 1 > 60]  # type: ignore[operator]
        assert not long

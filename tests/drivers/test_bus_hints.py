"""The hint after a CAN bus that would not open (drivers/bus_hints.py), and that both
programs print it and exit 2 for the same missing bus."""

from __future__ import annotations

import errno
import subprocess
import sys

import pytest

from drivers import bus_hints
from drivers.bus_hints import open_hint


def test_a_kernel_without_socketcan_gets_told_so_and_where_the_vm_tool_is(
        monkeypatch: pytest.MonkeyPatch, tmp_path: object) -> None:
    exc = OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    hint = open_hint("socketcan", "vcan0", exc)
    assert "no SocketCAN" in hint and "ip link" not in hint
    monkeypatch.setattr(bus_hints, "vcan_vm_tool", lambda: None)
    assert "run-in-vcan-vm" not in open_hint("socketcan", "vcan0", exc)
    # where the tool sits beside the checkout it is named by its path there, never a
    # machine's fixed path
    tool = bus_hints.Path("/x/shared/tools/vcan-vm/run-in-vcan-vm")
    monkeypatch.setattr(bus_hints, "vcan_vm_tool", lambda: tool)
    assert str(tool) in open_hint("socketcan", "vcan0", exc)


def test_a_vcan_channel_is_created_and_a_can_channel_brought_up() -> None:
    down = OSError(errno.ENODEV, "No such device")
    vcan = open_hint("socketcan", "vcan1", down)
    assert "ip link add dev vcan1 type vcan" in vcan and "bitrate" not in vcan
    can = open_hint("socketcan", "can1", down)
    assert "ip link set can1 up type can bitrate" in can
    assert open_hint("virtual", "x", down) == ""


def test_the_tool_is_found_relative_to_the_checkout() -> None:
    tool = bus_hints.vcan_vm_tool()
    if tool is not None:  # CI and this machine lay it out beside the checkout
        assert tool.parts[-4:] == ("shared", "tools", "vcan-vm", "run-in-vcan-vm")


@pytest.mark.parametrize("argv", [["rig", "--interface", "socketcan", "--channel", "vcan9",
                                   "--duration", "0.1"],
                                  ["check", "--interface", "socketcan", "--channel", "vcan9",
                                   "--ignore-can-config"]])
def test_hil_rig_and_hil_check_exit_2_for_a_bus_that_will_not_open(argv: list[str]) -> None:
    p = subprocess.run([sys.executable, "-m", "hil.cli", *argv], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "vcan9" in p.stderr and "Traceback" not in p.stderr

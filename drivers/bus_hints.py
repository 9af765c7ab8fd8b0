"""What to tell a user whose CAN bus did not open: one place for the hint that ``hil``
and ``python -m virtual_rig`` both print after the error itself.

The hint depends on what failed: a kernel without SocketCAN (``AF_CAN`` unsupported, as on
this project's CI machine) needs another host, or the vcan VM tool that the CI uses, found
beside this checkout (``../shared/tools/vcan-vm/run-in-vcan-vm``) when it is there; a
virtual ``vcan`` channel is created with ``ip link add``; a real ``can`` channel is brought
up with its bitrate.
"""

from __future__ import annotations

import errno
from pathlib import Path

#: The vcan VM tool, relative to the folder that holds this checkout (as CI lays it out).
VCAN_VM_TOOL = Path("shared") / "tools" / "vcan-vm" / "run-in-vcan-vm"


def vcan_vm_tool() -> Path | None:
    """The vcan VM tool beside this checkout, or None where there is none."""
    checkout = Path(__file__).resolve().parents[1]
    tool = checkout.parent / VCAN_VM_TOOL
    return tool if tool.is_file() else None


def _no_af_can(exc: BaseException) -> bool:
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT:
            return True
        if "Address family not supported" in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__  # type: ignore[assignment]
    return False


def open_hint(interface: str | None, channel: str | None, exc: BaseException) -> str:
    """A hint for a bus that would not open ("" where there is nothing to add)."""
    if interface != "socketcan":
        return ""
    ch = channel or "can0"
    if _no_af_can(exc):
        tool = vcan_vm_tool()
        where = (f"; this checkout's CI runs such commands with {tool} -- CMD, a Linux VM"
                 " with vcan0 up" if tool is not None else "")
        return f" (this kernel has no SocketCAN: run on a Linux host with it{where})"
    if ch.startswith("vcan"):
        return (f" (is {ch} there and up? `sudo ip link add dev {ch} type vcan &&"
                f" sudo ip link set {ch} up`)")
    return f" (is {ch} up? `sudo ip link set {ch} up type can bitrate 1000000`)"

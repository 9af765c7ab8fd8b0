"""Whether this process can use SocketCAN's ``vcan0``, for the tests marked ``socketcan``.

This machine's kernel has none; ``.ci/run`` runs those tests inside the vcan VM
(``../shared/tools/vcan-vm/run-in-vcan-vm``). Elsewhere they skip, saying why.
"""

from __future__ import annotations

import socket

import pytest

CHANNEL = "vcan0"
VCAN_TOOL = "../shared/tools/vcan-vm/run-in-vcan-vm"


def unavailable_reason() -> str | None:
    """None when a raw CAN socket binds to ``vcan0``, else why not (and what to do)."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return f"this Python has no socket.AF_CAN; run inside {VCAN_TOOL} -- ..."
    try:
        sock = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"SocketCAN unsupported here ({exc}); run inside {VCAN_TOOL} -- ..."
    try:
        sock.bind((CHANNEL,))
    except OSError as exc:
        return f"no {CHANNEL} interface ({exc}); {VCAN_TOOL} creates one"
    finally:
        sock.close()
    return None


REASON = unavailable_reason()

#: ``pytestmark`` for a module of SocketCAN tests.
MARKS = [pytest.mark.socketcan, pytest.mark.realtime,
         pytest.mark.skipif(REASON is not None, reason=REASON or "")]

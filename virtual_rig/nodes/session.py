"""The drive's authentication session (``drivers.secoc``): its nonce, what it verifies,
and what it does with a command that does not verify.

The session is bound to the drive's state machine by one call, :meth:`DriveSession.follow`,
made whenever the drive's state may have changed (the drive node makes it where it
reports a change): on entering SWITCH_ON_DISABLED or FAULT a new nonce is drawn
(:meth:`DriveSession.renew`), so that

* nothing recorded before a stop enables the drive again (a replay of a whole run, or of
  the enable sequence after a controlled stop, carries the old session's tags), and
* a host that restarted (after a crash the watchdog turned into a FAULT) can learn a
  session whose freshness starts from zero, and authenticate its fault reset.

The drive announces the nonce in DRIVE_SESSION before every DRIVE_STATUS while it makes
no force (:meth:`DriveSession.announces`).
"""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum

from drivers.protocol import DriveState
from drivers.secoc import Authenticator, CommandVerifier

_DISABLED = DriveState.SWITCH_ON_DISABLED
_FAULT = DriveState.FAULT
#: The states a new session starts in.
_RENEW_ON = frozenset({_DISABLED, _FAULT})
#: The states in which the drive makes force, and does not announce its session.
_POWERED = frozenset({DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE})
# CURRENT_CMD byte 1: the bits other than the alive counter and QUICK_STOP (ENABLE,
# FAULT_RESET and whatever else may ask the drive to leave SWITCH_ON_DISABLED)
_ASKS = 0xF0 & ~0x20


class Verdict(Enum):
    """What the drive does with one CURRENT_CMD (E2E-valid) under authentication."""

    #: its tag verified: act on it
    ACCEPT = "accept"
    #: it did not verify, and is not acted on; no fault: in FAULT (the drive is stopped;
    #: a fault reset needs a verified frame) or, in SWITCH_ON_DISABLED, a command that
    #: asks for nothing (what a host sends before it has learnt the session)
    IGNORE = "ignore"
    #: it did not verify and asked for something: FAULT_E2E, one ESTOP_DRIVE with REASON
    #: AUTHENTICATION, not acted on
    FAULT = "fault"


def asks_nothing(data: bytes | bytearray) -> bool:
    """A CURRENT_CMD payload that asks the drive for nothing: zero current, no enable, no
    fault reset (a quick stop allowed), whatever its tag."""
    return not data[1] & _ASKS and data[2] == 0 and data[3] == 0


class DriveSession:
    """The drive's end of authentication.

    Args:
        key: the key (32 bytes) or an :class:`~drivers.secoc.Authenticator`.
        draw: returns a new 32-bit nonce (``secrets.randbits(32)`` on a real drive; a
            seeded generator in lockstep, so that runs repeat bit for bit).

    Attributes:
        nonce: the current session's nonce (drawn at power-up, i.e. here).
        sessions: sessions begun (1 after power-up).
        ignored: commands that did not verify and were ignored (:attr:`Verdict.IGNORE`).
        faults: commands that did not verify and faulted the drive.
        estops_unverified: ESTOP_HOST frames whose tag did not verify (honoured anyway).
    """

    def __init__(self, key: bytes | Authenticator, draw: Callable[[], int]) -> None:
        self._draw = draw
        self.nonce = draw() & 0xFFFF_FFFF
        self.verifier = CommandVerifier(key, self.nonce)
        self._state = _DISABLED  # the drive powers up in SWITCH_ON_DISABLED
        self.sessions = 1
        self.ignored = self.faults = self.estops_unverified = 0

    def renew(self) -> None:
        """Begin a new session: a new nonce; nothing tagged for an earlier one verifies."""
        self.nonce = self._draw() & 0xFFFF_FFFF
        self.verifier.begin(self.nonce)
        self.sessions += 1

    def follow(self, state: DriveState) -> None:
        """The drive's state now: a new session on entering SWITCH_ON_DISABLED or FAULT."""
        if state != self._state:
            self._state = state
            if state in _RENEW_ON:
                self.renew()

    def announces(self, state: DriveState) -> bool:
        """DRIVE_SESSION goes with the status in ``state``: the drive makes no force."""
        return state not in _POWERED

    def judge_command(self, data: bytes | bytearray, state: DriveState) -> Verdict:
        """The verdict on an E2E-valid CURRENT_CMD payload received in ``state``."""
        if self.verifier.verify_current_cmd(data):
            return Verdict.ACCEPT
        if state == _FAULT or (state == _DISABLED and asks_nothing(data)):
            self.ignored += 1
            return Verdict.IGNORE
        self.faults += 1
        return Verdict.FAULT

    def check_estop(self, data: bytes | bytearray) -> bool:
        """Verify an ESTOP_HOST payload, counting one that does not verify (a stop is
        honoured either way)."""
        ok = self.verifier.verify_estop(data)
        if not ok:
            self.estops_unverified += 1
        return ok

    def as_dict(self) -> dict[str, int]:
        """The counts by name."""
        return {"sessions": self.sessions, "ignored": self.ignored, "faults": self.faults,
                "estops_unverified": self.estops_unverified, **self.verifier.as_dict()}

"""Authenticated commands (SecOC-style): key files, truncated HMAC tags, freshness, sessions.

A CRC and an alive counter prove that a frame was not damaged, not who sent it: any node
on the bus can compute both. With authentication on, the frames that can move the cart
(CURRENT_CMD) or stop it (ESTOP_HOST) carry a tag only a holder of the key can make::

    AUTH_TAG = HMAC-SHA256(key, DATA_ID ‖ SESSION_NONCE ‖ FRESHNESS ‖ body)[0:4]

* ``DATA_ID``: the message's 16-bit E2E data ID, low byte first (as in the CRC), so a tag
  made for one message never verifies on another;
* ``SESSION_NONCE``: 32 bits, little-endian, drawn at random by the drive at power-up and
  whenever it enters SWITCH_ON_DISABLED or FAULT, and announced in DRIVE_SESSION: a frame
  recorded in an earlier session never verifies in a later one;
* ``FRESHNESS``: 32 bits, little-endian, a counter of the sender per identifier and
  session whose low 4 bits are the frame's ALIVE_COUNTER (the only part that is sent): the
  first frame of a session has FRESHNESS = ALIVE_COUNTER, each next one the next larger
  value with its own counter. The receiver rebuilds it from the last value that verified
  plus the counter's step (1..15; 0 is never fresh) and remembers it only if the tag
  verifies: a replayed or older frame never verifies, and a forged one does not move the
  window;
* ``body``: payload bytes 1..3 of CURRENT_CMD, 1..2 of ESTOP_HOST (counter, flags, current
  or reason). The tag is the frame's last 4 bytes, in HMAC output order; the E2E CRC of
  byte 0 is computed last and covers it.

The key is 32 random bytes, in a file of 64 hex digits that only its owner may read
(:func:`read_key`, :func:`write_key`; ``hil keygen``). A session lasts at most 2³² frames
per identifier (49.7 days at 1 kHz); then the sender's tags stop verifying and the drive
faults, which starts a new one.

This module holds both ends: :class:`HostAuth` (the host learns sessions and tags what it
sends) and :class:`CommandVerifier` (what a drive checks; the virtual drive uses it, and
real firmware must compute the same). Per frame the work is two ``copy()`` of SHA-256
states precomputed once per session (RFC 2104's inner and outer keyed states), so a tag
costs about as much as two SHA-256 blocks; ``hil bench`` measures it.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
from pathlib import Path

from drivers.codec import CURRENT_CMD_SEED, ESTOP_SEEDS, protect
from drivers.protocol import (
    AUTH_TAG_BYTES,
    CURRENT_CMD_DATA_ID,
    CURRENT_CMD_TAG_OFFSET,
    ESTOP_HOST_DATA_ID,
    ESTOP_HOST_ID,
    ESTOP_HOST_TAG_OFFSET,
)

#: Key length in bytes (HMAC-SHA256's output length, the key length RFC 2104 recommends).
KEY_BYTES = 32
#: Largest freshness value; a session ends before it would wrap.
FRESHNESS_MAX = 0xFFFF_FFFF
#: Largest nonce value.
NONCE_MAX = 0xFFFF_FFFF

_SHA256_BLOCK = 64
_U32 = struct.Struct("<I").pack
_ESTOP_HOST_SEED = ESTOP_SEEDS[ESTOP_HOST_ID]
# The body each tagged message's tag covers: bytes 1 .. offset-1.
_CMD_END = CURRENT_CMD_TAG_OFFSET
_CMD_TAG_END = CURRENT_CMD_TAG_OFFSET + AUTH_TAG_BYTES
_ESTOP_END = ESTOP_HOST_TAG_OFFSET
_ESTOP_TAG_END = ESTOP_HOST_TAG_OFFSET + AUTH_TAG_BYTES
_compare = hmac.compare_digest


class KeyFileError(ValueError):
    """A key file that is missing, unreadable, malformed or readable by others (the message
    says which, and what to do)."""


# -- keys ---------------------------------------------------------------------------------

def generate_key() -> bytes:
    """A new key: :data:`KEY_BYTES` bytes from the operating system's CSPRNG."""
    return secrets.token_bytes(KEY_BYTES)


def _check_private(path: Path, mode: int) -> None:
    # Refused rather than warned about, as OpenSSH refuses a private key others can read:
    # whoever can read the key can make any command verify, and a warning scrolls past
    # unread on a bench; the fix is one chmod. (POSIX modes only: elsewhere the bits mean
    # nothing.)
    if os.name == "posix" and mode & 0o077:
        raise KeyFileError(
            f"key file {path} is accessible by group or others (mode {stat.filemode(mode)}):"
            f" whoever can read it can forge commands; make it private with `chmod 600 {path}`"
            " (or make a new one with `hil keygen`)")


def read_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file: :data:`KEY_BYTES` bytes as hex text (surrounding whitespace allowed).

    Args:
        path: the file.

    Returns:
        The key.

    Raises:
        KeyFileError: the file is missing, not a regular file, unreadable, readable by
            group or others, not hex, or not exactly 32 bytes (or all zero); the message
            names the file and what to do.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise KeyFileError(f"key file {p} does not exist: make one with `hil keygen {p}`"
                           " and give the drive the same key") from None
    except OSError as exc:
        raise KeyFileError(f"cannot read key file {p}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"key file {p} is not a regular file")
    _check_private(p, st.st_mode)
    try:
        text = p.read_text(encoding="ascii")
    except UnicodeDecodeError:
        raise KeyFileError(f"key file {p} is not hex text (it holds non-ASCII bytes): a key"
                           f" file holds {2 * KEY_BYTES} hex digits; make one with"
                           f" `hil keygen {p} --force`") from None
    except OSError as exc:
        raise KeyFileError(f"cannot read key file {p}: {exc.strerror}") from None
    digits = text.strip()
    if not digits:
        raise KeyFileError(f"key file {p} is empty: make a key with `hil keygen {p} --force`")
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise KeyFileError(f"key file {p} is not hex text: a key file holds {2 * KEY_BYTES}"
                           " hex digits (0-9, a-f) and nothing else; make one with"
                           f" `hil keygen {p} --force`") from None
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"key file {p} holds a {len(key)}-byte key ({len(digits)} hex"
                           f" digits); a key is {KEY_BYTES} bytes ({2 * KEY_BYTES} hex"
                           f" digits): make one with `hil keygen {p} --force`")
    if not any(key):
        raise KeyFileError(f"key file {p} holds a key of all zeros, which is no secret: make"
                           f" one with `hil keygen {p} --force`")
    return key


def write_key(path: str | os.PathLike[str], *, force: bool = False,
              key: bytes | None = None) -> bytes:
    """Write a new key file (mode 0600), refusing to overwrite one unless ``force``.

    The file is created with ``O_EXCL`` (so no other process's file is followed or
    truncated), or with ``force`` written beside the old one and renamed over it, so a
    crash leaves the old key or the new one, never half of one.

    Args:
        path: where to write it.
        force: replace an existing file.
        key: the key to write (default: :func:`generate_key`).

    Returns:
        The key written.

    Raises:
        KeyFileError: the file exists and ``force`` is not set, its folder does not
            exist, or it cannot be written.
    """
    p = Path(path)
    key = generate_key() if key is None else key
    if len(key) != KEY_BYTES:
        raise ValueError(f"a key is {KEY_BYTES} bytes, got {len(key)}")
    if p.exists() and not force:
        raise KeyFileError(f"{p} exists: refusing to overwrite a key (the drive holding it"
                           " would no longer verify this host's commands); give --force to"
                           " replace it")
    if not p.parent.is_dir():
        raise KeyFileError(f"cannot write key file {p}: folder {p.parent} does not exist")
    target = p if not force else p.with_name(f".{p.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{p} exists: refusing to overwrite a key; give --force to"
                           " replace it") from None
    except OSError as exc:
        raise KeyFileError(f"cannot write key file {p}: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            os.fchmod(f.fileno(), 0o600)  # whatever the umask took away or left
            f.write(key.hex() + "\n")
            f.flush()
            os.fsync(f.fileno())
        if target != p:
            os.replace(target, p)
    except OSError as exc:
        if target != p:
            target.unlink(missing_ok=True)
        raise KeyFileError(f"cannot write key file {p}: {exc.strerror}") from None
    return key


# -- tags ---------------------------------------------------------------------------------

class TagContext:
    """The tag function of one message in one session: HMAC-SHA256 with the key,
    DATA_ID and SESSION_NONCE already absorbed (the inner and outer keyed states of
    RFC 2104, each copied per frame)."""

    __slots__ = ("_inner", "_outer")

    def __init__(self, inner: hashlib._Hash, outer: hashlib._Hash) -> None:
        self._inner = inner
        self._outer = outer

    def tag(self, freshness: int, body: bytes | bytearray) -> bytes:
        """The 4-byte tag of ``body`` with 32-bit ``freshness``."""
        inner = self._inner.copy()
        inner.update(_U32(freshness) + body)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()[:AUTH_TAG_BYTES]


class Authenticator:
    """Truncated HMAC-SHA256 tags under one key (:data:`KEY_BYTES` bytes).

    Raises:
        ValueError: if the key is not :data:`KEY_BYTES` bytes.
    """

    __slots__ = ("_inner", "_outer")

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"an authentication key is {KEY_BYTES} bytes, got {len(key)}")
        # RFC 2104: a key no longer than the block is zero-padded to it
        padded = key.ljust(_SHA256_BLOCK, b"\0")
        self._inner = hashlib.sha256(bytes(b ^ 0x36 for b in padded))
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in padded))

    def context(self, data_id: int, nonce: int) -> TagContext:
        """The tag function of message ``data_id`` in session ``nonce``.

        Raises:
            ValueError: if ``data_id`` or ``nonce`` is out of range.
        """
        if not 0 <= data_id <= 0xFFFF or not 0 <= nonce <= NONCE_MAX:
            raise ValueError(f"data_id {data_id!r} or nonce {nonce!r} out of range")
        inner = self._inner.copy()
        inner.update(bytes((data_id & 0xFF, data_id >> 8)) + _U32(nonce))
        return TagContext(inner, self._outer.copy())

    def tag(self, data_id: int, nonce: int, freshness: int, body: bytes | bytearray) -> bytes:
        """One tag from scratch (for tools and tests; the hot path keeps a context)."""
        return self.context(data_id, nonce).tag(freshness, body)


# -- freshness ----------------------------------------------------------------------------

class FreshnessCounter:
    """The sender's freshness of one identifier in one session.

    Attributes:
        value: the last value used, -1 before the session's first frame.
    """

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value = -1

    def next(self, counter: int) -> int:
        """The freshness of the next frame, whose alive counter is ``counter``: the
        smallest value above the last with those low 4 bits. -1 once the session's 2³²
        values are used up (a tag made then must not verify)."""
        last = self.value
        if last < 0:
            value = counter
        else:
            value = (last & ~0xF) | counter
            if value <= last:
                value += 16
        if value > FRESHNESS_MAX:
            return -1
        self.value = value
        return value


class FreshnessWindow:
    """The receiver's freshness of one identifier in one session.

    Attributes:
        last: the last value that verified, -1 before the session's first.
    """

    __slots__ = ("last",)

    def __init__(self) -> None:
        self.last = -1

    def candidate(self, counter: int) -> int:
        """The freshness a frame with alive counter ``counter`` must have been tagged with:
        the last verified value plus the counter's step (1..15). -1 if it cannot be fresh
        (the same counter again, or past the session's last value)."""
        last = self.last
        if last < 0:
            return counter
        step = (counter - last) & 0xF
        if not step:
            return -1
        value = last + step
        return value if value <= FRESHNESS_MAX else -1


# -- the host's side ----------------------------------------------------------------------

class HostAuth:
    """The host's end: learns the drive's session from DRIVE_SESSION, tags every
    CURRENT_CMD and ESTOP_HOST it sends.

    Until a session is known the host has nothing to tag with: its frames go out with tag
    0, and :meth:`drivers.rig_drive.RigDriveAdapter` sends no command that would leave
    the disabled state.

    Args:
        key: the key (:data:`KEY_BYTES` bytes) or an :class:`Authenticator`.

    Attributes:
        nonce: the session the host tags for, None until one was learnt.
        sessions: sessions learnt.
        signed: frames tagged.
        untagged: frames sent with tag 0 (no session yet, or its freshness used up).
        held: commands that would have left the disabled state, sent as the safe
            command because no session was known (counted by the adapter).
    """

    __slots__ = ("_auth", "_cmd", "_cmd_fresh", "_estop", "_estop_fresh", "held", "nonce",
                 "sessions", "signed", "untagged")

    def __init__(self, key: bytes | Authenticator) -> None:
        self._auth = key if isinstance(key, Authenticator) else Authenticator(key)
        self.nonce: int | None = None
        self._cmd: TagContext | None = None
        self._estop: TagContext | None = None
        self._cmd_fresh = FreshnessCounter()
        self._estop_fresh = FreshnessCounter()
        self.sessions = self.signed = self.untagged = self.held = 0

    def learn(self, nonce: int) -> bool:
        """A valid DRIVE_SESSION said ``nonce``. A new one starts the freshness again.

        Returns:
            True if it was a new session.
        """
        if nonce == self.nonce:
            return False
        self.nonce = nonce
        self._cmd = self._auth.context(CURRENT_CMD_DATA_ID, nonce)
        self._estop = self._auth.context(ESTOP_HOST_DATA_ID, nonce)
        self._cmd_fresh = FreshnessCounter()
        self._estop_fresh = FreshnessCounter()
        self.sessions += 1
        return True

    def sign_current_cmd(self, payload: bytes) -> bytes:
        """CURRENT_CMD ``payload`` (8 bytes, tag 0) with its tag and CRC, for the session
        known now; unchanged without one."""
        return self._sign(self._cmd, self._cmd_fresh, payload, _CMD_END, CURRENT_CMD_SEED)

    def sign_estop(self, payload: bytes) -> bytes:
        """ESTOP_HOST ``payload`` (7 bytes, tag 0) with its tag and CRC; unchanged
        without a session."""
        return self._sign(self._estop, self._estop_fresh, payload, _ESTOP_END,
                          _ESTOP_HOST_SEED)

    def _sign(self, ctx: TagContext | None, freshness: FreshnessCounter, payload: bytes,
              end: int, seed: int) -> bytes:
        fresh = -1 if ctx is None else freshness.next(payload[1] & 0xF)
        if fresh < 0:
            self.untagged += 1
            return payload
        assert ctx is not None
        body = payload[1:end]
        self.signed += 1
        return protect(seed, body + ctx.tag(fresh, body))

    def as_dict(self) -> dict[str, int]:
        """The counts by name (and whether a session is known)."""
        return {"session_known": int(self.nonce is not None), "sessions": self.sessions,
                "signed": self.signed, "untagged": self.untagged, "held": self.held}


# -- the drive's side ---------------------------------------------------------------------

class CommandVerifier:
    """What a drive checks: the tags of CURRENT_CMD and ESTOP_HOST for its current session.

    Call :meth:`begin` with each new session's nonce (it forgets the old session's
    freshness). The payloads given have passed the E2E check (DLC, CRC, alive counter).

    Args:
        key: the key or an :class:`Authenticator`.
        nonce: the first session's nonce.

    Attributes:
        nonce: the current session.
        verified: frames whose tag verified.
        bad_tag: frames whose tag did not verify (forged, replayed from another session,
            tagged for an old one, or with the wrong key).
        not_fresh: frames refused before their tag was computed: the same alive counter
            as the last verified frame (a replay), or past the session's last value.
    """

    __slots__ = ("_auth", "_cmd", "_cmd_win", "_estop", "_estop_win", "bad_tag", "nonce",
                 "not_fresh", "verified")

    def __init__(self, key: bytes | Authenticator, nonce: int) -> None:
        self._auth = key if isinstance(key, Authenticator) else Authenticator(key)
        self.verified = self.bad_tag = self.not_fresh = 0
        self.begin(nonce)

    def begin(self, nonce: int) -> None:
        """Start session ``nonce``: nothing of an earlier session verifies any more."""
        self.nonce = nonce
        self._cmd = self._auth.context(CURRENT_CMD_DATA_ID, nonce)
        self._estop = self._auth.context(ESTOP_HOST_DATA_ID, nonce)
        self._cmd_win = FreshnessWindow()
        self._estop_win = FreshnessWindow()

    def _verify(self, ctx: TagContext, win: FreshnessWindow, data: bytes | bytearray,
                end: int, tag_end: int) -> bool:
        fresh = win.candidate(data[1] & 0xF)
        if fresh < 0:
            self.not_fresh += 1
            return False
        if not _compare(ctx.tag(fresh, data[1:end]), data[end:tag_end]):
            self.bad_tag += 1
            return False
        win.last = fresh
        self.verified += 1
        return True

    def verify_current_cmd(self, data: bytes | bytearray) -> bool:
        """True if a CURRENT_CMD payload (8 bytes) verifies; its freshness is then used."""
        return self._verify(self._cmd, self._cmd_win, data, _CMD_END, _CMD_TAG_END)

    def verify_estop(self, data: bytes | bytearray) -> bool:
        """True if an ESTOP_HOST payload (7 bytes) verifies; its freshness is then used."""
        return self._verify(self._estop, self._estop_win, data, _ESTOP_END, _ESTOP_TAG_END)

    def as_dict(self) -> dict[str, int]:
        """The counts by name."""
        return {"verified": self.verified, "bad_tag": self.bad_tag, "not_fresh": self.not_fresh}

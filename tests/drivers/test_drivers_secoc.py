"""drivers.secoc: tags against the stdlib's HMAC, freshness, sessions, key files."""

from __future__ import annotations

import hmac
import os
import stat
import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.codec import decode_current_cmd, decode_estop_host, encode_current_cmd, encode_estop
from drivers.frames import FrameReceiver, make_message
from drivers.protocol import (
    CURRENT_CMD_DATA_ID,
    CURRENT_CMD_ID,
    ESTOP_HOST_DATA_ID,
    ESTOP_HOST_ID,
    EstopReason,
    EstopSource,
)
from drivers.secoc import (
    FRESHNESS_MAX,
    KEY_BYTES,
    Authenticator,
    CommandVerifier,
    FreshnessCounter,
    FreshnessWindow,
    HostAuth,
    KeyFileError,
    read_key,
    write_key,
)

KEY = bytes(range(1, 33))
NONCE = 0x12345678


def reference_tag(key: bytes, data_id: int, nonce: int, freshness: int, body: bytes) -> bytes:
    """The DBC's definition, with the stdlib's hmac: nothing of drivers.secoc."""
    message = struct.pack("<HII", data_id, nonce, freshness) + body
    return hmac.new(key, message, "sha256").digest()[:4]


def command(counter: int, current_mA: int = 1000, **bits: bool) -> bytes:
    payload, _ = encode_current_cmd(counter, bits.get("enable", True),
                                    bits.get("quick_stop", False),
                                    bits.get("fault_reset", False), current_mA)
    return payload


# -- tags ---------------------------------------------------------------------------------

def test_a_pinned_vector() -> None:
    """The vector drivers/README.md gives firmware authors (key 01 02 .. 20)."""
    body = bytes((0x1C, 0xE8, 0x03))  # counter 12, ENABLE; 1000 mA
    assert reference_tag(KEY, CURRENT_CMD_DATA_ID, NONCE, 0x1C, body).hex() == "a032aa2b"
    assert Authenticator(KEY).tag(CURRENT_CMD_DATA_ID, NONCE, 0x1C, body).hex() == "a032aa2b"


@given(key=st.binary(min_size=KEY_BYTES, max_size=KEY_BYTES),
       data_id=st.sampled_from([CURRENT_CMD_DATA_ID, ESTOP_HOST_DATA_ID]),
       nonce=st.integers(0, 2**32 - 1), freshness=st.integers(0, FRESHNESS_MAX),
       body=st.binary(min_size=2, max_size=3))
def test_tags_are_the_stdlib_hmac_truncated(key: bytes, data_id: int, nonce: int,
                                            freshness: int, body: bytes) -> None:
    auth = Authenticator(key)
    expected = reference_tag(key, data_id, nonce, freshness, body)
    assert auth.tag(data_id, nonce, freshness, body) == expected
    ctx = auth.context(data_id, nonce)  # a context is reusable: it copies its states
    assert ctx.tag(freshness, body) == expected and ctx.tag(freshness, body) == expected


def test_an_authenticator_refuses_a_key_of_the_wrong_length() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        Authenticator(b"short")


def test_the_host_tags_what_the_verifier_accepts_and_the_crc_covers_the_tag() -> None:
    host, drive = HostAuth(KEY), CommandVerifier(KEY, NONCE)
    assert host.learn(NONCE) and not host.learn(NONCE)  # the same session again: no reset
    rx = FrameReceiver(["CURRENT_CMD"])
    for k in range(40):  # past two counter wraps
        signed = host.sign_current_cmd(command(k % 16, 100 * k))
        frame = rx.receive(make_message(CURRENT_CMD_ID, signed))
        assert frame is not None, rx.health.as_dict()  # the CRC was made over the tag
        assert frame.current_mA == 100 * k and frame.tag != 0
        assert signed[4:] == reference_tag(KEY, CURRENT_CMD_DATA_ID, NONCE, k, signed[1:4])
        assert drive.verify_current_cmd(bytearray(signed))
    assert drive.as_dict() == {"verified": 40, "bad_tag": 0, "not_fresh": 0}
    assert host.as_dict()["signed"] == 40


def test_estop_host_tags_verify_on_their_own_freshness() -> None:
    host, drive = HostAuth(KEY), CommandVerifier(KEY, NONCE)
    host.learn(NONCE)
    for k in range(3):
        payload, _ = encode_estop(ESTOP_HOST_ID, k, EstopSource.HOST, EstopReason.THETA_LIMIT)
        signed = host.sign_estop(payload)
        frame = decode_estop_host(signed)
        assert frame is not None and frame.reason == EstopReason.THETA_LIMIT
        assert signed[3:] == reference_tag(KEY, ESTOP_HOST_DATA_ID, NONCE, k, signed[1:3])
        assert drive.verify_estop(signed)
    # a CURRENT_CMD's tag is not an e-stop's: the data ID is in it
    cmd = host.sign_current_cmd(command(3))
    forged, _ = encode_estop(ESTOP_HOST_ID, 3, cmd[1] >> 4, cmd[2], cmd[4:8])
    assert not drive.verify_estop(forged)


def test_without_a_session_the_host_sends_tag_zero() -> None:
    host = HostAuth(KEY)
    payload = command(0)
    assert host.sign_current_cmd(payload) == payload
    assert host.as_dict() == {"session_known": 0, "sessions": 0, "signed": 0, "untagged": 1,
                              "held": 0}


# -- what does not verify ---------------------------------------------------------------

def test_replays_forgeries_and_other_sessions_do_not_verify() -> None:
    host, drive = HostAuth(KEY), CommandVerifier(KEY, NONCE)
    host.learn(NONCE)
    frames = [host.sign_current_cmd(command(k)) for k in range(5)]
    for f in frames[:3]:
        assert drive.verify_current_cmd(f)
    assert not drive.verify_current_cmd(frames[2])  # the same frame again
    assert drive.not_fresh == 1
    assert not drive.verify_current_cmd(frames[1])  # an older one: its counter looks ahead
    assert drive.bad_tag == 1
    # a forgery with the next counter and a guessed tag does not move the window: the
    # host's own next frame still verifies
    forged = encode_current_cmd(3, True, False, False, 2400, b"\x01\x02\x03\x04")[0]
    assert not drive.verify_current_cmd(forged)
    assert drive.verify_current_cmd(frames[3])
    # a new session: nothing of the old one verifies, the host's new tags do
    drive.begin(NONCE + 1)
    assert not drive.verify_current_cmd(frames[4])
    host.learn(NONCE + 1)
    assert drive.verify_current_cmd(host.sign_current_cmd(command(5)))
    # another key never verifies
    other = HostAuth(bytes(range(2, 34)))
    other.learn(NONCE + 1)
    assert not drive.verify_current_cmd(other.sign_current_cmd(command(6)))
    assert drive.as_dict() == {"verified": 5, "bad_tag": 4, "not_fresh": 1}


def test_flags_and_current_are_covered() -> None:
    host, drive = HostAuth(KEY), CommandVerifier(KEY, NONCE)
    host.learn(NONCE)
    signed = bytearray(host.sign_current_cmd(command(0, 0, enable=False)))
    signed[1] |= 0x40  # FAULT_RESET set after tagging (and the CRC made right again)
    resealed, _ = encode_current_cmd(0, False, False, True, 0, bytes(signed[4:]))
    assert decode_current_cmd(resealed) is not None
    assert not drive.verify_current_cmd(resealed)


def test_lost_frames_are_bridged_up_to_fifteen_steps() -> None:
    host, drive = HostAuth(KEY), CommandVerifier(KEY, NONCE)
    host.learn(NONCE)
    assert drive.verify_current_cmd(host.sign_current_cmd(command(0)))
    for k in range(1, 15):  # 14 frames lost
        host.sign_current_cmd(command(k))
    assert drive.verify_current_cmd(host.sign_current_cmd(command(15)))  # a step of 15
    for k in range(16, 32):  # 16 lost: the counter's step says 1, the freshness moved 17
        host.sign_current_cmd(command(k % 16))
    assert not drive.verify_current_cmd(host.sign_current_cmd(command(0)))


def test_freshness_counts_up_from_the_alive_counter_and_never_wraps() -> None:
    fresh = FreshnessCounter()
    assert [fresh.next(c % 16) for c in range(5, 40)] == list(range(5, 40))
    assert fresh.next(3) == 51  # a gap: the next value with those low bits
    fresh.value = FRESHNESS_MAX - 1
    assert fresh.next(15) == FRESHNESS_MAX
    assert fresh.next(0) == -1  # used up: the session must end
    win = FreshnessWindow()
    assert win.candidate(9) == 9
    win.last = 9
    assert win.candidate(9) == -1 and win.candidate(10) == 10 and win.candidate(8) == 24
    win.last = FRESHNESS_MAX
    assert win.candidate(0) == -1


# -- key files ----------------------------------------------------------------------------

def test_keygen_writes_a_private_key_and_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "rig.key"
    key = write_key(path)
    assert len(key) == KEY_BYTES and read_key(path) == key
    assert path.read_text() == key.hex() + "\n"
    if os.name == "posix":
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    with pytest.raises(KeyFileError, match=r"refusing to overwrite.*--force"):
        write_key(path)
    assert read_key(path) == key
    new = write_key(path, force=True)
    assert new != key and read_key(path) == new
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.key"]  # no temporary left
    with pytest.raises(KeyFileError, match="does not exist"):
        write_key(tmp_path / "missing" / "rig.key")


def _key_file(tmp_path: Path, text: str | bytes, mode: int = 0o600) -> Path:
    path = tmp_path / "k.key"
    if isinstance(text, str):
        path.write_text(text)
    else:
        path.write_bytes(text)
    path.chmod(mode)
    return path


@pytest.mark.parametrize(("text", "message"), [
    ("", "is empty"),
    ("00ff" * 8, "holds a 16-byte key"),
    ("zz" * 32, "not hex text"),
    (b"\xff" * 64, "non-ASCII"),
    ("00" * 32, "all zeros"),
])
def test_bad_key_files_say_what_is_wrong(tmp_path: Path, text: str | bytes,
                                         message: str) -> None:
    path = _key_file(tmp_path, text)
    with pytest.raises(KeyFileError, match=message) as info:
        read_key(path)
    assert str(path) in str(info.value) and "hil keygen" in str(info.value)


def test_a_missing_key_file_or_a_folder_says_so(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="does not exist: make one with `hil keygen"):
        read_key(tmp_path / "nope.key")
    with pytest.raises(KeyFileError, match="not a regular file"):
        read_key(tmp_path)


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644])
def test_a_key_others_can_read_is_refused(tmp_path: Path, mode: int) -> None:
    path = _key_file(tmp_path, KEY.hex(), mode)
    with pytest.raises(KeyFileError, match=r"group or others.*chmod 600"):
        read_key(path)
    path.chmod(0o600)
    assert read_key(path) == KEY
    assert read_key(_key_file(tmp_path, f"  {KEY.hex().upper()}\n\n", 0o400)) == KEY

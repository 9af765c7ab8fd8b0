"""Micro-benchmarks of the hot-path codecs and of authentication, for ``hil bench``.

Each figure is the median over ``repeats`` batches of the mean time per call within a
batch of ``batch`` calls, measured with ``time.perf_counter_ns``; it includes the
Python call overhead a caller pays. No test asserts on these numbers (timing depends on
the machine); the budget is 3 µs per encode or decode.
"""

from __future__ import annotations

import hmac
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

from drivers.codec import (
    decode_current_cmd,
    decode_drive_session,
    decode_drive_status,
    decode_encoder,
    decode_estop,
    decode_estop_host,
    decode_sync,
    encode_current_cmd,
    encode_drive_session,
    encode_drive_status,
    encode_encoder,
    encode_estop,
    encode_sync,
)
from drivers.frames import FrameReceiver, FrameTransmitter
from drivers.protocol import (
    CURRENT_CMD_DATA_ID,
    ESTOP_BUTTON_ID,
    ESTOP_HOST_ID,
    DriveState,
    EstopReason,
    EstopSource,
)
from drivers.secoc import KEY_BYTES, Authenticator, CommandVerifier, HostAuth


def _time_calls(fn: Callable[..., Any], args: Sequence[Any], batch: int, repeats: int) -> float:
    """Median µs per call of ``fn(*args)``."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        for _ in range(batch):
            fn(*args)
        samples.append((time.perf_counter_ns() - start) / batch / 1000.0)
    return statistics.median(samples)


def _time_receive(batch: int, repeats: int) -> float:
    """Median µs per ``FrameReceiver.receive`` of a good ENCODER frame (full path)."""
    tx = FrameTransmitter()
    # 16 consecutive frames cycle through every alive counter, so each is accepted.
    frames = [tx.encoder(0, k, 1234, -56789)[0] for k in range(16)]
    rx = FrameReceiver(["ENCODER"])
    receive = rx.receive
    samples = []
    for repeat in range(repeats):
        # Continue the counter sequence across batches so no frame looks like a jump.
        offset = repeat * batch
        start = time.perf_counter_ns()
        for k in range(offset, offset + batch):
            receive(frames[k & 15])
        samples.append((time.perf_counter_ns() - start) / batch / 1000.0)
    if rx.health.rejected:
        raise AssertionError(f"benchmark frames were rejected: {rx.health.as_dict()}")
    return statistics.median(samples)


def codec_timings(batch: int = 2000, repeats: int = 15) -> dict[str, float]:
    """Measure every encode and decode, and the full ENCODER receive path.

    Args:
        batch: calls per timed batch.
        repeats: batches per operation; the median is reported.

    Returns:
        Median µs per call, keyed ``"encode_<message>"``, ``"decode_<message>"`` (the
        e-stops: ``encode_estop``, ``decode_estop`` for ESTOP_BUTTON/ESTOP_DRIVE and
        ``decode_estop_host``) and ``"receive_encoder"`` (frame type, ID dispatch, DLC,
        CRC, counter, decode).

    Raises:
        ValueError: if ``batch`` or ``repeats`` is below 1.
    """
    if batch < 1 or repeats < 1:
        raise ValueError(f"batch and repeats must be >= 1, got {batch!r}, {repeats!r}")
    encoder, _ = encode_encoder(3, 0, 17, 1234, -56789)
    current, _ = encode_current_cmd(3, True, False, False, -1500)
    status, _ = encode_drive_status(3, DriveState.OPERATION_ENABLED, 0, 1480)
    estop, _ = encode_estop(ESTOP_BUTTON_ID, 3, EstopSource.BUTTON, EstopReason.BUTTON)
    estop_host, _ = encode_estop(ESTOP_HOST_ID, 3, EstopSource.HOST, EstopReason.THETA_LIMIT)
    session, _ = encode_drive_session(3, 0x12345678)
    cases: dict[str, tuple[Callable[..., Any], tuple[Any, ...]]] = {
        "encode_sync": (encode_sync, (17,)),
        "decode_sync": (decode_sync, (encode_sync(17),)),
        "encode_encoder": (encode_encoder, (3, 0, 17, 1234, -56789)),
        "decode_encoder": (decode_encoder, (encoder,)),
        "encode_current_cmd": (encode_current_cmd, (3, True, False, False, -1500)),
        "decode_current_cmd": (decode_current_cmd, (current,)),
        "encode_drive_status": (
            encode_drive_status,
            (3, int(DriveState.OPERATION_ENABLED), 0, 1480),
        ),
        "decode_drive_status": (decode_drive_status, (status,)),
        "encode_estop": (encode_estop, (ESTOP_HOST_ID, 3, 1, 2)),
        "decode_estop": (decode_estop, (estop,)),
        "decode_estop_host": (decode_estop_host, (estop_host,)),
        "encode_drive_session": (encode_drive_session, (3, 0x12345678)),
        "decode_drive_session": (decode_drive_session, (session,)),
    }
    result = {name: _time_calls(fn, args, batch, repeats) for name, (fn, args) in cases.items()}
    result["receive_encoder"] = _time_receive(batch, repeats)
    return result


def auth_timings(batch: int = 2000, repeats: int = 15) -> dict[str, float]:
    """Measure what authentication costs per frame (:mod:`drivers.secoc`).

    Args:
        batch: calls per timed batch.
        repeats: batches per operation; the median is reported.

    Returns:
        Median µs per frame, keyed ``"sign_current_cmd"`` (the host: freshness, tag and
        the CRC again, on an encoded 8-byte payload), ``"verify_current_cmd"`` (the
        drive: freshness window, tag, constant-time compare), ``"tag"`` (the tag alone:
        two copies of precomputed SHA-256 states) and ``"tag_hmac_new"`` (the same tag
        with a fresh ``hmac.new`` per frame, the stdlib's one-shot way, for comparison).

    Raises:
        ValueError: if ``batch`` or ``repeats`` is below 1.
    """
    if batch < 1 or repeats < 1:
        raise ValueError(f"batch and repeats must be >= 1, got {batch!r}, {repeats!r}")
    key = bytes(range(1, KEY_BYTES + 1))
    nonce = 0x12345678
    payloads = [encode_current_cmd(k, True, False, False, -1500)[0] for k in range(16)]
    host = HostAuth(key)
    host.learn(nonce)
    sign = host.sign_current_cmd

    def time_sign() -> float:
        samples = []
        for repeat in range(repeats):
            offset = repeat * batch
            start = time.perf_counter_ns()
            for k in range(offset, offset + batch):
                sign(payloads[k & 15])
            samples.append((time.perf_counter_ns() - start) / batch / 1000.0)
        return statistics.median(samples)

    # the frames the drive verifies, in order (each fresh once), signed beforehand
    signer = HostAuth(key)
    signer.learn(nonce)
    frames = [bytearray(signer.sign_current_cmd(payloads[k & 15]))
              for k in range(batch * repeats)]
    verifier = CommandVerifier(key, nonce)
    verify = verifier.verify_current_cmd

    def time_verify() -> float:
        samples = []
        for repeat in range(repeats):
            chunk = frames[repeat * batch:(repeat + 1) * batch]
            start = time.perf_counter_ns()
            for data in chunk:
                verify(data)
            samples.append((time.perf_counter_ns() - start) / batch / 1000.0)
        return statistics.median(samples)

    result = {"sign_current_cmd": time_sign(), "verify_current_cmd": time_verify()}
    if verifier.bad_tag or verifier.not_fresh:
        raise AssertionError(f"benchmark frames did not verify: {verifier.as_dict()}")
    ctx = Authenticator(key).context(CURRENT_CMD_DATA_ID, nonce)
    body = payloads[3][1:4]
    result["tag"] = _time_calls(ctx.tag, (12345, body), batch, repeats)
    message = bytes((0x10, 0xA2)) + nonce.to_bytes(4, "little") + (12345).to_bytes(4, "little") \
        + body

    def one_shot() -> bytes:
        return hmac.new(key, message, "sha256").digest()[:4]

    result["tag_hmac_new"] = _time_calls(one_shot, (), batch, repeats)
    return result

"""Micro-benchmarks of the hot-path codecs, for the project's ``hil bench`` command.

Each figure is the median over ``repeats`` batches of the mean time per call within a
batch of ``batch`` calls, measured with ``time.perf_counter_ns``; it includes the
Python call overhead a caller pays. No test asserts on these numbers (timing depends on
the machine); the budget is 3 µs per encode or decode.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

from drivers.codec import (
    decode_current_cmd,
    decode_drive_status,
    decode_encoder,
    decode_estop,
    decode_sync,
    encode_current_cmd,
    encode_drive_status,
    encode_encoder,
    encode_estop,
    encode_sync,
)
from drivers.frames import FrameReceiver, FrameTransmitter
from drivers.protocol import ESTOP_HOST_ID, DriveState, EstopReason, EstopSource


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
        Median µs per call, keyed ``"encode_<message>"``, ``"decode_<message>"`` and
        ``"receive_encoder"`` (frame type, ID dispatch, DLC, CRC, counter, decode).

    Raises:
        ValueError: if ``batch`` or ``repeats`` is below 1.
    """
    if batch < 1 or repeats < 1:
        raise ValueError(f"batch and repeats must be >= 1, got {batch!r}, {repeats!r}")
    encoder, _ = encode_encoder(3, 0, 17, 1234, -56789)
    current, _ = encode_current_cmd(3, True, False, False, -1500)
    status, _ = encode_drive_status(3, DriveState.OPERATION_ENABLED, 0, 1480)
    estop, _ = encode_estop(ESTOP_HOST_ID, 3, EstopSource.HOST, EstopReason.THETA_LIMIT)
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
    }
    result = {name: _time_calls(fn, args, batch, repeats) for name, (fn, args) in cases.items()}
    result["receive_encoder"] = _time_receive(batch, repeats)
    return result

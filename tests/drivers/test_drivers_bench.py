"""The codec benchmark runs and reports every operation (no timing assertions)."""

from __future__ import annotations

import math

import pytest

from drivers.bench import auth_timings, codec_timings

MESSAGES = ["sync", "encoder", "current_cmd", "drive_status", "estop", "drive_session"]


def test_codec_timings_reports_every_encode_and_decode() -> None:
    timings = codec_timings(batch=20, repeats=3)
    expected = {f"{op}_{m}" for op in ("encode", "decode") for m in MESSAGES}
    expected |= {"receive_encoder", "decode_estop_host"}
    assert set(timings) == expected
    assert all(math.isfinite(v) and v > 0 for v in timings.values())


def test_codec_timings_refuses_empty_batches() -> None:
    with pytest.raises(ValueError, match="batch and repeats"):
        codec_timings(batch=0)


def test_auth_timings_report_sign_verify_and_the_tag() -> None:
    timings = auth_timings(batch=20, repeats=3)
    assert set(timings) == {"sign_current_cmd", "verify_current_cmd", "tag", "tag_hmac_new"}
    assert all(math.isfinite(v) and v > 0 for v in timings.values())
    with pytest.raises(ValueError, match="batch and repeats"):
        auth_timings(repeats=0)

"""Run-log codec properties: any record of plain values becomes valid JSON, NaN → null."""

from __future__ import annotations

import json
import math
from typing import Any, NamedTuple

from hypothesis import given
from hypothesis import strategies as st

from hil.schemas import ChannelCodec, ChannelSpec, Field, Kind

SPEC = ChannelSpec(
    "/test", "test.Record", "every kind once",
    (
        Field("stamp", Kind.TIME),
        Field("f", Kind.NUMBER, "a float, m"),
        Field("i", Kind.INTEGER),
        Field("b", Kind.BOOLEAN),
        Field("s", Kind.STRING),
        Field("h", Kind.HEX),
        Field("lv", Kind.LEVEL),
    ),
    constants=(("source", "test"),),
)
CODEC = ChannelCodec(SPEC)


class Rec(NamedTuple):
    f: float
    i: int
    b: bool
    s: str
    h: bytes
    lv: int


class Reordered(NamedTuple):  # same names, another order: must be read by name
    lv: int
    h: bytes
    s: str
    b: bool
    i: int
    f: float
    extra: float = 0.0


def _parse(data: bytes) -> dict[str, Any]:
    # Strict JSON: the standard token set only (no NaN/Infinity).
    def bad(token: str) -> None:
        raise AssertionError(f"non-standard JSON token {token}")

    obj: dict[str, Any] = json.loads(data.decode("utf-8"), parse_constant=bad)
    return obj


records = st.builds(
    Rec,
    f=st.floats(allow_nan=True, allow_infinity=True),
    i=st.integers(-(2**63), 2**63 - 1),
    b=st.booleans(),
    s=st.text(),
    h=st.binary(max_size=64),
    lv=st.integers(0, 5),
)


@given(records, st.integers(0, 2**63 - 1))
def test_any_record_encodes_to_strict_json(rec: Rec, t_ns: int) -> None:
    for form in (rec, tuple(rec), rec._asdict(),
                 Reordered(rec.lv, rec.h, rec.s, rec.b, rec.i, rec.f)):
        obj = _parse(CODEC.encode(t_ns, form))
        assert obj["f"] == (rec.f if math.isfinite(rec.f) else None)
        assert obj["i"] == rec.i and obj["b"] is rec.b and obj["s"] == rec.s
        assert bytes.fromhex(obj["h"]) == rec.h
        assert obj["lv"] == rec.lv
        assert obj["stamp"] == {"sec": t_ns // 10**9, "nsec": t_ns % 10**9}
        assert obj["source"] == "test"
        assert set(obj) == set(SPEC.json_schema()["properties"])


def test_object_records_are_read_by_attribute() -> None:
    class Obj:
        f, i, b, s, h, lv = 1.0, 2, True, "x", b"\x00", 40

    obj = _parse(CODEC.encode(5, Obj()))
    assert obj["lv"] == 4 and obj["h"] == "00"


def test_numpy_floats_and_ints_are_plain_json() -> None:
    import numpy as np

    obj = _parse(CODEC.encode(0, (np.float64("nan"), np.int64(3), np.bool_(True), "s",
                                  b"", 2)))
    assert obj["f"] is None and obj["i"] == 3 and obj["b"] is True

"""Run-log codec properties: any record of plain values becomes valid JSON, NaN → null."""

from __future__ import annotations

import json
import math
from enum import Enum, IntEnum
from typing import Any, NamedTuple

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.runlog.channels import ChannelSpec, Field, Kind, channel_table
from hil.runlog.encode import ChannelCodec

NAN, INF = math.nan, math.inf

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


@pytest.mark.slow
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


# --- the generated encoders against the reference (dict + json.dumps) --------------------


class Colour(IntEnum):
    RED = 0
    GREEN = 7


class Phase(Enum):
    ARMING = "arming"


def _numpy_values() -> st.SearchStrategy[Any]:
    import numpy as np

    return st.one_of(
        st.floats(width=64).map(np.float64),
        st.floats(width=32).map(np.float32),
        st.integers(-(2**62), 2**62).map(np.int64),
        st.booleans().map(np.bool_),
    )


_ANY_NUMBERISH = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.none(),
    st.booleans(),
    st.sampled_from(list(Colour)),
    _numpy_values(),
)

#: Values per field kind: the plain type the fast path expects, and what else may come.
VALUES: dict[Kind, st.SearchStrategy[Any]] = {
    Kind.NUMBER: _ANY_NUMBERISH,
    Kind.INTEGER: st.one_of(st.integers(-(2**70), 2**70), st.none(), st.booleans(),
                            st.sampled_from(list(Colour)), _numpy_values(), st.floats()),
    Kind.BOOLEAN: st.one_of(st.booleans(), st.integers(), st.none(), st.floats()),
    Kind.STRING: st.one_of(st.text(), st.sampled_from([*Colour, *Phase]), st.integers(),
                           st.floats()),
    Kind.HEX: st.one_of(st.binary(max_size=16), st.binary(max_size=16).map(bytearray),
                        st.text(max_size=8)),
    Kind.LEVEL: st.one_of(st.integers(0, 60), st.sampled_from(["warning", "CRITICAL", "x"])),
}

MIXED = ChannelSpec(
    "/mixed", "test.Mixed", "kinds in an odd order, twice",
    (
        Field("n1", Kind.NUMBER), Field("b1", Kind.BOOLEAN), Field("t", Kind.TIME),
        Field("i1", Kind.INTEGER), Field("s1", Kind.STRING), Field("h1", Kind.HEX),
        Field("n2", Kind.NUMBER), Field("lv", Kind.LEVEL), Field("i2", Kind.INTEGER),
        Field("b2", Kind.BOOLEAN), Field("s2", Kind.STRING), Field("h2", Kind.HEX),
    ),
    constants=(("c_str", "x"), ("c_int", 3), ("c_bool", False)),
)
MIXED_CODEC = ChannelCodec(MIXED)


def _record_for(spec: ChannelSpec) -> st.SearchStrategy[tuple[Any, ...]]:
    return st.tuples(*[VALUES[f.kind] for f in spec.fields if f.kind is not Kind.TIME])


def _reference(codec: ChannelCodec, t_ns: int, rec: tuple[Any, ...]) -> Any:
    """The reference message, or the exception type it raises."""
    try:
        return _parse(codec.encode_reference(t_ns, rec))
    except (ValueError, TypeError, OverflowError, UnicodeEncodeError) as e:
        return type(e)


def _check_generated(codec: ChannelCodec, t_ns: int, rec: tuple[Any, ...]) -> None:
    ref = _reference(codec, t_ns, rec)
    for enc in codec.encoders():
        if isinstance(ref, type):
            with pytest.raises(Exception):  # noqa: B017 - the same records fail either way
                enc(rec, t_ns)
        else:
            assert _parse(enc(rec, t_ns)) == ref, enc


@settings(max_examples=400)
@given(_record_for(MIXED), st.integers(0, 2**63 - 1))
def test_generated_encoders_match_the_reference(rec: tuple[Any, ...], t_ns: int) -> None:
    _check_generated(MIXED_CODEC, t_ns, rec)


@settings(max_examples=200)
@given(st.tuples(*([st.floats(allow_nan=True, allow_infinity=True)] * 14), st.booleans()))
def test_controller_encoder_matches_the_reference(rec: tuple[Any, ...]) -> None:
    codec = ChannelCodec(channel_table()["/controller"])
    _check_generated(codec, 0, rec)
    assert _parse(codec.encode_values(rec, 0)) == codec.to_json_obj(0, rec)


def test_plain_records_take_the_fast_path() -> None:
    codec = ChannelCodec(channel_table()["/measurement"])
    rec = (0.01, NAN, -0.2, INF, 10, -20, 0, 1, 2, True, False, 0.5, -0.5)
    calls: list[object] = []
    fast, slow = codec.encoders()

    def spy(r: tuple[Any, ...], t: int) -> bytes:
        calls.append(r)
        return slow(r, t)

    fast.__globals__["slow"] = spy
    try:
        codec.encode_values(rec, 0)
        assert calls == [], "plain floats, ints and bools (and NaN) stay on the fast path"
        codec.encode_values((0.01, NAN, -0.2, INF, 10.0, -20, 0, 1, 2, True, False, 0.5,
                             -0.5), 0)
        assert len(calls) == 1, "a float in an INTEGER field takes the slow path"
    finally:
        fast.__globals__["slow"] = slow


def test_wrong_length_is_a_clear_error() -> None:
    codec = ChannelCodec(channel_table()["/timing"])
    with pytest.raises(ValueError, match="record has 2 values, the channel has 8 fields"):
        codec.encode(0, (1, 2.0))
    with pytest.raises(ValueError):
        codec.encode_values((1, 2.0), 0)


@pytest.mark.parametrize("name", ['a"b', "a\\b", "{x}", "a'b", "ü", "%s", "\n"])
def test_odd_field_names_and_constants_are_escaped(name: str) -> None:
    spec = ChannelSpec("/odd", "odd", "", (Field(name, Kind.NUMBER), Field("s", Kind.STRING)),
                       constants=((name + "c", name),))
    codec = ChannelCodec(spec)
    got = _parse(codec.encode_values((1.5, name), 0))
    assert got == {name: 1.5, "s": name, name + "c": name}


def test_empty_channels() -> None:
    assert _parse(ChannelCodec(ChannelSpec("/e", "e", "", ())).encode(0, ())) == {}
    only = ChannelSpec("/c", "c", "", (), constants=(("k", 1),))
    assert _parse(ChannelCodec(only).encode(0, ())) == {"k": 1}
    stamp = ChannelSpec("/t", "t", "", (Field("at", Kind.TIME),))
    assert _parse(ChannelCodec(stamp).encode(3 * 10**9 + 4, ())) == {
        "at": {"sec": 3, "nsec": 4}}


def test_plain_values_encode_the_same() -> None:
    import numpy as np

    rec = (np.float64(0.5), np.True_, Colour.GREEN, Phase.ARMING, bytearray(b"\x01"),
           None, "warning", np.int64(4), 0, Colour.RED, b"\xff")
    plain = MIXED_CODEC.plain(rec)
    assert all(type(v) in (float, int, bool, str, type(None)) for v in plain)
    assert _parse(MIXED_CODEC.encode(7, plain)) == _parse(MIXED_CODEC.encode(7, rec))


PLAIN: dict[Kind, st.SearchStrategy[Any]] = {
    Kind.NUMBER: st.floats(allow_nan=True, allow_infinity=True),
    Kind.INTEGER: st.integers(-(2**70), 2**70),
    Kind.BOOLEAN: st.booleans(),
    Kind.STRING: st.text(),
    Kind.HEX: st.binary(max_size=16),
    Kind.LEVEL: st.integers(0, 5),
}


@settings(max_examples=300)
@given(st.tuples(*[PLAIN[f.kind] for f in MIXED.fields if f.kind is not Kind.TIME]),
       st.integers(0, 2**63 - 1))
def test_generated_fast_path_matches_the_reference(rec: tuple[Any, ...], t_ns: int) -> None:
    _check_generated(MIXED_CODEC, t_ns, rec)

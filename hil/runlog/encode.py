"""The run log's JSON encoders: a record of a channel → its JSON message, by field name.

A :class:`ChannelCodec` per channel turns records into messages with no per-channel
code: the field names, their order and their kinds come from the channel's
:class:`~hil.runlog.channels.ChannelSpec` (:mod:`hil.runlog.channels` says what each
kind becomes in JSON). The writer process encodes with the generated encoders of
:func:`compile_encoders`; :meth:`ChannelCodec.to_json_obj` is the reference they are
tested against. The loop's process uses a codec only for :meth:`ChannelCodec.values`
(records that are not plain tuples) and :meth:`ChannelCodec.plain`, and never compiles.
"""

from __future__ import annotations

import json
import math
import operator
from collections.abc import Callable, Mapping
from enum import Enum
from typing import Any

from hil.runlog.channels import ChannelSpec, Kind, foxglove_level

JsonValue = None | bool | int | float | str | dict[str, Any] | list[Any]


# --- converters: record value → JSON value (the reference encoder's) -------------------


def _number(v: Any) -> float | int | None:
    if v is None:
        return None
    if type(v) is int:  # keep integers exact (counts passed to a NUMBER field)
        return v
    f = float(v)
    return f if math.isfinite(f) else None


def _integer(v: Any) -> int | None:
    return None if v is None else int(v)


def _boolean(v: Any) -> bool:
    return bool(v)


def _string(v: Any) -> str:
    if isinstance(v, Enum):
        return v.name
    return str(v)


def _hex(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, int):  # bytes(8) would be eight zero bytes, not a payload
        raise TypeError(f"payload bytes expected, got the int {v!r}")
    return bytes(v).hex()


CONVERTERS: dict[Kind, Callable[[Any], JsonValue]] = {
    Kind.NUMBER: _number,
    Kind.INTEGER: _integer,
    Kind.BOOLEAN: _boolean,
    Kind.STRING: _string,
    Kind.HEX: _hex,
    Kind.LEVEL: foxglove_level,
}


_NS_PER_S = 1_000_000_000
_ENCODE = json.JSONEncoder(ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode

# --- the compiled encoders: record tuple → JSON bytes (run in the writer process) --------
#
# Each channel gets two small generated functions, ``fast(values, log_time_ns)`` and
# ``slow(values, log_time_ns)``. ``fast`` checks the exact type of every typed field
# (float for NUMBER, int for INTEGER, str for STRING, bytes for HEX) and, when they all
# match, renders the message with one f-string: no dict, no ``json.dumps``, one
# finiteness test per number (``v - v == 0.0`` is False for NaN and ±inf). Anything else
# (None, numpy scalars, Enums, ints in a NUMBER field, bytearray, ...) goes to ``slow``,
# which converts field by field with the same rules as :meth:`ChannelCodec.to_json_obj`.
# Most of what remains is CPython's float repr (shortest round-trip digits, as
# ``json.dumps`` writes them), about 0.2-0.4 µs per float on this project's machines.


def _j_number(v: Any) -> str:
    if v is None:
        return "null"
    if type(v) is int:
        return str(v)
    f = float(v)
    return repr(f) if f - f == 0.0 else "null"


def _j_integer(v: Any) -> str:
    return "null" if v is None else str(int(v))


def _j_boolean(v: Any) -> str:
    return "true" if v else "false"


def _j_string(v: Any) -> str:
    return _json_str(v if type(v) is str else _string(v))


def _j_hex(v: Any) -> str:
    if isinstance(v, str):
        return _json_str(v)
    if isinstance(v, int):  # bytes(8) would be eight zero bytes, not a payload
        raise TypeError(f"payload bytes expected, got the int {v!r}")
    return '"' + bytes(v).hex() + '"'


def _j_level(v: Any) -> str:
    return str(foxglove_level(v))


_json_str: Callable[[str], str] = json.encoder.encode_basestring


class _Null:
    """Stands in for a non-finite number in a generated f-string: its repr is ``null``."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "null"

_SLOW_CONVERTERS: dict[Kind, str] = {
    Kind.NUMBER: "_jn", Kind.INTEGER: "_ji", Kind.BOOLEAN: "_jb", Kind.STRING: "_js",
    Kind.HEX: "_jh", Kind.LEVEL: "_jl",
}
_GEN_GLOBALS: dict[str, Any] = {
    "_jn": _j_number, "_ji": _j_integer, "_jb": _j_boolean, "_js": _j_string,
    "_jh": _j_hex, "_jl": _j_level, "_json_str": _json_str, "_NS": _NS_PER_S,
    "_null": _Null(),
}
# The exact type a field must have for the fast path (BOOLEAN and LEVEL take anything).
_FAST_TYPE: dict[Kind, str] = {
    Kind.NUMBER: "_f", Kind.INTEGER: "_i", Kind.STRING: "_s", Kind.HEX: "_b",
}


def _lit(text: str) -> str:
    """``text`` as the literal part of a single-quoted Python f-string."""
    return (text.replace("\\", "\\\\").replace("'", "\\'")
            .replace("{", "{{").replace("}", "}}"))


def _key(name: str) -> str:
    return json.dumps(name, ensure_ascii=True) + ":"


def _fast_expr(kind: Kind, v: str) -> str:
    if kind is Kind.NUMBER:  # ``!r`` is float.__repr__ (``format(v, "")`` is twice as slow)
        return f"{{({v} if {v} - {v} == 0.0 else _null)!r}}"
    if kind is Kind.INTEGER:
        return f"{{{v}}}"
    if kind is Kind.BOOLEAN:
        return f'{{"true" if {v} else "false"}}'
    if kind is Kind.STRING:
        return f"{{_json_str({v})}}"
    if kind is Kind.HEX:
        return f'"{{{v}.hex()}}"'
    assert kind is Kind.LEVEL, kind
    return f"{{_jl({v})}}"


def compile_encoders(spec: ChannelSpec) -> tuple[
    Callable[[tuple[Any, ...], int], bytes], Callable[[tuple[Any, ...], int], bytes]
]:
    """The channel's generated ``(fast, slow)`` encoders: ``f(values, log_time_ns)``.

    ``values`` is a tuple of the record fields in order (:attr:`ChannelSpec.record_fields`);
    a wrong length raises ValueError. ``fast`` falls back to ``slow`` by itself when a value
    is not of the plain type its kind expects, so ``fast`` is the one to call.
    """
    names = [f"v{i}" for i in range(len(spec.record_fields))]
    unpack = (", ".join(names) + ",") if names else "()"
    fast_parts: list[str] = []
    slow_parts: list[str] = []
    guards: list[str] = []
    sep = "{"
    it = iter(names)
    for f in spec.fields:
        head = _lit(sep + _key(f.name))
        sep = ","
        if f.kind is Kind.TIME:
            part = head + _lit('{"sec":') + "{_sec}" + _lit(',"nsec":') + "{_nsec}" + _lit("}")
            fast_parts.append(part)
            slow_parts.append(part)
            continue
        v = next(it)
        fast_parts.append(head + _fast_expr(f.kind, v))
        slow_parts.append(head + f"{{{_SLOW_CONVERTERS[f.kind]}({v})}}")
        if f.kind in _FAST_TYPE:
            guards.append(f"_t({v}) is {_FAST_TYPE[f.kind]}")
    for k, c in spec.constants:
        part = _lit(sep + _key(k) + json.dumps(c, ensure_ascii=True))
        sep = ","
        fast_parts.append(part)
        slow_parts.append(part)
    tail = _lit("{}") if sep == "{" else _lit("}")
    fast_body = "".join(fast_parts) + tail
    slow_body = "".join(slow_parts) + tail
    timing = "    _sec, _nsec = divmod(t, _NS)\n" if spec.time_fields else ""
    guard = " and ".join(guards) or "True"
    src = (
        "def slow(r, t):\n"
        f"    {unpack} = r\n"
        f"{timing}"
        f"    return f'{slow_body}'.encode()\n"
        "def fast(r, t, _t=type, _f=float, _i=int, _s=str, _b=bytes):\n"
        f"    {unpack} = r\n"
        f"    if not ({guard}):\n"
        "        return slow(r, t)\n"
        f"{timing}"
        f"    return f'{fast_body}'.encode()\n"
    )
    ns = dict(_GEN_GLOBALS)
    exec(compile(src, f"<hil.runlog.encode encoder {spec.topic}>", "exec"), ns)
    return ns["fast"], ns["slow"]


class ChannelCodec:
    """Turns records of one channel into JSON messages, by the spec's field names.

    A record is one of:

    * a plain tuple, or a NamedTuple whose ``_fields`` equal the spec's record fields:
      taken by position (the fast path is a plain ``tuple`` of plain ``float``/``int``/
      ``bool``/``str``/``bytes`` values in field order);
    * another NamedTuple or any object: taken by attribute name (so a python-can
      ``Message`` or a NamedTuple with extra fields can be logged as it is);
    * a mapping: taken by key.

    :meth:`values` turns any of them into the plain tuple; :meth:`encode_values` encodes
    that tuple with the channel's generated encoder (:func:`compile_encoders`).
    :meth:`to_json_obj` is the reference the generated encoders are tested against.
    """

    def __init__(self, spec: ChannelSpec) -> None:
        self.spec = spec
        self.names = spec.record_fields
        convs = [CONVERTERS[f.kind] for f in spec.fields if f.kind is not Kind.TIME]
        self._pairs = tuple(zip(self.names, convs, strict=True))
        self._time = spec.time_fields
        self._const = dict(spec.constants)
        self._getter = operator.attrgetter(*self.names) if self.names else None
        self._positional: dict[type, bool] = {tuple: True}
        self._encoders: tuple[Callable[[tuple[Any, ...], int], bytes],
                              Callable[[tuple[Any, ...], int], bytes]] | None = None

    def encoders(self) -> tuple[Callable[[tuple[Any, ...], int], bytes],
                                Callable[[tuple[Any, ...], int], bytes]]:
        """The generated ``(fast, slow)`` encoders (:func:`compile_encoders`), compiled at
        the first call (~1 ms; a codec used only for :meth:`values` never compiles)."""
        if self._encoders is None:
            self._encoders = compile_encoders(self.spec)
        return self._encoders

    def encode_values(self, values: tuple[Any, ...], log_time_ns: int) -> bytes:
        """``values`` (the plain tuple of :meth:`values`) as compact UTF-8 JSON. A hot
        loop should call ``encoders()[0]`` directly (one call less)."""
        return self.encoders()[0](values, log_time_ns)

    def values(self, record: object) -> tuple[Any, ...]:
        """The record's field values as a tuple in field order.

        Raises:
            ValueError, KeyError, AttributeError, TypeError: the record does not fit the
                channel's fields.
        """
        names = self.names
        if isinstance(record, tuple):
            tp = type(record)
            pos = self._positional.get(tp)
            if pos is None:
                pos = tuple(getattr(tp, "_fields", ())) == names
                self._positional[tp] = pos
            if pos:
                if len(record) != len(names):
                    raise ValueError(
                        f"record has {len(record)} values, the channel has {len(names)} "
                        f"fields {names}"
                    )
                return record if tp is tuple else tuple(record)
        elif isinstance(record, Mapping):
            return tuple([record[n] for n in names])
        if self._getter is None:
            return ()
        got = self._getter(record)
        return (got,) if len(names) == 1 else tuple(got)

    def plain(self, values: tuple[Any, ...]) -> tuple[Any, ...]:
        """``values`` with every value made a JSON-ready builtin (None, bool, int, float,
        str); encoding the result gives the same message. For records that cannot be
        pickled as they are (e.g. an Enum of a ``__main__`` module)."""
        return tuple(c(v) for (_, c), v in zip(self._pairs, values, strict=True))

    def to_json_obj(self, log_time_ns: int, record: object) -> dict[str, Any]:
        """The message as a JSON-ready dict (NaN → None, bytes → hex, TIME filled).

        Raises:
            ValueError, KeyError, AttributeError, TypeError: the record does not fit the
                channel's fields.
        """
        out: dict[str, Any] = {
            n: c(v) for (n, c), v in zip(self._pairs, self.values(record), strict=True)
        }
        for name in self._time:
            out[name] = {"sec": log_time_ns // _NS_PER_S, "nsec": log_time_ns % _NS_PER_S}
        if self._const:
            out.update(self._const)
        return out

    def encode(self, log_time_ns: int, record: object) -> bytes:
        """The message as compact UTF-8 JSON (always valid JSON: no NaN), for any record
        form; equal, once parsed, to :meth:`to_json_obj`."""
        return self.encode_values(self.values(record), log_time_ns)

    def encode_reference(self, log_time_ns: int, record: object) -> bytes:
        """:meth:`to_json_obj` through ``json.dumps``: the slow reference encoder."""
        return _ENCODE(self.to_json_obj(log_time_ns, record)).encode()

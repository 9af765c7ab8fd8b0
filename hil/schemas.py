"""The run log's channel table: topic → JSON schema → record field names.

Every channel of the MCAP run log is one :class:`ChannelSpec` in :data:`CHANNELS`. A
spec lists its fields in record order; the writer turns a record (a tuple or NamedTuple
in that order, a mapping by field name, or any object with those attributes) into a JSON
object by the field names, with no per-channel code. Adding a channel is one entry.

Field kinds and their JSON form (:class:`Kind`):

* ``NUMBER``: a JSON number; NaN and ±inf become ``null`` (``json.dumps`` would emit the
  invalid token ``NaN``). The schema says ``"type": "number"``: Foxglove's JSON-schema
  parser rejects type unions such as ``["number", "null"]``, so ``null`` is documented in
  the description instead ("null = not a finite number"). Foxglove draws it as a gap.
* ``INTEGER``: a JSON integer (IntEnum/IntFlag values become plain ints), or ``null`` when
  not available.
* ``BOOLEAN``, ``STRING`` (an Enum is logged by its name).
* ``HEX``: bytes as a lower-case hex string (``"0a1b"``); plain ``"type": "string"``,
  since Foxglove accepts no content encoding but base64.
* ``LEVEL``: a ``foxglove.LogLevel`` (0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR,
  5 FATAL); Python ``logging`` levels are mapped (see :func:`foxglove_level`).
* ``TIME``: ``{"sec", "nsec"}``, filled by the writer from the message's log time. A TIME
  field is *not* part of the record.

Schemas are JSON Schema objects with ``"type": "object"``, ``properties`` and ``required``
(every field is always present), so Foxglove derives the plottable fields from them.
"""

from __future__ import annotations

import json
import logging
import math
import operator
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Any

from controller.contract import Command

JsonValue = None | bool | int | float | str | dict[str, Any] | list[Any]


class Kind(Enum):
    """How a record value is converted to JSON and declared in the schema."""

    NUMBER = "number"
    INTEGER = "integer"
    BOOLEAN = "boolean"
    STRING = "string"
    HEX = "hex"
    LEVEL = "level"
    TIME = "time"


class LogLevel(IntEnum):
    """``foxglove.LogLevel``: the values of ``foxglove.Log.level``."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


_LEVEL_NAMES = {
    "UNKNOWN": LogLevel.UNKNOWN,
    "DEBUG": LogLevel.DEBUG,
    "INFO": LogLevel.INFO,
    "WARN": LogLevel.WARNING,
    "WARNING": LogLevel.WARNING,
    "ERROR": LogLevel.ERROR,
    "FATAL": LogLevel.FATAL,
    "CRITICAL": LogLevel.FATAL,
}


def foxglove_level(level: object) -> int:
    """Map a log level to ``foxglove.LogLevel`` (an int 0..5).

    Args:
        level: a :class:`LogLevel`; an int 0..5 (taken as a foxglove level); an int >= 6
            (taken as a Python ``logging`` level: <= DEBUG → DEBUG, <= INFO → INFO,
            <= WARNING → WARNING, <= ERROR → ERROR, above → FATAL); or a level name
            (``"warning"``, ``"CRITICAL"``, ...).

    Returns:
        The foxglove level; UNKNOWN (0) for an unrecognised name.

    Raises:
        TypeError: for anything else (e.g. None or a float).
    """
    if isinstance(level, str):
        return int(_LEVEL_NAMES.get(level.strip().upper(), LogLevel.UNKNOWN))
    if isinstance(level, bool) or not isinstance(level, int):
        raise TypeError(f"log level {level!r}: expected an int or a level name")
    if 0 <= level <= 5:
        return int(level)
    if level <= logging.DEBUG:
        return int(LogLevel.DEBUG)
    if level <= logging.INFO:
        return int(LogLevel.INFO)
    if level <= logging.WARNING:
        return int(LogLevel.WARNING)
    if level <= logging.ERROR:
        return int(LogLevel.ERROR)
    return int(LogLevel.FATAL)


# --- converters: record value → JSON value (run on the writer thread) -------------------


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


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a channel's messages.

    Attributes:
        name: the JSON key, and the record's attribute name / position name.
        kind: how the value is converted and declared (:class:`Kind`).
        doc: description with the unit, e.g. ``"pendulum angle from upright, rad"``.
    """

    name: str
    kind: Kind
    doc: str = ""


_TIME_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}

_LEVEL_SCHEMA: dict[str, Any] = {
    "title": "foxglove.LogLevel",
    "oneOf": [
        {"title": lv.name, "const": int(lv), "description": f"{lv.name.capitalize()} log level"}
        for lv in LogLevel
    ],
}


def _field_schema(f: Field) -> dict[str, Any]:
    k = f.kind
    if k is Kind.NUMBER:
        s: dict[str, Any] = {"type": "number"}
        doc = f"{f.doc} (null = not a finite number)" if f.doc else "null = not a finite number"
        s["description"] = doc
        return s
    if k is Kind.INTEGER:
        s = {"type": "integer"}
    elif k is Kind.BOOLEAN:
        s = {"type": "boolean"}
    elif k is Kind.STRING:
        s = {"type": "string"}
    elif k is Kind.HEX:
        s = {"type": "string", "pattern": "^([0-9a-f]{2})*$"}
    elif k is Kind.LEVEL:
        s = json.loads(json.dumps(_LEVEL_SCHEMA))
    else:
        assert k is Kind.TIME, k
        s = json.loads(json.dumps(_TIME_SCHEMA))
    if f.doc:
        s["description"] = f.doc
    return s


@dataclass(frozen=True)
class ChannelSpec:
    """One channel of the run log.

    Attributes:
        topic: the MCAP topic, e.g. ``"/timing"``.
        schema_name: the schema's name (``foxglove.Log`` for Foxglove's log panel).
        description: what a message on this channel is.
        fields: the message fields; the non-TIME ones in record order.
        constants: key/value pairs added to every message (e.g. ``direction``).
    """

    topic: str
    schema_name: str
    description: str
    fields: tuple[Field, ...]
    constants: tuple[tuple[str, str | int | bool], ...] = field(default=())

    def __post_init__(self) -> None:
        names = [f.name for f in self.fields] + [k for k, _ in self.constants]
        assert len(set(names)) == len(names), f"{self.topic}: duplicate field names"
        assert self.topic.startswith("/"), self.topic

    @property
    def record_fields(self) -> tuple[str, ...]:
        """Names of the fields a record carries, in order (all but TIME fields)."""
        return tuple(f.name for f in self.fields if f.kind is not Kind.TIME)

    @property
    def time_fields(self) -> tuple[str, ...]:
        """Names of the TIME fields the writer fills from the log time."""
        return tuple(f.name for f in self.fields if f.kind is Kind.TIME)

    def json_schema(self) -> dict[str, Any]:
        """The channel's JSON Schema (encoding ``jsonschema``)."""
        props: dict[str, Any] = {f.name: _field_schema(f) for f in self.fields}
        for k, v in self.constants:
            t = "boolean" if isinstance(v, bool) else "integer" if isinstance(v, int) else "string"
            props[k] = {"type": t, "const": v}
        return {
            "title": self.schema_name,
            "description": self.description,
            "type": "object",
            "properties": props,
            "required": list(props),
        }

    def schema_bytes(self) -> bytes:
        """:meth:`json_schema` as UTF-8 JSON."""
        return json.dumps(self.json_schema(), ensure_ascii=False).encode()


_N, _I, _B, _S = Kind.NUMBER, Kind.INTEGER, Kind.BOOLEAN, Kind.STRING

# python-can ``Message`` attribute names, so a frame object can be logged as it is.
_CAN_FIELDS = (
    Field("timestamp", _N, "frame time, s since the epoch: received, python-can's (the"
          " virtual bus's wall clock, SocketCAN's kernel stamp); sent, the host's wall clock"
          " when the frame was handed to the bus"),
    Field("arbitration_id", _I, "CAN identifier"),
    Field("is_extended_id", _B, "29-bit identifier"),
    Field("dlc", _I, "data length code"),
    Field("data", Kind.HEX, "payload bytes, hex"),
    Field("is_error_frame", _B, "error frame"),
    Field("is_remote_frame", _B, "remote frame"),
)

_COMMAND_DOCS = {
    "u": "force on the cart from the controller, before limiting, N",
    "s1": "integral sliding surface s1 (9)",
    "s2": "integral sliding surface s2 (9)",
    "S_sosl1": "first-level surface S_sosl1 (10)",
    "S_sosl2": "first-level surface S_sosl2 (10)",
    "S": "second-level surface S (14)",
    "u_eq1": "equivalent control u_eq1 (11), N",
    "u_eq2": "equivalent control u_eq2 (12), N",
    "u_sw": "switching control u_sw (18), N",
    "n1_hat": "DOB disturbance estimate n1_hat (5), rad/s^2",
    "n2_hat": "DOB disturbance estimate n2_hat (5), m/s^2",
    "x2": "theta rate the law used (TD estimate or measured), rad/s",
    "x4": "cart rate the law used (TD estimate or measured), m/s",
    "denom": "a1*b1 + a2*b2 of (18)/(19), unguarded, 1/kg",
    "singular": "|denom| was below its guard floor",
}

_PY_KINDS = {"float": _N, "int": _I, "bool": _B, "str": _S}


def namedtuple_fields(nt: type[tuple[Any, ...]], docs: Mapping[str, str]) -> tuple[Field, ...]:
    """Fields for a NamedTuple, kinds from its annotations (float, int, bool, str).

    The controller's :class:`~controller.contract.Command` is logged this way, so a field
    added to the contract shows up in the log without touching this table.
    """
    hints = typing.get_type_hints(nt)
    out = []
    for name in nt._fields:  # type: ignore[attr-defined]
        kind = _PY_KINDS.get(getattr(hints[name], "__name__", ""), _N)
        out.append(Field(name, kind, docs.get(name, "")))
    return tuple(out)


CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec(
        "/can/rx", "hil.CanFrame", "A raw CAN frame received by the host",
        _CAN_FIELDS, constants=(("direction", "rx"),),
    ),
    ChannelSpec(
        "/can/tx", "hil.CanFrame", "A raw CAN frame sent by the host",
        _CAN_FIELDS, constants=(("direction", "tx"),),
    ),
    ChannelSpec(
        "/measurement", "hil.Measurement", "Encoder frame decoded to SI",
        (
            Field("theta", _N, "pendulum angle from upright, rad (+ leaning towards -x)"),
            Field("theta_dot", _N, "pendulum rate, rad/s: the supervisor's tracking"
                  " differentiator on theta (held when there is no sample)"),
            Field("x", _N, "cart position from track centre, m"),
            Field("x_dot", _N, "cart velocity, m/s: the supervisor's tracking"
                  " differentiator on x (held when there is no sample)"),
            Field("angle_counts", _I, "raw angle encoder counts"),
            Field("cart_counts", _I, "raw cart encoder counts"),
            Field("status", _I, "encoder status flags (drivers.protocol.EncoderStatus)"),
            Field("counter", _I, "E2E alive counter of the frame"),
            Field("cycle", _I, "SYNC cycle the frame answers"),
            Field("e2e_ok", _B, "this cycle's frame arrived and its alive counter and CRC"
                  " checks passed"),
            Field("stale", _B, "no valid sample this cycle (no frame, or its status flags"
                  " the sample); the values are the last good ones"),
        ),
    ),
    ChannelSpec(
        "/controller", "hil.ControllerCommand",
        "The controller's output each cycle: TD and DOB estimates, sliding variables "
        "(every field of controller.contract.Command)",
        namedtuple_fields(Command, _COMMAND_DOCS),
    ),
    ChannelSpec(
        "/command", "hil.Command", "The command before and after the supervisor's limits",
        (
            Field("force_cmd", _N, "force requested by the controller, N"),
            Field("force", _N, "force after limiting, N"),
            Field("current_cmd", _N, "current for force_cmd, force_cmd / K_f, A"),
            Field("current", _N, "current sent to the drive, A"),
            Field("limited", _B, "a limit changed the command this cycle"),
            Field("force_limit", _N, "force limit in force this cycle, N (a magnitude,"
                  " whatever the drive's sign)"),
            Field("current_limit", _N, "current limit in force this cycle, A"),
        ),
    ),
    ChannelSpec(
        "/supervisor/state", "hil.SupervisorState", "A supervisor state change",
        (
            Field("state", _S, "new state (DISCONNECTED, CHECKING, ..., ESTOP)"),
            Field("previous", _S, "state before the change"),
            Field("reason", _S, "why the state changed"),
            Field("cycle", _I, "cycle index k of the change"),
        ),
    ),
    ChannelSpec(
        "/supervisor/log", "foxglove.Log", "A log message",
        (
            Field("timestamp", Kind.TIME, "Timestamp of log message"),
            Field("level", Kind.LEVEL, "Log level"),
            Field("message", _S, "Log message"),
            Field("name", _S, "Process or node name"),
            Field("file", _S, "Filename"),
            Field("line", _I, "Line number in the file"),
        ),
    ),
    ChannelSpec(
        "/timing", "hil.Timing", "Loop timing of one cycle",
        (
            Field("cycle", _I, "cycle index k"),
            Field("period_us", _N, "time since the previous cycle's wake, us"),
            Field("jitter_us", _N, "wake lateness after the deadline, us"),
            Field("read_us", _N, "read phase (SYNC, encoder frame, decode), us"),
            Field("compute_us", _N, "update phase (estimate, control, supervise), us"),
            Field("write_us", _N, "write phase (command frame), us"),
            Field("overrun", _B, "the cycle ended after the next deadline"),
            Field("missed", _I, "whole periods skipped before this cycle"),
        ),
    ),
    ChannelSpec(
        "/truth/state", "hil.TruthState", "The virtual rig's true state",
        (
            Field("theta", _N, "true pendulum angle from upright, rad"),
            Field("theta_dot", _N, "true pendulum rate, rad/s"),
            Field("x", _N, "true cart position from track centre, m"),
            Field("x_dot", _N, "true cart velocity, m/s"),
            Field("force", _N, "force the drive applied to the cart, N"),
        ),
    ),
    ChannelSpec(
        "/truth/disturbance", "hil.TruthDisturbance",
        "The virtual rig's true disturbance, comparable with the DOB estimates",
        (
            Field("n1", _N, "true lumped disturbance on the pendulum channel, rad/s^2"),
            Field("n2", _N, "true lumped disturbance on the cart channel, m/s^2"),
        ),
    ),
)


def channel_table(specs: tuple[ChannelSpec, ...] = CHANNELS) -> dict[str, ChannelSpec]:
    """Topic → spec, checking that topics are unique.

    Raises:
        ValueError: if two specs share a topic.
    """
    out: dict[str, ChannelSpec] = {}
    for s in specs:
        if s.topic in out:
            raise ValueError(f"channel table: topic {s.topic!r} declared twice")
        out[s.topic] = s
    return out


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
    exec(compile(src, f"<hil.schemas encoder {spec.topic}>", "exec"), ns)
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

"""The run log's channel table: topic → JSON schema → record field names.

Every channel of the MCAP run log is one :class:`ChannelSpec` in :data:`CHANNELS`. A
spec lists its fields in record order; the writer turns a record (a tuple or NamedTuple
in that order, a mapping by field name, or any object with those attributes) into a JSON
object by the field names, with no per-channel code (:mod:`hil.runlog.encode`). Adding a
channel is one entry; its keyword-only record builder is generated from it
(:mod:`hil.runlog.records`).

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
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Any

from controller.contract import Command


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
            Field("theta_dot_model", _N, "pendulum rate, rad/s: the supervisor's force-fed"
                  " model observer (predicts without a sample)"),
            Field("x_dot_model", _N, "cart velocity, m/s: the supervisor's force-fed model"
                  " observer, which does not lag under hard acceleration (CART_SPEED and the"
                  " stopping distance judge it)"),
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



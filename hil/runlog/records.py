"""Log records built from named fields: one keyword-only builder per channel.

A record is a plain tuple of its channel's record fields in the channel's order: the
fast path from :meth:`RunLog.put <hil.runlog.RunLog.put>` to the writer's encoder (see
:mod:`hil.runlog.shipping`). Written as a tuple literal at the call site, its order is
checked only by its length, in the writer process, after the fact. The builders here
take every field by name and return that tuple::

    log.put("/measurement", t_ns, measurement(theta=theta, theta_dot=theta_dot, x=x, ...))

They are generated from :data:`~hil.runlog.channels.CHANNELS` when this module is first
imported, so the channel table stays the one place that names and orders the fields; for
``/truth/disturbance`` the builder is exactly::

    def truth_disturbance(*, n1, n2):
        return (n1, n2)

A missing, extra or misspelt keyword is a ``TypeError`` at the call (and
``tests/hil/test_log_records.py`` checks every ``put`` of the product against the table).
A keyword costs ~25 ns more than a position: a call of :func:`measurement` (11 fields when
measured, 13 now) takes ~0.4 µs on this project's 2-core VM against ~0.1 µs for the tuple
literal.

The builders: :func:`can_frame` (``/can/rx`` and ``/can/tx``, the same fields) and
:data:`can_frame_of` (from a python-can ``Message``, whose attribute names the channel's
fields are); :func:`measurement`, :func:`command`, :func:`supervisor_state`,
:func:`supervisor_log`, :func:`timing`, :func:`truth_state`, :func:`truth_disturbance`;
:func:`controller_record` (``/controller``, from a :class:`~controller.contract.Command`,
whose fields are the channel's); :data:`BUILDERS`, topic → builder. Each generated
builder's docstring lists its fields with their units.
"""

from __future__ import annotations

import keyword
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

from controller.contract import Command
from hil.runlog.channels import CHANNELS, ChannelSpec, Kind, channel_table

if TYPE_CHECKING:
    import can

#: A record builder: keyword arguments in, the plain record tuple out.
Builder = Callable[..., tuple[Any, ...]]

#: Builder names that are not the topic's path joined with ``_`` (``/truth/state`` →
#: ``truth_state``): the two CAN channels share one builder.
_NAMES = {"/can/rx": "can_frame", "/can/tx": "can_frame", "/controller": "controller_record"}

_TABLE = channel_table()


def builder_name(topic: str) -> str:
    """The name of ``topic``'s builder in this module, e.g. ``"supervisor_state"``."""
    return _NAMES.get(topic) or topic.strip("/").replace("/", "_")


def _doc(spec: ChannelSpec, topics: list[str]) -> str:
    fields = [f for f in spec.fields if f.kind is not Kind.TIME]
    lines = [f"A {' or '.join(topics)} record, the plain tuple of its fields in order.", "",
             "Args:"]
    lines += [f"    {f.name}: {f.doc or f.kind.value}" for f in fields]
    return "\n".join(lines)


def _generate(name: str, spec: ChannelSpec, topics: list[str]) -> Builder:
    """``def name(*, f1, f2, ...): return (f1, f2, ...)`` for the spec's record fields."""
    fields = spec.record_fields
    for f in fields:  # a field must be able to be a keyword
        assert f.isidentifier() and not keyword.iskeyword(f), (spec.topic, f)
    params = ", ".join(fields)
    src = (f"def {name}(*, {params}):\n    return ({params},)\n" if fields
           else f"def {name}():\n    return ()\n")
    ns: dict[str, Any] = {}
    exec(compile(src, f"<hil.runlog.records {name}>", "exec"), ns)
    fn: Builder = ns[name]
    fn.__module__ = __name__
    fn.__qualname__ = name
    fn.__doc__ = _doc(spec, topics)
    return fn


class FrameOf(Protocol):
    """The signature of :data:`can_frame_of`."""

    def __call__(self, msg: can.Message, timestamp: float | None = None) -> tuple[Any, ...]:
        """The record of ``msg``."""
        ...


_FRAME_OF_DOC = """A /can/rx or /can/tx record of a python-can frame (its payload as ``bytes``).

Args:
    msg: the frame.
    timestamp: the frame's time, s since the epoch; default ``msg.timestamp`` (a received
        frame's, python-can's). A sent frame passes the host's wall clock when it was
        handed to the bus.
"""


def _generate_frame_of(spec: ChannelSpec) -> FrameOf:
    """``can_frame_of(msg, timestamp=None)``: each field from the ``Message`` attribute of
    its name (``timestamp`` unless given; HEX fields as ``bytes``), in one tuple display
    (no call of :func:`can_frame`: this runs for every frame both ways)."""
    assert "timestamp" in spec.record_fields, spec.topic
    parts = []
    for f in spec.fields:
        if f.kind is Kind.TIME:
            continue
        if f.name == "timestamp":
            parts.append("msg.timestamp if timestamp is None else timestamp")
        elif f.kind is Kind.HEX:  # bytes, not the message's (reusable) bytearray
            parts.append(f"bytes(msg.{f.name})")
        else:
            parts.append(f"msg.{f.name}")
    src = f"def can_frame_of(msg, timestamp=None):\n    return ({', '.join(parts)},)\n"
    ns: dict[str, Any] = {}
    exec(compile(src, "<hil.runlog.records can_frame_of>", "exec"), ns)
    fn: FrameOf = ns["can_frame_of"]
    fn.__module__ = __name__
    fn.__doc__ = _FRAME_OF_DOC
    return fn


def controller_record(cmd: Command) -> tuple[Any, ...]:
    """A /controller record: every field of the controller's output, in order.

    Args:
        cmd: the :class:`~controller.contract.Command` of this cycle (its fields are the
            channel's, by construction of the table: asserted when this module loads).
    """
    return tuple(cmd)


assert Command._fields == _TABLE["/controller"].record_fields, (
    "the /controller channel's fields are not controller.contract.Command's")


def _builders() -> dict[str, Builder]:
    by_name: dict[str, list[ChannelSpec]] = {}
    for spec in CHANNELS:
        by_name.setdefault(builder_name(spec.topic), []).append(spec)
    out: dict[str, Builder] = {}
    for name, specs in by_name.items():
        assert len({s.record_fields for s in specs}) == 1, (
            f"{name}: {[s.topic for s in specs]} share a builder but not their fields")
        fn = (controller_record if name == "controller_record"
              else _generate(name, specs[0], [s.topic for s in specs]))
        out.update((s.topic, fn) for s in specs)
    return out


#: Topic → its record builder, for every channel of :data:`~hil.runlog.channels.CHANNELS`.
BUILDERS: dict[str, Builder] = _builders()

can_frame: Builder = BUILDERS["/can/rx"]
measurement: Builder = BUILDERS["/measurement"]
command: Builder = BUILDERS["/command"]
supervisor_state: Builder = BUILDERS["/supervisor/state"]
supervisor_log: Builder = BUILDERS["/supervisor/log"]
timing: Builder = BUILDERS["/timing"]
truth_state: Builder = BUILDERS["/truth/state"]
truth_disturbance: Builder = BUILDERS["/truth/disturbance"]

#: ``can_frame_of(msg, timestamp=None)``: a /can/rx or /can/tx record of a python-can frame.
can_frame_of: FrameOf = _generate_frame_of(_TABLE["/can/rx"])

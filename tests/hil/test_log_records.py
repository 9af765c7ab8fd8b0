"""Log records are built from named fields: the builders of hil.runlog.records follow the
channel table, and every put of the product uses them (checked on the sources, and on
every record of a lockstep bridge run)."""

from __future__ import annotations

import ast
import inspect
import os
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest

from controller.contract import Command
from hil import app
from hil.config import load_config
from hil.runlog import records
from hil.runlog.channels import CHANNELS, ChannelSpec, Kind, channel_table
from hil.runlog.encode import ChannelCodec
from hil.runlog.records import BUILDERS, builder_name, can_frame_of, controller_record

TABLE = channel_table()


def test_every_channel_has_a_builder_named_in_the_module() -> None:
    assert set(BUILDERS) == set(TABLE)
    for topic, fn in BUILDERS.items():
        assert fn.__name__ == builder_name(topic)
        assert getattr(records, fn.__name__) is fn, f"records.{fn.__name__} is not bound"
    assert BUILDERS["/can/rx"] is BUILDERS["/can/tx"] is records.can_frame
    assert BUILDERS["/controller"] is controller_record


@pytest.mark.parametrize("spec", [s for s in CHANNELS if s.topic != "/controller"],
                         ids=lambda s: s.topic)
def test_a_builder_takes_the_record_fields_by_keyword_only_and_keeps_their_order(
        spec: ChannelSpec) -> None:
    fields = spec.record_fields
    build = BUILDERS[spec.topic]
    params = inspect.signature(build).parameters
    assert list(params) == list(fields)
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params.values())
    values = {name: f"value of {name}" for name in fields}
    rec = build(**dict(reversed(values.items())))  # the order of the keywords is free
    assert type(rec) is tuple and rec == tuple(values[n] for n in fields)
    with pytest.raises(TypeError):
        build(*rec)
    with pytest.raises(TypeError):
        build(**{**values, "no_such_field": 1})
    if fields:
        with pytest.raises(TypeError):
            build(**{n: v for n, v in values.items() if n != fields[-1]})
    assert all(name in (build.__doc__ or "") for name in fields)  # with their units


def test_a_frame_record_is_the_message_with_its_payload_as_bytes() -> None:
    payload = bytearray(b"\x01\x02\xff")
    msg = can.Message(timestamp=12.5, arbitration_id=0x181, is_extended_id=False,
                      data=payload)
    rec = can_frame_of(msg)
    assert rec == records.can_frame(timestamp=12.5, arbitration_id=0x181,
                                    is_extended_id=False, dlc=3, data=b"\x01\x02\xff",
                                    is_error_frame=False, is_remote_frame=False)
    assert type(rec[4]) is bytes  # a copy: the frame's bytearray may be reused
    assert can_frame_of(msg, timestamp=99.0)[0] == 99.0
    # the writer takes it as a can.Message would be taken, by attribute name
    codec = ChannelCodec(TABLE["/can/tx"])
    assert codec.encode(0, rec) == codec.encode(0, msg)


def test_the_controller_record_is_every_field_of_the_command() -> None:
    cmd = Command._make([float(i) for i in range(len(Command._fields) - 1)] + [True])
    rec = controller_record(cmd)
    assert type(rec) is tuple and rec == tuple(cmd)
    assert TABLE["/controller"].record_fields == Command._fields


# --- every put of the product against the channel table ----------------------------------
#
# Parsed, not run: every ``.put(`` call in controller/, drivers/, virtual_rig/ and hil/ is a
# log put (but the operator command queues'), and must name a channel of the table and
# build its record at the call with that channel's builder, keywords only; every call of a
# builder anywhere in the product must give exactly the channel's fields.

ROOT = Path(__file__).resolve().parents[2]
PRODUCT = ("controller", "drivers", "virtual_rig", "hil")

#: ``.put(`` calls that are a queue's, not a log's: the operator commands.
QUEUE_PUTS = {"self.commands", "self._commands"}
#: Puts whose record is built before the call, by a builder (so checked below too):
#: (file, topic, record expression) → (the file that builds it, with which builder). The
#: loop's truth source returns the rig's truth as two records, built in hil.app.
BUILT_BEFORE = {
    ("hil/loop.py", "/truth/state", "tr[0]"): ("hil/app.py", "truth_state"),
    ("hil/loop.py", "/truth/disturbance", "tr[1]"): ("hil/app.py", "truth_disturbance"),
}
#: Puts whose topic is not a literal: (file, topic expression) → the channel it stands for.
TOPIC_OF = {("hil/runlog/handler.py", "self._topic"): "/supervisor/log"}
#: Files that put records of every channel, built beforehand, to time put() itself.
REPLAYS = {"hil/runlog/bench.py"}

#: Builders that take a whole object rather than the fields: name → the positional
#: arguments and the keywords they take.
OBJECT_BUILDERS = {"controller_record": (1, set()), "can_frame_of": (1, {"timestamp"})}
FIELDS_OF = {fn.__name__: TABLE[topic].record_fields for topic, fn in BUILDERS.items()
             if fn.__name__ not in OBJECT_BUILDERS}
BUILDER_NAMES = set(FIELDS_OF) | set(OBJECT_BUILDERS)


def _allowed_builders(topic: str) -> set[str]:
    name = BUILDERS[topic].__name__
    return {name, "can_frame_of"} if name == "can_frame" else {name}


@dataclass
class Uses:
    """Which exemptions a source used."""

    built_before: set[tuple[str, str, str]] = field(default_factory=set)
    topic_of: set[tuple[str, str]] = field(default_factory=set)
    builder_calls: set[tuple[str, str]] = field(default_factory=set)  # (file, builder)
    puts: int = 0


def _builder_aliases(tree: ast.Module) -> tuple[dict[str, str], set[str]]:
    """Local name → builder name (``from hil.runlog.records import x [as y]``), and the
    names the records module itself is bound to."""
    names: dict[str, str] = {}
    modules: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "hil.runlog.records":
            names.update({a.asname or a.name: a.name for a in node.names
                          if a.name in BUILDER_NAMES})
        elif isinstance(node, ast.ImportFrom) and node.module == "hil.runlog":
            modules.update(a.asname or a.name for a in node.names if a.name == "records")
        elif isinstance(node, ast.Import):
            modules.update(a.asname for a in node.names
                           if a.name == "hil.runlog.records" and a.asname)
    return names, modules


def _builder_of(func: ast.expr, names: dict[str, str], modules: set[str]) -> str | None:
    if isinstance(func, ast.Name):
        return names.get(func.id)
    if (isinstance(func, ast.Attribute) and func.attr in BUILDER_NAMES
            and ast.unparse(func.value) in modules | {"hil.runlog.records"}):
        return func.attr
    return None


def _check_builder_call(call: ast.Call, name: str) -> str | None:
    """What is wrong with a call of builder ``name``, or None."""
    if any(k.arg is None for k in call.keywords):
        return f"{name}(**...): the fields cannot be checked; name each one"
    kws = {k.arg for k in call.keywords if k.arg is not None}
    if name in OBJECT_BUILDERS:
        n_args, optional = OBJECT_BUILDERS[name]
        if len(call.args) != n_args or not kws <= optional:
            return f"{name} takes {n_args} argument(s) and the keywords {sorted(optional)}"
        return None
    fields = FIELDS_OF[name]
    if call.args:
        return f"{name}() takes its fields by keyword only"
    if kws != set(fields):
        missing, extra = sorted(set(fields) - kws), sorted(kws - set(fields))
        return f"{name}() keywords: missing {missing}, not fields {extra}"
    return None


def check_source(rel: str, source: str, uses: Uses | None = None) -> list[str]:
    """The problems of one product source's puts and builder calls, ``file:line: what``."""
    uses = uses if uses is not None else Uses()
    tree = ast.parse(source, filename=rel)
    names, modules = _builder_aliases(tree)
    problems = []
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call)):
        where = f"{rel}:{call.lineno}"
        name = _builder_of(call.func, names, modules)
        if name is not None:
            uses.builder_calls.add((rel, name))
            wrong = _check_builder_call(call, name)
            if wrong:
                problems.append(f"{where}: {wrong}")
        if not (isinstance(call.func, ast.Attribute) and call.func.attr == "put"):
            continue
        if ast.unparse(call.func.value) in QUEUE_PUTS:
            continue
        uses.puts += 1
        if rel in REPLAYS:
            continue
        if len(call.args) != 3 or call.keywords:
            problems.append(f"{where}: put(topic, t_ns, record) takes three arguments")
            continue
        topic_node, _, record = call.args
        topic_src = ast.unparse(topic_node)
        if isinstance(topic_node, ast.Constant) and isinstance(topic_node.value, str):
            topic = topic_node.value
            if topic not in TABLE:
                problems.append(f"{where}: {topic!r} is no channel of the table")
                continue
        elif (rel, topic_src) in TOPIC_OF:
            uses.topic_of.add((rel, topic_src))
            topic = TOPIC_OF[(rel, topic_src)]
        else:
            problems.append(f"{where}: the topic {topic_src} is not a literal")
            continue
        record_src = ast.unparse(record)
        if (rel, topic, record_src) in BUILT_BEFORE:
            uses.built_before.add((rel, topic, record_src))
            continue
        built_by = _builder_of(record.func, names, modules) if isinstance(
            record, ast.Call) else None
        if built_by not in _allowed_builders(topic):
            problems.append(f"{where}: the {topic} record {record_src[:60]} is not built by "
                            f"{' or '.join(sorted(_allowed_builders(topic)))}(...)")
    return problems


def _product_sources() -> list[tuple[str, str]]:
    return [(str(p.relative_to(ROOT)), p.read_text(encoding="utf-8"))
            for pkg in PRODUCT for p in sorted((ROOT / pkg).rglob("*.py"))]


def test_every_put_of_the_product_builds_its_record_by_name_for_a_channel_of_the_table(
        ) -> None:
    uses = Uses()
    problems = [p for rel, src in _product_sources() for p in check_source(rel, src, uses)]
    assert not problems, "\n".join(problems)
    assert uses.puts >= 15  # the loop's, the app's, the handler's, the bench's
    # the exemptions above are all still needed, and the records put as they are built
    assert uses.built_before == set(BUILT_BEFORE)
    assert uses.topic_of == set(TOPIC_OF)
    assert set(BUILT_BEFORE.values()) <= uses.builder_calls


@pytest.mark.parametrize("line", [
    'log.put("/measurement", t, (1.0, 2.0))',
    'log.put("/measurement", t, rec)',
    'log.put("/timing", t, measurement(**values))',
    'log.put("/nowhere", t, truth_disturbance(n1=1.0, n2=2.0))',
    'log.put(topic, t, truth_disturbance(n1=1.0, n2=2.0))',
    'log.put("/truth/state", t, truth_disturbance(n1=1.0, n2=2.0))',
    'log.put("/truth/disturbance", t, truth_disturbance(n1=1.0))',
    'log.put("/truth/disturbance", t, truth_disturbance(n1=1.0, n2=2.0, n3=0.0))',
    'log.put("/truth/disturbance", t, truth_disturbance(1.0, 2.0))',
    'log.put("/controller", t, tuple(cmd))',
    'log.put("/can/rx", t, can_frame_of(msg, 1.0, 2.0))',
    'x = truth_disturbance(n1=1.0)',
])
def test_the_check_finds_a_record_not_built_by_name(line: str) -> None:
    source = ("from hil.runlog.records import can_frame_of, measurement, truth_disturbance\n"
              + line + "\n")
    assert check_source("hil/example.py", source)


def test_the_check_takes_the_builders_however_they_are_imported() -> None:
    good = textwrap.dedent("""
        from hil.runlog import records
        from hil.runlog.records import truth_disturbance as dist
        log.put("/truth/disturbance", t, dist(n2=2.0, n1=1.0))
        log.put("/truth/disturbance", t, records.truth_disturbance(n1=1.0, n2=2.0))
        log.put("/can/tx", t, records.can_frame_of(msg, timestamp=1.0))
        log.put("/controller", t, records.controller_record(cmd))
        self.commands.put("arm")
    """)
    assert check_source("hil/example.py", good) == []


# --- and at run time: every record of a lockstep bridge run ----------------------------------

#: The exact types of a record's values on the fast path (see hil.runlog.shipping).
KIND_TYPES = {Kind.NUMBER: float, Kind.INTEGER: int, Kind.BOOLEAN: bool, Kind.STRING: str,
              Kind.HEX: bytes, Kind.LEVEL: int}


class _Recorder:
    """A loop's log that keeps every record as it was handed over."""

    def __init__(self) -> None:
        self.records: list[tuple[str, int, object]] = []

    def put(self, topic: str, t_ns: int, record: object) -> None:
        self.records.append((topic, t_ns, record))


@pytest.mark.slow
def test_every_record_of_a_lockstep_bridge_run_fits_its_channel() -> None:
    cfg = load_config("sim", {
        "run": {"clock": "lockstep", "duration": 0.0},
        "bus": {"channel": f"test-log-records-{os.getpid()}", "ignore_config": True},
        "log": {"enabled": False},
    })
    s = app.build(cfg)
    recorder = _Recorder()
    s.bridge.log = recorder
    s.bridge.command("arm")  # an operator command is logged too
    try:
        s.bridge.run(duration=3.0)  # checks, capture, arming, balancing
    finally:
        s.close()
    assert s.bridge.sup.trip is None
    seen = {topic for topic, _, _ in recorder.records}
    assert seen == set(TABLE), f"not logged: {set(TABLE) - seen}"
    wrong = []
    for topic, t_ns, rec in recorder.records:
        spec = TABLE[topic]
        kinds = [f.kind for f in spec.fields if f.kind is not Kind.TIME]
        if type(t_ns) is not int or type(rec) is not tuple or len(rec) != len(kinds):
            wrong.append(f"{topic}: {t_ns!r}, {rec!r}")
            continue
        wrong += [f"{topic}.{name} = {v!r}: not a {KIND_TYPES[k].__name__}"
                  for name, k, v in zip(spec.record_fields, kinds, rec, strict=True)
                  if type(v) is not KIND_TYPES[k]]
    assert not wrong, "\n".join(wrong[:20])

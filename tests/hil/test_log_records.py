"""Log records are built from named fields: the builders of hil.runlog.records follow the
channel table."""

from __future__ import annotations

import inspect

import can
import pytest

from controller.contract import Command
from hil.runlog import records
from hil.runlog.channels import CHANNELS, ChannelSpec, channel_table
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

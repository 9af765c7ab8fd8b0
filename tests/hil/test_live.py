"""The live view (hil/live.py): a Foxglove WebSocket client subscribes and gets the run
log's channels, decoded against their schemas."""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from hil.live import LiveView  # noqa: E402
from hil.runlog.channels import CHANNELS, channel_table  # noqa: E402


async def _subscribe_and_receive(port: int, topics: list[str], view: LiveView,
                                 messages: dict[str, bytes]) -> dict[str, Any]:
    async with websockets.connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=["foxglove.sdk.v1"]) as ws:
        advertised: dict[str, Any] = {}
        while len(advertised) < len(CHANNELS):
            m = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if m["op"] == "advertise":
                advertised.update({c["topic"]: c for c in m["channels"]})
        subs = [{"id": i, "channelId": advertised[t]["id"]} for i, t in enumerate(topics)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        await asyncio.sleep(0.3)  # the server takes the subscription
        for t, data in messages.items():
            view.publish(t, 123_456_789, data)
        got: dict[str, Any] = {"advertised": advertised}
        while len(got) - 1 < len(messages):
            frame = await asyncio.wait_for(ws.recv(), 5)
            assert isinstance(frame, bytes) and frame[0] == 0x01  # a message data frame
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            got[topics[sub]] = (log_time, json.loads(frame[13:]))
        return got


def _recorded(tmp_path: Path, topics: list[str]) -> dict[str, bytes]:
    """The first message of each topic, as its bytes, from a real lockstep run's MCAP."""
    from mcap.reader import make_reader

    log = tmp_path / "run.mcap"
    p = subprocess.run([sys.executable, "-m", "hil.cli", "sim", "--lockstep", "--duration",
                        "0.6", "--log", str(log), "--ignore-can-config"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out: dict[str, bytes] = {}
    with open(log, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=topics):
            out.setdefault(channel.topic, message.data)
    assert set(out) == set(topics)
    return out


def test_a_client_gets_the_run_logs_channels_decoded_against_their_schemas(
        tmp_path: Path) -> None:
    from test_runlog import check_schema, validate

    table = channel_table()
    messages = _recorded(tmp_path, ["/measurement", "/supervisor/state"])
    view = LiveView(port=0)
    try:
        got = asyncio.run(_subscribe_and_receive(view.port, list(messages), view, messages))
    finally:
        view.close()
    adv = got["advertised"]
    assert set(adv) == {s.topic for s in CHANNELS}  # every channel, as the MCAP has them
    for topic, data in messages.items():
        assert adv[topic]["encoding"] == "json" and adv[topic]["schemaEncoding"] == "jsonschema"
        schema = json.loads(adv[topic]["schema"])
        assert schema == table[topic].json_schema()
        check_schema(schema)
        log_time, value = got[topic]
        assert log_time == 123_456_789 and value == json.loads(data)
        validate(schema, value)  # the live message decodes against its channel's schema
    assert view.published == 2


def test_a_busy_port_is_one_clear_error() -> None:
    first = LiveView(port=0)
    try:
        with pytest.raises(OSError, match=f"cannot listen on 127.0.0.1:{first.port}.*--live-port"):
            LiveView(port=first.port)
    finally:
        first.close()

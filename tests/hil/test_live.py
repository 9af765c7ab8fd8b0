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


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _watch(port: int, topics: list[str], want: int,
                 then: Any) -> dict[str, list[Any]]:
    """Subscribe to ``topics``; once ``want`` messages of the first came, call ``then()``
    (which stops the run) and go on until the last topic says STOPPED or the run ends."""
    async with websockets.connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=["foxglove.sdk.v1"]) as ws:
        advertised: dict[str, Any] = {}
        while not set(topics) <= set(advertised):
            m = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if m["op"] == "advertise":
                advertised.update({c["topic"]: c for c in m["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": advertised[t]["id"]} for i, t in enumerate(topics)]}))
        got: dict[str, list[Any]] = {t: [] for t in topics}
        got["schemas"] = [json.loads(advertised[t]["schema"]) for t in topics]
        stopped = False
        while not (stopped and got[topics[-1]] and got[topics[-1]][-1]["state"] == "STOPPED"):
            try:
                frame = await asyncio.wait_for(ws.recv(), 10)
            except websockets.ConnectionClosed:
                break
            if isinstance(frame, bytes) and frame[0] == 0x01:
                sub = struct.unpack_from("<I", frame, 1)[0]
                got[topics[sub]].append(json.loads(frame[13:]))
            if not stopped and len(got[topics[0]]) >= want:
                then()
                stopped = True
        return got


def test_a_lockstep_run_with_live_is_watched_by_a_websocket_client(tmp_path: Path) -> None:
    import signal

    from test_runlog import validate

    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "sim", "--lockstep", "--duration", "120", "--live",
         "--live-port", str(port), "--log", str(tmp_path / "live.mcap"),
         "--ignore-can-config"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if line.startswith("live view: "):
                assert f"ws://127.0.0.1:{port}" in line
                break
        topics = ["/measurement", "/supervisor/state"]
        # 200 measurements, then Ctrl-C: the controlled stop's state change comes live too
        got = asyncio.run(_watch(port, topics, 200, lambda: proc.send_signal(signal.SIGINT)))
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    assert proc.returncode == 0
    table = channel_table()
    meas = got["/measurement"]
    assert len(meas) >= 200
    for value in meas[:50]:
        validate(table["/measurement"].json_schema(), value)
    assert got["schemas"][0] == table["/measurement"].json_schema()
    states = got["/supervisor/state"]
    assert states and states[-1]["state"] == "STOPPED", states
    validate(table["/supervisor/state"].json_schema(), states[-1])
    # the live stream is the log's: the file holds these very messages
    from mcap.reader import make_reader

    with open(tmp_path / "live.mcap", "rb") as f:
        logged = [json.loads(m.data) for _, _, m in
                  make_reader(f).iter_messages(topics=["/measurement"])]
    first = logged.index(meas[0])
    assert logged[first:first + len(meas)] == meas


def test_the_shipped_layout_shows_only_what_the_channels_carry() -> None:
    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove-layout.json")
                        .read_text())
    table = channel_table()

    def panels(node: Any) -> list[str]:
        if isinstance(node, str):
            return [node]
        return panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    paths += [cfg["topicToRender"] for cfg in layout["configById"].values()
              if "topicToRender" in cfg]
    assert len(paths) > 15
    for path in paths:
        topic, _, field = path.partition(".")  # "/topic.field" (no topic has a dot)
        assert topic in table, path
        if field:
            assert field in {f.name for f in table[topic].fields}, path
    # what the issue names: θ and x, the force before and after limiting, the supervisor's
    # state and log, the DOB against the truth, the loop's timing
    for needed in ("/measurement.theta", "/measurement.x", "/command.force_cmd",
                   "/command.force", "/supervisor/state.state", "/supervisor/log",
                   "/controller.n1_hat", "/truth/disturbance.n1", "/timing.jitter_us"):
        assert needed in paths, needed

"""The live view: the run's channels served on a Foxglove WebSocket server while it runs.

Same topics and JSON schemas as the MCAP run log (:data:`hil.runlog.channels.CHANNELS`),
so one Foxglove layout serves a live run and its file. Built on ``foxglove-sdk``: its
server runs on its own native threads and keeps a bounded backlog per client (a slow
client loses the oldest messages, never the run); :meth:`LiveView.publish` is a quick call
with no Python thread behind it. The server is bound to localhost unless told otherwise:
it has no authentication.

Where it runs: in the run log's writer process, which already receives every record off
the loop's thread through a bounded, counted hand-off (``hil/runlog``), so the loop pays
nothing for a live view it would not pay for its log.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from hil.runlog.channels import CHANNELS, ChannelSpec

#: The Foxglove WebSocket port by default (Foxglove's own default).
DEFAULT_PORT = 8765
#: Messages a client may lag behind before the server drops its oldest.
CLIENT_BACKLOG = 4096


class LiveView:
    """A Foxglove WebSocket server carrying the run log's channels.

    Args:
        host: the address to bind (``127.0.0.1``: this machine only).
        port: the TCP port (0: any free one; :attr:`port` says which).
        specs: the channels (default: the run log's).
        name: the server's name, shown by Foxglove.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 specs: Iterable[ChannelSpec] = CHANNELS, name: str = "pendulum-hil") -> None:
        import foxglove  # only for a live run

        self._fox = foxglove
        self._ctx = foxglove.Context()
        self._specs = {s.topic: s for s in specs}
        self._channels: dict[str, Any] = {}
        self.published = 0
        self.unknown = 0  # messages on topics outside the channel table (not served)
        self._server: Any = None
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port,
                                                 context=self._ctx,
                                                 message_backlog_size=CLIENT_BACKLOG)
        except Exception as exc:  # the SDK raises its own error types
            raise OSError(f"the live view cannot listen on {host}:{port}: {exc}; give another"
                          " --live-port, or stop what uses this one") from exc
        for topic in self._specs:  # advertised from the start: a layout finds them all
            self._channel(topic)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    def _channel(self, topic: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            spec = self._specs[topic]
            schema = self._fox.Schema(name=spec.schema_name, encoding="jsonschema",
                                      data=spec.schema_bytes())
            ch = self._channels[topic] = self._fox.Channel(
                topic, schema=schema, message_encoding="json", context=self._ctx)
        return ch

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Serve one message (the JSON the MCAP log holds for it) to the subscribed
        clients."""
        if topic not in self._specs:
            self.unknown += 1
            return
        self._channel(topic).log(data, log_time=log_time_ns)
        self.published += 1

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self._server = self._server, None
        if server is not None:
            server.stop()

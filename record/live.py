"""The recorded channels live over the Foxglove WebSocket protocol (foxglove-sdk), on
loopback by default: a node's ``--live PORT`` serves what its recorder writes, so
Foxglove opens the bench as it runs with the same layout (docs/foxglove-layout.json).
The recorder's thread hands each encoded message on; with no client connected the
channel has no sink and nothing is sent."""

from __future__ import annotations

import json
from typing import Any

from record.channels import CHANNELS, ENCODING

HOST = "127.0.0.1"


class LiveServer:
    """One node's Foxglove WebSocket server and its channels."""

    def __init__(self, port: int, host: str = HOST, name: str = "turner") -> None:
        import foxglove

        self._fox = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.port = self.server.port
        self._channels: dict[str, Any] = {}

    def channel(self, topic: str) -> Any:
        c = self._channels.get(topic)
        if c is None:
            spec = CHANNELS[topic]
            schema = self._fox.Schema(
                name=spec.schema_name, encoding="jsonschema", data=json.dumps(spec.schema).encode()
            )
            c = self._channels[topic] = self._fox.Channel(
                topic, schema=schema, message_encoding=ENCODING, context=self.context
            )
        return c

    def log(self, topic: str, data: bytes, log_time_ns: int) -> None:
        c = self.channel(topic)
        if c.has_sinks():
            c.log(data, log_time=log_time_ns)

    def stop(self) -> None:
        self.server.stop()

"""The recorded channels live over the Foxglove WebSocket protocol (foxglove-sdk's
server on loopback), read by a plain WebSocket client as Foxglove would: the
server advertises the channels with their schemas and sends a subscribed channel's
messages, the same bytes the MCAP gets."""

from __future__ import annotations

import json
import struct
import time

import pytest

from record import channels as ch
from record.live import LiveServer
from record.reader import read_recording
from record.writer import Recorder

websocket = pytest.importorskip("websocket")  # websocket-client (selenium's)


def _command(t: float) -> dict:
    return {
        "unix_s": t,
        "linear_mps": 0.25,
        "angular_radps": 0.01,
        "drum": False,
        "phase": "follow",
    }


def test_a_subscribed_channel_gets_the_recorded_messages_live(tmp_path):
    live = LiveServer(0)
    rec = Recorder(tmp_path / "a.mcap", "test", live=live, flush_s=0.1)
    rec.write(ch.NAV_COMMAND, _command(1.0), 1.0)
    time.sleep(0.3)
    ws = websocket.create_connection(
        f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1"], timeout=5
    )
    try:
        adv = None
        for _ in range(5):
            m = json.loads(ws.recv())
            if m["op"] == "advertise":
                adv = {c["topic"]: c for c in m["channels"]}
                break
        assert adv is not None and ch.NAV_COMMAND in adv
        c = adv[ch.NAV_COMMAND]
        assert c["schemaName"] == "turner.NavCommand" and c["encoding"] == "json"
        sub = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": c["id"]}]}
        ws.send(json.dumps(sub))
        time.sleep(0.2)
        rec.write(ch.NAV_COMMAND, _command(2.0), 2.0)
        frame = ws.recv()
        while isinstance(frame, str):
            frame = ws.recv()
        opcode, sub_id, log_time = struct.unpack_from("<BIQ", frame)
        assert (opcode, sub_id, log_time) == (1, 7, 2_000_000_000)  # Message Data
        assert json.loads(frame[13:]) == _command(2.0)
    finally:
        ws.close()
        rec.close()
    assert len(read_recording(tmp_path / "a.mcap").topic(ch.NAV_COMMAND)) == 2

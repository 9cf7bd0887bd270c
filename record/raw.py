"""Building and reading the raw channels' messages (record/schemas/sensor_bytes.py,
can_frame.py): the bytes base64 in JSON, the receive time on both clocks."""

from __future__ import annotations

import base64
import time
from typing import Any


def sensor_bytes(data: bytes, receive_unix_s: float, receive_monotonic_s: float | None = None):
    """A SensorBytes message: ``data`` as received at ``receive_unix_s`` (wall clock)."""
    mono = time.monotonic() if receive_monotonic_s is None else receive_monotonic_s
    return {
        "receive_unix_s": receive_unix_s,
        "receive_monotonic_s": mono,
        "data": base64.b64encode(data).decode("ascii"),
    }


def can_frame(
    bus: str,
    arbitration_id: int,
    data: bytes,
    receive_unix_s: float,
    bus_timestamp_s: float,
    extended: bool = False,
    receive_monotonic_s: float | None = None,
) -> dict[str, Any]:
    """A CanFrame message: a frame read from ``bus``."""
    mono = time.monotonic() if receive_monotonic_s is None else receive_monotonic_s
    return {
        "bus": bus,
        "receive_unix_s": receive_unix_s,
        "receive_monotonic_s": mono,
        "bus_timestamp_s": bus_timestamp_s,
        "id": arbitration_id,
        "extended": extended,
        "dlc": len(data),
        "data": base64.b64encode(data).decode("ascii"),
    }


def payload(message: dict[str, Any]) -> bytes:
    """The recorded bytes of a raw message."""
    return base64.b64decode(message["data"])

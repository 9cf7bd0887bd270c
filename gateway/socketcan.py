"""SocketCAN-only settings of the PLC's bus: kernel receive filters from the DBC
and a bigger receive buffer.

Why filters in the kernel: every frame the PLC does not use costs its receive
thread a wake-up and the GIL, taken from the scan (a flood of unknown IDs is a
fault row). The filter list comes from the DBC, never a copy of its IDs: every
standard ID the PLC receives, and its own IDs too, so a foreign sender of the
PLC's own identifier still reaches the bus-integrity check. Error frames are
not subject to ``CAN_RAW_FILTER`` (python-can enables them with
``CAN_RAW_ERR_FILTER``).

Why a bigger buffer: this machine kind pauses processes for up to 300 ms; at
the DBC's cycle times that is well inside the default receive buffer, but a
stalled receive thread behind a flood is not. 1 MiB holds more than a second
of a full 500 kbit/s bus.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Iterable
from typing import Any

import can

log = logging.getLogger(__name__)

RCVBUF_BYTES = 1 << 20
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # root may exceed rmem_max
CAN_ERR_BUSOFF = 0x00000040  # linux/can/error.h: error class "bus off"
CAN_ERR_CRTL = 0x00000004  # controller problems (error passive, warning)


def is_socketcan(bus: can.BusABC) -> bool:
    """True for python-can's SocketCAN backend (the only one with kernel filters)."""
    return type(bus).__name__ == "SocketcanBus" and hasattr(bus, "socket")


def kernel_filters(frame_ids: Iterable[int]) -> list[dict[str, Any]]:
    """One exact-match filter per standard (11-bit) identifier."""
    return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in sorted(set(frame_ids))]


def tune(bus: can.BusABC, frame_ids: Iterable[int]) -> dict[str, Any]:
    """Install the filters and the receive buffer on a SocketCAN bus; returns
    what took effect (``filters``, ``rcvbuf_bytes`` as the kernel reports it)."""
    filters = kernel_filters(frame_ids)
    bus.set_filters(filters)
    sock: socket.socket = bus.socket  # type: ignore[attr-defined]
    for option in (_SO_RCVBUFFORCE, socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, option, RCVBUF_BYTES)
            break
        except OSError:
            continue
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    info = {
        "filters": len(filters),
        "in_kernel": bool(getattr(bus, "_is_filtered", False)),
        "rcvbuf_bytes": got,
    }
    log.info("socketcan: %s", info)
    return info

"""The receiver's NMEA over TCP: the navigation process's GNSS input.

Reads what the RTK receiver (or the simulated one) serves on a TCP port and
yields what sensing/nmea.py's strict parser makes of it.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from sensing.nmea import NmeaMessage, NmeaParser


@dataclass(slots=True)
class NmeaTcpSource:
    """Reads NMEA from a TCP server (the receiver or the bench's simulator)."""

    host: str = "127.0.0.1"
    port: int = 0
    parser: NmeaParser = field(default_factory=NmeaParser)
    connect_timeout_s: float = 2.0

    async def messages(self) -> AsyncIterator[NmeaMessage]:
        """Yield parsed messages until the server closes the connection."""
        reader, writer = await asyncio.wait_for(
            asyncio.open_connection(self.host, self.port), self.connect_timeout_s
        )
        try:
            while True:
                chunk = await reader.read(4096)
                if not chunk:
                    return
                for msg in self.parser.feed(chunk):
                    yield msg
        finally:
            writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await writer.wait_closed()

"""Navigation's NTRIP v2 client: RTCM 3 from the caster to the receiver's port, GGA back.

It connects to ``[sensors.gnss.ntrip] url`` for the mountpoint with basic
auth (sensing.ntrip), sends the receiver's latest GGA in the request's
chunked body every ``gga_interval_s`` and writes every byte of the reply's
RTCM stream, unchanged, to the receiver (``forward``, the GnssPort's write).
The RTCM is not parsed here: the receiver is its reader. After an outage
(the caster gone, the link down, the stream silent for ``stall_s``) it
reconnects with backoff. A refusal of the credentials (401) is a
configuration error: ``first_result`` says so at start so that navigation
can stop with exit 2; later refusals are counted and retried slowly.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlsplit

from sensing.ntrip import (
    MAX_HEADER_BYTES,
    ChunkDecoder,
    NtripCredentials,
    chunk,
    parse_head,
    request,
)

CONNECT_TIMEOUT_S = 3.0
MAX_BACKOFF_S = 5.0


class NtripRefused(Exception):
    """The caster said no: wrong credentials (401) or no such mountpoint (404...)."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(f"caster replied {status} {reason}".strip())
        self.status = status


@dataclass
class NtripCounters:
    connects: int = 0  # replies 200
    failures: int = 0  # could not connect, lost, stalled
    refusals: int = 0  # 401, 404...
    rtcm_bytes: int = 0  # forwarded to the receiver
    gga_sent: int = 0
    last_rtcm_unix: float = 0.0


class NtripClient:
    def __init__(
        self,
        url: str,
        mountpoint: str,
        credentials: NtripCredentials,
        forward: Callable[[bytes], object],
        latest_gga: Callable[[], str],
        gga_interval_s: float = 10.0,
        stall_s: float = 5.0,
    ) -> None:
        parts = urlsplit(url)
        if parts.scheme != "http" or not parts.hostname:
            raise ValueError(f"[sensors.gnss.ntrip] url: expected http://host:port, got {url!r}")
        self.host = parts.hostname
        self.port = parts.port or 2101
        self.mountpoint = mountpoint.lstrip("/")
        self.credentials = credentials
        self.forward, self.latest_gga = forward, latest_gga
        self.gga_interval_s, self.stall_s = gga_interval_s, stall_s
        self.counters = NtripCounters()
        self.connected = False
        self.last_error = ""
        self._first: asyncio.Future[str] | None = None

    async def first_result(self, timeout_s: float) -> str:
        """After ``run`` started: "ok" (streaming), "refused: ..." (401, 404...), or
        "unreachable: ..." / "timeout" (navigation goes on; the client keeps trying)."""
        if self._first is None:
            self._first = asyncio.get_running_loop().create_future()
        try:
            return await asyncio.wait_for(asyncio.shield(self._first), timeout_s)
        except TimeoutError:
            return "timeout"

    def _settle_first(self, result: str) -> None:
        if self._first is None:
            self._first = asyncio.get_running_loop().create_future()
        if not self._first.done():
            self._first.set_result(result)

    async def run(self) -> None:
        """Connect, stream, reconnect; until cancelled."""
        backoff = 0.2
        while True:
            try:
                await self._session()
                backoff = 0.2
            except NtripRefused as err:
                self.counters.refusals += 1
                self.last_error = str(err)
                self._settle_first(f"refused: {err}")
                backoff = MAX_BACKOFF_S
            except (OSError, TimeoutError, ValueError, asyncio.IncompleteReadError) as err:
                self.counters.failures += 1
                self.last_error = f"{type(err).__name__}: {err}"
                self._settle_first(f"unreachable: {self.last_error}")
            self.connected = False
            await asyncio.sleep(backoff)
            backoff = min(2.0 * backoff, MAX_BACKOFF_S)

    async def _session(self) -> None:
        reader, writer = await asyncio.wait_for(
            asyncio.open_connection(self.host, self.port), CONNECT_TIMEOUT_S
        )
        gga_task: asyncio.Task[None] | None = None
        try:
            writer.write(request(f"{self.host}:{self.port}", self.mountpoint, self.credentials, ""))
            await writer.drain()
            head_raw = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), CONNECT_TIMEOUT_S)
            if len(head_raw) > MAX_HEADER_BYTES:
                raise ValueError("reply header too long")
            head = parse_head(head_raw[:-4])
            if head.status != 200:
                reason = head.first_line.split(" ", 2)[2] if head.first_line.count(" ") >= 2 else ""
                raise NtripRefused(head.status, reason)
            self.counters.connects += 1
            self.connected = True
            self._settle_first("ok")
            gga_task = asyncio.create_task(self._send_gga(writer), name="ntrip-gga")
            decoder = ChunkDecoder() if head.chunked else None
            while True:
                data = await asyncio.wait_for(reader.read(4096), self.stall_s)
                if not data:
                    raise ConnectionError("the caster closed the stream")
                payload = decoder.feed(data) if decoder is not None else data
                if payload:
                    self.forward(payload)
                    self.counters.rtcm_bytes += len(payload)
                    self.counters.last_rtcm_unix = time.time()
                if decoder is not None and decoder.finished:
                    raise ConnectionError("the caster ended the stream")
        finally:
            if gga_task is not None:
                gga_task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await gga_task
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _send_gga(self, writer: asyncio.StreamWriter) -> None:
        """The latest GGA upstream at once and then every ``gga_interval_s``."""
        while True:
            gga = self.latest_gga()
            if gga:
                writer.write(chunk(f"{gga}\r\n".encode("ascii")))
                await writer.drain()
                self.counters.gga_sent += 1
            # No GGA yet (no fix): look again soon, the caster may want one to start.
            await asyncio.sleep(self.gga_interval_s if gga else min(0.5, self.gga_interval_s))

"""The bench's NTRIP v2 caster on loopback: basic auth, one mountpoint, RTCM 3 at 1 Hz.

A thread per client (a handful on the bench). A request for the mountpoint
with the right user and password gets ``200 OK`` and a chunked stream: each
second the reference station (1005) and MSM7 observations of GPS (1077) and
GLONASS (1087), built by sensing.rtcm; wrong credentials get ``401``, another
mountpoint ``404``. The client's chunked body is read for its GGA lines
(counted, kept with their receive time: the tests check the interval).
``stop`` takes the caster off the network (listener and streams closed: an
outage); ``start`` brings it back on the same port.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from dataclasses import dataclass, field

from sensing.frames import geodetic_to_ecef
from sensing.ntrip import (
    MAX_HEADER_BYTES,
    NTRIP_VERSION,
    ChunkDecoder,
    NtripCredentials,
    chunk,
    parse_basic_auth,
    parse_head,
)
from sensing.rtcm import GLONASS_MSM7, GPS_MSM7, msm7, station_1005

GPS_EPOCH_UNIX_S = 315_964_800
GPS_LEAP_S = 18
_GPS_SATS = (3, 7, 8, 11, 14, 17, 19, 22, 28, 30)
_GLONASS_SATS = (1, 2, 8, 9, 15, 16, 23)


def rtcm_epoch(unix_s: float, station_id: int, ecef_m: tuple[float, float, float]) -> bytes:
    """One second's corrections: 1005, 1077, 1087 (rough ranges of a fixed sky)."""
    gps_ms = int(round((unix_s - GPS_EPOCH_UNIX_S + GPS_LEAP_S) * 1000.0))
    tow_ms = gps_ms % (7 * 86_400_000)
    # GLONASS time is UTC + 3 h; MSM carries the day of week and the time of day.
    glo_ms = int(round((unix_s + 3 * 3600.0) * 1000.0))
    glo_day = ((glo_ms // 86_400_000) + 4) % 7  # 1970-01-01 was a Thursday (day 4, Sunday 0)
    glo_field = glo_day * 86_400_000 + glo_ms % 86_400_000
    gps = {p: 2.0e7 + 1.1e5 * p for p in _GPS_SATS}
    glo = {p: 1.9e7 + 1.3e5 * p for p in _GLONASS_SATS}
    return (
        station_1005(station_id, ecef_m)
        + msm7(GPS_MSM7, station_id, tow_ms, gps, multiple=True)
        + msm7(GLONASS_MSM7, station_id, glo_field, glo)
    )


@dataclass
class CasterStats:
    requests: int = 0
    accepted: int = 0
    unauthorized: int = 0
    not_found: int = 0
    bad_requests: int = 0
    epochs_sent: int = 0
    bytes_sent: int = 0
    gga: list[tuple[float, str]] = field(default_factory=list)  # (unix s, line) received


class NtripCaster:
    def __init__(
        self,
        credentials: NtripCredentials,
        mountpoint: str = "TURNER0",
        host: str = "127.0.0.1",
        port: int = 0,
        station_id: int = 1,
        station_llh: tuple[float, float, float] = (48.0, 16.0, 200.0),
        rate_hz: float = 1.0,
        keep_sent: bool = False,
    ) -> None:
        self.credentials, self.mountpoint = credentials, mountpoint.lstrip("/")
        self.host, self.port = host, port
        self.station_id = station_id
        self.ecef_m = geodetic_to_ecef(*station_llh)
        self.period_s = 1.0 / rate_hz
        self.keep_sent = keep_sent  # keep every RTCM byte sent (tests compare byte for byte)
        self.sent = bytearray()
        self.stats = CasterStats()
        self._lock = threading.Lock()
        self._listener: socket.socket | None = None
        self._clients: list[socket.socket] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._listener is not None

    def __enter__(self) -> NtripCaster:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Listen (again, on the same port once it has one)."""
        if self._listener is not None:
            return
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, self.port))
        listener.listen(8)
        listener.settimeout(0.2)
        self.port = listener.getsockname()[1]
        self._listener = listener
        self._stop = threading.Event()
        t = threading.Thread(target=self._accept, args=(listener, self._stop), daemon=True)
        t.start()
        self._threads = [t]

    def stop(self) -> None:
        """Off the network: no listener, every stream cut."""
        self._stop.set()
        listener, self._listener = self._listener, None
        if listener is not None:
            listener.close()
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            c.close()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []

    def _accept(self, listener: socket.socket, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                sock, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self._clients.append(sock)
            t = threading.Thread(target=self._serve, args=(sock, stop), daemon=True)
            t.start()
            self._threads.append(t)

    def _reply(self, sock: socket.socket, status: str, extra: str = "") -> None:
        head = (
            f"HTTP/1.1 {status}\r\nNtrip-Version: {NTRIP_VERSION}\r\nServer: NTRIP turner-bench\r\n"
            f"{extra}Connection: close\r\nContent-Length: 0\r\n\r\n"
        )
        sock.sendall(head.encode("ascii"))

    def _serve(self, sock: socket.socket, stop: threading.Event) -> None:
        try:
            self._session(sock, stop)
        except OSError:
            pass
        finally:
            with self._lock:
                if sock in self._clients:
                    self._clients.remove(sock)
            sock.close()

    def _session(self, sock: socket.socket, stop: threading.Event) -> None:
        s = self.stats
        sock.settimeout(2.0)
        raw = bytearray()
        while b"\r\n\r\n" not in raw:
            data = sock.recv(1024)
            if not data or len(raw) > MAX_HEADER_BYTES:
                return
            raw += data
        head_raw, _, rest = bytes(raw).partition(b"\r\n\r\n")
        s.requests += 1
        try:
            head = parse_head(head_raw)
            method, path, _ = head.first_line.split(" ", 2)
        except ValueError:
            s.bad_requests += 1
            self._reply(sock, "400 Bad Request")
            return
        creds = parse_basic_auth(head.headers.get("authorization", ""))
        if creds != self.credentials:
            s.unauthorized += 1
            self._reply(sock, "401 Unauthorized", 'WWW-Authenticate: Basic realm="TURNER"\r\n')
            return
        if method != "GET" or path.lstrip("/") != self.mountpoint:
            s.not_found += 1
            self._reply(sock, "404 Not Found")
            return
        s.accepted += 1
        sock.sendall(
            (
                f"HTTP/1.1 200 OK\r\nNtrip-Version: {NTRIP_VERSION}\r\n"
                "Server: NTRIP turner-bench\r\nContent-Type: gnss/data\r\n"
                "Cache-Control: no-store, no-cache, max-age=0\r\n"
                "Transfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
            ).encode("ascii")
        )
        body = ChunkDecoder() if head.chunked else None
        pending = bytearray()
        self._take_gga(body, rest, pending)
        sock.settimeout(0.05)
        next_s = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_s:
                data = rtcm_epoch(time.time(), self.station_id, self.ecef_m)
                sock.sendall(chunk(data))
                s.epochs_sent += 1
                s.bytes_sent += len(data)
                if self.keep_sent:
                    self.sent += data
                next_s += self.period_s
                if next_s < now:
                    next_s = now + self.period_s
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            if not data:
                return
            self._take_gga(body, data, pending)

    def _take_gga(self, body: ChunkDecoder | None, data: bytes, pending: bytearray) -> None:
        try:
            pending += body.feed(data) if body is not None else data
        except ValueError:
            self.stats.bad_requests += 1
            return
        while (end := pending.find(b"\n")) >= 0:
            line = bytes(pending[:end]).strip().decode("ascii", "replace")
            del pending[: end + 1]
            if line[3:6] == "GGA":
                self.stats.gga.append((time.time(), line))

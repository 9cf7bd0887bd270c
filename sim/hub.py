"""The bench's CAN bus without SocketCAN (`turner hub`, turner/hub.py).

A python-can-remote websocket server whose every client gets a python-can
``virtual`` bus on one shared channel, so frames sent by one client reach all
others, as on a wire. It binds to 127.0.0.1 only: nothing leaves loopback.
With ``--log`` a listener on the same virtual channel writes every frame in
candump ``.log`` format (readable by python-can and cantools), flushed often
so a killed run still leaves its log.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
import time
from pathlib import Path

import can
import can_remote.server
from can_remote import DEFAULT_PORT, RemoteServer

HOST = "127.0.0.1"
VIRTUAL_CHANNEL = "hub0"  # the name the candump log shows: the hub, no kernel vcan
FLUSH_INTERVAL_S = 0.2


_log = logging.getLogger("turner.hub")


class FlushingLogWriter(can.Listener):
    """candump-format writer that flushes at least every ``flush_interval_s``.

    A timer thread flushes too, so the tail of a quiet bus reaches the disk.
    """

    def __init__(self, path: str | Path, flush_interval_s: float = FLUSH_INTERVAL_S) -> None:
        self._writer = can.CanutilsLogWriter(str(path), channel=VIRTUAL_CHANNEL)
        self._lock = threading.Lock()
        self._interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._dirty = False
        self._stop = threading.Event()
        self._timer = threading.Thread(target=self._flush_loop, name="log-flush", daemon=True)
        self._timer.start()
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._writer.on_message_received(msg)
            self.frames += 1
            self._dirty = True
            now = time.monotonic()
            if now - self._last_flush >= self._interval_s:
                self._flush_locked(now)

    def _flush_locked(self, now: float) -> None:
        self._writer.file.flush()
        self._last_flush = now
        self._dirty = False

    def _flush_loop(self) -> None:
        while not self._stop.wait(self._interval_s):
            with self._lock:
                if self._dirty:
                    self._flush_locked(time.monotonic())

    def stop(self) -> None:
        self._stop.set()
        self._timer.join(1.0)
        with self._lock:
            self._writer.stop()


class _ClientSession(can_remote.server.RemoteServerProtocol):
    """python-can-remote's per-client session, quiet when a client goes away.

    A bench process that exits (or is killed) closes its socket mid-frame:
    the stock session then prints BrokenPipeError / ConnectionResetError
    tracebacks from two threads and leaves its virtual bus to the garbage
    collector ("VirtualBus was not properly shut down"). That is a normal
    end of a client, so it is logged as one line and the bus is shut down.
    """

    def terminate(self, exc: BaseException) -> None:
        with contextlib.suppress(OSError):  # the peer is gone already: nothing to tell it
            super().terminate(exc)

    def _send_to_client(self) -> None:
        try:
            while self.running:
                msg = self.bus.recv(0.5)
                if msg is not None:
                    self.send_msg(msg)
        except OSError as err:
            _log.info("client gone while sending: %s", err)
            self.running = False
        finally:
            self.bus.shutdown()


class _ClientHandler(can_remote.server.ClientRequestHandler):
    """The stock websocket upgrade (python-can-remote 0.3), with ``_ClientSession``."""

    def start_websocket(self) -> None:
        from can_remote.websocket import WebSocket, get_accept_key

        self.send_response(101)
        self.send_header("Upgrade", "WebSocket")
        self.send_header("Connection", "Upgrade")
        self.send_header("Sec-WebSocket-Accept", get_accept_key(self.headers["Sec-WebSocket-Key"]))
        offered = [p.strip() for p in self.headers.get("Sec-WebSocket-Protocol", "").split(",")]
        protocol = "can.binary+json.v1" if "can.binary+json.v1" in offered else "can.json.v1"
        self.send_header("Sec-WebSocket-Protocol", protocol)
        self.end_headers()
        session = _ClientSession(self.server.config, WebSocket(None, protocol, sock=self.request))
        self.server.clients.append(session)
        try:
            session.run()
        finally:
            self.server.clients.remove(session)


class _QuietServer(RemoteServer):
    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.RequestHandlerClass = _ClientHandler

    def handle_error(self, request: object, client_address: object) -> None:
        err = sys.exc_info()[1]
        if isinstance(err, OSError):
            _log.info("client %s went away: %s", client_address, err)
            return
        super().handle_error(request, client_address)  # type: ignore[arg-type]


class Hub:
    """The hub as an object, so tests and the bench runner can also host it."""

    def __init__(
        self,
        port: int = DEFAULT_PORT,
        log_path: str | Path | None = None,
        record_dir: str | Path | None = None,
    ) -> None:
        self.server = _QuietServer(HOST, port, interface="virtual", channel=VIRTUAL_CHANNEL)
        self.port: int = self.server.server_port
        self.channel = f"ws://{HOST}:{self.port}/"
        self._log: FlushingLogWriter | None = None
        self._log_bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._record = None
        listeners: list[can.Listener] = []
        if log_path is not None:
            self._log = FlushingLogWriter(log_path)
            listeners.append(self._log)
        if record_dir is not None:  # the bus to DIR/bus.mcap (record/bus.py)
            from record.bus import BusRecorder

            self._record = BusRecorder(record_dir, VIRTUAL_CHANNEL)
            listeners.append(self._record)
        if listeners:
            self._log_bus = can.Bus(interface="virtual", channel=VIRTUAL_CHANNEL)
            self._notifier = can.Notifier(self._log_bus, listeners, timeout=0.1)
        self._thread = threading.Thread(
            target=self.server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True
        )

    def start(self) -> Hub:
        self._thread.start()
        return self

    def stop(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        if self._notifier is not None:
            self._notifier.stop()
        if self._log_bus is not None:
            self._log_bus.shutdown()
        if self._log is not None:
            self._log.stop()
        if self._record is not None:
            self._record.stop()


def serve(
    port: int = DEFAULT_PORT,
    log_path: str | None = None,
    verbose: bool = False,
    record_dir: str | None = None,
) -> int:
    """Run the hub on 127.0.0.1:``port`` until SIGTERM/SIGINT (READY/STOPPED on
    stdout); 1 if the port cannot be had."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s hub %(levelname)s %(message)s",
    )
    if log_path:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    try:
        hub = Hub(port, log_path, record_dir)
    except OSError as err:
        print(f"hub: cannot listen on {HOST}:{port}: {err.strerror}", file=sys.stderr)
        return 1
    stop = threading.Event()

    def _on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    hub.start()
    print(f"READY {hub.channel}", flush=True)
    while not stop.wait(0.5):
        pass
    hub.stop()
    print("STOPPED", flush=True)
    return 0

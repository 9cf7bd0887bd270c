"""``Recorder``: channels to an MCAP file (zstd chunks) from any thread, never raising.

A node calls ``write(topic, message, unix_s)``: a dict goes on a queue (cheap: the
node's loop is not held up by JSON or compression) and a writer thread encodes it,
adds it to the MCAP and flushes a chunk at least every ``flush_s`` (what a crash
loses). Any error of the file (a full disk, a removed folder) stops the recording:
``failed`` says why, one event line goes to stderr (the journal) and to the live view's
/log, ``on_failed(why)`` lets the node raise its status flag (``FAILED_FLAG`` in its
systemd STATUS, which ``systemctl status`` shows), and the node goes on. ``close()``
writes the summary, so a finished file is indexed; a file cut off mid-run is still
readable up to its last chunk (record/reader.py).
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from record.channels import CHANNELS, ENCODING, LOG
from record.schemas.foxglove import stamp

PROFILE = ""  # not ROS: JSON messages with JSON schemas
LIBRARY = "turner record"
CHUNK_SIZE = 256 * 1024
ZSTD_LEVEL = 1  # a third of level 3's CPU for 6 % more bytes (the guard's packets, measured)
CLOSE_WAIT_S = 10.0  # close() waits this long for the writer thread
FAILED_FLAG = "RECORDING FAILED"  # the flag in a node's status while its recording is stopped


def status_with_flag(status: str, recorder: Recorder | None) -> str:
    """A node's status line with the recording's flag when its recording stopped."""
    if recorder is None or not recorder.failed:
        return status
    return f"{status}; {FAILED_FLAG}: {recorder.failed}"


def _fast_zstd() -> None:
    """mcap's writer compresses each chunk with ``zstandard.compress(data)`` (level 3,
    its module global); give it level ``ZSTD_LEVEL``. Recording runs beside the guard's
    cycle: its CPU matters more than its size."""
    import types

    import mcap.writer
    import zstandard

    if getattr(mcap.writer.zstandard, "level", None) != ZSTD_LEVEL:
        mcap.writer.zstandard = types.SimpleNamespace(  # type: ignore[attr-defined]
            compress=lambda data: zstandard.compress(data, ZSTD_LEVEL), level=ZSTD_LEVEL
        )


class Recorder:
    """One process's recording (see the module doc)."""

    def __init__(
        self,
        path: str | Path,
        node: str,
        flush_s: float = 1.0,
        chunk_size: int = CHUNK_SIZE,
        metadata: dict[str, dict[str, str]] | None = None,
        events: bool = True,
        live: Any = None,
        on_failed: Callable[[str], None] | None = None,
        open_file: Callable[[Path], BinaryIO] | None = None,
    ) -> None:
        self.path = Path(path)
        self.on_failed = on_failed  # called once, from the writer thread, with why
        self.failed_unix_s: float | None = None
        self.events = events  # "recording to ...", "recording ends" on /log (not in a copy)
        self.live = live  # record/live.py's LiveServer: the same messages over WebSocket
        self.node = node
        self.flush_s = flush_s
        self.failed = ""  # why recording stopped early; "" while it runs or ran through
        self.counts: dict[str, int] = {}
        self.dropped = 0  # messages after a failure, or of unknown topics
        self._q: deque[tuple[str, Any, int]] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._writer: Any = None
        self._stream: Any = None
        self._channel_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self.cpu_s = 0.0  # the writer thread's CPU time (the recording's cost)
        try:
            from mcap.writer import CompressionType, Writer

            _fast_zstd()
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if open_file is None:
                self._stream = open(self.path, "wb")  # noqa: SIM115 - closed by close()
            else:
                self._stream = open_file(self.path)  # a test's file that fills up
            self._writer = Writer(
                self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD
            )
            self._writer.start(profile=PROFILE, library=LIBRARY)
            for name, data in (metadata or {}).items():
                self._writer.add_metadata(name, data)
        except Exception as err:  # noqa: BLE001 - never the node's failure
            self._fail(f"cannot open {self.path}: {err}")
        self._thread = threading.Thread(target=self._run, name=f"record-{node}", daemon=True)
        self._thread.start()
        if events:
            self.log(f"{node}: recording to {self.path}")

    @property
    def active(self) -> bool:
        return not self.failed and not self._stop.is_set()

    def write(
        self, topic: str, message: dict[str, Any] | Callable[[], dict[str, Any]], unix_s: float
    ) -> None:
        """Queue ``message`` on ``topic`` with log time ``unix_s`` (wall clock). A
        callable is called on the writer thread: a hot loop (the guard's) leaves the
        message's building (base64, a point cloud's bytes) to the recorder."""
        self.write_ns(topic, message, int(unix_s * 1e9))

    def write_ns(
        self, topic: str, message: dict[str, Any] | Callable[[], dict[str, Any]], log_time_ns: int
    ) -> None:
        """``write`` with the log time in nanoseconds as it stands (a copy keeps it exact)."""
        if self.failed or self._stop.is_set():
            self.dropped += 1
            return
        self._q.append((topic, message, log_time_ns))

    def log(self, text: str, level: int = 2, unix_s: float | None = None) -> None:
        """An event on the Log channel (2: info, 3: warning, 4: error)."""
        t = time.time() if unix_s is None else unix_s
        msg = {"timestamp": stamp(t), "level": level, "message": text, "name": self.node}
        self.write(LOG, msg, t)

    def close(self) -> None:
        """Write what is queued and the summary; safe to call twice."""
        if self._stop.is_set():
            return
        if self.events:
            self.log(f"{self.node}: recording ends")
        self._stop.set()
        self._wake.set()
        # A long queue (a merge, a node behind at shutdown) drains for as long as it
        # takes; only a writer that stops making progress is given up on, and then
        # the file is left to it: finishing or closing it under the thread loses data.
        left = len(self._q) + 1
        while self._thread.is_alive():
            self._thread.join(timeout=CLOSE_WAIT_S)
            if self._thread.is_alive() and len(self._q) >= left:
                self._fail(
                    f"the writer did not finish in {CLOSE_WAIT_S:g} s: "
                    f"{len(self._q)} messages not recorded"
                )
                return
            left = len(self._q)
        if self._writer is not None and not self.failed:
            try:
                self._writer.finish()
            except Exception as err:  # noqa: BLE001
                self._fail(f"cannot finish {self.path}: {err}")
        if self.live is not None:
            self.live.stop()
        if self._stream is not None:
            try:
                self._stream.close()
            except Exception as err:  # noqa: BLE001
                self._fail(f"cannot close {self.path}: {err}")
            self._stream = None

    def summary(self) -> str:
        """One line for the node's end-of-run summary."""
        n = sum(self.counts.values())
        state = f"FAILED ({self.failed})" if self.failed else "ok"
        return f"record: {self.path} {state}, {n} messages, {self.dropped} dropped"

    # -- the writer thread ----------------------------------------------------------

    def _fail(self, why: str) -> None:
        """The recording stops (once): the event, the flag; the node goes on."""
        if self.failed:
            return
        self.failed = why
        self.failed_unix_s = t = time.time()
        text = (
            f"{self.node}: recording stopped ({FAILED_FLAG}): {why}; the node goes on "
            f"unrecorded, {self.path} readable up to its last chunk"
        )
        print(f"turner {text}", file=sys.stderr, flush=True)
        if self.live is not None:  # the file cannot take the event: the live view can
            msg = {"timestamp": stamp(t), "level": 4, "message": text, "name": self.node}
            with contextlib.suppress(Exception):  # the live view only
                self.live.log(LOG, json.dumps(msg, separators=(",", ":")).encode(), int(t * 1e9))
        if self.on_failed is not None:
            try:
                self.on_failed(why)
            except Exception as err:  # noqa: BLE001 - the flag's failure is not the node's
                print(f"turner {self.node}: status flag not raised: {err}", file=sys.stderr)

    def _channel(self, topic: str) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None:
            spec = CHANNELS[topic]
            sid = self._schema_ids.get(spec.schema_name)
            if sid is None:
                sid = self._writer.register_schema(
                    spec.schema_name, "jsonschema", json.dumps(spec.schema).encode()
                )
                self._schema_ids[spec.schema_name] = sid
            cid = self._writer.register_channel(topic, ENCODING, sid, {"node": self.node})
            self._channel_ids[topic] = cid
        return cid

    def _drain(self) -> None:
        w = self._writer
        while self._q:
            topic, message, t_ns = self._q.popleft()
            if self.failed or w is None:
                self.dropped += 1
                continue
            if topic not in CHANNELS:
                self.dropped += 1
                continue
            try:
                cid = self._channel(topic)
                if callable(message):
                    message = message()
                data = json.dumps(message, separators=(",", ":")).encode()
                n = self.counts.get(topic, 0)
                w.add_message(cid, t_ns, data, t_ns, sequence=n)
                self.counts[topic] = n + 1
            except Exception as err:  # noqa: BLE001 - full disk, closed file: stop, go on
                self._fail(f"{type(err).__name__}: {err}")
                continue
            if self.live is not None:
                try:
                    self.live.log(topic, data, t_ns)
                except Exception as err:  # noqa: BLE001 - the live view only: it stops
                    print(f"turner {self.node}: live view stopped: {err}", file=sys.stderr)
                    self.live = None

    def _run(self) -> None:
        t0 = time.thread_time()
        last_flush = time.monotonic()
        while True:
            stopping = self._stop.wait(0.05)
            self._drain()
            now = time.monotonic()
            if self._writer is not None and not self.failed and now - last_flush >= self.flush_s:
                try:
                    self._writer.flush()  # a chunk on disk: what a crash keeps
                except Exception as err:  # noqa: BLE001
                    self._fail(f"{type(err).__name__}: {err}")
                last_flush = now
            self.cpu_s = time.thread_time() - t0
            if stopping:
                self._drain()
                self.cpu_s = time.thread_time() - t0
                return

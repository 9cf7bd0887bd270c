"""The PLC's telemetry uplink: compost readings stored on disk and forwarded.

Store and forward, in the IIoT module (the PLC process), never in the scan:

- ``UplinkStore`` is a SQLite database in WAL mode. ``add`` inserts readings
  idempotently (the reading id is unique: a retried OPC-UA call stores
  nothing twice) and returns only after the commit, so a reading navigation
  was told is accepted survives a crash of the PLC.
- ``Uplink`` runs its own thread: it takes the oldest waiting readings as a
  batch with a batch id (kept in the store, so after a restart the same
  batch is sent again with the same id and content), compresses it with
  zstd and POSTs it over HTTPS with the turner's bearer token. Only a 200
  answer deletes the batch; a dead server, a cut link or a 5xx means wait
  and send the same batch again (exponential back-off). The server ingests
  idempotently (server/), so every reading arrives exactly once.
- A full disk (SQLITE_FULL, or the configured queue limit) refuses new
  readings with ``StoreFull``: navigation keeps them and retries; the
  control task never notices, it only reads ``status()`` (a dict copy
  under a lock) for the OPC-UA Status.
- A night's job report (gateway/job_report.py) goes the same way:
  ``submit_job_report`` stores it on disk, the thread POSTs it to the
  server's ``/api/jobs`` before the next batch of readings, and only a 200
  (or a duplicate) forgets it.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import random
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zstandard

from gateway.compost_record import CompostReading, iso_utc
from gateway.job_report import JOBS_PATH, JobReport

_log = logging.getLogger(__name__)

ZSTD_LEVEL = 3
CONTENT_TYPE = "application/json"
CONTENT_ENCODING = "zstd"


UPLINK_NICE = 10  # the uplink thread yields the CPU to the scan thread under load


def lower_thread_priority(nice: int) -> bool:
    """Give the calling thread a lower CPU priority (Linux: per-thread nice);
    best effort, False where the platform does not allow it."""
    import os

    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (AttributeError, OSError):
        return False
    return True


class StoreFull(RuntimeError):
    """The queue cannot take more readings now (disk full or queue limit)."""


class UplinkStore:
    """SQLite WAL queue of readings waiting for the server; one connection,
    used from one thread at a time (callers serialise through a lock)."""

    def __init__(
        self, path: str | Path, max_readings: int = 1_000_000, remember_sent_s: float = 2 * 86400.0
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.max_readings = max_readings
        # Ids acknowledged by the server are remembered this long, so a retried
        # OPC-UA call (its answer lost) is not queued and sent a second time.
        self.remember_sent_s = remember_sent_s
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(
            """
            CREATE TABLE IF NOT EXISTS readings (
                seq INTEGER PRIMARY KEY AUTOINCREMENT,
                reading_id TEXT NOT NULL UNIQUE,
                body TEXT NOT NULL,
                queued_s REAL NOT NULL,
                batch_id TEXT
            );
            CREATE INDEX IF NOT EXISTS readings_batch ON readings(batch_id);
            CREATE TABLE IF NOT EXISTS sent (reading_id TEXT PRIMARY KEY, sent_s REAL NOT NULL);
            CREATE TABLE IF NOT EXISTS job_reports (
                seq INTEGER PRIMARY KEY AUTOINCREMENT,
                job_id TEXT NOT NULL UNIQUE,
                body TEXT NOT NULL,
                queued_s REAL NOT NULL
            );
            CREATE INDEX IF NOT EXISTS sent_time ON sent(sent_s);
            """
        )

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def limit_pages(self, max_pages: int) -> None:
        """Cap the database file (SQLite's max_page_count): a disk that is full."""
        with self._lock:
            self._db.execute(f"PRAGMA max_page_count={int(max_pages)}")

    def add(self, readings: list[CompostReading], now_s: float | None = None) -> int:
        """Queue readings (idempotent per reading id); returns how many were new.

        Raises StoreFull when the disk or the queue limit refuses them: nothing
        of the call is stored then (one transaction)."""
        now_s = time.time() if now_s is None else now_s
        rows = [(r.reading_id, json.dumps(r.to_json_dict()), now_s) for r in readings]
        with self._lock:
            (depth,) = self._db.execute("SELECT count(*) FROM readings").fetchone()
            if depth + len(rows) > self.max_readings:
                raise StoreFull(f"queue limit of {self.max_readings} readings reached")
            try:
                self._db.execute("BEGIN IMMEDIATE")
                before = self._db.total_changes
                self._db.executemany(
                    "INSERT OR IGNORE INTO readings(reading_id, body, queued_s) SELECT ?, ?, ? "
                    "WHERE NOT EXISTS (SELECT 1 FROM sent WHERE reading_id = ?)",
                    [(*row, row[0]) for row in rows],
                )
                added = self._db.total_changes - before
                self._db.execute("COMMIT")
            except sqlite3.OperationalError as err:
                self._rollback()
                if "full" in str(err).lower():
                    raise StoreFull(f"disk full: {err}") from None
                raise
            return added

    def _rollback(self) -> None:
        with contextlib.suppress(sqlite3.OperationalError):
            self._db.execute("ROLLBACK")

    def next_batch(self, max_readings: int) -> tuple[str, list[dict[str, Any]]] | None:
        """The batch to send: the open one again, or the oldest waiting readings
        under a new batch id. None when nothing waits."""
        with self._lock:
            row = self._db.execute(
                "SELECT batch_id FROM readings WHERE batch_id IS NOT NULL ORDER BY seq LIMIT 1"
            ).fetchone()
            if row is None:
                batch_id = uuid.uuid4().hex
                try:
                    self._db.execute("BEGIN IMMEDIATE")
                    self._db.execute(
                        "UPDATE readings SET batch_id = ? WHERE seq IN "
                        "(SELECT seq FROM readings WHERE batch_id IS NULL ORDER BY seq LIMIT ?)",
                        (batch_id, max_readings),
                    )
                    self._db.execute("COMMIT")
                except sqlite3.OperationalError:
                    self._rollback()
                    raise
            else:
                batch_id = row[0]
            bodies = self._db.execute(
                "SELECT body FROM readings WHERE batch_id = ? ORDER BY seq", (batch_id,)
            ).fetchall()
        if not bodies:
            return None
        return batch_id, [json.loads(b) for (b,) in bodies]

    def ack(self, batch_id: str) -> int:
        """The server has the batch: forget its readings; returns how many."""
        now_s = time.time()
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute(
                "INSERT OR REPLACE INTO sent(reading_id, sent_s) "
                "SELECT reading_id, ? FROM readings WHERE batch_id = ?",
                (now_s, batch_id),
            )
            cur = self._db.execute("DELETE FROM readings WHERE batch_id = ?", (batch_id,))
            self._db.execute("DELETE FROM sent WHERE sent_s < ?", (now_s - self.remember_sent_s,))
            self._db.execute("COMMIT")
            return cur.rowcount

    def quarantine(self, batch_id: str) -> int:
        """A batch the server refuses for good: moved aside (kept, not resent)."""
        with self._lock:
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS rejected AS SELECT * FROM readings WHERE 0"
            )
            self._db.execute("BEGIN IMMEDIATE")
            self._db.execute(
                "INSERT INTO rejected SELECT * FROM readings WHERE batch_id = ?", (batch_id,)
            )
            cur = self._db.execute("DELETE FROM readings WHERE batch_id = ?", (batch_id,))
            self._db.execute("COMMIT")
            return cur.rowcount

    def add_job_report(self, report: JobReport) -> bool:
        """Queue a job report durably (once per job id); True if it was new."""
        body = json.dumps(report.to_json_dict())
        with self._lock:
            cur = self._db.execute(
                "INSERT OR IGNORE INTO job_reports(job_id, body, queued_s) VALUES (?, ?, ?)",
                (report.job_id, body, time.time()),
            )
            return cur.rowcount == 1

    def next_job_report(self) -> tuple[str, dict[str, Any]] | None:
        with self._lock:
            row = self._db.execute(
                "SELECT job_id, body FROM job_reports ORDER BY seq LIMIT 1"
            ).fetchone()
        return None if row is None else (row[0], json.loads(row[1]))

    def forget_job_report(self, job_id: str) -> None:
        with self._lock:
            self._db.execute("DELETE FROM job_reports WHERE job_id = ?", (job_id,))

    def job_reports_waiting(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT count(*) FROM job_reports").fetchone()[0])

    def depth(self) -> tuple[int, float | None]:
        """(readings waiting, queue time of the oldest in unix s or None)."""
        with self._lock:
            n, oldest = self._db.execute("SELECT count(*), min(queued_s) FROM readings").fetchone()
        return int(n), oldest


def encode_batch(turner_id: str, batch_id: str, readings: list[dict[str, Any]]) -> bytes:
    """The request body: the Batch JSON (gateway.compost_record), zstd-compressed."""
    doc = {
        "turner_id": turner_id,
        "batch_id": batch_id,
        "created_utc": iso_utc(dt.datetime.now(dt.UTC)),
        "readings": readings,
    }
    raw = json.dumps(doc, separators=(",", ":")).encode()
    return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(raw)


class Uplink:
    """The sender thread. ``submit`` is what the OPC-UA compost method calls."""

    def __init__(
        self,
        store: UplinkStore,
        url: str,
        turner_id: str,
        token: str,
        ca_file: str | None = None,
        batch_max_readings: int = 500,
        timeout_s: float = 10.0,
        retry_initial_s: float = 0.5,
        retry_max_s: float = 30.0,
        idle_s: float = 0.5,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.store = store
        self.url = url.rstrip("/") + "/api/ingest"
        self.jobs_url = url.rstrip("/") + JOBS_PATH
        self.turner_id = turner_id
        self._token = token
        self.ca_file = ca_file
        self.batch_max_readings = batch_max_readings
        self.timeout_s = timeout_s
        self.retry_initial_s = retry_initial_s
        self.retry_max_s = retry_max_s
        self.idle_s = idle_s
        self._clock = clock
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._state: dict[str, Any] = {
            "State": "idle",
            "QueueDepth": 0,
            "OldestWaiting_s": 0.0,
            "LastSuccessUtc": "",
            "LastError": "",
            "BatchesSent": 0,
            "ReadingsSent": 0,
            "DuplicateBatches": 0,
            "Retries": 0,
            "RejectedBatches": 0,
            "RefusedFull": 0,
            "Accepted": 0,
        }
        self.job_reports_sent = 0  # not in the OPC-UA Status (its names are fixed)
        self._refresh_depth()

    # ------------------------------------------------------------- callers
    def submit(self, readings: list[CompostReading]) -> int:
        """Queue readings durably (any thread); StoreFull when it cannot."""
        try:
            added = self.store.add(readings)
        except StoreFull:
            with self._lock:
                self._state["RefusedFull"] += 1
                self._state["State"] = "disk_full"
            raise
        with self._lock:
            self._state["Accepted"] += added
        self._refresh_depth()
        self._wake.set()
        return added

    def submit_job_report(self, report: JobReport) -> bool:
        """Queue the night's job report durably (any thread); True if new."""
        added = self.store.add_job_report(report)
        self._wake.set()
        return added

    def status(self) -> dict[str, Any]:
        """A copy of the uplink's state for the OPC-UA Status (O(1), never blocks long)."""
        with self._lock:
            state = dict(self._state)
            oldest = self._oldest_s
        state["OldestWaiting_s"] = 0.0 if oldest is None else max(0.0, self._clock() - oldest)
        return state

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="uplink", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    # -------------------------------------------------------------- thread
    def _refresh_depth(self) -> None:
        depth, oldest = self.store.depth()
        with self._lock:
            self._state["QueueDepth"] = depth
            self._oldest_s = oldest

    def _set(self, **kw: Any) -> None:
        with self._lock:
            self._state.update(kw)

    def _run(self) -> None:
        import ssl

        lower_thread_priority(UPLINK_NICE)

        import httpx

        backoff = self.retry_initial_s
        while not self._stop.is_set():
            try:
                verify = ssl.create_default_context(cafile=self.ca_file or None)
                http = httpx.Client(verify=verify, timeout=self.timeout_s)
                break
            except (OSError, ValueError) as err:  # e.g. the CA file vanished
                self._set(State="tls_error", LastError=f"{type(err).__name__}: {err}")
                self._stop.wait(5.0)
        else:
            return
        with http:
            while not self._stop.is_set():
                try:
                    job = self.store.next_job_report()
                except sqlite3.Error as err:
                    self._set(State="store_error", LastError=str(err))
                    self._stop.wait(1.0)
                    continue
                if job is not None:
                    outcome = self._send_job(http, *job)
                    if outcome in ("ok", "rejected"):
                        self.store.forget_job_report(job[0])
                        backoff = self.retry_initial_s
                    else:
                        with self._lock:
                            self._state["Retries"] += 1
                        delay = backoff * (1.0 + 0.2 * random.random())
                        backoff = min(backoff * 2.0, self.retry_max_s)
                        self._stop.wait(delay)
                    continue
                try:
                    batch = self.store.next_batch(self.batch_max_readings)
                except sqlite3.Error as err:
                    self._set(State="store_error", LastError=str(err))
                    self._stop.wait(1.0)
                    continue
                if batch is None:
                    self._set(State="idle")
                    self._wake.wait(self.idle_s)
                    self._wake.clear()
                    continue
                batch_id, readings = batch
                outcome = self._send(http, batch_id, readings)
                if outcome in ("ok", "rejected"):
                    backoff = self.retry_initial_s
                    try:
                        if outcome == "ok":
                            self.store.ack(batch_id)
                        else:
                            self.store.quarantine(batch_id)
                    except sqlite3.Error as err:  # e.g. a full disk: the batch is sent again
                        self._set(State="store_error", LastError=str(err))
                        self._stop.wait(1.0)
                else:
                    with self._lock:
                        self._state["Retries"] += 1
                    delay = backoff * (1.0 + 0.2 * random.random())
                    backoff = min(backoff * 2.0, self.retry_max_s)
                    self._refresh_depth()
                    self._stop.wait(delay)
                    continue
                self._refresh_depth()

    def _send_job(self, http: Any, job_id: str, doc: dict[str, Any]) -> str:
        import httpx

        headers = {"Authorization": f"Bearer {self._token}", "Content-Type": CONTENT_TYPE}
        try:
            resp = http.post(self.jobs_url, content=json.dumps(doc), headers=headers)
        except httpx.HTTPError as err:
            self._set(State="link_down", LastError=f"{type(err).__name__}: {err}")
            return "retry"
        if resp.status_code == 200:
            with self._lock:
                self.job_reports_sent += 1
                self._state["State"] = "ok"
            return "ok"
        text = resp.text[:200]
        if resp.status_code in (401, 403, 408, 425, 429) or resp.status_code >= 500:
            self._set(State="server_error", LastError=f"job {job_id}: HTTP {resp.status_code}")
            return "retry"
        _log.error("server refused job report %s: HTTP %s %s", job_id, resp.status_code, text)
        with self._lock:
            self._state["RejectedBatches"] += 1
        return "rejected"

    def _send(self, http: Any, batch_id: str, readings: list[dict[str, Any]]) -> str:
        import httpx

        body = encode_batch(self.turner_id, batch_id, readings)
        headers = {
            "Authorization": f"Bearer {self._token}",
            "Content-Type": CONTENT_TYPE,
            "Content-Encoding": CONTENT_ENCODING,
        }
        try:
            resp = http.post(self.url, content=body, headers=headers)
        except httpx.HTTPError as err:
            self._set(State="link_down", LastError=f"{type(err).__name__}: {err}")
            return "retry"
        if resp.status_code == 200:
            info: dict[str, Any] = {}
            with contextlib.suppress(ValueError):
                info = resp.json()
            with self._lock:
                self._state["BatchesSent"] += 1
                self._state["ReadingsSent"] += len(readings)
                if info.get("duplicate"):
                    self._state["DuplicateBatches"] += 1
                self._state["State"] = "ok"
                self._state["LastSuccessUtc"] = iso_utc(dt.datetime.now(dt.UTC))
                self._state["LastError"] = ""
            return "ok"
        text = resp.text[:200]
        if resp.status_code in (408, 425, 429) or resp.status_code >= 500:
            self._set(State="server_error", LastError=f"HTTP {resp.status_code}: {text}")
            return "retry"
        if resp.status_code in (401, 403):
            # A credential problem is fixed by a person; keep the batch and retry slowly.
            self._set(State="unauthorized", LastError=f"HTTP {resp.status_code}: {text}")
            return "retry"
        _log.error("server refused batch %s for good: HTTP %s %s", batch_id, resp.status_code, text)
        with self._lock:
            self._state["RejectedBatches"] += 1
            self._state["LastError"] = f"HTTP {resp.status_code}: {text}"
        return "rejected"

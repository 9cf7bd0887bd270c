"""The plant server's Prometheus metrics (prometheus-client), on an address of its own
(``metrics.server_address``; `turner server --metrics HOST:PORT`).

Ingest: batches by outcome (the HTTP status of /api/ingest: 200 stored, 4xx
rejected, 503 database down), readings received and stored; the database: the
latency of each ingest and health query; the plant's alerts (how many of each
kind are current, set whenever the alerts are evaluated: after an ingest or a
job report, and on ``/api/alerts``). A scrape never touches the database.
"""

from __future__ import annotations

import time
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

DB_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)


class ServerMetrics:
    """The server's registry; ``wrap(app)`` counts the ingest outcomes,
    ``instrument(store)`` times the database."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        self.registry = registry if registry is not None else CollectorRegistry()
        r = self.registry
        self.batches = Counter(
            "turner_server_ingest_batches",
            "ingest requests by HTTP status (200 stored or duplicate; 4xx rejected; 503 db down)",
            ["code"],
            registry=r,
        )
        self.rejected = Counter(
            "turner_server_rejected_batches", "ingest requests refused (status >= 400)", registry=r
        )
        self.received = Counter(
            "turner_server_readings_received", "readings in accepted batches", registry=r
        )
        self.stored = Counter(
            "turner_server_readings_stored", "readings newly stored (not duplicates)", registry=r
        )
        self.db_seconds = Histogram(
            "turner_server_database_seconds",
            "database latency by operation",
            ["operation"],
            buckets=DB_BUCKETS_S,
            registry=r,
        )

        self.alerts = Gauge(
            "turner_server_alerts",
            "current alerts by plant and kind (overheating, ch4, not_turned, probe_silent)",
            ["plant", "kind"],
            registry=r,
        )

    def set_alerts(self, plant_id: str, alerts: Any) -> None:
        """The plant's current alerts (a list of server.alerts.Alert)."""
        from server.alerts import KINDS

        for kind in KINDS:
            self.alerts.labels(plant_id, kind).set(sum(1 for a in alerts if a.kind == kind))

    def instrument(self, store: Any) -> Any:
        """Time ``store.ingest`` and ``store.healthy`` and count what ingest stored."""
        ingest, healthy = store.ingest, store.healthy

        def timed_ingest(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                result = ingest(*args, **kwargs)
            finally:
                self.db_seconds.labels("ingest").observe(time.perf_counter() - t0)
            self.received.inc(result.readings)
            self.stored.inc(result.stored + result.marks)
            return result

        def timed_healthy() -> Any:
            with self.db_seconds.labels("health").time():
                return healthy()

        store.ingest, store.healthy = timed_ingest, timed_healthy
        return store

    def wrap(self, app: Any) -> Any:
        """An ASGI wrapper that counts each /api/ingest response by its status."""
        metrics = self

        async def counted(scope: dict, receive: Any, send: Any) -> None:
            if scope.get("type") != "http" or scope.get("path") != "/api/ingest":
                await app(scope, receive, send)
                return

            async def send_counted(message: dict) -> None:
                if message.get("type") == "http.response.start":
                    code = int(message.get("status", 0))
                    metrics.batches.labels(str(code)).inc()
                    if code >= 400:
                        metrics.rejected.inc()
                await send(message)

            await app(scope, receive, send_counted)

        return counted

    def serve(self, address: str) -> tuple[str, int]:
        """Start the /metrics endpoint (a thread of prometheus-client's); (host, port)."""
        host, _, port = address.rpartition(":")
        server, _thread = start_http_server(int(port), addr=host, registry=self.registry)
        return host, server.server_address[1]

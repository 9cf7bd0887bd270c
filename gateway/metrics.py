"""The communication process's Prometheus metrics (prometheus-client), on
``metrics.comm_address``: never in the scan's process, so a scrape (an HTTP
request, text formatting, a thread of prometheus-client's) never takes the scan's
interpreter lock.

What the communication process knows it learns from the process image: the scan's
status every status update (every few scans), the output image (mode, faults) at
the bridge's 50 Hz, and its own OPC-UA and uplink counters. So:

- scan period and jitter are histograms of samples: the jitter of the scan that
  built each status, and the mean period between two status updates (scans
  counted by the scan itself); overruns and scans are the scan's own totals;
- the PLC mode is a gauge per mode; faults count their onsets by name, safety
  reactions (entries into SAFE_STOP or FAULT) by the program's cause;
- CAN: frames received and sent, bus errors by kind (the CAN link's totals), E2E
  errors by frame and kind (the scan adds its per-frame counters to the status as
  ``M.e2e.<frame>.<kind>`` keys, which this module strips before OPC-UA sees them);
- OPC-UA: sessions, refused calls by reason; the uplink's queue depth and retries.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Mapping
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram, start_http_server
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

from dbc.contract import Mode

E2E_PREFIX = "M.e2e."
E2E_KINDS = ("wrong_crc", "repeated", "wrong_sequence", "sync", "ok_some_lost", "wrong_length")
JITTER_BUCKETS_S = (50e-6, 100e-6, 200e-6, 500e-6, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3)
PERIOD_BUCKETS_S = (5e-3, 8e-3, 9e-3, 9.5e-3, 10e-3, 10.5e-3, 11e-3, 12e-3, 15e-3, 20e-3, 50e-3)
REACTION_MODES = (Mode.SAFE_STOP, Mode.FAULT)
CAN_ERRORS = ("bus_errors", "error_frames", "bus_off", "unknown_id", "decode_error")


def e2e_status(counters_by_message: Mapping[str, Mapping[str, int]]) -> dict[str, int]:
    """The scan's per-frame E2E error counters as status keys (non-zero ones only:
    the status record stays small)."""
    out: dict[str, int] = {}
    for frame, counters in counters_by_message.items():
        for kind in E2E_KINDS:
            n = counters.get(kind, 0)
            if n:
                out[f"{E2E_PREFIX}{frame}.{kind}"] = n
    return out


def _num(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return 0.0


class CommMetrics:
    """Fed by ``observe(out, status)`` (the bridge thread), read by scrapes."""

    def __init__(self, gateway: Any = None, registry: CollectorRegistry | None = None) -> None:
        self.registry = registry if registry is not None else CollectorRegistry()
        self.gateway = gateway
        self._lock = threading.Lock()
        self._status: dict[str, Any] = {}
        self._e2e: dict[str, int] = {}
        self._mode = ""
        self._faults: frozenset[str] = frozenset()
        self._last_scans = -1
        self._last_t: float | None = None
        r = self.registry
        self.jitter = Histogram(
            "turner_scan_jitter_seconds",
            "scan start minus its deadline (one sample per status update)",
            buckets=JITTER_BUCKETS_S,
            registry=r,
        )
        self.period = Histogram(
            "turner_scan_period_seconds",
            "mean scan period between two status updates",
            buckets=PERIOD_BUCKETS_S,
            registry=r,
        )
        self.faults = Counter(
            "turner_plc_faults",
            "fault onsets seen in the output image, by fault",
            ["fault"],
            registry=r,
        )
        self.reactions = Counter(
            "turner_safety_reactions",
            "entries into SAFE_STOP or FAULT, by mode and the program's cause",
            ["mode", "cause"],
            registry=r,
        )
        r.register(_Collector(self))

    def observe(self, out: Any, status: Mapping[str, Any], now_s: float) -> None:
        """One bridge tick: the output image and the status as the scan published them."""
        mode = out.mode.name
        faults = frozenset(out.faults)
        with self._lock:
            scans = int(_num(status.get("Scans", 0)))
            if scans != self._last_scans:
                if "JitterLast_us" in status:
                    self.jitter.observe(max(_num(status["JitterLast_us"]), 0.0) / 1e6)
                if self._last_t is not None and self._last_scans >= 0 < scans - self._last_scans:
                    self.period.observe((now_s - self._last_t) / (scans - self._last_scans))
                self._last_scans, self._last_t = scans, now_s
            for fault in faults - self._faults:
                self.faults.labels(fault).inc()
            if mode != self._mode and out.mode in REACTION_MODES:
                cause = str(status.get("Cause", "")) or "unknown"
                self.reactions.labels(mode, cause).inc()
            self._mode, self._faults = mode, faults
            self._status = dict(status)
            self._e2e = {k: v for k, v in status.items() if k.startswith(E2E_PREFIX)}

    def attach(self, gateway: Any, clock: Any) -> None:
        """Observe every ``gateway.publish`` (and strip the metrics-only status keys
        before the OPC-UA address space sees them)."""
        self.gateway = gateway
        publish = gateway.publish

        def observed(out: Any, status: Mapping[str, Any]) -> None:
            with contextlib.suppress(Exception):  # metrics must never stop the bridge
                self.observe(out, status, clock())
            publish(out, {k: v for k, v in status.items() if not k.startswith(E2E_PREFIX)})

        gateway.publish = observed

    def serve(self, address: str) -> tuple[str, int]:
        """Start /metrics (prometheus-client's thread); returns (host, port)."""
        host, _, port = address.rpartition(":")
        server, _thread = start_http_server(int(port), addr=host, registry=self.registry)
        return host, server.server_address[1]

    def snapshot(self) -> tuple[dict[str, Any], dict[str, int], str]:
        with self._lock:
            return dict(self._status), dict(self._e2e), self._mode


class _Collector:
    """The totals the scan, the CAN link, the gateway and the uplink keep, read at
    scrape time."""

    def __init__(self, metrics: CommMetrics) -> None:
        self.m = metrics

    def describe(self) -> list:  # no scrape at registration
        return []

    def collect(self):  # noqa: ANN201 - prometheus-client's collector protocol
        status, e2e, mode = self.m.snapshot()
        g = GaugeMetricFamily("turner_plc_mode", "the PLC's mode (1: current)", labels=["mode"])
        for m in Mode:
            g.add_metric([m.name], 1.0 if m.name == mode else 0.0)
        yield g
        scans = CounterMetricFamily("turner_scans", "scans run by the scan task")
        scans.add_metric([], _num(status.get("Scans", 0)))
        yield scans
        over = CounterMetricFamily("turner_scan_overruns", "scans that missed their deadline")
        over.add_metric([], _num(status.get("Overruns", 0)))
        yield over
        frames = CounterMetricFamily("turner_can_frames", "CAN frames", labels=["direction"])
        frames.add_metric(["rx"], _num(status.get("Can_rx_frames", 0)))
        frames.add_metric(["tx"], _num(status.get("Can_tx_frames", 0)))
        yield frames
        errs = CounterMetricFamily("turner_can_bus_errors", "CAN errors by kind", labels=["kind"])
        for kind in CAN_ERRORS:
            errs.add_metric([kind], _num(status.get(f"Can_{kind}", 0)))
        yield errs
        e = CounterMetricFamily(
            "turner_e2e_errors",
            "E2E (Profile 11) errors by frame and kind",
            labels=["frame", "kind"],
        )
        for key, value in sorted(e2e.items()):
            frame, _, kind = key.removeprefix(E2E_PREFIX).rpartition(".")
            e.add_metric([frame, kind], _num(value))
        yield e
        gw = self.m.gateway
        counters = getattr(gw, "counters", None) or {}  # a property of the gateway
        if callable(counters):
            counters = counters()
        refused = CounterMetricFamily(
            "turner_opcua_refused", "OPC-UA calls and writes refused, by reason", labels=["reason"]
        )
        for key, value in sorted(counters.items()):
            if key.startswith("refused_"):
                refused.add_metric([key.removeprefix("refused_")], _num(value))
        yield refused
        accepted = CounterMetricFamily("turner_opcua_commands_accepted", "SetCommand accepted")
        accepted.add_metric([], _num(counters.get("commands_accepted", 0)))
        yield accepted
        sessions = GaugeMetricFamily("turner_opcua_sessions", "open OPC-UA sessions")
        sessions.add_metric([], float(_sessions(gw)))
        yield sessions
        depth = GaugeMetricFamily("turner_uplink_queue_depth", "readings waiting in the queue")
        depth.add_metric([], _num(status.get("Uplink.QueueDepth", 0)))
        yield depth
        retries = CounterMetricFamily("turner_uplink_retries", "uplink batches retried")
        retries.add_metric([], _num(status.get("Uplink.Retries", 0)))
        yield retries
        rejected = CounterMetricFamily("turner_uplink_rejected_batches", "refused by the server")
        rejected.add_metric([], _num(status.get("Uplink.RejectedBatches", 0)))
        yield rejected


def _sessions(gateway: Any) -> int:
    """Open sessions of the gateway's asyncua server (its internal server's map of
    activated sessions; 0 before it starts)."""
    server = getattr(gateway, "_server", None)
    sessions = getattr(getattr(server, "iserver", None), "_external_sessions", None)
    try:
        return len(sessions) if sessions is not None else 0
    except TypeError:
        return 0


def start_comm_metrics(config: Any, gateway: Any, clock: Any) -> CommMetrics | None:
    """The communication process's endpoint at ``metrics.comm_address`` ('' : none)."""
    address = config.metrics.comm_address
    if not address:
        return None
    metrics = CommMetrics()
    metrics.attach(gateway, clock)
    host, port = metrics.serve(address)
    print(f"METRICS url=http://{host}:{port}/metrics", flush=True)
    return metrics

"""Compost probe readings in navigation: read (CANopen), tag, forward (OPC-UA).

* ``ProbeReader`` is the probe's CANopen master on the bus: at start (and
  whenever the probe boots again) it configures the TPDO mapping, the event
  timer and the heartbeat by SDO and starts the node with NMT; it pairs
  TPDO1 (gases) and TPDO2 (temperature) by the sample counter, checks every
  value against the EDS limits and the status bits, and watches the
  heartbeat. A probe that is not OPERATIONAL or whose heartbeat stops yields
  ``stopped`` marks (one per sample period) instead of samples.
* ``WindrowMap`` finds the windrow a position is in, from a detected-windrows
  GeoJSON FeatureCollection (LineString ridges, ``id``, ``base_width_m``; the
  format windrow detection writes), in the same plant frame as the pose.
* ``tag`` makes the contract record (gateway.compost_record) from a sample,
  the fused pose and its covariance, the UTC time and the drum state.
* ``ReadingForwarder`` submits records to the PLC's own method
  Turner/Compost/SubmitReadings (never the Command variables), in batches,
  keeping them and retrying after a refusal or a link loss; a retried call
  carries the same reading ids, so nothing is stored twice.

Threads: the reader's callbacks run on canopen's notifier thread and only
put records into the forwarder's deque; the forwarder runs on an asyncio loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import json
import logging
import math
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import canopen
from shapely import STRtree
from shapely.geometry import LineString, Point

from dbc import load_database
from dbc.compost_probe import (
    CH4_INDEX,
    CO2_INDEX,
    HEARTBEAT_MS,
    HEARTBEAT_TIME_INDEX,
    HEARTBEAT_TIMEOUT_FACTOR,
    PROBE_NODE_ID,
    SAMPLE_PERIOD_MS,
    TEMPERATURE_INDEX,
    TPDO_MAPPING,
    ProbeStatus,
    heartbeat_cob_id,
    load_probe_od,
    quantity,
)
from dbc.contract import MCU_STATUS
from gateway.compost_record import (
    MAX_READINGS_PER_SUBMIT,
    CompostReading,
    dumps_readings,
)

_log = logging.getLogger(__name__)

FAULT_BITS = ProbeStatus.CO2_FAULT | ProbeStatus.CH4_FAULT | ProbeStatus.TEMPERATURE_FAULT
DRUM_ON_RPS = 0.5  # measured drum speed above this: the drum is turning


@dataclass(frozen=True)
class ProbeSample:
    """One paired sample (raw values as on the bus) or a ``stopped`` mark."""

    t_s: float  # unix time the sample's second TPDO was on the bus
    quality: str
    counter: int = 0
    co2_raw: int | None = None
    ch4_raw: int | None = None
    temperature_raw: int | None = None
    status: int = 0

    def values(self) -> tuple[float | None, float | None, float | None]:
        co2, ch4, temp = (quantity(i) for i in (CO2_INDEX, CH4_INDEX, TEMPERATURE_INDEX))
        return (
            None if self.co2_raw is None else co2.physical(self.co2_raw),
            None if self.ch4_raw is None else ch4.physical(self.ch4_raw),
            None if self.temperature_raw is None else temp.physical(self.temperature_raw),
        )


def classify(co2_raw: int, ch4_raw: int, temperature_raw: int, status: int) -> str:
    """``ok``, ``bad_status`` (fault or warming-up bits) or ``out_of_range`` (EDS limits)."""
    if status & (FAULT_BITS | ProbeStatus.WARMING_UP) or status > 15:
        return "bad_status"
    for index, raw in (
        (CO2_INDEX, co2_raw),
        (CH4_INDEX, ch4_raw),
        (TEMPERATURE_INDEX, temperature_raw),
    ):
        if not quantity(index).in_range(raw):
            return "out_of_range"
    return "ok"


class ProbeReader:
    """CANopen master of the compost probe on ``bus`` (the bus stays the caller's)."""

    def __init__(
        self,
        bus: can.BusABC,
        on_sample: Callable[[ProbeSample], None],
        node_id: int = PROBE_NODE_ID,
        sample_period_ms: int = SAMPLE_PERIOD_MS,
        heartbeat_ms: int = HEARTBEAT_MS,
        sdo_timeout_s: float = 1.0,
        on_drum_speed: Callable[[float], None] | None = None,
    ) -> None:
        self.on_sample = on_sample
        self.node_id = node_id
        self.sample_period_ms = sample_period_ms
        self.heartbeat_ms = heartbeat_ms
        self.network = canopen.Network(bus)
        self.node = canopen.RemoteNode(node_id, load_probe_od(node_id))
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        self.network.add_node(self.node)
        self._lock = threading.Lock()
        self._half: dict[int, tuple[int, dict[int, int]]] = {}  # counter -> (pdo, values)
        self._last_heartbeat_s: float | None = None
        self._nmt_state: int | None = None
        self._configured = threading.Event()
        self._reconfigure = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_mark_s = 0.0
        self._seen_operational = False
        self.counters = {
            "samples": 0,
            "ok": 0,
            "out_of_range": 0,
            "bad_status": 0,
            "stopped": 0,
            "unpaired": 0,
            "configured": 0,
            "config_errors": 0,
            "boot_ups": 0,
        }
        self._on_drum_speed = on_drum_speed
        if on_drum_speed is not None:
            self._mcu = load_database().get_message_by_name(MCU_STATUS)
            self.network.subscribe(self._mcu.frame_id, self._on_mcu_status)

    # ----------------------------------------------------------------- API
    def start(self) -> None:
        """Start listening, configure the probe, and watch it (own thread)."""
        self.network.subscribe(heartbeat_cob_id(self.node_id), self._on_heartbeat)
        self.network.connect()
        self._thread = threading.Thread(target=self._supervise, name="probe-reader", daemon=True)
        self._thread.start()

    def wait_configured(self, timeout_s: float = 10.0) -> bool:
        return self._configured.wait(timeout_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.network.notifier is not None:
            self.network.notifier.stop(2.0)
            self.network.notifier = None

    @property
    def nmt_state(self) -> int | None:
        return self._nmt_state

    # -------------------------------------------------------- configuration
    def configure(self) -> None:
        """Write the TPDO mapping, event timer and heartbeat by SDO, then NMT start."""
        node = self.node
        node.nmt.state = "PRE-OPERATIONAL"
        node.sdo[HEARTBEAT_TIME_INDEX].raw = self.heartbeat_ms
        node.tpdo.read(from_od=True)
        for pdo, objects in TPDO_MAPPING.items():
            m = node.tpdo[pdo]
            m.clear()
            for index in objects:
                m.add_variable(index)
            m.trans_type = 254
            m.event_timer = self.sample_period_ms
            m.enabled = True
            m.save()
            if self._on_pdo not in m.callbacks:
                m.add_callback(self._on_pdo)
        node.nmt.state = "OPERATIONAL"
        self.counters["configured"] += 1
        _log.info(
            "compost probe 0x%02X configured: %d ms samples, %d ms heartbeat",
            self.node_id,
            self.sample_period_ms,
            self.heartbeat_ms,
        )

    def _supervise(self) -> None:
        period_s = self.sample_period_ms / 1000.0
        while not self._stop.is_set():
            if not self._configured.is_set() or self._reconfigure.is_set():
                self._reconfigure.clear()
                try:
                    self.configure()
                    self._configured.set()
                except Exception as err:  # no answer: the probe is absent or booting
                    self._reconfigure.set()  # try again
                    self.counters["config_errors"] += 1
                    _log.warning("compost probe configuration failed: %s", err)
                    self._stop.wait(1.0)
                    continue
            self._check_alive(time.time(), period_s)
            self._stop.wait(min(period_s, 0.1))

    def _check_alive(self, now_s: float, period_s: float) -> None:
        timeout_s = HEARTBEAT_TIMEOUT_FACTOR * self.heartbeat_ms / 1000.0
        hb = self._last_heartbeat_s
        alive = hb is not None and now_s - hb <= timeout_s and self._nmt_state == 5
        if alive:
            self._seen_operational = True
            self._last_mark_s = now_s
            return
        # Marks only for a probe that has measured before: one that never came up
        # is absent (counted in config_errors), not a gap in the windrow's data.
        if self._seen_operational and now_s - self._last_mark_s >= period_s:
            self._last_mark_s = now_s
            self.counters["stopped"] += 1
            self._emit(ProbeSample(t_s=now_s, quality="stopped"))

    # ---------------------------------------------------------- bus handlers
    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not data:
            return
        state = data[0] & 0x7F
        self._last_heartbeat_s = time.time()
        previous, self._nmt_state = self._nmt_state, state
        if state == 0:  # boot-up: the probe restarted and lost its configuration
            self.counters["boot_ups"] += 1
            self._reconfigure.set()
        elif previous == 5 and state != 5:
            _log.warning("compost probe left OPERATIONAL (NMT state %d)", state)

    def _on_mcu_status(self, can_id: int, data: bytearray, timestamp: float) -> None:
        try:
            values = self._mcu.decode(bytes(data), decode_choices=False)
        except Exception:
            return
        if self._on_drum_speed is not None:
            self._on_drum_speed(float(values["DrumSpeed"]))

    def _on_pdo(self, pdo_map: Any) -> None:
        pdo = 1 if pdo_map.cob_id == self.node.tpdo[1].cob_id else 2
        values = {var.index: int(var.raw) for var in pdo_map.map}
        counter = values.get(0x2004, 0)
        with self._lock:
            other = self._half.pop(counter, None)
            if other is None or other[0] == pdo:
                if other is not None:
                    self.counters["unpaired"] += 1
                self._half[counter] = (pdo, values)
                if len(self._half) > 8:  # a lost partner: forget the oldest half
                    self._half.pop(next(iter(self._half)))
                    self.counters["unpaired"] += 1
                return
        merged = {**other[1], **values}
        status = merged.get(0x2003, 0)
        quality = classify(merged[CO2_INDEX], merged[CH4_INDEX], merged[TEMPERATURE_INDEX], status)
        self.counters["samples"] += 1
        self.counters[quality] += 1
        # The bus's time of the frame (the hub's or the kernel's), not this
        # thread's: a busy host must not tag a sample with a later pose.
        stamp = getattr(pdo_map, "timestamp", None)
        self._emit(
            ProbeSample(
                t_s=float(stamp) if stamp else time.time(),
                quality=quality,
                counter=counter,
                co2_raw=merged[CO2_INDEX],
                ch4_raw=merged[CH4_INDEX],
                temperature_raw=merged[TEMPERATURE_INDEX],
                status=status,
            )
        )

    def _emit(self, sample: ProbeSample) -> None:
        try:
            self.on_sample(sample)
        except Exception:
            _log.exception("compost sample handler failed")


# -- windrows ---------------------------------------------------------------------------


class WindrowMapError(ValueError):
    """A windrows file that is not the detected-windrows GeoJSON."""


class WindrowMap:
    """Which windrow a point is in: within half the base width of its ridge."""

    def __init__(self, collection: dict[str, Any]) -> None:
        if not isinstance(collection, dict) or collection.get("type") != "FeatureCollection":
            raise WindrowMapError("expected a GeoJSON FeatureCollection")
        self.ids: list[str] = []
        self.lines: list[LineString] = []
        self.half_widths: list[float] = []
        for i, f in enumerate(collection.get("features", [])):
            geom = (f or {}).get("geometry") or {}
            props = (f or {}).get("properties") or {}
            if geom.get("type") != "LineString":
                raise WindrowMapError(f"feature {i}: geometry must be a LineString ridge")
            if props.get("id") is None:
                raise WindrowMapError(f"feature {i}: properties.id is missing")
            width = float(props.get("base_width_m", 2.8))
            if not width > 0:
                raise WindrowMapError(f"feature {i}: base_width_m must be > 0")
            coords = [(float(c[0]), float(c[1])) for c in geom.get("coordinates", [])]
            if len(coords) < 2:
                raise WindrowMapError(f"feature {i}: a ridge needs 2+ points")
            self.ids.append(str(props["id"]))
            self.lines.append(LineString(coords))
            self.half_widths.append(width / 2.0)
        self._tree = STRtree(self.lines) if self.lines else None

    @classmethod
    def load(cls, path: str | Path) -> WindrowMap:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as err:
            raise WindrowMapError(f"{path}: {err}") from None
        try:
            return cls(doc)
        except WindrowMapError as err:
            raise WindrowMapError(f"{path}: {err}") from None

    def locate(self, x_m: float, y_m: float) -> str | None:
        """The id of the windrow whose base contains the point (nearest ridge), or None."""
        if self._tree is None:
            return None
        p = Point(x_m, y_m)
        best, best_d = None, float("inf")
        for i in self._tree.query(p.buffer(max(self.half_widths))):
            d = self.lines[int(i)].distance(p)
            if d <= self.half_widths[int(i)] and d < best_d:
                best, best_d = self.ids[int(i)], d
        return best


# -- tagging -------------------------------------------------------------------------


@dataclass(frozen=True)
class TaggedPose:
    """The fused pose at the sample's time: position, heading and covariance."""

    x_m: float
    y_m: float
    yaw_rad: float
    cov: tuple[float, float, float, float, float, float]  # xx, xy, xyaw, yy, yyaw, yawyaw


def new_reading_id() -> str:
    return uuid.uuid4().hex


def tag(
    sample: ProbeSample,
    pose: TaggedPose,
    time_utc: dt.datetime,
    drum_on: bool,
    windrows: WindrowMap | None,
    reading_id: str | None = None,
) -> CompostReading:
    co2, ch4, temp = sample.values()
    if sample.quality != "ok":
        # Marks keep no value a daily mean could pick up by mistake.
        co2 = ch4 = temp = None
    return CompostReading(
        reading_id=reading_id or new_reading_id(),
        time_utc=time_utc,
        x_m=pose.x_m,
        y_m=pose.y_m,
        yaw_rad=pose.yaw_rad,
        pose_cov=pose.cov,
        windrow_id=None if windrows is None else windrows.locate(pose.x_m, pose.y_m),
        drum_on=drum_on,
        quality=sample.quality,  # type: ignore[arg-type]
        co2_ppm=co2,
        ch4_pct_vol=ch4,
        core_temperature_c=temp,
        probe_status=sample.status,
    )


class ProbeTagger:
    """Tags the probe's samples with navigation's fused pose, on navigation's loop.

    The reader's callbacks (canopen's notifier thread) only append to a deque
    and note the measured drum speed; ``flush`` runs on the loop that owns the
    filter, so the pose is never read while the filter is half updated. A
    sample waits at most one flush period (the pose then is up to that much
    newer than the sample: 0.1 s at 0.5 m/s is 5 cm, inside an RTK-guided
    windrow's metre-wide core). Samples that arrive before the filter has a
    pose are counted and dropped: a reading without a position is no
    measurement of a windrow.
    """

    def __init__(
        self,
        put: Callable[[CompostReading], None],
        pose: Callable[[], TaggedPose | None],
        windrows: WindrowMap | None = None,
        drum_on_rps: float = DRUM_ON_RPS,
        max_waiting: int = 10_000,
    ) -> None:
        self._put = put
        self._pose = pose
        self.windrows = windrows
        self.drum_on_rps = drum_on_rps
        self._waiting: deque[ProbeSample] = deque(maxlen=max_waiting)
        self._drum_rps = 0.0
        self.counters = {"tagged": 0, "no_pose": 0, "in_windrow": 0, "drum_on": 0}

    def on_sample(self, sample: ProbeSample) -> None:
        """Any thread: one sample (or mark) from the reader."""
        self._waiting.append(sample)

    def on_drum_speed(self, drum_rps: float) -> None:
        """Any thread: the MCU's measured drum speed."""
        self._drum_rps = drum_rps

    @property
    def drum_on(self) -> bool:
        return abs(self._drum_rps) > self.drum_on_rps

    def flush(self) -> int:
        """Tag and hand on every waiting sample; returns how many were tagged."""
        if not self._waiting:
            return 0
        pose = self._pose()
        n = 0
        while self._waiting:
            sample = self._waiting.popleft()
            if pose is None:
                self.counters["no_pose"] += 1
                continue
            utc = dt.datetime.fromtimestamp(sample.t_s, dt.UTC)
            reading = tag(sample, pose, utc, self.drum_on, self.windrows)
            self._put(reading)
            n += 1
            self.counters["in_windrow"] += reading.windrow_id is not None
            self.counters["drum_on"] += reading.drum_on
        self.counters["tagged"] += n
        return n


def pose_of(x: Any, P: Any, ix: int, iy: int, iyaw: int) -> TaggedPose:
    """A TaggedPose from a filter's state vector and covariance (their indices)."""
    return TaggedPose(
        x_m=float(x[ix]),
        y_m=float(x[iy]),
        yaw_rad=math.remainder(float(x[iyaw]), math.tau),
        cov=(
            float(P[ix, ix]),
            float(P[ix, iy]),
            float(P[ix, iyaw]),
            float(P[iy, iy]),
            float(P[iy, iyaw]),
            float(P[iyaw, iyaw]),
        ),
    )


# -- forwarding ------------------------------------------------------------------------


class ReadingForwarder:
    """Submit readings to the PLC's Turner/Compost/SubmitReadings method."""

    def __init__(
        self,
        endpoint: str,
        pki_dir: str | Path,
        user: str,
        password: str,
        max_buffered: int = 100_000,
        batch_size: int = 200,
        flush_s: float = 0.2,
        backoff_max_s: float = 5.0,
    ) -> None:
        self.endpoint = endpoint
        self.pki_dir = Path(pki_dir)
        self.user = user
        self._password = password
        self.batch_size = min(batch_size, MAX_READINGS_PER_SUBMIT)
        self.flush_s = flush_s
        self.backoff_max_s = backoff_max_s
        self._buf: deque[CompostReading] = deque()
        self.max_buffered = max_buffered
        self._lock = threading.Lock()
        self._stop = asyncio.Event()
        self.stats = {
            "queued": 0,
            "submitted": 0,
            "calls": 0,
            "refused": 0,
            "link_losses": 0,
            "dropped_overflow": 0,
        }

    def put(self, reading: CompostReading) -> None:
        """Any thread: queue one reading (the oldest is dropped, counted, when full)."""
        with self._lock:
            if len(self._buf) >= self.max_buffered:
                self._buf.popleft()
                self.stats["dropped_overflow"] += 1
            self._buf.append(reading)
            self.stats["queued"] += 1

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._buf)

    def stop(self) -> None:
        self._stop.set()

    async def drain(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.pending and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        return not self.pending

    async def run(self) -> None:
        from asyncua import ua

        from gateway.opcua_contract import COMPOST, NAMESPACE_URI, SUBMIT_READINGS
        from nav.client import _LINK_ERRORS, connect_client, turner_node

        backoff = 0.2
        while not self._stop.is_set():
            client = None
            try:
                client = await connect_client(
                    self.endpoint, self.pki_dir, self.user, self._password
                )
                compost = await turner_node(client, COMPOST)
                ns = await client.get_namespace_index(NAMESPACE_URI)
                method = f"{ns}:{SUBMIT_READINGS}"
                backoff = 0.2
                while not self._stop.is_set():
                    with self._lock:
                        chunk = [self._buf[i] for i in range(min(self.batch_size, len(self._buf)))]
                    if not chunk:
                        with contextlib.suppress(TimeoutError):
                            await asyncio.wait_for(self._stop.wait(), self.flush_s)
                        continue
                    self.stats["calls"] += 1
                    try:
                        await asyncio.wait_for(
                            compost.call_method(method, ua.Variant(dumps_readings(chunk))), 10.0
                        )
                    except ua.UaStatusCodeError as err:
                        self.stats["refused"] += 1
                        _log.warning("PLC refused %d readings: %s", len(chunk), err)
                        await asyncio.sleep(min(backoff, self.backoff_max_s))
                        backoff *= 2
                        continue
                    done = {r.reading_id for r in chunk}
                    with self._lock:
                        while self._buf and self._buf[0].reading_id in done:
                            self._buf.popleft()
                    self.stats["submitted"] += len(chunk)
                    backoff = 0.2
            except _LINK_ERRORS as err:
                self.stats["link_losses"] += 1
                _log.warning("compost forwarder: link to the PLC lost (%s)", err)
            finally:
                if client is not None:
                    with contextlib.suppress(Exception):
                        await asyncio.wait_for(client.disconnect(), 2.0)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), backoff)
            backoff = min(backoff * 2, self.backoff_max_s)

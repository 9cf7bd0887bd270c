"""`turner bench compost --out DIR`: a composting season in minutes.

A plant with several windrows built weeks apart ages over simulated months;
every day the turner passes over each windrow with the probe (the drum on
when it is a turning day, more often while a windrow is young). The chain
is the real one: the probe is a CANopen node on the hub's bus, navigation's
reader configures it by SDO and pairs its TPDOs, the samples are tagged
(pose with covariance, UTC, windrow by position from the detected-windrows
GeoJSON, drum state) and forwarded over OPC-UA to the PLC process, whose
uplink queues them in SQLite and sends zstd batches over HTTPS through a
link that goes down now and then to the plant server, which is also killed
once mid-batch and restarted. Probe faults (bad status, out of range, a
stopped probe that reboots) become marks. At the end ``summary.json`` counts
what was generated, stored, doubled and lost, and a headless browser looks
at the page.

What is simulated: time (each sample is a point in the season; the probe
samples every ``SAMPLE_PERIOD_MS`` of wall time), the turner's pose (the
season's truth for that sample, matched by the probe's sample counter, with
RTK-like noise and covariance, stands in for the EKF's pose at the sample's
bus time),
and the drum state (the season's turning plan; on the machine it is the
MCU's measured drum speed, which the reader also decodes from MCU_Status).
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.compost_stack import CompostChain
from nav.compost import ProbeReader, ProbeSample, TaggedPose, WindrowMap, tag
from sim.compost_probe import CompostModel, ProbeNode, ProbeSite

SEASON_START = dt.datetime(2026, 4, 1, 6, 0, tzinfo=dt.UTC)
SAMPLE_PERIOD_MS = 20  # wall time per sample on the bench (the machine: 1000 ms)
PASS_MINUTES = 4.0  # simulated time one pass over a windrow takes
TURNING_AGES = (1, 3, 6, 10, 14, 19, 25, 32, 40, 49, 59, 70, 82, 95, 110, 126, 143, 161)
RTK_SIGMA_M = 0.01
BENCH_PASSWORD = "bench-compost"  # the page's viewer in a bench run (loopback only)


@dataclass
class Windrow:
    wid: str
    ridge: np.ndarray  # (n, 2) plant frame, metres
    base_width_m: float
    built_day: int
    turnings: set[int] = field(default_factory=set)

    def point(self, s: float) -> tuple[float, float, float]:
        """Position and heading at fraction s (0..1) of the ridge."""
        seg = np.diff(self.ridge, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        d = s * cum[-1]
        i = int(min(np.searchsorted(cum, d, side="right") - 1, len(seg) - 1))
        f = (d - cum[i]) / lengths[i]
        x, y = self.ridge[i] + f * seg[i]
        return float(x), float(y), math.atan2(seg[i][1], seg[i][0])


def make_plant(n_windrows: int, seed: int) -> list[Windrow]:
    """Curved ridges 45-60 m long, 8 m apart, built three weeks apart."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_windrows):
        length = float(rng.uniform(45, 60))
        xs = np.linspace(0, length, 12)
        ys = 8.0 * k + 0.8 * np.sin(xs / length * math.pi * rng.uniform(0.8, 1.6))
        w = Windrow(f"W{k + 1}", np.column_stack([xs, ys]), float(rng.uniform(2.5, 3.0)), 21 * k)
        w.turnings = {w.built_day + a for a in TURNING_AGES}
        out.append(w)
    return out


def plant_geojson(windrows: list[Windrow]) -> dict[str, Any]:
    """The detected-windrows format (windrow detection's output)."""
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [[round(x, 3), round(y, 3), 1.6] for x, y in w.ridge],
                },
                "properties": {
                    "id": w.wid,
                    "base_width_m": round(w.base_width_m, 2),
                    "length_m": round(float(np.sum(np.hypot(*np.diff(w.ridge, axis=0).T))), 2),
                    "height_m": 1.6,
                    "confidence": 1.0,
                },
            }
            for w in windrows
        ],
    }


@dataclass(frozen=True)
class WorldState:
    wall_s: float
    site: ProbeSite
    pose: TaggedPose
    utc: dt.datetime
    drum_on: bool
    day: int


class Season:
    """The season's truth, advanced one probe sample at a time (the probe's site())."""

    def __init__(
        self, windrows: list[Windrow], days: int, samples_per_pass: int, seed: int
    ) -> None:
        self.windrows = windrows
        self.days = days
        self.samples_per_pass = samples_per_pass
        self.rng = np.random.default_rng(seed + 1)
        self._plan = self._build_plan()
        self.index = 0
        self._lock = threading.Lock()
        self._history: list[WorldState] = []
        self._by_counter: dict[int, WorldState] = {}
        self.finished = threading.Event()
        self.faults: dict[int, str] = {}
        n = len(self._plan)
        for frac, kind in ((0.3, "bad_status"), (0.5, "out_of_range"), (0.7, "stop")):
            self.faults[int(frac * n)] = kind
        self.on_fault = None  # set by the runner: callable(kind)

    def _build_plan(self) -> list[tuple[int, Windrow | None, float, float]]:
        """(day, windrow or None for transit, fraction along, minutes into the day)."""
        plan = []
        for day in range(self.days):
            minute = 0.0
            for w in self.windrows:
                if day < w.built_day:
                    continue
                plan.append((day, None, 0.0, minute))  # driving to the windrow: outside
                for j in range(self.samples_per_pass):
                    s = (j + 0.5) / self.samples_per_pass
                    plan.append((day, w, s, minute + PASS_MINUTES * s))
                minute += PASS_MINUTES + 6.0
        return plan

    @property
    def total(self) -> int:
        return len(self._plan)

    def advance(self) -> ProbeSite:
        """Called by the probe before each sample: move on and say where it is."""
        with self._lock:
            i = min(self.index, len(self._plan) - 1)
            day, w, s, minute = self._plan[i]
            utc = SEASON_START + dt.timedelta(days=day, minutes=minute)
            if w is None:
                x, y, yaw = -6.0, 8.0 * (self.index % 4), 0.0
                site = ProbeSite(0, 0, 1, in_windrow=False)
                drum = False
            else:
                x0, y0, yaw = w.point(s)
                lateral = float(self.rng.uniform(-0.35, 0.35))
                x = x0 - math.sin(yaw) * lateral * w.base_width_m / 2
                y = y0 + math.cos(yaw) * lateral * w.base_width_m / 2
                age = day - w.built_day + minute / 1440.0
                last = max((t for t in w.turnings if t <= day), default=w.built_day)
                since = day - last + minute / 1440.0
                drum = day in w.turnings
                site = ProbeSite(age, since, abs(lateral))
            noise = self.rng.normal(0.0, RTK_SIGMA_M, 2)
            var = RTK_SIGMA_M**2
            pose = TaggedPose(
                float(x + noise[0]),
                float(y + noise[1]),
                float(math.atan2(math.sin(yaw), math.cos(yaw))),
                (var, 0.0, 0.0, var, 0.0, 1e-5),
            )
            state = WorldState(time.time(), site, pose, utc, drum, day)
            self._history.append(state)
            if len(self._history) > 64:
                del self._history[:32]
            fault = self.faults.pop(self.index, None)
            self.index += 1
            if self.index >= len(self._plan):
                self.finished.set()
        if fault is not None and self.on_fault is not None:
            self.on_fault(fault)
        return site

    def sent(self, counter: int) -> None:
        """The probe sent the sample it last asked ``advance`` for, as ``counter``."""
        with self._lock:
            if self._history:
                self._by_counter[counter] = self._history[-1]

    def state_for(self, counter: int) -> WorldState | None:
        """The world at the sample the probe sent as ``counter`` (the bench's stand-in
        for the EKF's pose at the sample's time: on a busy host the bus time of a
        frame can be a sample late, the counter never is)."""
        with self._lock:
            return self._by_counter.get(counter)

    def state_at(self, wall_s: float) -> WorldState | None:
        """The latest world state at or before ``wall_s`` (the tagger's pose source)."""
        with self._lock:
            for st in reversed(self._history):
                if st.wall_s <= wall_s:
                    return st
            return self._history[0] if self._history else None


def run_season(
    out: Path,
    days: int = 150,
    n_windrows: int = 4,
    samples_per_pass: int = 6,
    database: str | None = None,
    seed: int = 7,
    serve: bool = False,
) -> dict[str, Any]:
    import can

    from bench.compost_page import look_at_page
    from server.store import Store

    out.mkdir(parents=True, exist_ok=True)
    windrows = make_plant(n_windrows, seed)
    geo_path = out / "windrows.geojson"
    geo_path.write_text(json.dumps(plant_geojson(windrows), indent=1))
    season = Season(windrows, days, samples_per_pass, seed)
    wmap = WindrowMap.load(geo_path)
    t_start = time.monotonic()
    outages: list[dict[str, Any]] = []
    generated: list[str] = []
    print(
        f"bench compost: {n_windrows} windrows, {days} days, {season.total} probe samples planned",
        flush=True,
    )
    with CompostChain(out, database=database, windrows=geo_path) as chain:
        print(f"  chain up: server {chain.server_url}, PLC {chain.endpoint}", flush=True)
        probe_bus = can.Bus(interface="remote", channel=chain.channel)
        reader_bus = can.Bus(interface="remote", channel=chain.channel)
        probe = ProbeNode(probe_bus, season.advance, CompostModel(seed), on_sample=season.sent)

        def fault(kind: str) -> None:
            if kind == "bad_status":
                probe.status_bits = 2
                threading.Timer(0.1, setattr, (probe, "status_bits", 0)).start()
            elif kind == "out_of_range":
                probe.out_of_range = True
                threading.Timer(0.1, setattr, (probe, "out_of_range", False)).start()
            elif kind == "stop":
                probe.stop()
                threading.Timer(1.0, probe.reboot).start()
            print(f"  probe fault: {kind} at sample {season.index}", flush=True)

        season.on_fault = fault
        fwd = chain.forwarder(batch_size=200)

        def on_sample(sample: ProbeSample) -> None:
            st = (
                season.state_for(sample.counter)
                if sample.quality != "stopped"
                else season.state_at(sample.t_s)
            )
            if st is None:
                return
            reading = tag(sample, st.pose, st.utc, st.drum_on, wmap)
            generated.append(reading.reading_id)
            fwd.put(reading)

        reader = ProbeReader(
            reader_bus, on_sample, sample_period_ms=SAMPLE_PERIOD_MS, heartbeat_ms=100
        )
        loop = asyncio.new_event_loop()
        fwd_thread = threading.Thread(
            target=loop.run_until_complete, args=(fwd.run(),), daemon=True
        )
        fwd_thread.start()
        probe.start()
        reader.start()
        if not reader.wait_configured(20.0):
            raise RuntimeError("the probe was not configured")
        outage_at = [0.2, 0.45, 0.8]
        server_kill_at = 0.6
        next_progress = time.monotonic()
        last_index, last_move = -1, time.monotonic()
        while not season.finished.wait(0.1):
            if season.index != last_index:
                last_index, last_move = season.index, time.monotonic()
            elif time.monotonic() - last_move > 60.0:
                raise RuntimeError(
                    f"the probe stopped sampling at {season.index}/{season.total}: "
                    f"reader {reader.counters}"
                )
            frac = season.index / season.total
            if outage_at and frac >= outage_at[0]:
                outage_at.pop(0)
                t0 = time.monotonic() - t_start
                chain.link.down()
                time.sleep(4.0)
                chain.link.up()
                outages.append({"kind": "link_down", "at_s": round(t0, 1), "duration_s": 4.0})
                print(f"  uplink link down for 4 s at {t0:.0f} s", flush=True)
            if server_kill_at is not None and frac >= server_kill_at:
                server_kill_at = None
                t0 = time.monotonic() - t_start
                chain.kill_server()
                held = chain.start_server(env={"TURNER_SERVER_COMMIT_DELAY_S": "30"})
                held.wait_for_line(r"INGEST-HOLD", 60.0)
                chain.kill_server()  # killed with a batch's transaction open
                chain.start_server()
                outages.append(
                    {
                        "kind": "server_killed_twice_second_mid_batch",
                        "at_s": round(t0, 1),
                        "duration_s": round(time.monotonic() - t_start - t0, 1),
                    }
                )
                print(f"  server killed, and killed again mid-batch, at {t0:.0f} s", flush=True)
            if time.monotonic() >= next_progress:
                st = season.state_at(time.time())
                day = st.day if st else 0
                print(
                    f"  day {day:3d}/{days}  samples {season.index}/{season.total}  "
                    f"forwarder pending {fwd.pending}",
                    flush=True,
                )
                next_progress += 5.0
        time.sleep(0.5)  # the last sample's stopped-probe marks, if any
        reader.stop()
        probe.close()
        deadline = time.monotonic() + 120
        store = Store(chain.database)
        while time.monotonic() < deadline:
            if fwd.pending == 0:
                status = asyncio.run(chain.read_status("Uplink.QueueDepth"))
                if status["Uplink.QueueDepth"] == 0:
                    break
            time.sleep(0.5)
        fwd.stop()
        fwd_thread.join(10)
        uplink = asyncio.run(
            chain.read_status(
                "Uplink.QueueDepth",
                "Uplink.BatchesSent",
                "Uplink.DuplicateBatches",
                "Uplink.Retries",
                "Uplink.LastSuccessUtc",
                "Uplink.State",
            )
        )
        counts = store.counts()
        stored_ids = store.reading_ids("readings") + store.reading_ids("probe_marks")
        page_url = chain.server_url + "/"
        shot = out / "page.png"
        store.add_user("bench", chain.plant_id, "viewer", password=BENCH_PASSWORD)
        page = look_at_page(
            page_url,
            out / "server-tls" / "cert.pem",
            shot,
            windrow=windrows[0].wid,
            sign_in=("bench", BENCH_PASSWORD),
        )
        for b in (probe_bus, reader_bus):
            b.shutdown()
        summary = {
            "benchmark": "compost season",
            "days": days,
            "windrows": [w.wid for w in windrows],
            "probe_samples": probe.samples_sent,
            "reader": reader.counters,
            "readings_generated": len(generated),
            "readings_stored": len(stored_ids),
            "measurements_stored": counts["readings"],
            "marks_stored": counts["probe_marks"],
            "duplicates": len(stored_ids) - len(set(stored_ids)),
            "lost": len(set(generated) - set(stored_ids)),
            "unexpected": len(set(stored_ids) - set(generated)),
            "forwarder": dict(fwd.stats),
            "uplink": uplink,
            "outages": outages,
            "database": {"dialect": store.dialect, "url": str(store.engine.url)},
            "daily_rows": counts["daily"],
            "page_url": page_url,
            "page": {k: v for k, v in page.items() if k != "windrow_colours"},
            "wall_s": round(time.monotonic() - t_start, 1),
        }
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        print(
            json.dumps(
                {
                    k: summary[k]
                    for k in (
                        "readings_generated",
                        "readings_stored",
                        "duplicates",
                        "lost",
                        "outages",
                        "database",
                    )
                },
                indent=2,
                default=str,
            )
        )
        print(f"page: {page_url}  (screenshot {shot})", flush=True)
        if serve:
            print("serving the page until Ctrl-C", flush=True)
            try:
                while True:
                    time.sleep(1)
            except KeyboardInterrupt:
                pass
        else:
            print(
                f"serve it again: turner server --database {chain.database} "
                f"--tls-dir {out / 'server-tls'}",
                flush=True,
            )
    return summary

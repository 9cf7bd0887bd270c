"""`turner perf plant --json`: the plant server at plant scale.

A plant of ``windrows`` windrows with ``days`` of probe readings (the issue's
plant: 100 windrows, three years at one sample a minute per probe position
is ~1.6e8; ``--readings`` sets how many) is generated in bulk:

- PostgreSQL (a private cluster, bench/pg_cluster.py, or ``--pg-url``): the
  readings go in with ``COPY ... (FORMAT BINARY)`` from fixed-width numpy
  records (no per-row Python), into the schema the migrations build, with
  the readings' primary key and index dropped for the load and built after
  it (what a bulk load does); the daily and hourly roll-ups are then built
  with one ``INSERT ... SELECT ... GROUP BY`` each. From then on the server
  keeps them as data arrives: ``ingest`` times the real ``/api/ingest`` with
  its incremental roll-up on top of the big table.
- SQLite (the default for a small plant): the same rows through
  ``executemany`` in large transactions.

Then a real `turner server` process over HTTPS answers, ``requests`` times
each: the plan of the last night (``/api/plan``), a windrow's six months of
daily min/mean/max (``/api/windrows/{id}/daily``, the page's months view) and
its hygienisation record (``/api/windrows/{id}/report``, from the hourly
roll-up over its life), with p50/p95; the database's size on disk.
Progress goes to stderr; the JSON object is the result.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import shutil
import sqlite3
import ssl
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

PLANT = "plant"
TURNER = "t1"
END_DAY = dt.date(2026, 12, 24)
LIFE_DAYS = 150  # a windrow place is rebuilt every 150 days
PG_EPOCH = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)
COV = b"[1e-4,0,0,1e-4,0,1e-5]"
COLUMNS = (
    "turner_id, reading_id, time_utc, plant_id, windrow_id, x_m, y_m, yaw_rad, pose_cov, "
    "drum_on, co2_ppm, ch4_pct_vol, core_temperature_c, probe_status, batch_id"
)


@dataclass
class PlantBenchSettings:
    """What `turner perf plant` measures (turner/perf_plant.py has the options)."""

    json: bool = False
    readings: int = 1_000_000  # on PostgreSQL
    sqlite_readings: int = 1_000_000
    windrows: int = 100
    days: int = 1095
    requests: int = 50
    databases: str = "postgresql,sqlite"
    chunk: int = 500_000
    pg_url: str = ""  # an existing server instead of a private cluster
    ingest_batches: int = 10


def _say(msg: str) -> None:
    print(f"perf plant: {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------ the data
def _model(idx: np.ndarray, s: PlantBenchSettings, n_total: int) -> dict[str, np.ndarray]:
    """Readings ``idx`` (global numbers) of the plant: windrow = idx % W, the
    sample step idx // W (all windrows sampled at the same times)."""
    w = s.windrows
    k = (idx % w).astype(np.int64)
    step = idx // w
    steps = max(1, n_total // w)
    interval_s = s.days * 86400.0 / steps
    t_s = step * interval_s  # seconds since the first day
    age = (t_s / 86400.0 + (k * 37) % LIFE_DAYS) % LIFE_DAYS
    heat = (1.0 - np.exp(-age / 2.0)) * np.exp(-age / 90.0)
    rng = np.random.default_rng(int(idx[0]) if len(idx) else 0)
    temp = 12.0 + 58.0 * heat + rng.normal(0, 0.8, len(idx))
    ch4 = 7.0 * np.exp(-age / 35.0) * (0.5 + 0.5 * rng.random(len(idx)))
    co2 = 1500.0 + 30000.0 * np.exp(-age / 70.0) * rng.random(len(idx))
    return {
        "k": k,
        "t_s": t_s,
        "age": age,
        "temp": temp,
        "ch4": ch4,
        "co2": co2,
        "x": 2.0 + 40.0 * rng.random(len(idx)),
        "y": 8.0 * k + rng.normal(0, 0.3, len(idx)),
        "drum": (age % 3.0) < (interval_s / 86400.0),
    }


def _total(s: PlantBenchSettings, db: str = "postgresql") -> int:
    return s.readings if db == "postgresql" else s.sqlite_readings


def _start(s: PlantBenchSettings) -> dt.datetime:
    return dt.datetime.combine(END_DAY - dt.timedelta(days=s.days - 1), dt.time(), tzinfo=dt.UTC)


HEX = np.frombuffer(b"0123456789abcdef", dtype=np.uint8)


def _ids(idx: np.ndarray) -> np.ndarray:
    """Reading ids ``r`` + 11 hex digits (fixed width for the binary COPY)."""
    shifts = np.arange(40, -4, -4, dtype=np.uint64)
    digits = (idx.astype(np.uint64)[:, None] >> shifts) & np.uint64(0xF)
    buf = np.empty((len(idx), 12), dtype=np.uint8)
    buf[:, 0] = ord("r")
    buf[:, 1:] = HEX[digits]
    return buf.view("S12").ravel()


def _wids(n: int) -> np.ndarray:
    return np.array([f"W{k + 1:03d}".encode() for k in range(n)], dtype="S4")


def _binary_dtype() -> np.dtype:
    f: list[tuple[str, str]] = [("nf", ">i2")]
    for name, kind in (
        ("turner", "S2"),
        ("rid", "S12"),
        ("t", ">i8"),
        ("plant", "S5"),
        ("wid", "S4"),
        ("x", ">f8"),
        ("y", ">f8"),
        ("yaw", ">f8"),
        ("cov", f"S{len(COV)}"),
        ("drum", "u1"),
        ("co2", ">f8"),
        ("ch4", ">f8"),
        ("temp", ">f8"),
        ("status", ">i4"),
        ("batch", "S4"),
    ):
        f += [(f"len_{name}", ">i4"), (name, kind)]
    return np.dtype(f)


def _binary_chunk(a: int, b: int, s: PlantBenchSettings) -> bytes:
    idx = np.arange(a, b, dtype=np.int64)
    m = _model(idx, s, s.readings)
    dtype = _binary_dtype()
    rec = np.zeros(len(idx), dtype=dtype)
    rec["nf"] = 15
    for name in dtype.names:
        if name.startswith("len_"):
            rec[name] = dtype[name[4:]].itemsize
    start_us = int((_start(s) - PG_EPOCH).total_seconds() * 1e6)
    rec["turner"] = TURNER.encode()
    rec["rid"] = _ids(idx)
    rec["t"] = start_us + (m["t_s"] * 1e6).astype(np.int64)
    rec["plant"] = PLANT.encode()
    rec["wid"] = _wids(s.windrows)[m["k"]]
    rec["x"], rec["y"], rec["yaw"] = m["x"], m["y"], 0.0
    rec["cov"] = COV
    rec["drum"] = m["drum"]
    rec["co2"], rec["ch4"], rec["temp"] = m["co2"], m["ch4"], m["temp"]
    rec["batch"] = b"bulk"
    return rec.tobytes()


def _sqlite_rows(a: int, b: int, s: PlantBenchSettings):  # type: ignore[no-untyped-def]
    idx = np.arange(a, b, dtype=np.int64)
    m = _model(idx, s, s.sqlite_readings)
    start = np.datetime64(_start(s).replace(tzinfo=None), "us")
    times = start + (m["t_s"] * 1e6).astype("timedelta64[us]")
    text = np.char.replace(np.datetime_as_string(times, unit="us"), "T", " ")
    rids = _ids(idx).astype(str)
    wids = _wids(s.windrows).astype(str)[m["k"]]
    cov = COV.decode()
    for i in range(len(idx)):
        yield (
            TURNER,
            rids[i],
            text[i],
            PLANT,
            wids[i],
            float(m["x"][i]),
            float(m["y"][i]),
            0.0,
            cov,
            bool(m["drum"][i]),
            float(m["co2"][i]),
            float(m["ch4"][i]),
            float(m["temp"][i]),
            0,
            "bulk",
        )


# ------------------------------------------------------------------ loading
def _hour_sql(dialect: str) -> str:
    if dialect == "postgresql":
        return "date_trunc('hour', time_utc AT TIME ZONE 'UTC') AT TIME ZONE 'UTC'"
    return "strftime('%Y-%m-%d %H:00:00.000000', time_utc)"


def _day_sql(dialect: str) -> str:
    return "(time_utc AT TIME ZONE 'UTC')::date" if dialect == "postgresql" else "date(time_utc)"


def _rollups_sql(dialect: str) -> list[str]:
    day, hour = _day_sql(dialect), _hour_sql(dialect)
    turned = "bool_or(drum_on)" if dialect == "postgresql" else "max(drum_on)"
    stats = ", ".join(
        f"min({c}), avg({c}), max({c})" for c in ("core_temperature_c", "co2_ppm", "ch4_pct_vol")
    )
    return [
        "INSERT INTO daily (plant_id, windrow_id, day, n, temperature_min_c, temperature_mean_c, "
        "temperature_max_c, co2_min_ppm, co2_mean_ppm, co2_max_ppm, ch4_min_pct_vol, "
        "ch4_mean_pct_vol, ch4_max_pct_vol, turned) "
        f"SELECT plant_id, windrow_id, {day}, count(*), {stats}, {turned} FROM readings "
        f"WHERE windrow_id IS NOT NULL GROUP BY plant_id, windrow_id, {day}",
        "INSERT INTO hourly (plant_id, windrow_id, hour_utc, n, temperature_min_c, "
        "temperature_mean_c, temperature_max_c) "
        f"SELECT plant_id, windrow_id, {hour}, count(*), min(core_temperature_c), "
        "avg(core_temperature_c), max(core_temperature_c) FROM readings "
        f"WHERE windrow_id IS NOT NULL GROUP BY plant_id, windrow_id, {hour}",
    ]


def _load_postgresql(url: str, s: PlantBenchSettings) -> dict[str, Any]:
    import psycopg

    n = _total(s, "postgresql")
    conninfo = url.replace("postgresql+psycopg://", "postgresql://")
    out: dict[str, Any] = {"readings": n}
    with psycopg.connect(conninfo, autocommit=True) as conn:
        conn.execute("SET maintenance_work_mem = '1GB'")
        conn.execute("SET work_mem = '1GB'")  # the roll-ups' hash aggregation in memory
        conn.execute("SET synchronous_commit = off")
        conn.execute("ALTER TABLE readings DROP CONSTRAINT readings_pkey")
        conn.execute("DROP INDEX readings_windrow_time")
        t0 = time.perf_counter()
        header = b"PGCOPY\n\xff\r\n\x00" + (0).to_bytes(4, "big") + (0).to_bytes(4, "big")
        sql = f"COPY readings ({COLUMNS}) FROM STDIN (FORMAT BINARY)"
        with conn.cursor() as cur, cur.copy(sql) as copy:
            copy.write(header)
            last = time.monotonic()
            for a in range(0, n, s.chunk):
                copy.write(_binary_chunk(a, min(n, a + s.chunk), s))
                if time.monotonic() - last > 10:
                    last = time.monotonic()
                    rate = (a + s.chunk) / (time.perf_counter() - t0)
                    _say(f"postgresql: COPY {a + s.chunk:,}/{n:,} ({rate:,.0f} rows/s)")
            copy.write((-1).to_bytes(2, "big", signed=True))
        copy_s = time.perf_counter() - t0
        out["copy_s"] = round(copy_s, 1)
        out["copy_rows_per_s"] = round(n / copy_s)
        _say(f"postgresql: COPY done in {copy_s:.0f} s; building the key and the index")
        t1 = time.perf_counter()
        conn.execute(
            "ALTER TABLE readings ADD CONSTRAINT readings_pkey "
            "PRIMARY KEY (turner_id, reading_id, time_utc)"
        )
        conn.execute(
            "CREATE INDEX readings_windrow_time ON readings (plant_id, windrow_id, time_utc)"
        )
        out["index_s"] = round(time.perf_counter() - t1, 1)
        _say(f"postgresql: key and index in {out['index_s']} s; roll-ups")
        t2 = time.perf_counter()
        for q in _rollups_sql("postgresql"):
            conn.execute(q)
        out["rollups_s"] = round(time.perf_counter() - t2, 1)
        conn.execute("ANALYZE")
        out["load_total_s"] = round(time.perf_counter() - t0, 1)
        out["load_rows_per_s"] = round(n / out["load_total_s"])
        out["database_bytes"] = int(
            conn.execute("SELECT pg_database_size(current_database())").fetchone()[0]
        )
        out["readings_table_bytes"] = int(
            conn.execute("SELECT pg_total_relation_size('readings')").fetchone()[0]
        )
    return out


def _load_sqlite(path: Path, s: PlantBenchSettings) -> dict[str, Any]:
    n = _total(s, "sqlite")
    out: dict[str, Any] = {"readings": n}
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=OFF")
    db.execute("DROP INDEX readings_windrow_time")
    t0 = time.perf_counter()
    last = time.monotonic()
    marks = ",".join("?" * 15)
    for a in range(0, n, s.chunk):
        db.execute("BEGIN")
        db.executemany(
            f"INSERT INTO readings ({COLUMNS}) VALUES ({marks})",
            _sqlite_rows(a, min(n, a + s.chunk), s),
        )
        db.execute("COMMIT")
        if time.monotonic() - last > 10:
            last = time.monotonic()
            rate = (a + s.chunk) / (time.perf_counter() - t0)
            _say(f"sqlite: {a + s.chunk:,}/{n:,} ({rate:,.0f} rows/s)")
    out["insert_s"] = round(time.perf_counter() - t0, 1)
    out["insert_rows_per_s"] = round(n / out["insert_s"])
    t1 = time.perf_counter()
    db.execute("CREATE INDEX readings_windrow_time ON readings (plant_id, windrow_id, time_utc)")
    out["index_s"] = round(time.perf_counter() - t1, 1)
    _say(f"sqlite: inserted in {out['insert_s']} s, index {out['index_s']} s; roll-ups")
    t2 = time.perf_counter()
    db.execute("BEGIN")
    for q in _rollups_sql("sqlite"):
        db.execute(q)
    db.execute("COMMIT")
    out["rollups_s"] = round(time.perf_counter() - t2, 1)
    db.execute("ANALYZE")
    db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    db.close()
    out["load_total_s"] = round(time.perf_counter() - t0, 1)
    out["load_rows_per_s"] = round(n / out["load_total_s"])
    out["database_bytes"] = path.stat().st_size
    return out


def _plant_records(url: str, s: PlantBenchSettings) -> str:
    """Windrows on the map, each one's current life, a viewer; returns the token."""
    from server.store import Store

    store = Store(url)
    geo = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[0, 8 * k], [45, 8 * k]]},
                "properties": {"id": f"W{k + 1:03d}", "base_width_m": 2.8},
            }
            for k in range(s.windrows)
        ],
    }
    store.set_windrows(PLANT, geo)
    for k in range(s.windrows):
        # The age of windrow k at the end (the model's), so its life started then.
        age_end = ((s.days - 1) + (k * 37) % LIFE_DAYS) % LIFE_DAYS
        set_up = END_DAY - dt.timedelta(days=int(age_end))
        store.set_life(PLANT, f"W{k + 1:03d}", set_up, batch_id=f"B{k // 10:02d}")
    store.add_turner(TURNER, PLANT, token="perf-turner-token")
    token = store.add_user("perf", PLANT, "viewer")
    store.engine.dispose()
    return token


# ---------------------------------------------------------------- requests
def _percentiles(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1000.0
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p95_ms": round(float(np.percentile(a, 95)), 2),
        "max_ms": round(float(a.max()), 2),
        "n": len(xs),
    }


def _measure_http(url: str, run_dir: Path, token: str, s: PlantBenchSettings) -> dict[str, Any]:
    import httpx

    from bench.procs import spawn
    from gateway.uplink import encode_batch

    args = ["server", "--database", url, "--port", "0", "--tls-dir", str(run_dir / "tls")]
    proc = spawn(args, run_dir / "server.log", name="server")
    try:
        base = proc.wait_for_line(r"READY url=(https://\S+)", 120).group(1).rstrip("/")
        ca = ssl.create_default_context(cafile=run_dir / "tls" / "cert.pem")
        head = {"Authorization": f"Bearer {token}"}
        out: dict[str, Any] = {}
        with httpx.Client(base_url=base, verify=ca, timeout=120, headers=head) as http:
            night = END_DAY.isoformat()
            first = (END_DAY - dt.timedelta(days=182)).isoformat()
            wids = [f"W{k + 1:03d}" for k in range(s.windrows)]
            http.get(f"/api/plan?date={night}")  # warm the connection and the caches
            for name, path in (
                ("plan", lambda i: f"/api/plan?date={night}"),
                (
                    "months_view",
                    lambda i: f"/api/windrows/{wids[i % len(wids)]}/daily?from={first}&to={night}",
                ),
                ("report", lambda i: f"/api/windrows/{wids[i % len(wids)]}/report"),
            ):
                times, last = [], None
                for i in range(s.requests):
                    t0 = time.perf_counter()
                    r = http.get(path(i))
                    times.append(time.perf_counter() - t0)
                    if r.status_code != 200:
                        raise RuntimeError(f"{name}: HTTP {r.status_code}: {r.text[:200]}")
                    last = r.json()
                out[name] = _percentiles(times)
                if name == "plan":
                    out[name]["due"] = len(last["due"])
                elif name == "months_view":
                    out[name]["days"] = len(last["days"])
                else:
                    out[name]["proof_days"] = len(last["proof"])
                _say(f"{name}: p50 {out[name]['p50_ms']} ms, p95 {out[name]['p95_ms']} ms")
            # New data on top of the big table: the roll-ups kept at ingest.
            times = []
            t_new = dt.datetime.combine(END_DAY, dt.time(20), tzinfo=dt.UTC)
            for b in range(s.ingest_batches):
                readings = [
                    {
                        "reading_id": f"new{b:03d}-{j:04d}",
                        "time_utc": (t_new + dt.timedelta(seconds=60 * j + b)).isoformat(),
                        "x_m": 10.0,
                        "y_m": 8.0 * (j % s.windrows),
                        "yaw_rad": 0.0,
                        "pose_cov": [1e-4, 0, 0, 1e-4, 0, 1e-5],
                        "windrow_id": wids[j % len(wids)],
                        "drum_on": False,
                        "quality": "ok",
                        "co2_ppm": 5000.0,
                        "ch4_pct_vol": 1.0,
                        "core_temperature_c": 60.0,
                        "probe_status": 0,
                    }
                    for j in range(500)
                ]
                body = encode_batch(TURNER, f"perf-{b}", readings)
                t0 = time.perf_counter()
                r = http.post(
                    "/api/ingest",
                    content=body,
                    headers={
                        "Authorization": "Bearer perf-turner-token",
                        "Content-Encoding": "zstd",
                    },
                )
                times.append(time.perf_counter() - t0)
                if r.status_code != 200:
                    raise RuntimeError(f"ingest: HTTP {r.status_code}: {r.text[:200]}")
            out["ingest_500_readings"] = _percentiles(times)
            out["ingest_500_readings"]["readings_per_s"] = round(500 / float(np.median(times)))
        return out
    finally:
        proc.terminate()


def _run_one(db: str, s: PlantBenchSettings, work: Path) -> dict[str, Any]:
    from server.store import Store

    if db == "postgresql":
        from bench.pg_cluster import fresh_database, pg_cluster

        if s.pg_url:
            return _run_pg(fresh_database(s.pg_url), s, work)
        with pg_cluster() as url:
            return _run_pg(fresh_database(url), s, work)
    path = work / "plant.sqlite"
    store = Store(str(path))
    store.migrate()
    store.engine.dispose()
    _say(f"sqlite: {s.sqlite_readings:,} readings into {path}")
    load = _load_sqlite(path, s)
    token = _plant_records(str(path), s)
    http = _measure_http(f"sqlite:///{path}", work, token, s)
    return {"database": "sqlite", "load": load, **http}


def _run_pg(url: str, s: PlantBenchSettings, work: Path) -> dict[str, Any]:
    from server.store import Store

    store = Store(url)
    store.migrate()
    store.engine.dispose()
    _say(f"postgresql: {s.readings:,} readings")
    load = _load_postgresql(url, s)
    token = _plant_records(url, s)
    http = _measure_http(url, work, token, s)
    return {"database": "postgresql", "load": load, **http}


def measure(s: PlantBenchSettings) -> dict[str, Any]:
    dbs = [d.strip() for d in s.databases.split(",") if d.strip()]
    bad = [d for d in dbs if d not in ("postgresql", "sqlite")]
    if bad or not dbs:
        raise ValueError(f"--databases: postgresql and/or sqlite, got {s.databases!r}")
    if s.windrows < 1 or s.windrows > 999 or s.days < 1 or s.requests < 1:
        raise ValueError("--windrows 1..999, --days >= 1, --requests >= 1")
    result: dict[str, Any] = {
        "benchmark": "plant server at plant scale",
        "host": {"machine": platform.machine(), "cpus": os.cpu_count()},
        "plant": {"windrows": s.windrows, "days": s.days, "end_day": END_DAY.isoformat()},
        "requests_each": s.requests,
        "goals": {"plan_s": 1.0, "months_view_p95_ms": 200, "report_p95_ms": 200},
        "results": [],
    }
    for db in dbs:
        work = Path(tempfile.mkdtemp(prefix=f"turner-perf-plant-{db}-"))
        try:
            result["results"].append(_run_one(db, s, work))
        finally:
            shutil.rmtree(work, ignore_errors=True)
    for r in result["results"]:
        r["meets_goals"] = (
            r["plan"]["p95_ms"] <= 1000.0
            and r["months_view"]["p95_ms"] <= 200.0
            and r["report"]["p95_ms"] <= 200.0
        )
    return result


def main_json(s: PlantBenchSettings) -> str:
    return json.dumps(measure(s), indent=2)

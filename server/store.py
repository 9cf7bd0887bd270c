"""The plant server's storage: one SQL layer (SQLAlchemy Core) over SQLite or
PostgreSQL.

``Store.ingest`` is the idempotent heart: in ONE transaction it records the
batch id (with a hash of its readings), inserts the readings not stored
before (primary key turner + reading id + time), keeps probe marks apart,
and recomputes the daily aggregates of every (windrow, day) it touched. A
server killed in the middle rolls the whole batch back; the uplink sends the
same batch again, and it lands once. A batch id seen before with the same
content is a duplicate (nothing stored, answered as a success); with other
content it is a replay and refused.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import json
import secrets
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from gateway.compost_record import Batch, CompostReading
from gateway.job_report import JobReport
from server.hygienisation import HourStats
from server.schema import (
    alerts_sent,
    batches,
    daily,
    hourly,
    jobs,
    metadata,
    probe_marks,
    readings,
    sessions,
    turners,
    turnings,
    users,
    windrow_life,
    windrow_matches,
    windrows,
)
from server.turning_rules import DayStats, Turning, WindrowLife
from server.windrow_identity import match_windrows

ROLES = ("viewer", "operator", "admin")
SESSION_LIFETIME = dt.timedelta(hours=12)

MIGRATIONS_DIR = Path(__file__).with_name("migrations")


class StoreError(RuntimeError):
    """A database that cannot be used (message names what failed)."""


class ReplayError(ValueError):
    """A batch id seen before with different content."""


@dataclass(frozen=True)
class IngestResult:
    batch_id: str
    duplicate: bool
    readings: int
    stored: int
    marks: int
    already_stored: int

    def to_json(self) -> dict[str, Any]:
        return {
            "batch_id": self.batch_id,
            "duplicate": self.duplicate,
            "readings": self.readings,
            "stored": self.stored,
            "marks": self.marks,
            "already_stored": self.already_stored,
        }


def normalise_url(url: str) -> str:
    """``postgresql://`` means psycopg 3; a bare path means a SQLite file."""
    if url.startswith("postgresql://") or url.startswith("postgres://"):
        return "postgresql+psycopg://" + url.split("://", 1)[1]
    if "://" not in url:
        return f"sqlite:///{Path(url).resolve()}"
    return url


def make_engine(url: str) -> Engine:
    url = normalise_url(url)
    if url.startswith("sqlite"):
        engine = sa.create_engine(url, connect_args={"timeout": 30})

        @sa.event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=FULL")
            cur.close()

        return engine
    return sa.create_engine(url, pool_pre_ping=True)


def migrate(engine: Engine) -> None:
    """Bring the schema to the newest Alembic revision."""
    from alembic import command
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def content_hash(batch: Batch) -> str:
    body = json.dumps([r.to_json_dict() for r in batch.readings], sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def _day_bounds(day: dt.date) -> tuple[dt.datetime, dt.datetime]:
    start = dt.datetime.combine(day, dt.time(), tzinfo=dt.UTC)
    return start, start + dt.timedelta(days=1)


def _aware(t: dt.datetime) -> dt.datetime:
    return t if t.tzinfo is not None else t.replace(tzinfo=dt.UTC)


def _hour(t: dt.datetime) -> dt.datetime:
    return t.astimezone(dt.UTC).replace(minute=0, second=0, microsecond=0)


def _as_date(v: Any) -> dt.date:
    return v if isinstance(v, dt.date) else dt.date.fromisoformat(str(v))


def _as_hour(v: Any) -> dt.datetime:
    if isinstance(v, dt.datetime):
        return _aware(v).astimezone(dt.UTC)
    text = str(v)
    return dt.datetime.fromisoformat(text if len(text) > 13 else text + ":00").replace(
        tzinfo=dt.UTC
    )


def hash_password(password: str) -> str:
    """scrypt with a random salt (hashlib's: no new dependency)."""
    salt = secrets.token_bytes(16)
    digest = hashlib.scrypt(password.encode(), salt=salt, n=2**14, r=8, p=1)
    return f"scrypt$16384$8$1${salt.hex()}${digest.hex()}"


def check_password(password: str, stored: str | None) -> bool:
    if not stored:
        return False
    try:
        _, n, r, p, salt, digest = stored.split("$")
        got = hashlib.scrypt(
            password.encode(), salt=bytes.fromhex(salt), n=int(n), r=int(r), p=int(p)
        )
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got.hex(), digest)


class Store:
    def __init__(self, url: str, commit_delay_s: float = 0.0) -> None:
        self.url = normalise_url(url)
        self.engine = make_engine(url)
        self.dialect = self.engine.dialect.name
        # Fault injection for the bench: hold each ingest transaction open this long
        # before its commit (a server killed then must lose the whole batch).
        self.commit_delay_s = commit_delay_s
        self._lock = threading.Lock()  # SQLite: one writer at a time

    # ---------------------------------------------------------------- admin
    def migrate(self) -> None:
        try:
            migrate(self.engine)
        except sa.exc.SQLAlchemyError as err:
            raise StoreError(f"--database: cannot migrate {self.engine.url!r}: {err}") from None

    def healthy(self) -> bool:
        try:
            with self.engine.connect() as conn:
                conn.execute(sa.text("SELECT 1"))
            return True
        except sa.exc.SQLAlchemyError:
            return False

    def add_turner(self, turner_id: str, plant_id: str, token: str | None = None) -> str:
        """Register a turner with a new token (returned once; only its hash is kept)."""
        token = token or secrets.token_urlsafe(32)
        with self.engine.begin() as conn:
            conn.execute(sa.delete(turners).where(turners.c.turner_id == turner_id))
            conn.execute(
                sa.insert(turners).values(
                    turner_id=turner_id,
                    plant_id=plant_id,
                    token_sha256=token_hash(token),
                    created_utc=dt.datetime.now(dt.UTC),
                )
            )
        return token

    def authenticate(self, token: str) -> tuple[str, str] | None:
        """(turner id, plant id) for a token, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(turners.c.turner_id, turners.c.plant_id).where(
                    turners.c.token_sha256 == token_hash(token)
                )
            ).first()
        return None if row is None else (row[0], row[1])

    # --------------------------------------------------------------- ingest
    def ingest(self, batch: Batch, turner_id: str, plant_id: str) -> IngestResult:
        digest = content_hash(batch)
        with self._lock, self.engine.begin() as conn:
            seen = conn.execute(
                sa.select(batches.c.content_sha256).where(
                    batches.c.turner_id == turner_id, batches.c.batch_id == batch.batch_id
                )
            ).first()
            if seen is not None:
                if seen[0] != digest:
                    raise ReplayError(
                        f"batch {batch.batch_id} was received before with other content"
                    )
                return IngestResult(batch.batch_id, True, len(batch.readings), 0, 0, 0)
            measurements = [r for r in batch.readings if r.is_measurement()]
            marks = [r for r in batch.readings if not r.is_measurement()]
            new_m = self._insert_new(conn, readings, measurements, turner_id, plant_id, batch)
            new_k = self._insert_new(conn, probe_marks, marks, turner_id, plant_id, batch)
            tagged = [r for r in new_m if r.windrow_id is not None]
            if tagged:
                self._refresh_daily(
                    conn, plant_id, {(r.windrow_id, r.time_utc.date()) for r in tagged}
                )
                self._refresh_hourly(
                    conn, plant_id, {(r.windrow_id, _hour(r.time_utc)) for r in tagged}
                )
            conn.execute(
                sa.insert(batches).values(
                    turner_id=turner_id,
                    batch_id=batch.batch_id,
                    content_sha256=digest,
                    n_readings=len(batch.readings),
                    n_new=len(new_m) + len(new_k),
                    received_utc=dt.datetime.now(dt.UTC),
                )
            )
            if self.commit_delay_s > 0:
                print(f"INGEST-HOLD batch={batch.batch_id}", flush=True)
                time.sleep(self.commit_delay_s)
        already = len(batch.readings) - len(new_m) - len(new_k)
        return IngestResult(
            batch.batch_id, False, len(batch.readings), len(new_m), len(new_k), already
        )

    def _insert_new(
        self,
        conn: Connection,
        table: sa.Table,
        items: list[CompostReading],
        turner_id: str,
        plant_id: str,
        batch: Batch,
    ) -> list[CompostReading]:
        if not items:
            return []
        existing: set[str] = set()
        ids = [r.reading_id for r in items]
        for i in range(0, len(ids), 500):
            chunk = ids[i : i + 500]
            existing.update(
                row[0]
                for row in conn.execute(
                    sa.select(table.c.reading_id).where(
                        table.c.turner_id == turner_id, table.c.reading_id.in_(chunk)
                    )
                )
            )
        new: list[CompostReading] = []
        seen: set[str] = set()
        for r in items:
            if r.reading_id in existing or r.reading_id in seen:
                continue
            seen.add(r.reading_id)
            new.append(r)
        if new:
            rows = []
            for r in new:
                row = {
                    "turner_id": turner_id,
                    "reading_id": r.reading_id,
                    "time_utc": r.time_utc,
                    "plant_id": plant_id,
                    "windrow_id": r.windrow_id,
                    "x_m": r.x_m,
                    "y_m": r.y_m,
                    "yaw_rad": r.yaw_rad,
                    "pose_cov": json.dumps(list(r.pose_cov)),
                    "drum_on": r.drum_on,
                    "co2_ppm": r.co2_ppm,
                    "ch4_pct_vol": r.ch4_pct_vol,
                    "core_temperature_c": r.core_temperature_c,
                    "probe_status": r.probe_status,
                    "batch_id": batch.batch_id,
                }
                if table is probe_marks:
                    row["quality"] = r.quality
                rows.append(row)
            conn.execute(sa.insert(table), rows)
        return new

    def _day_of(self, column: Any) -> Any:
        """The UTC calendar day of a timestamp column, in this database's SQL."""
        if self.dialect == "postgresql":
            return sa.cast(sa.func.timezone("UTC", column), sa.Date)
        return sa.func.date(column)

    def _refresh_daily(
        self, conn: Connection, plant_id: str, touched: set[tuple[str, dt.date]]
    ) -> None:
        """Recompute the daily rows of the (windrow, day) pairs a batch touched from
        the readings: one grouped query and one delete, whatever their number."""
        wids = sorted({w for w, _ in touched})
        start, _ = _day_bounds(min(d for _, d in touched))
        _, end = _day_bounds(max(d for _, d in touched))
        c = readings.c
        day = self._day_of(c.time_utc).label("day")
        rows = conn.execute(
            sa.select(
                c.windrow_id,
                day,
                sa.func.count(),
                sa.func.min(c.core_temperature_c),
                sa.func.avg(c.core_temperature_c),
                sa.func.max(c.core_temperature_c),
                sa.func.min(c.co2_ppm),
                sa.func.avg(c.co2_ppm),
                sa.func.max(c.co2_ppm),
                sa.func.min(c.ch4_pct_vol),
                sa.func.avg(c.ch4_pct_vol),
                sa.func.max(c.ch4_pct_vol),
                sa.func.max(sa.case((c.drum_on, 1), else_=0)),
            )
            .where(
                c.plant_id == plant_id,
                c.windrow_id.in_(wids),
                c.time_utc >= start,
                c.time_utc < end,
            )
            .group_by(c.windrow_id, day)
        ).all()
        fresh = []
        for row in rows:
            d = _as_date(row[1])
            if (row[0], d) not in touched:
                continue
            fresh.append(
                {
                    "plant_id": plant_id,
                    "windrow_id": row[0],
                    "day": d,
                    "n": int(row[2]),
                    "temperature_min_c": float(row[3]),
                    "temperature_mean_c": float(row[4]),
                    "temperature_max_c": float(row[5]),
                    "co2_min_ppm": float(row[6]),
                    "co2_mean_ppm": float(row[7]),
                    "co2_max_ppm": float(row[8]),
                    "ch4_min_pct_vol": float(row[9]),
                    "ch4_mean_pct_vol": float(row[10]),
                    "ch4_max_pct_vol": float(row[11]),
                    "turned": bool(row[12]),
                }
            )
        conn.execute(
            sa.delete(daily).where(
                daily.c.plant_id == plant_id,
                sa.tuple_(daily.c.windrow_id, daily.c.day).in_(sorted(touched)),
            )
        )
        if fresh:
            conn.execute(sa.insert(daily), fresh)

    def _hour_of(self, column: Any) -> Any:
        """The UTC hour of a timestamp column, in this database's SQL."""
        if self.dialect == "postgresql":
            return sa.func.date_trunc("hour", sa.func.timezone("UTC", column))
        return sa.func.strftime("%Y-%m-%d %H", column)

    def _refresh_hourly(
        self, conn: Connection, plant_id: str, touched: set[tuple[str, dt.datetime]]
    ) -> None:
        """Recompute the hourly core-temperature rows of the (windrow, hour) pairs a
        batch touched (one grouped query and one delete)."""
        wids = sorted({w for w, _ in touched})
        c = readings.c
        hour = self._hour_of(c.time_utc).label("hour")
        rows = conn.execute(
            sa.select(
                c.windrow_id,
                hour,
                sa.func.count(),
                sa.func.min(c.core_temperature_c),
                sa.func.avg(c.core_temperature_c),
                sa.func.max(c.core_temperature_c),
            )
            .where(
                c.plant_id == plant_id,
                c.windrow_id.in_(wids),
                c.time_utc >= min(h for _, h in touched),
                c.time_utc < max(h for _, h in touched) + dt.timedelta(hours=1),
            )
            .group_by(c.windrow_id, hour)
        ).all()
        fresh = []
        for row in rows:
            h = _as_hour(row[1])
            if (row[0], h) not in touched:
                continue
            fresh.append(
                {
                    "plant_id": plant_id,
                    "windrow_id": row[0],
                    "hour_utc": h,
                    "n": int(row[2]),
                    "temperature_min_c": float(row[3]),
                    "temperature_mean_c": float(row[4]),
                    "temperature_max_c": float(row[5]),
                }
            )
        conn.execute(
            sa.delete(hourly).where(
                hourly.c.plant_id == plant_id,
                sa.tuple_(hourly.c.windrow_id, hourly.c.hour_utc).in_(sorted(touched)),
            )
        )
        if fresh:
            conn.execute(sa.insert(hourly), fresh)

    # -------------------------------------------------------------- windrows
    def set_windrows(self, plant_id: str, collection: dict[str, Any]) -> int:
        """Load a detected-windrows FeatureCollection (identity kept by position)."""
        return int(self.detect_windrows(plant_id, collection)["windrows"])

    def detect_windrows(
        self, plant_id: str, collection: dict[str, Any], max_distance_m: float = 2.0
    ) -> dict[str, Any]:
        """A new detection of the plant's windrows. A detection matched by position
        to a known windrow updates that windrow's geometry under its own id; a new
        one is added under the detected id; an ambiguous one waits for the
        operator (``confirm_match``); a known windrow not seen keeps its last
        geometry. Returns the matching."""
        now = dt.datetime.now(dt.UTC)
        detected: dict[str, dict[str, Any]] = {}
        for f in collection.get("features", []):
            props = dict(f.get("properties") or {})
            detected[str(props.get("id"))] = {"geometry": f["geometry"], "properties": props}
        with self._lock, self.engine.begin() as conn:
            known = {
                wid: json.loads(geom)["coordinates"]
                for wid, geom in conn.execute(
                    sa.select(windrows.c.windrow_id, windrows.c.geometry).where(
                        windrows.c.plant_id == plant_id
                    )
                )
            }
            m = match_windrows(
                known,
                {k: v["geometry"]["coordinates"] for k, v in detected.items()},
                max_distance_m,
            )
            rows = []
            for det_id, kid in m.matched.items():
                rows.append((kid, detected[det_id]))
            for det_id in m.new:
                wid = det_id if det_id not in known else f"{det_id}-new"
                rows.append((wid, detected[det_id]))
            for wid, d in rows:
                props = dict(d["properties"], id=wid)
                conn.execute(
                    sa.delete(windrows).where(
                        windrows.c.plant_id == plant_id, windrows.c.windrow_id == wid
                    )
                )
                conn.execute(
                    sa.insert(windrows).values(
                        plant_id=plant_id,
                        windrow_id=wid,
                        geometry=json.dumps(d["geometry"]),
                        properties=json.dumps(props),
                        updated_utc=now,
                    )
                )
            conn.execute(sa.delete(windrow_matches).where(windrow_matches.c.plant_id == plant_id))
            for det_id, cands in m.ambiguous.items():
                conn.execute(
                    sa.insert(windrow_matches).values(
                        plant_id=plant_id,
                        detected_id=det_id,
                        candidates=json.dumps(cands),
                        geometry=json.dumps(detected[det_id]["geometry"]),
                        properties=json.dumps(detected[det_id]["properties"]),
                        created_utc=now,
                    )
                )
        return {
            "windrows": len(rows),
            "matched": m.matched,
            "new": m.new,
            "ambiguous": m.ambiguous,
            "missing": m.missing,
        }

    def pending_matches(self, plant_id: str) -> list[dict[str, Any]]:
        with self.engine.connect() as conn:
            return [
                {"detected_id": d, "candidates": json.loads(c)}
                for d, c in conn.execute(
                    sa.select(windrow_matches.c.detected_id, windrow_matches.c.candidates).where(
                        windrow_matches.c.plant_id == plant_id
                    )
                )
            ]

    def confirm_match(self, plant_id: str, detected_id: str, windrow_id: str | None) -> bool:
        """The operator's word on an ambiguous detection: it is ``windrow_id``
        (its geometry replaces that windrow's), or a new windrow (None)."""
        with self._lock, self.engine.begin() as conn:
            row = conn.execute(
                sa.select(windrow_matches).where(
                    windrow_matches.c.plant_id == plant_id,
                    windrow_matches.c.detected_id == detected_id,
                )
            ).first()
            if row is None:
                return False
            wid = windrow_id or detected_id
            props = dict(json.loads(row.properties), id=wid)
            conn.execute(
                sa.delete(windrows).where(
                    windrows.c.plant_id == plant_id, windrows.c.windrow_id == wid
                )
            )
            conn.execute(
                sa.insert(windrows).values(
                    plant_id=plant_id,
                    windrow_id=wid,
                    geometry=row.geometry,
                    properties=json.dumps(props),
                    updated_utc=dt.datetime.now(dt.UTC),
                )
            )
            conn.execute(
                sa.delete(windrow_matches).where(
                    windrow_matches.c.plant_id == plant_id,
                    windrow_matches.c.detected_id == detected_id,
                )
            )
        return True

    def ridges(self, plant_id: str) -> dict[str, list[tuple[float, float]]]:
        with self.engine.connect() as conn:
            return {
                wid: [(float(c[0]), float(c[1])) for c in json.loads(geom)["coordinates"]]
                for wid, geom in conn.execute(
                    sa.select(windrows.c.windrow_id, windrows.c.geometry).where(
                        windrows.c.plant_id == plant_id
                    )
                )
            }

    # ------------------------------------------------------------ lifecycle
    def set_life(
        self,
        plant_id: str,
        windrow_id: str,
        set_up_day: dt.date,
        batch_id: str = "",
        material: str = "",
        curing_day: dt.date | None = None,
        broken_up_day: dt.date | None = None,
    ) -> None:
        """Set up a windrow (or change its record: curing, broken up)."""
        with self._lock, self.engine.begin() as conn:
            conn.execute(
                sa.delete(windrow_life).where(
                    windrow_life.c.plant_id == plant_id, windrow_life.c.windrow_id == windrow_id
                )
            )
            conn.execute(
                sa.insert(windrow_life).values(
                    plant_id=plant_id,
                    windrow_id=windrow_id,
                    batch_id=batch_id,
                    material=material,
                    set_up_day=set_up_day,
                    curing_day=curing_day,
                    broken_up_day=broken_up_day,
                    updated_utc=dt.datetime.now(dt.UTC),
                )
            )

    def lives(self, plant_id: str, batch_id: str | None = None) -> list[WindrowLife]:
        q = sa.select(windrow_life).where(windrow_life.c.plant_id == plant_id)
        if batch_id is not None:
            q = q.where(windrow_life.c.batch_id == batch_id)
        with self.engine.connect() as conn:
            return [
                WindrowLife(
                    r.windrow_id,
                    _as_date(r.set_up_day),
                    r.batch_id,
                    r.material,
                    None if r.curing_day is None else _as_date(r.curing_day),
                    None if r.broken_up_day is None else _as_date(r.broken_up_day),
                )
                for r in conn.execute(q.order_by(windrow_life.c.windrow_id))
            ]

    # ----------------------------------------------------------------- jobs
    def record_job(self, report: JobReport, plant_id: str) -> dict[str, Any]:
        """Record a night's job report once (a report sent again is a duplicate;
        the same job id with other content is refused as a replay)."""
        body = json.dumps(report.to_json_dict(), sort_keys=True)
        digest = hashlib.sha256(body.encode()).hexdigest()
        with self._lock, self.engine.begin() as conn:
            seen = conn.execute(
                sa.select(jobs.c.content_sha256).where(
                    jobs.c.turner_id == report.turner_id, jobs.c.job_id == report.job_id
                )
            ).first()
            if seen is not None:
                if seen[0] != digest:
                    raise ReplayError(f"job {report.job_id} was reported before with other content")
                return {"job_id": report.job_id, "duplicate": True, "turnings": 0}
            conn.execute(
                sa.insert(jobs).values(
                    turner_id=report.turner_id,
                    job_id=report.job_id,
                    plant_id=plant_id,
                    plan_day=report.plan_day,
                    content_sha256=digest,
                    report=body,
                    received_utc=dt.datetime.now(dt.UTC),
                )
            )
            rows = {
                (t.windrow_id, t.start_utc): {
                    "turner_id": report.turner_id,
                    "job_id": report.job_id,
                    "windrow_id": t.windrow_id,
                    "start_utc": t.start_utc,
                    "plant_id": plant_id,
                    "end_utc": t.end_utc,
                    "coverage": t.coverage,
                }
                for t in report.turned
            }
            if rows:
                conn.execute(sa.insert(turnings), list(rows.values()))
        return {"job_id": report.job_id, "duplicate": False, "turnings": len(rows)}

    def recent_jobs(self, plant_id: str, limit: int = 10) -> list[dict[str, Any]]:
        """The plant's last job reports, newest first (the page's "Last jobs")."""
        q = (
            sa.select(jobs.c.report, jobs.c.received_utc)
            .where(jobs.c.plant_id == plant_id)
            .order_by(jobs.c.received_utc.desc())
            .limit(limit)
        )
        with self.engine.connect() as conn:
            return [
                {**json.loads(r.report), "received_utc": _aware(r.received_utc).isoformat()}
                for r in conn.execute(q)
            ]

    def turnings(
        self, plant_id: str, windrow_id: str | None = None, before: dt.datetime | None = None
    ) -> list[Turning]:
        q = sa.select(turnings).where(turnings.c.plant_id == plant_id)
        if windrow_id is not None:
            q = q.where(turnings.c.windrow_id == windrow_id)
        if before is not None:
            q = q.where(turnings.c.end_utc < before)
        with self.engine.connect() as conn:
            return [
                Turning(r.windrow_id, _aware(r.end_utc), float(r.coverage), r.job_id)
                for r in conn.execute(q.order_by(turnings.c.end_utc))
            ]

    def last_turnings(self, plant_id: str, before: dt.datetime) -> list[Turning]:
        """Each windrow's turnings of the last weeks before ``before`` (what a plan
        and its alerts need; older ones cannot change them)."""
        with self.engine.connect() as conn:
            q = sa.select(turnings).where(
                turnings.c.plant_id == plant_id,
                turnings.c.end_utc < before,
                turnings.c.end_utc >= before - dt.timedelta(days=400),
            )
            return [
                Turning(r.windrow_id, _aware(r.end_utc), float(r.coverage), r.job_id)
                for r in conn.execute(q)
            ]

    # ------------------------------------------------------------ roll-ups
    def day_stats(self, plant_id: str, first: dt.date, last: dt.date) -> list[DayStats]:
        c = daily.c
        q = sa.select(
            c.windrow_id, c.day, c.n, c.temperature_max_c, c.co2_max_ppm, c.ch4_max_pct_vol
        ).where(c.plant_id == plant_id, c.day >= first, c.day <= last)
        with self.engine.connect() as conn:
            return [
                DayStats(r[0], _as_date(r[1]), int(r[2]), float(r[3]), float(r[4]), float(r[5]))
                for r in conn.execute(q)
            ]

    def hourly_series(
        self,
        plant_id: str,
        windrow_id: str,
        start: dt.datetime | None = None,
        end: dt.datetime | None = None,
    ) -> list[HourStats]:
        c = hourly.c
        q = sa.select(
            c.hour_utc, c.n, c.temperature_min_c, c.temperature_mean_c, c.temperature_max_c
        ).where(c.plant_id == plant_id, c.windrow_id == windrow_id)
        if start is not None:
            q = q.where(c.hour_utc >= start)
        if end is not None:
            q = q.where(c.hour_utc < end)
        with self.engine.connect() as conn:
            return [
                HourStats(_as_hour(r[0]), int(r[1]), float(r[2]), float(r[3]), float(r[4]))
                for r in conn.execute(q.order_by(c.hour_utc))
            ]

    def last_measurements(self, plant_id: str, windrow_ids: list[str]) -> dict[str, dt.datetime]:
        """Each windrow's latest measured hour's end (from the hourly roll-up)."""
        out = {}
        with self.engine.connect() as conn:
            for wid in windrow_ids:
                v = conn.execute(
                    sa.select(sa.func.max(hourly.c.hour_utc)).where(
                        hourly.c.plant_id == plant_id, hourly.c.windrow_id == wid
                    )
                ).scalar()
                if v is not None:
                    out[wid] = _as_hour(v) + dt.timedelta(hours=1)
        return out

    # --------------------------------------------------------------- alerts
    def mark_alert_sent(self, plant_id: str, key: str) -> bool:
        """True the first time a plant's alert is marked (the webhook sends it then)."""
        with self._lock, self.engine.begin() as conn:
            seen = conn.execute(
                sa.select(alerts_sent.c.alert_key).where(
                    alerts_sent.c.plant_id == plant_id, alerts_sent.c.alert_key == key
                )
            ).first()
            if seen is not None:
                return False
            conn.execute(
                sa.insert(alerts_sent).values(
                    plant_id=plant_id, alert_key=key, sent_utc=dt.datetime.now(dt.UTC)
                )
            )
        return True

    def unmark_alert_sent(self, plant_id: str, key: str) -> None:
        with self._lock, self.engine.begin() as conn:
            conn.execute(
                sa.delete(alerts_sent).where(
                    alerts_sent.c.plant_id == plant_id, alerts_sent.c.alert_key == key
                )
            )

    # ---------------------------------------------------------------- staff
    def add_user(
        self, user_name: str, plant_id: str, role: str, password: str | None = None
    ) -> str:
        """Add (or replace) a plant's user; returns their API token (once: only a
        hash is kept). ``password`` lets them sign in on the page."""
        if role not in ROLES:
            raise ValueError(f"--role: one of {', '.join(ROLES)}, got {role!r}")
        token = secrets.token_urlsafe(32)
        with self._lock, self.engine.begin() as conn:
            conn.execute(sa.delete(users).where(users.c.user_name == user_name))
            conn.execute(sa.delete(sessions).where(sessions.c.user_name == user_name))
            conn.execute(
                sa.insert(users).values(
                    user_name=user_name,
                    plant_id=plant_id,
                    role=role,
                    token_sha256=token_hash(token),
                    password_hash=hash_password(password) if password else None,
                    created_utc=dt.datetime.now(dt.UTC),
                )
            )
        return token

    def user_by_token(self, token: str) -> tuple[str, str, str] | None:
        """(user, plant, role) for an API token, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(users.c.user_name, users.c.plant_id, users.c.role).where(
                    users.c.token_sha256 == token_hash(token)
                )
            ).first()
        return None if row is None else (row[0], row[1], row[2])

    def check_login(self, user_name: str, password: str) -> tuple[str, str, str] | None:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(users).where(users.c.user_name == user_name)).first()
        if row is None:
            check_password(password, hash_password("timing"))  # same work for unknown names
            return None
        if not check_password(password, row.password_hash):
            return None
        return row.user_name, row.plant_id, row.role

    def new_session(self, user_name: str) -> tuple[str, str]:
        """(session id for the cookie, CSRF token); only the id's hash is stored."""
        sid, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
        now = dt.datetime.now(dt.UTC)
        with self._lock, self.engine.begin() as conn:
            conn.execute(sa.delete(sessions).where(sessions.c.expires_utc < now))
            conn.execute(
                sa.insert(sessions).values(
                    session_sha256=token_hash(sid),
                    user_name=user_name,
                    csrf_token=csrf,
                    expires_utc=now + SESSION_LIFETIME,
                )
            )
        return sid, csrf

    def session(self, sid: str) -> tuple[str, str, str, str] | None:
        """(user, plant, role, CSRF token) of a live session, or None."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(
                    users.c.user_name,
                    users.c.plant_id,
                    users.c.role,
                    sessions.c.csrf_token,
                    sessions.c.expires_utc,
                )
                .select_from(sessions.join(users, users.c.user_name == sessions.c.user_name))
                .where(sessions.c.session_sha256 == token_hash(sid))
            ).first()
        if row is None or _aware(row[4]) < dt.datetime.now(dt.UTC):
            return None
        return row[0], row[1], row[2], row[3]

    def end_session(self, sid: str) -> None:
        with self._lock, self.engine.begin() as conn:
            conn.execute(sa.delete(sessions).where(sessions.c.session_sha256 == token_hash(sid)))

    # --------------------------------------------------------------- queries
    def plants(self) -> list[str]:
        with self.engine.connect() as conn:
            ids = {r[0] for r in conn.execute(sa.select(windrows.c.plant_id).distinct())}
            ids |= {r[0] for r in conn.execute(sa.select(turners.c.plant_id).distinct())}
            ids |= {r[0] for r in conn.execute(sa.select(users.c.plant_id).distinct())}
        return sorted(ids)

    def plant_map(self, plant_id: str) -> dict[str, Any]:
        """The plant's windrows as GeoJSON, each with its latest daily values."""
        with self.engine.connect() as conn:
            features = []
            for wid, geom, props in conn.execute(
                sa.select(windrows.c.windrow_id, windrows.c.geometry, windrows.c.properties)
                .where(windrows.c.plant_id == plant_id)
                .order_by(windrows.c.windrow_id)
            ):
                latest = conn.execute(
                    sa.select(daily)
                    .where(daily.c.plant_id == plant_id, daily.c.windrow_id == wid)
                    .order_by(daily.c.day.desc())
                    .limit(1)
                ).first()
                p = json.loads(props)
                if latest is not None:
                    m = latest._mapping
                    p["latest_day"] = m["day"].isoformat()
                    p["latest_temperature_c"] = round(m["temperature_mean_c"], 2)
                    p["latest_ch4_pct_vol"] = round(m["ch4_mean_pct_vol"], 3)
                    p["latest_co2_ppm"] = round(m["co2_mean_ppm"], 1)
                features.append({"type": "Feature", "geometry": json.loads(geom), "properties": p})
        return {"type": "FeatureCollection", "plant_id": plant_id, "features": features}

    def daily_series(
        self,
        plant_id: str,
        windrow_id: str,
        start: dt.date | None = None,
        end: dt.date | None = None,
    ) -> list[dict[str, Any]]:
        q = sa.select(daily).where(daily.c.plant_id == plant_id, daily.c.windrow_id == windrow_id)
        if start is not None:
            q = q.where(daily.c.day >= start)
        if end is not None:
            q = q.where(daily.c.day <= end)
        with self.engine.connect() as conn:
            rows = conn.execute(q.order_by(daily.c.day)).all()
        out = []
        for row in rows:
            m = dict(row._mapping)
            m["day"] = m["day"].isoformat()
            m["turned"] = bool(m["turned"])
            out.append(m)
        return out

    def readings_between(
        self, plant_id: str, windrow_id: str, start: dt.datetime, end: dt.datetime
    ) -> list[dict[str, Any]]:
        """Raw measurements of a windrow in [start, end)."""
        q = (
            sa.select(readings)
            .where(
                readings.c.plant_id == plant_id,
                readings.c.windrow_id == windrow_id,
                readings.c.time_utc >= start,
                readings.c.time_utc < end,
            )
            .order_by(readings.c.time_utc)
        )
        with self.engine.connect() as conn:
            out = [dict(r._mapping) for r in conn.execute(q)]
        for m in out:
            m["time_utc"] = _aware(m["time_utc"])
        return out

    def counts(self) -> dict[str, int]:
        with self.engine.connect() as conn:
            out = {}
            for t in (readings, probe_marks, batches, daily):
                out[t.name] = int(conn.execute(sa.select(sa.func.count()).select_from(t)).scalar())
            out["distinct_reading_ids"] = int(
                conn.execute(
                    sa.select(sa.func.count()).select_from(
                        sa.select(readings.c.turner_id, readings.c.reading_id).distinct().subquery()
                    )
                ).scalar()
            )
        return out

    def reading_ids(self, table_name: str = "readings") -> list[str]:
        table = readings if table_name == "readings" else probe_marks
        with self.engine.connect() as conn:
            return [r[0] for r in conn.execute(sa.select(table.c.reading_id))]


def tables() -> Iterable[str]:
    return [t.name for t in metadata.sorted_tables]

"""The plant server's storage on SQLite AND a real PostgreSQL (a private cluster
started for the session, bench/pg_cluster.py): migrations, idempotent ingest,
daily aggregates, queries by windrow and time range."""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator

import numpy as np
import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from bench.pg_cluster import fresh_database, pg_cluster
from server.schema import metadata
from server.store import ReplayError, Store
from tests.compost_helpers import T0, batch, reading


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    with pg_cluster() as url:
        yield url


@pytest.fixture(params=["sqlite", "postgresql"])
def store(request: pytest.FixtureRequest, tmp_path) -> Iterator[Store]:
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'compost.sqlite'}"
    else:
        url = fresh_database(request.getfixturevalue("pg_url"))
    s = Store(url)
    s.migrate()
    s.add_turner("t1", "plantA", token="token-t1")
    s.add_turner("t2", "plantA", token="token-t2")
    yield s
    s.engine.dispose()


def test_migrations_build_the_schema_the_code_uses(store: Store):
    store.migrate()  # a second start migrates nothing
    with store.engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), metadata)
        version = conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar()
    assert diff == [], diff
    assert version == "0002"
    assert store.healthy()


def test_ingest_is_idempotent_per_batch_and_per_reading(store: Store):
    rs = [reading(i) for i in range(50)]
    b = batch(rs, batch_id="b-1")
    first = store.ingest(b, "t1", "plantA")
    assert (first.stored, first.duplicate) == (50, False)
    again = store.ingest(b, "t1", "plantA")  # the answer was lost: sent again
    assert again.duplicate and again.stored == 0
    overlap = store.ingest(batch(rs[40:] + [reading(50)], batch_id="b-2"), "t1", "plantA")
    assert (overlap.stored, overlap.already_stored) == (1, 10)
    assert store.counts()["readings"] == 51 == store.counts()["distinct_reading_ids"]
    # The same reading id from another turner is another reading.
    store.ingest(batch([reading(0)], turner_id="t2"), "t2", "plantA")
    assert store.counts()["readings"] == 52


def test_a_batch_id_reused_with_other_content_is_a_replay_and_stores_nothing(store: Store):
    store.ingest(batch([reading(1)], batch_id="b-9"), "t1", "plantA")
    with pytest.raises(ReplayError):
        store.ingest(batch([reading(2)], batch_id="b-9"), "t1", "plantA")
    assert store.counts()["readings"] == 1


def test_marks_are_kept_apart_and_never_in_the_daily_values(store: Store):
    rs = [reading(i) for i in range(6)]
    marks = [
        reading(10, quality="stopped", co2_ppm=None, ch4_pct_vol=None, core_temperature_c=None),
        reading(
            11, quality="out_of_range", co2_ppm=None, ch4_pct_vol=None, core_temperature_c=None
        ),
        reading(
            12,
            quality="bad_status",
            probe_status=1,
            co2_ppm=None,
            ch4_pct_vol=None,
            core_temperature_c=None,
        ),
    ]
    result = store.ingest(batch(rs + marks), "t1", "plantA")
    assert (result.stored, result.marks) == (6, 3)
    day = store.daily_series("plantA", "W1")
    assert sum(d["n"] for d in day) == 6
    assert sorted(store.reading_ids("probe_marks")) == ["r0000010", "r0000011", "r0000012"]


def test_daily_aggregates_match_the_readings_and_mark_turning_days(store: Store):
    rng = np.random.default_rng(3)
    rs = []
    for i in range(300):  # 300 readings every 2 h: 25 days
        t = T0 + dt.timedelta(hours=2 * i)
        rs.append(
            reading(
                i,
                time_utc=t,
                core_temperature_c=float(40 + 20 * rng.random()),
                co2_ppm=float(1000 + 9000 * rng.random()),
                ch4_pct_vol=float(5 * rng.random()),
                drum_on=(t.day % 4 == 0 and t.hour == 10),
            )
        )
    for k in range(0, 300, 70):  # several batches, touching the same days twice
        store.ingest(batch(rs[k : k + 70]), "t1", "plantA")
    days = store.daily_series("plantA", "W1")
    assert len(days) == len({r.time_utc.date() for r in rs}) == 26
    for d in days:
        same = [r for r in rs if r.time_utc.date().isoformat() == d["day"]]
        temps = [r.core_temperature_c for r in same]
        assert d["n"] == len(same)
        assert d["temperature_min_c"] == pytest.approx(min(temps))
        assert d["temperature_max_c"] == pytest.approx(max(temps))
        assert d["temperature_mean_c"] == pytest.approx(float(np.mean(temps)))
        assert d["co2_mean_ppm"] == pytest.approx(float(np.mean([r.co2_ppm for r in same])))
        assert d["ch4_max_pct_vol"] == pytest.approx(max(r.ch4_pct_vol for r in same))
        assert d["turned"] == any(r.drum_on for r in same)
    window = store.daily_series("plantA", "W1", dt.date(2026, 4, 5), dt.date(2026, 4, 9))
    assert [d["day"] for d in window] == [f"2026-04-0{k}" for k in range(5, 10)]
    raw = store.readings_between("plantA", "W1", T0, T0 + dt.timedelta(days=1))
    assert len(raw) == 12 and all(r["time_utc"] < T0 + dt.timedelta(days=1) for r in raw)


def test_plant_map_carries_the_latest_values(store: Store):
    geo = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[0, 0], [40, 0]]},
                "properties": {"id": "W1", "base_width_m": 2.8},
            },
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[0, 8], [40, 8]]},
                "properties": {"id": "W2", "base_width_m": 2.6},
            },
        ],
    }
    assert store.set_windrows("plantA", geo) == 2
    store.ingest(batch([reading(i, core_temperature_c=60.0) for i in range(3)]), "t1", "plantA")
    plant = store.plant_map("plantA")
    props = {f["properties"]["id"]: f["properties"] for f in plant["features"]}
    assert props["W1"]["latest_temperature_c"] == 60.0
    assert "latest_temperature_c" not in props["W2"]
    assert store.plants() == ["plantA"]


def test_hourly_roll_up_turnings_and_the_plan_whatever_the_arrival_order(store: Store):
    """The hourly roll-up agrees with the readings on both databases; a job report
    lands once; two plants fed the same readings in different batches and
    orders get the same plan and the same hygienisation record."""
    import random

    from gateway.job_report import JobReport, TurnedWindrow
    from server.hygienisation import hourly_from_points
    from server.planner import Planner
    from server.plant_config import load_plant_config

    store.add_turner("t3", "plantB", token="token-t3")
    rs = [
        reading(
            i,
            time_utc=T0 + dt.timedelta(minutes=17 * i),
            windrow_id="W1" if i % 3 else "W2",
            core_temperature_c=50.0 + (i % 13),
            co2_ppm=25_000.0 if i == 200 else 5000.0,
            ch4_pct_vol=0.1,
        )
        for i in range(300)
    ]
    for k in range(0, 300, 100):
        store.ingest(batch(rs[k : k + 100]), "t1", "plantA")
    shuffled = list(rs)
    random.Random(4).shuffle(shuffled)
    for k in range(0, 300, 70):
        store.ingest(batch(shuffled[k : k + 70], turner_id="t3"), "t3", "plantB")
    want = hourly_from_points(
        (r.time_utc, r.core_temperature_c) for r in rs if r.windrow_id == "W1"
    )
    for plant in ("plantA", "plantB"):
        got = store.hourly_series(plant, "W1")
        assert [(h.hour_utc, h.n, h.temperature_min_c, h.temperature_max_c) for h in got] == [
            (h.hour_utc, h.n, h.temperature_min_c, h.temperature_max_c) for h in want
        ]
        for w in ("W1", "W2"):
            store.set_life(plant, w, T0.date(), batch_id="B1")
    night = T0 + dt.timedelta(days=1, hours=14)
    for turner, plant in (("t1", "plantA"), ("t3", "plantB")):
        job = JobReport(
            turner_id=turner,
            job_id="job-1",
            plan_day=T0.date() + dt.timedelta(days=1),
            started_utc=night,
            finished_utc=night + dt.timedelta(hours=1),
            turned=[TurnedWindrow(windrow_id="W2", start_utc=night, end_utc=night, coverage=1.0)],
        )
        assert store.record_job(job, plant)["turnings"] == 1
        assert store.record_job(job, plant)["duplicate"] is True
    planner = Planner(store, load_plant_config(None))
    for days in range(0, 5):
        day = T0.date() + dt.timedelta(days=days)
        a, b = planner.plan("plantA", day), planner.plan("plantB", day)
        a.pop("plant_id"), b.pop("plant_id")
        assert a == b, day
    assert (
        planner.report_json("plantA", "W1")["thresholds"]
        == (planner.report_json("plantB", "W1")["thresholds"])
    )
    due2 = planner.plan("plantA", T0.date() + dt.timedelta(days=2))
    # W2 was turned last night; W1 is due by the schedule and for its CO2.
    assert [d["windrow_id"] for d in due2["due"]] == ["W1"]
    assert {r["rule"] for r in due2["due"][0]["reasons"]} == {"schedule", "co2"}

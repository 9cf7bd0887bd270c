"""The plant server's tables (SQLAlchemy Core). Migrations in server/migrations
create them; tests/test_server_store.py checks both agree.

Times are UTC. ``readings`` holds measurements only (quality ``ok``);
``probe_marks`` holds where and when the probe could not measure; ``daily``
is the per-windrow, per-UTC-day min/mean/max kept up to date at ingest, so a
page asking for months reads a few hundred rows, not millions.
"""

from __future__ import annotations

from sqlalchemy import (
    Boolean,
    Column,
    Date,
    DateTime,
    Float,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
)

metadata = MetaData()

ID = 64

turners = Table(
    "turners",
    metadata,
    Column("turner_id", String(ID), primary_key=True),
    Column("plant_id", String(ID), nullable=False),
    Column("token_sha256", String(64), nullable=False, unique=True),
    Column("created_utc", DateTime(timezone=True), nullable=False),
)

batches = Table(
    "batches",
    metadata,
    Column("turner_id", String(ID), primary_key=True),
    Column("batch_id", String(ID), primary_key=True),
    Column("content_sha256", String(64), nullable=False),
    Column("n_readings", Integer, nullable=False),
    Column("n_new", Integer, nullable=False),
    Column("received_utc", DateTime(timezone=True), nullable=False),
)


def _reading_columns(values_nullable: bool) -> list[Column]:
    return [
        Column("turner_id", String(ID), primary_key=True),
        Column("reading_id", String(ID), primary_key=True),
        Column("time_utc", DateTime(timezone=True), primary_key=True),
        Column("plant_id", String(ID), nullable=False),
        Column("windrow_id", String(ID), nullable=True),
        Column("x_m", Float, nullable=False),
        Column("y_m", Float, nullable=False),
        Column("yaw_rad", Float, nullable=False),
        Column("pose_cov", Text, nullable=False),
        Column("drum_on", Boolean, nullable=False),
        Column("co2_ppm", Float, nullable=values_nullable),
        Column("ch4_pct_vol", Float, nullable=values_nullable),
        Column("core_temperature_c", Float, nullable=values_nullable),
        Column("probe_status", Integer, nullable=False),
        Column("batch_id", String(ID), nullable=False),
    ]


readings = Table("readings", metadata, *_reading_columns(False))
Index("readings_windrow_time", readings.c.plant_id, readings.c.windrow_id, readings.c.time_utc)

probe_marks = Table(
    "probe_marks",
    metadata,
    *_reading_columns(True),
    Column("quality", String(16), nullable=False),
)

windrows = Table(
    "windrows",
    metadata,
    Column("plant_id", String(ID), primary_key=True),
    Column("windrow_id", String(ID), primary_key=True),
    Column("geometry", Text, nullable=False),
    Column("properties", Text, nullable=False),
    Column("updated_utc", DateTime(timezone=True), nullable=False),
)

daily = Table(
    "daily",
    metadata,
    Column("plant_id", String(ID), primary_key=True),
    Column("windrow_id", String(ID), primary_key=True),
    Column("day", Date, primary_key=True),
    Column("n", Integer, nullable=False),
    Column("temperature_min_c", Float, nullable=False),
    Column("temperature_mean_c", Float, nullable=False),
    Column("temperature_max_c", Float, nullable=False),
    Column("co2_min_ppm", Float, nullable=False),
    Column("co2_mean_ppm", Float, nullable=False),
    Column("co2_max_ppm", Float, nullable=False),
    Column("ch4_min_pct_vol", Float, nullable=False),
    Column("ch4_mean_pct_vol", Float, nullable=False),
    Column("ch4_max_pct_vol", Float, nullable=False),
    Column("turned", Boolean, nullable=False),
)

# The planner's tables (migration 0002).
hourly = Table(
    "hourly",
    metadata,
    Column("plant_id", String(ID), primary_key=True),
    Column("windrow_id", String(ID), primary_key=True),
    Column("hour_utc", DateTime(timezone=True), primary_key=True),
    Column("n", Integer, nullable=False),
    Column("temperature_min_c", Float, nullable=False),
    Column("temperature_mean_c", Float, nullable=False),
    Column("temperature_max_c", Float, nullable=False),
)
Index("daily_plant_day", daily.c.plant_id, daily.c.day)

windrow_life = Table(
    "windrow_life",
    metadata,
    Column("plant_id", String(ID), primary_key=True),
    Column("windrow_id", String(ID), primary_key=True),
    Column("batch_id", String(ID), nullable=False),
    Column("material", String(200), nullable=False),
    Column("set_up_day", Date, nullable=False),
    Column("curing_day", Date, nullable=True),
    Column("broken_up_day", Date, nullable=True),
    Column("updated_utc", DateTime(timezone=True), nullable=False),
)
Index("windrow_life_batch", windrow_life.c.plant_id, windrow_life.c.batch_id)

jobs = Table(
    "jobs",
    metadata,
    Column("turner_id", String(ID), primary_key=True),
    Column("job_id", String(ID), primary_key=True),
    Column("plant_id", String(ID), nullable=False),
    Column("plan_day", Date, nullable=False),
    Column("content_sha256", String(64), nullable=False),
    Column("report", Text, nullable=False),
    Column("received_utc", DateTime(timezone=True), nullable=False),
)

turnings = Table(
    "turnings",
    metadata,
    Column("turner_id", String(ID), primary_key=True),
    Column("job_id", String(ID), primary_key=True),
    Column("windrow_id", String(ID), primary_key=True),
    Column("start_utc", DateTime(timezone=True), primary_key=True),
    Column("plant_id", String(ID), nullable=False),
    Column("end_utc", DateTime(timezone=True), nullable=False),
    Column("coverage", Float, nullable=False),
)
Index("turnings_windrow_time", turnings.c.plant_id, turnings.c.windrow_id, turnings.c.end_utc)

users = Table(
    "users",
    metadata,
    Column("user_name", String(ID), primary_key=True),
    Column("plant_id", String(ID), nullable=False),
    Column("role", String(16), nullable=False),
    Column("token_sha256", String(64), nullable=False, unique=True),
    Column("password_hash", Text, nullable=True),
    Column("created_utc", DateTime(timezone=True), nullable=False),
)

sessions = Table(
    "sessions",
    metadata,
    Column("session_sha256", String(64), primary_key=True),
    Column("user_name", String(ID), nullable=False),
    Column("csrf_token", String(64), nullable=False),
    Column("expires_utc", DateTime(timezone=True), nullable=False),
)

alerts_sent = Table(
    "alerts_sent",
    metadata,
    Column("plant_id", String(ID), primary_key=True),
    Column("alert_key", String(200), primary_key=True),
    Column("sent_utc", DateTime(timezone=True), nullable=False),
)

windrow_matches = Table(
    "windrow_matches",
    metadata,
    Column("plant_id", String(ID), primary_key=True),
    Column("detected_id", String(ID), primary_key=True),
    Column("candidates", Text, nullable=False),
    Column("geometry", Text, nullable=False),
    Column("properties", Text, nullable=False),
    Column("created_utc", DateTime(timezone=True), nullable=False),
)

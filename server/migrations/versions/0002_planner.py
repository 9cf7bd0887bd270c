"""The planner: hourly roll-ups, windrow lifecycle, job reports and turnings,
plant staff (users, sessions), alerts sent, matches left for the operator.

Revision ID: 0002
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

ID = 64
TZ = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "hourly",
        sa.Column("plant_id", sa.String(ID), primary_key=True),
        sa.Column("windrow_id", sa.String(ID), primary_key=True),
        sa.Column("hour_utc", TZ, primary_key=True),
        sa.Column("n", sa.Integer, nullable=False),
        sa.Column("temperature_min_c", sa.Float, nullable=False),
        sa.Column("temperature_mean_c", sa.Float, nullable=False),
        sa.Column("temperature_max_c", sa.Float, nullable=False),
    )
    op.create_index("daily_plant_day", "daily", ["plant_id", "day"])
    op.create_table(
        "windrow_life",
        sa.Column("plant_id", sa.String(ID), primary_key=True),
        sa.Column("windrow_id", sa.String(ID), primary_key=True),
        sa.Column("batch_id", sa.String(ID), nullable=False),
        sa.Column("material", sa.String(200), nullable=False),
        sa.Column("set_up_day", sa.Date, nullable=False),
        sa.Column("curing_day", sa.Date, nullable=True),
        sa.Column("broken_up_day", sa.Date, nullable=True),
        sa.Column("updated_utc", TZ, nullable=False),
    )
    op.create_index("windrow_life_batch", "windrow_life", ["plant_id", "batch_id"])
    op.create_table(
        "jobs",
        sa.Column("turner_id", sa.String(ID), primary_key=True),
        sa.Column("job_id", sa.String(ID), primary_key=True),
        sa.Column("plant_id", sa.String(ID), nullable=False),
        sa.Column("plan_day", sa.Date, nullable=False),
        sa.Column("content_sha256", sa.String(64), nullable=False),
        sa.Column("report", sa.Text, nullable=False),
        sa.Column("received_utc", TZ, nullable=False),
    )
    op.create_table(
        "turnings",
        sa.Column("turner_id", sa.String(ID), primary_key=True),
        sa.Column("job_id", sa.String(ID), primary_key=True),
        sa.Column("windrow_id", sa.String(ID), primary_key=True),
        sa.Column("start_utc", TZ, primary_key=True),
        sa.Column("plant_id", sa.String(ID), nullable=False),
        sa.Column("end_utc", TZ, nullable=False),
        sa.Column("coverage", sa.Float, nullable=False),
    )
    op.create_index("turnings_windrow_time", "turnings", ["plant_id", "windrow_id", "end_utc"])
    op.create_table(
        "users",
        sa.Column("user_name", sa.String(ID), primary_key=True),
        sa.Column("plant_id", sa.String(ID), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("token_sha256", sa.String(64), nullable=False, unique=True),
        sa.Column("password_hash", sa.Text, nullable=True),
        sa.Column("created_utc", TZ, nullable=False),
    )
    op.create_table(
        "sessions",
        sa.Column("session_sha256", sa.String(64), primary_key=True),
        sa.Column("user_name", sa.String(ID), nullable=False),
        sa.Column("csrf_token", sa.String(64), nullable=False),
        sa.Column("expires_utc", TZ, nullable=False),
    )
    op.create_table(
        "alerts_sent",
        sa.Column("plant_id", sa.String(ID), primary_key=True),
        sa.Column("alert_key", sa.String(200), primary_key=True),
        sa.Column("sent_utc", TZ, nullable=False),
    )
    op.create_table(
        "windrow_matches",
        sa.Column("plant_id", sa.String(ID), primary_key=True),
        sa.Column("detected_id", sa.String(ID), primary_key=True),
        sa.Column("candidates", sa.Text, nullable=False),
        sa.Column("geometry", sa.Text, nullable=False),
        sa.Column("properties", sa.Text, nullable=False),
        sa.Column("created_utc", TZ, nullable=False),
    )
    # The hours of the readings stored before this revision.
    if op.get_bind().dialect.name == "postgresql":
        hour = "date_trunc('hour', time_utc AT TIME ZONE 'UTC') AT TIME ZONE 'UTC'"
    else:
        hour = "strftime('%Y-%m-%d %H:00:00.000000', time_utc)"
    op.execute(
        "INSERT INTO hourly (plant_id, windrow_id, hour_utc, n, temperature_min_c, "
        "temperature_mean_c, temperature_max_c) "
        f"SELECT plant_id, windrow_id, {hour}, count(*), min(core_temperature_c), "
        "avg(core_temperature_c), max(core_temperature_c) FROM readings "
        f"WHERE windrow_id IS NOT NULL GROUP BY plant_id, windrow_id, {hour}"
    )


def downgrade() -> None:
    for name in (
        "windrow_matches",
        "alerts_sent",
        "sessions",
        "users",
        "turnings",
        "jobs",
        "windrow_life",
        "hourly",
    ):
        op.drop_table(name)
    op.drop_index("daily_plant_day", "daily")

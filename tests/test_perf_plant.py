"""`turner perf plant` in miniature (seconds): the binary COPY, the roll-ups and the
timed requests over HTTPS run end to end on PostgreSQL, and the JSON carries
every figure the full run reports (the SQLite path shares all but the load:
tests/test_server_store.py checks its roll-ups)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.bench


def test_perf_plant_tiny_runs_and_reports_every_figure():
    r = subprocess.run(
        [sys.executable, "-m", "turner", "perf", "plant", "--json"]
        + ["--databases", "postgresql", "--readings", "20000", "--windrows", "4"]
        + ["--days", "30", "--requests", "3", "--ingest-batches", "1", "--chunk", "7000"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert [x["database"] for x in doc["results"]] == ["postgresql"]
    for x in doc["results"]:
        assert x["load"]["readings"] == 20000 and x["load"]["database_bytes"] > 0
        assert x["plan"]["n"] == 3 and x["plan"]["due"] >= 1
        assert x["months_view"]["days"] == 30
        assert {"p50_ms", "p95_ms"} <= set(x["report"])
        assert x["ingest_500_readings"]["readings_per_s"] > 0
    assert "perf plant:" in r.stderr  # progress on stderr, JSON alone on stdout

"""A short season of the turning planner against a real `turner server` (the full
150 days is `turner bench planner`): the plan follows the rules night by
night, every turning comes from a job report, and the records are written."""

from __future__ import annotations

import csv
import json

import pytest

from bench.compost_plan_season import run_planner_season

pytestmark = pytest.mark.bench


def test_a_short_season_plans_by_the_rules_and_records_every_turning(tmp_path):
    summary = run_planner_season(tmp_path / "out", days=30, n_windrows=2, work=tmp_path / "w")
    assert summary["schedule_due_but_not_planned"] == 0
    assert summary["planned_by_schedule_not_due_by_bookkeeping"] == 0
    # The one gap over the phase interval is the scripted pass with too little coverage.
    assert [g["why"] for g in summary["gaps_over_the_phase_interval"]] == [
        "a pass with too little coverage"
    ]
    plan = list(csv.DictReader((tmp_path / "out" / "plan.csv").open()))
    turnings = list(csv.DictReader((tmp_path / "out" / "turnings.csv").open()))
    due = {(r["day"], r["windrow_id"]) for r in plan if r["due"] == "True"}
    assert {(t["day"], t["windrow_id"]) for t in turnings} == due  # each due one turned
    assert summary["turnings_reported"] == len(turnings) == summary["turnings_counting"] + 1
    verdicts = json.loads((tmp_path / "out" / "verdicts.json").read_text())
    assert set(verdicts["windrows"]) == {"W1", "W2"}
    assert all(v["turnings"] > 0 for v in verdicts["windrows"].values())
    assert (tmp_path / "out" / "season.png").stat().st_size > 10_000
    assert not (tmp_path / "out" / "plant.sqlite").exists()  # the database stays in work

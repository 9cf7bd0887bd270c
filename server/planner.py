"""The plant's planner over the store: the pure rules (turning_rules, hygienisation,
alerts) fed from the roll-ups the store keeps as data arrives. What the API,
the page, the season bench and `turner perf plant` call.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from server.alerts import Alert, alerts_on
from server.hygienisation import HygienisationReport, hygienisation
from server.plant_config import PlantConfig
from server.store import Store
from server.turning_rules import NightPlan, night_start, plan_night, suggest_order


class Planner:
    def __init__(self, store: Store, config: PlantConfig) -> None:
        self.store = store
        self.config = config

    def night_plan(self, plant_id: str, day: dt.date) -> NightPlan:
        rules = self.config.rules(plant_id).turning
        lives = self.store.lives(plant_id)
        window = dt.timedelta(days=rules.trigger_window_days + 1)
        stats = self.store.day_stats(plant_id, day - window, day)
        turns = self.store.last_turnings(plant_id, night_start(day))
        return plan_night(day, lives, turns, stats, rules)

    def plan(self, plant_id: str, day: dt.date) -> dict[str, Any]:
        """``GET /api/plan``: the due windrows, why, and a suggested order."""
        plan = self.night_plan(plant_id, day)
        ridges = self.store.ridges(plant_id)
        order = suggest_order(plan.due_ids(), ridges)
        return {
            "plant_id": plant_id,
            "day": day.isoformat(),
            "due": [
                {
                    "windrow_id": d.windrow_id,
                    "phase": d.phase,
                    "age_days": d.age_days,
                    "days_since_turning": d.days_since_turning,
                    "reasons": [{"rule": r.rule, "text": r.text} for r in d.reasons],
                }
                for d in plan.due
            ],
            "not_due": list(plan.not_due),
            "order": order,
            "pending_matches": self.store.pending_matches(plant_id),
        }

    def report(self, plant_id: str, windrow_id: str) -> HygienisationReport | None:
        """A windrow's hygienisation record over its life (set-up to break-up)."""
        life = next((w for w in self.store.lives(plant_id) if w.windrow_id == windrow_id), None)
        start = end = None
        if life is not None:
            start = dt.datetime.combine(life.set_up_day, dt.time(), tzinfo=dt.UTC)
            if life.broken_up_day is not None:
                end = dt.datetime.combine(life.broken_up_day, dt.time(), tzinfo=dt.UTC)
        hours = self.store.hourly_series(plant_id, windrow_id, start, end)
        if life is None and not hours:
            return None
        turns = [
            t
            for t in self.store.turnings(plant_id, windrow_id)
            if (start is None or t.time_utc >= start) and (end is None or t.time_utc < end)
        ]
        return hygienisation(windrow_id, hours, turns, self.config.rules(plant_id).hygienisation)

    def report_json(self, plant_id: str, windrow_id: str) -> dict[str, Any] | None:
        rep = self.report(plant_id, windrow_id)
        if rep is None:
            return None
        life = next((w for w in self.store.lives(plant_id) if w.windrow_id == windrow_id), None)
        doc = rep.to_json()
        doc["plant_id"] = plant_id
        doc["life"] = None if life is None else life_json(life)
        return doc

    def batch_report(self, plant_id: str, batch_id: str) -> dict[str, Any]:
        lives = self.store.lives(plant_id, batch_id)
        reports = [self.report_json(plant_id, w.windrow_id) for w in lives]
        reports = [r for r in reports if r is not None]
        return {
            "plant_id": plant_id,
            "batch_id": batch_id,
            "windrows": reports,
            "met": bool(reports) and all(r["met"] for r in reports),
        }

    def alerts(
        self, plant_id: str, day: dt.date, now_utc: dt.datetime | None = None
    ) -> list[Alert]:
        rules = self.config.rules(plant_id)
        lives = self.store.lives(plant_id)
        stats = self.store.day_stats(plant_id, day, day)
        previous = self.night_plan(plant_id, day - dt.timedelta(days=1))
        turns = self.store.last_turnings(plant_id, night_start(day))
        active = [w.windrow_id for w in lives if w.active_on(day)]
        last = self.store.last_measurements(plant_id, active)
        return alerts_on(
            day, lives, stats, previous, turns, last, rules.alerts, rules.turning, now_utc
        )


def life_json(life: Any) -> dict[str, Any]:
    return {
        "windrow_id": life.windrow_id,
        "batch_id": life.batch_id,
        "material": life.material,
        "set_up_day": life.set_up_day.isoformat(),
        "curing_day": life.curing_day.isoformat() if life.curing_day else None,
        "broken_up_day": life.broken_up_day.isoformat() if life.broken_up_day else None,
    }

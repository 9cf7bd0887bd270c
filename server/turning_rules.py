"""Which windrows are due tonight, and why: pure logic, no I/O.

A windrow's age (days since it was set up) puts it in a phase of the plant's
schedule (by default the paper's: every other day in weeks 1-2, every third
day in week 3, weekly in weeks 4-5, then curing); it is due when the days
since its last turning (or since set-up) reach the phase's interval. The data
can make it due earlier: a core temperature above the maximum, CO2 above the
threshold, CH4 present (each read from the daily maxima of the last
``trigger_window_days`` days, only days after the last turning, so a turning
answers them), or too long since the last turning whatever the phase.

A turning (a pass covering at least ``min_coverage`` of the windrow) resets
the schedule's clock and the data triggers' window of that windrow only;
its age, phase, batch and record stay.

The night of date D is the night after D's daytime: the plan reads the data
up to the end of D and the turnings before the night.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from server.plant_config import Phase, TurningRules

REASONS = ("schedule", "temperature", "co2", "ch4", "overdue")


@dataclass(frozen=True)
class WindrowLife:
    """A windrow's lifecycle as the plant records it."""

    windrow_id: str
    set_up_day: dt.date
    batch_id: str = ""
    material: str = ""
    curing_day: dt.date | None = None  # the operator's word; else the schedule's
    broken_up_day: dt.date | None = None

    def active_on(self, day: dt.date) -> bool:
        return self.set_up_day <= day and (self.broken_up_day is None or day < self.broken_up_day)


@dataclass(frozen=True)
class Turning:
    windrow_id: str
    time_utc: dt.datetime
    coverage: float = 1.0
    job_id: str = ""


@dataclass(frozen=True)
class DayStats:
    """A windrow's daily maxima (and the rest of the day's roll-up where known)."""

    windrow_id: str
    day: dt.date
    n: int
    temperature_max_c: float
    co2_max_ppm: float
    ch4_max_pct_vol: float


@dataclass(frozen=True)
class Reason:
    rule: str  # one of REASONS
    text: str


@dataclass(frozen=True)
class DueWindrow:
    windrow_id: str
    phase: str
    age_days: int
    days_since_turning: int
    reasons: tuple[Reason, ...]


@dataclass(frozen=True)
class NightPlan:
    day: dt.date
    due: tuple[DueWindrow, ...]
    not_due: tuple[str, ...] = field(default=())

    def due_ids(self) -> list[str]:
        return [d.windrow_id for d in self.due]


def night_start(day: dt.date) -> dt.datetime:
    """The end of D's daytime in UTC (the plan reads data and turnings before it)."""
    return dt.datetime.combine(day + dt.timedelta(days=1), dt.time(), tzinfo=dt.UTC)


def phase_of(life: WindrowLife, day: dt.date, rules: TurningRules) -> Phase:
    """The phase of the schedule the windrow is in on ``day`` (curing from the
    operator's word if earlier than the schedule's)."""
    age = (day - life.set_up_day).days
    phases = sorted(rules.phase, key=lambda p: p.from_day)
    if life.curing_day is not None and day >= life.curing_day:
        curing = [p for p in phases if p.name == "curing"]
        if curing:
            return curing[0]
    for p in phases:
        if p.from_day <= age and (p.to_day is None or age < p.to_day):
            return p
    return phases[0]


def last_turning(
    windrow_id: str, turnings: Iterable[Turning], before: dt.datetime, rules: TurningRules
) -> dt.datetime | None:
    """The latest turning of the windrow before ``before`` that counts (coverage)."""
    times = [
        t.time_utc
        for t in turnings
        if t.windrow_id == windrow_id and t.time_utc < before and t.coverage >= rules.min_coverage
    ]
    return max(times, default=None)


def _turning_day(t: dt.datetime) -> dt.date:
    """The date whose night a turning belongs to (a turning at 02:00 is the
    previous evening's night)."""
    return (t - dt.timedelta(hours=12)).date()


def due_reasons(
    life: WindrowLife,
    day: dt.date,
    turnings: Iterable[Turning],
    stats: Iterable[DayStats],
    rules: TurningRules,
) -> tuple[Phase, int, int, list[Reason]]:
    """(phase, age in days, days since the last turning, the reasons it is due)."""
    phase = phase_of(life, day, rules)
    age = (day - life.set_up_day).days
    last = last_turning(life.windrow_id, turnings, night_start(day), rules)
    ref_day = life.set_up_day if last is None else _turning_day(last)
    since = (day - ref_day).days
    reasons: list[Reason] = []
    if since >= phase.interval_days:
        reasons.append(
            Reason(
                "schedule",
                f"{phase.name}: every {phase.interval_days} days, {since} days since "
                + ("set-up" if last is None else "the last turning"),
            )
        )
    if since >= rules.max_days_since_turning:
        reasons.append(
            Reason(
                "overdue",
                f"{since} days since the last turning (max {rules.max_days_since_turning})",
            )
        )
    first = day - dt.timedelta(days=rules.trigger_window_days - 1)
    window = [
        s
        for s in stats
        if s.windrow_id == life.windrow_id and first <= s.day <= day and s.day > ref_day and s.n > 0
    ]
    if window:
        t_max = max(s.temperature_max_c for s in window)
        co2 = max(s.co2_max_ppm for s in window)
        ch4 = max(s.ch4_max_pct_vol for s in window)
        if t_max > rules.max_core_temperature_c:
            reasons.append(
                Reason(
                    "temperature",
                    f"core temperature {t_max:.1f} °C > {rules.max_core_temperature_c:g} °C",
                )
            )
        if co2 > rules.max_co2_ppm:
            reasons.append(Reason("co2", f"CO2 {co2:.0f} ppm > {rules.max_co2_ppm:g} ppm"))
        if ch4 >= rules.ch4_present_pct_vol:
            reasons.append(
                Reason("ch4", f"CH4 {ch4:.2f} %vol >= {rules.ch4_present_pct_vol:g} %vol")
            )
    return phase, age, since, reasons


def plan_night(
    day: dt.date,
    windrows: Sequence[WindrowLife],
    turnings: Iterable[Turning],
    stats: Iterable[DayStats],
    rules: TurningRules,
) -> NightPlan:
    """The windrows due on the night of ``day``, each with the rules that made it due
    (sorted by windrow id; the route order is ``suggest_order``'s)."""
    turnings = list(turnings)
    stats = list(stats)
    due, not_due = [], []
    for life in sorted(windrows, key=lambda w: w.windrow_id):
        if not life.active_on(day):
            continue
        phase, age, since, reasons = due_reasons(life, day, turnings, stats, rules)
        if reasons:
            due.append(DueWindrow(life.windrow_id, phase.name, age, since, tuple(reasons)))
        else:
            not_due.append(life.windrow_id)
    return NightPlan(day, tuple(due), tuple(not_due))


def suggest_order(
    due_ids: Sequence[str],
    ridges: dict[str, Sequence[tuple[float, float]]],
    start_xy: tuple[float, float] = (0.0, 0.0),
) -> list[dict[str, object]]:
    """An order through the due windrows: from the start, each time the windrow whose
    nearer tip is closest to where the last pass ended, driven from that tip (the
    obstacle-free lower bound the route planner orders by; the route itself, with
    its turns, is the turner's). Windrows without a known ridge come last."""
    known = [w for w in due_ids if w in ridges and len(ridges[w]) >= 2]
    unknown = [w for w in due_ids if w not in known]
    at = start_xy
    out: list[dict[str, object]] = []
    left = list(known)
    while left:
        best = None
        for w in left:
            a, b = ridges[w][0], ridges[w][-1]
            for reverse, tip in ((False, a), (True, b)):
                d = math.dist(at, (tip[0], tip[1]))
                if best is None or d < best[0] - 1e-9:
                    best = (d, w, reverse)
        assert best is not None
        _, w, reverse = best
        left.remove(w)
        end = ridges[w][0] if reverse else ridges[w][-1]
        at = (end[0], end[1])
        out.append({"windrow_id": w, "reverse": reverse, "map_known": True})
    out += [{"windrow_id": w, "reverse": False, "map_known": False} for w in unknown]
    return out

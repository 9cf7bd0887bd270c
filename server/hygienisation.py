"""A windrow's hygienisation record: pure logic, no I/O.

Input: the windrow's hourly roll-ups (per UTC hour: count, min, mean, max of
the core temperature; the server keeps them as readings arrive) and its
turnings. An hour counts above a threshold only if its *minimum* is at or
above it (the conservative reading: one sample below spoils the hour).

A qualifying stretch is a run of such hours. Between two of them the stretch
survives at most ``max_gap_h`` hours without proof (no readings, or hours
below) of which at most ``tolerated_dip_h`` hours measured below the
threshold (0 by default: a measured dip breaks it). Its length runs from the
start of its first hour to the end of its last. A rule (``>= 55 °C over 14
days``) is met when the longest stretch at its temperature lasts its days.
The daily min/mean/max over the stretch are the readings that prove it.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from server.plant_config import Hygienisation
from server.turning_rules import Turning

HOUR = dt.timedelta(hours=1)


@dataclass(frozen=True)
class HourStats:
    hour_utc: dt.datetime  # the hour's start
    n: int
    temperature_min_c: float
    temperature_mean_c: float
    temperature_max_c: float


@dataclass(frozen=True)
class Stretch:
    start_utc: dt.datetime
    end_utc: dt.datetime
    hours_with_proof: int
    turnings: tuple[Turning, ...] = ()

    @property
    def length_h(self) -> float:
        return (self.end_utc - self.start_utc) / HOUR


@dataclass(frozen=True)
class ThresholdFigures:
    threshold_c: float
    hours_above: int
    days_above: float  # hours_above / 24
    whole_days_above: int  # UTC days whose every measured hour was above
    longest: Stretch | None


@dataclass(frozen=True)
class RuleVerdict:
    label: str
    min_temperature_c: float
    min_days: float
    longest: Stretch | None
    met: bool


@dataclass(frozen=True)
class DailyProof:
    day: dt.date
    n: int
    temperature_min_c: float
    temperature_mean_c: float
    temperature_max_c: float


@dataclass(frozen=True)
class HygienisationReport:
    windrow_id: str
    thresholds: tuple[ThresholdFigures, ...]
    rules: tuple[RuleVerdict, ...]
    met: bool
    met_by: str | None
    proof: tuple[DailyProof, ...]  # the days of the deciding stretch
    turnings: tuple[Turning, ...] = field(default=())

    def to_json(self) -> dict[str, Any]:
        def stretch(s: Stretch | None) -> dict[str, Any] | None:
            if s is None:
                return None
            return {
                "start_utc": s.start_utc.isoformat(),
                "end_utc": s.end_utc.isoformat(),
                "length_h": round(s.length_h, 2),
                "length_days": round(s.length_h / 24, 3),
                "hours_with_proof": s.hours_with_proof,
                "turnings": [t.time_utc.isoformat() for t in s.turnings],
            }

        return {
            "windrow_id": self.windrow_id,
            "met": self.met,
            "met_by": self.met_by,
            "thresholds": [
                {
                    "threshold_c": f.threshold_c,
                    "hours_above": f.hours_above,
                    "days_above": round(f.days_above, 3),
                    "whole_days_above": f.whole_days_above,
                    "longest": stretch(f.longest),
                }
                for f in self.thresholds
            ],
            "rules": [
                {
                    "rule": r.label,
                    "min_temperature_c": r.min_temperature_c,
                    "min_days": r.min_days,
                    "met": r.met,
                    "longest": stretch(r.longest),
                }
                for r in self.rules
            ],
            "proof": [
                {
                    "day": p.day.isoformat(),
                    "n": p.n,
                    "temperature_min_c": round(p.temperature_min_c, 2),
                    "temperature_mean_c": round(p.temperature_mean_c, 2),
                    "temperature_max_c": round(p.temperature_max_c, 2),
                }
                for p in self.proof
            ],
            "turnings": [t.time_utc.isoformat() for t in self.turnings],
        }


def hourly_from_points(points: Iterable[tuple[dt.datetime, float]]) -> list[HourStats]:
    """Roll raw (UTC time, core temperature) samples up into hours (as the store does)."""
    acc: dict[dt.datetime, list[float]] = {}
    for t, v in points:
        acc.setdefault(t.replace(minute=0, second=0, microsecond=0), []).append(v)
    return [
        HourStats(h, len(vs), min(vs), sum(vs) / len(vs), max(vs)) for h, vs in sorted(acc.items())
    ]


def stretches(hours: Sequence[HourStats], threshold_c: float, cfg: Hygienisation) -> list[Stretch]:
    """Every qualifying stretch at ``threshold_c`` (hours sorted by time)."""
    out: list[Stretch] = []
    start: HourStats | None = None
    last_ok: HourStats | None = None
    count = 0
    dip_h = 0
    for h in hours:
        if h.n <= 0:
            continue
        ok = h.temperature_min_c >= threshold_c
        if ok:
            if last_ok is not None:
                between_h = (h.hour_utc - last_ok.hour_utc) / HOUR - 1
                if between_h > cfg.max_gap_h or dip_h > cfg.tolerated_dip_h:
                    out.append(Stretch(start.hour_utc, last_ok.hour_utc + HOUR, count))  # type: ignore[union-attr]
                    start, count = None, 0
            if start is None:
                start = h
            last_ok, count, dip_h = h, count + 1, 0
        elif last_ok is not None:
            dip_h += 1
    if start is not None and last_ok is not None:
        out.append(Stretch(start.hour_utc, last_ok.hour_utc + HOUR, count))
    return out


def _with_turnings(s: Stretch | None, turnings: Sequence[Turning]) -> Stretch | None:
    if s is None:
        return None
    inside = tuple(
        sorted(
            (t for t in turnings if s.start_utc <= t.time_utc < s.end_utc), key=lambda t: t.time_utc
        )
    )
    return Stretch(s.start_utc, s.end_utc, s.hours_with_proof, inside)


def daily_proof(
    hours: Sequence[HourStats], start: dt.datetime, end: dt.datetime
) -> list[DailyProof]:
    """Daily min/mean/max (mean weighted by the samples) of the hours in [start, end)."""
    days: dict[dt.date, list[HourStats]] = {}
    for h in hours:
        if start <= h.hour_utc < end and h.n > 0:
            days.setdefault(h.hour_utc.date(), []).append(h)
    out = []
    for day, hs in sorted(days.items()):
        n = sum(h.n for h in hs)
        out.append(
            DailyProof(
                day,
                n,
                min(h.temperature_min_c for h in hs),
                sum(h.temperature_mean_c * h.n for h in hs) / n,
                max(h.temperature_max_c for h in hs),
            )
        )
    return out


def hygienisation(
    windrow_id: str,
    hours: Sequence[HourStats],
    turnings: Sequence[Turning],
    cfg: Hygienisation,
) -> HygienisationReport:
    """The record: figures per threshold, each rule's verdict, the deciding proof."""
    hours = sorted(hours, key=lambda h: h.hour_utc)
    turnings = [t for t in turnings if t.windrow_id == windrow_id]
    by_day: dict[dt.date, list[HourStats]] = {}
    for h in hours:
        if h.n > 0:
            by_day.setdefault(h.hour_utc.date(), []).append(h)
    figures = []
    for thr in sorted(set(cfg.thresholds_c) | {r.min_temperature_c for r in cfg.rule}):
        above = sum(1 for h in hours if h.n > 0 and h.temperature_min_c >= thr)
        whole = sum(1 for hs in by_day.values() if all(h.temperature_min_c >= thr for h in hs))
        runs = stretches(hours, thr, cfg)
        longest = max(runs, key=lambda s: (s.length_h, -s.start_utc.timestamp()), default=None)
        figures.append(
            ThresholdFigures(thr, above, above / 24.0, whole, _with_turnings(longest, turnings))
        )
    by_thr = {f.threshold_c: f for f in figures}
    verdicts = []
    for r in cfg.rule:
        longest = by_thr[r.min_temperature_c].longest
        met = longest is not None and longest.length_h >= 24.0 * r.min_days
        verdicts.append(RuleVerdict(r.label, r.min_temperature_c, r.min_days, longest, met))
    met = [v for v in verdicts if v.met]
    deciding = met[0] if met else verdicts[0]
    proof: list[DailyProof] = []
    if deciding.longest is not None:
        proof = daily_proof(hours, deciding.longest.start_utc, deciding.longest.end_utc)
    return HygienisationReport(
        windrow_id,
        tuple(figures),
        tuple(verdicts),
        bool(met),
        met[0].label if met else None,
        tuple(proof),
        tuple(sorted(turnings, key=lambda t: t.time_utc)),
    )

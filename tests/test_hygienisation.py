"""Hygienisation on constructed series with known answers: a steady hot run,
a one-hour dip, a data gap, a turning inside the stretch, and the alerts."""

from __future__ import annotations

import datetime as dt

from server.alerts import alerts_on
from server.hygienisation import hourly_from_points, hygienisation
from server.plant_config import Alerts, Hygienisation, TurningRules
from server.turning_rules import DayStats, Turning, WindrowLife, plan_night

T0 = dt.datetime(2026, 4, 1, 0, 0, tzinfo=dt.UTC)
CFG = Hygienisation()


def series(days: float, temp, every_min: int = 10, start: dt.datetime = T0):
    """Samples every ``every_min`` minutes; temp(t_hours) gives the value."""
    n = int(days * 24 * 60 / every_min)
    return [
        (start + dt.timedelta(minutes=every_min * k), temp(k * every_min / 60)) for k in range(n)
    ]


def verdict(report, label_temp):
    return next(r for r in report.rules if r.min_temperature_c == label_temp)


def test_sixteen_days_at_58_degrees_meet_the_55_rule_not_the_65_rule():
    hours = hourly_from_points(series(16, lambda h: 58.0))
    rep = hygienisation("W1", hours, [], CFG)
    r55 = verdict(rep, 55.0)
    assert r55.met and r55.longest.length_h == 16 * 24
    assert not verdict(rep, 65.0).met
    assert rep.met and rep.met_by == ">= 55 °C over 14 days"
    f55 = next(f for f in rep.thresholds if f.threshold_c == 55.0)
    assert f55.hours_above == 384 and f55.whole_days_above == 16
    assert len(rep.proof) == 16 and all(p.temperature_min_c == 58.0 for p in rep.proof)


def test_a_one_hour_dip_breaks_the_stretch_unless_tolerated():
    # Day 10, 12:00-13:00 at 50 degC: the stretch is cut into 10.5 d and 5.46 d.
    dip = lambda h: 50.0 if 252 <= h < 253 else 60.0  # noqa: E731
    hours = hourly_from_points(series(16, dip))
    rep = hygienisation("W1", hours, [], CFG)
    r55 = verdict(rep, 55.0)
    assert not r55.met
    assert r55.longest.length_h == 252  # 0 .. day 10 12:00
    f55 = next(f for f in rep.thresholds if f.threshold_c == 55.0)
    assert f55.hours_above == 16 * 24 - 1
    lenient = Hygienisation(tolerated_dip_h=1.0)
    rep2 = hygienisation("W1", hours, [], lenient)
    assert verdict(rep2, 55.0).met and verdict(rep2, 55.0).longest.length_h == 16 * 24
    # The proof shows the dip: day 10's minimum is 50.
    day10 = next(p for p in rep2.proof if p.day == dt.date(2026, 4, 11))
    assert day10.temperature_min_c == 50.0 and day10.temperature_max_c == 60.0


def test_a_data_gap_longer_than_allowed_breaks_the_stretch_a_short_one_does_not():
    pts = series(16, lambda h: 66.0)
    short = [
        (t, v)
        for t, v in pts
        if not (T0 + dt.timedelta(hours=100) <= t < T0 + dt.timedelta(hours=102))
    ]
    long_ = [
        (t, v)
        for t, v in pts
        if not (T0 + dt.timedelta(hours=100) <= t < T0 + dt.timedelta(hours=110))
    ]
    rep_short = hygienisation("W1", hourly_from_points(short), [], CFG)
    assert verdict(rep_short, 65.0).met
    assert verdict(rep_short, 65.0).longest.length_h == 16 * 24
    assert verdict(rep_short, 65.0).longest.hours_with_proof == 16 * 24 - 2
    rep_long = hygienisation("W1", hourly_from_points(long_), [], CFG)
    longest = verdict(rep_long, 65.0).longest
    assert longest.length_h == 16 * 24 - 110  # the part after the gap: 274 h
    assert verdict(rep_long, 65.0).met  # 274 h >= 7 days
    assert not verdict(rep_long, 55.0).met or verdict(rep_long, 55.0).longest.length_h == 274


def test_turnings_inside_the_stretch_are_listed_and_a_cool_down_after_one_counts():
    turn_at = T0 + dt.timedelta(days=5, hours=23)
    # After the turning the pile stays at 56 (above 55) for its whole length.
    temp = lambda h: 56.0 if 143 <= h < 147 else 62.0  # noqa: E731
    turnings = [
        Turning("W1", turn_at),
        Turning("W2", turn_at),
        Turning("W1", T0 + dt.timedelta(days=30)),
    ]
    rep = hygienisation("W1", hourly_from_points(series(15, temp)), turnings, CFG)
    r55 = verdict(rep, 55.0)
    assert r55.met
    assert [t.time_utc for t in r55.longest.turnings] == [turn_at]
    assert len(rep.turnings) == 2  # W1's, inside and outside the stretch


def test_nothing_hot_is_no_stretch_and_not_met():
    rep = hygienisation("W1", hourly_from_points(series(5, lambda h: 30.0)), [], CFG)
    assert not rep.met and rep.met_by is None and rep.proof == ()
    assert all(r.longest is None for r in rep.rules)


def test_alerts_overheating_ch4_not_turned_and_a_silent_probe():
    rules = TurningRules()
    day = dt.date(2026, 4, 10)
    lives = [WindrowLife(w, dt.date(2026, 4, 1)) for w in ("W1", "W2", "W3")]
    stats = [
        DayStats("W1", day, 24, 78.0, 5000.0, 0.1),
        DayStats("W2", day, 24, 60.0, 5000.0, 4.0),
    ]
    prev = plan_night(day - dt.timedelta(days=1), lives, [], [], rules)
    assert set(prev.due_ids()) == {"W1", "W2", "W3"}
    turned = [Turning("W1", dt.datetime(2026, 4, 9, 23, tzinfo=dt.UTC))]
    last = {
        "W1": dt.datetime(2026, 4, 10, 12, tzinfo=dt.UTC),
        "W2": dt.datetime(2026, 4, 10, 12, tzinfo=dt.UTC),
        "W3": dt.datetime(2026, 4, 8, 6, tzinfo=dt.UTC),
    }
    got = alerts_on(day, lives, stats, prev, turned, last, Alerts(), rules)
    assert {(a.kind, a.windrow_id) for a in got} == {
        ("overheating", "W1"),
        ("ch4", "W2"),
        ("not_turned", "W2"),
        ("not_turned", "W3"),
        ("probe_silent", "W3"),
    }
    assert len({a.key for a in got}) == len(got)

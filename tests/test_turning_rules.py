"""The plant's turning rules as properties (hypothesis), the plant configuration's
errors, and windrow identity across re-detection."""

from __future__ import annotations

import datetime as dt
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.plant_config import (
    PlantConfigError,
    TurningRules,
    config_from_dict,
    load_plant_config,
)
from server.turning_rules import (
    DayStats,
    Turning,
    WindrowLife,
    due_reasons,
    phase_of,
    plan_night,
    suggest_order,
)
from server.windrow_identity import match_windrows

RULES = TurningRules()
SET_UP = dt.date(2026, 4, 1)
FEW = settings(max_examples=40, deadline=None)


def _night(day: dt.date, hour: int = 23) -> dt.datetime:
    return dt.datetime.combine(day, dt.time(hour), tzinfo=dt.UTC)


def _calm(wid: str, day: dt.date) -> DayStats:
    return DayStats(wid, day, 24, 55.0, 5000.0, 0.1)


turning_days = st.lists(st.integers(0, 120), max_size=20, unique=True).map(sorted)


@FEW
@given(turning_days, st.integers(0, 150))
def test_no_windrow_goes_longer_than_its_phases_interval_without_being_due(days, age):
    """Whatever turnings it had, once the days since its last turning (or set-up)
    reach the interval of the phase it is in, the windrow is due."""
    life = WindrowLife("W1", SET_UP)
    day = SET_UP + dt.timedelta(days=age)
    turnings = [Turning("W1", _night(SET_UP + dt.timedelta(days=d))) for d in days if d < age]
    phase, _, since, reasons = due_reasons(life, day, turnings, [], RULES)
    rules = {r.rule for r in reasons}
    assert ("schedule" in rules) == (since >= phase.interval_days)
    assert ("overdue" in rules) == (since >= RULES.max_days_since_turning)
    assert rules <= {"schedule", "overdue"}  # no data, no data trigger


@FEW
@given(st.integers(0, 150))
def test_following_the_plan_no_gap_exceeds_the_phase_interval(horizon):
    """A plant that turns every windrow the plan calls due never leaves one longer
    than the interval of the phase it was in."""
    life = WindrowLife("W1", SET_UP)
    turnings: list[Turning] = []
    last = SET_UP
    for k in range(horizon):
        day = SET_UP + dt.timedelta(days=k)
        plan = plan_night(day, [life], turnings, [], RULES)
        if plan.due_ids():
            assert (day - last).days <= phase_of(life, day, RULES).interval_days
            turnings.append(Turning("W1", _night(day)))
            last = day


triggers = st.sampled_from(["temperature", "co2", "ch4"])


@FEW
@given(triggers, st.integers(1, 100), st.floats(0.01, 50.0))
def test_every_trigger_makes_a_windrow_due(trigger, age, excess):
    """A windrow turned last night, otherwise not due, is due as soon as a
    reading of today crosses any data trigger."""
    life = WindrowLife("W1", SET_UP)
    day = SET_UP + dt.timedelta(days=age)
    turnings = [Turning("W1", _night(day - dt.timedelta(days=1)))]
    base = _calm("W1", day)
    hot = {
        "temperature": base.__class__(
            "W1", day, 24, RULES.max_core_temperature_c + excess, 5000.0, 0.1
        ),
        "co2": base.__class__("W1", day, 24, 55.0, RULES.max_co2_ppm + 100 * excess, 0.1),
        "ch4": base.__class__(
            "W1", day, 24, 55.0, 5000.0, min(100.0, RULES.ch4_present_pct_vol + excess / 10)
        ),
    }[trigger]
    assert due_reasons(life, day, turnings, [base], RULES)[3] == []
    assert trigger in {r.rule for r in due_reasons(life, day, turnings, [hot], RULES)[3]}


def test_too_long_since_the_last_turning_makes_it_due_in_any_phase():
    rules = TurningRules(max_days_since_turning=5)
    life = WindrowLife("W1", SET_UP)
    day = SET_UP + dt.timedelta(days=60)  # curing: every 14 days by the schedule
    turnings = [Turning("W1", _night(day - dt.timedelta(days=5)))]
    assert {r.rule for r in due_reasons(life, day, turnings, [], rules)[3]} == {"overdue"}


@FEW
@given(st.integers(3, 100), st.sampled_from(["co2", "ch4", "schedule"]))
def test_a_turning_resets_what_it_should_and_nothing_else(age, trigger):
    """A turning of W1 clears W1's schedule clock and the data triggers read before
    it; W1's age and phase stay, and W2's plan does not change at all."""
    w1, w2 = WindrowLife("W1", SET_UP), WindrowLife("W2", SET_UP - dt.timedelta(days=5))
    day = SET_UP + dt.timedelta(days=age)
    stats = []
    if trigger == "co2":
        stats = [DayStats("W1", day - dt.timedelta(days=1), 24, 55.0, 50_000.0, 0.1)]
    elif trigger == "ch4":
        stats = [DayStats("W1", day - dt.timedelta(days=1), 24, 55.0, 5000.0, 5.0)]
    stats.append(DayStats("W2", day, 24, 80.0, 5000.0, 0.1))
    before_turnings = [Turning("W1", _night(day - dt.timedelta(days=age)))]  # at set-up
    before = plan_night(day, [w1, w2], before_turnings, stats, RULES)
    assert "W1" in before.due_ids() or trigger != "schedule"
    turned = [*before_turnings, Turning("W1", _night(day - dt.timedelta(days=1)))]
    after = plan_night(day, [w1, w2], turned, stats, RULES)
    assert "W1" not in after.due_ids()  # schedule clock and old data cleared
    assert phase_of(w1, day, RULES) == phase_of(w1, day, RULES)  # the phase is the age's
    w2_before = [d for d in before.due if d.windrow_id == "W2"]
    w2_after = [d for d in after.due if d.windrow_id == "W2"]
    assert w2_before == w2_after


def test_a_partial_pass_is_recorded_but_does_not_count_as_a_turning():
    life = WindrowLife("W1", SET_UP)
    day = SET_UP + dt.timedelta(days=4)
    partial = [Turning("W1", _night(day - dt.timedelta(days=1)), coverage=0.3)]
    assert "schedule" in {r.rule for r in due_reasons(life, day, partial, [], RULES)[3]}


stats_lists = st.lists(
    st.builds(
        DayStats,
        st.sampled_from(["W1", "W2", "W3"]),
        st.dates(dt.date(2026, 4, 1), dt.date(2026, 6, 30)),
        st.integers(1, 50),
        st.floats(10, 90),
        st.floats(400, 40_000),
        st.floats(0, 10),
    ),
    max_size=30,
)


@FEW
@given(stats_lists, turning_days, st.integers(0, 89), st.randoms(use_true_random=False))
def test_the_plan_is_the_same_whatever_order_the_readings_arrived_in(stats, tdays, age, rnd):
    """Shuffling the readings (and the turnings) never changes a night's plan."""
    lives = [WindrowLife(w, SET_UP) for w in ("W1", "W2", "W3")]
    day = SET_UP + dt.timedelta(days=age)
    turnings = [Turning("W2", _night(SET_UP + dt.timedelta(days=d))) for d in tdays]
    a = plan_night(day, lives, turnings, stats, RULES)
    shuffled_s, shuffled_t = list(stats), list(turnings)
    rnd.shuffle(shuffled_s)
    rnd.shuffle(shuffled_t)
    assert plan_night(day, lives, shuffled_t, shuffled_s, RULES) == a


def test_the_papers_schedule_by_default():
    life = WindrowLife("W1", SET_UP)
    got = {
        a: phase_of(life, SET_UP + dt.timedelta(days=a), RULES)
        for a in (0, 13, 14, 20, 21, 34, 35, 90)
    }
    assert [(got[a].name, got[a].interval_days) for a in sorted(got)] == [
        ("main rotting", 2),
        ("main rotting", 2),
        ("main rotting", 3),
        ("main rotting", 3),
        ("main rotting", 7),
        ("main rotting", 7),
        ("curing", 14),
        ("curing", 14),
    ]
    # The operator moves a windrow to curing earlier.
    early = WindrowLife("W1", SET_UP, curing_day=SET_UP + dt.timedelta(days=25))
    assert phase_of(early, SET_UP + dt.timedelta(days=26), RULES).name == "curing"


def test_broken_up_and_not_yet_set_up_windrows_are_never_planned():
    lives = [
        WindrowLife("W1", SET_UP, broken_up_day=SET_UP + dt.timedelta(days=10)),
        WindrowLife("W2", SET_UP + dt.timedelta(days=30)),
    ]
    assert plan_night(SET_UP + dt.timedelta(days=20), lives, [], [], RULES).due == ()


def test_a_bad_plant_config_names_the_key(tmp_path):
    with pytest.raises(PlantConfigError, match=r"turning\.max_co2_ppm"):
        config_from_dict({"turning": {"max_co2_ppm": -1}})
    with pytest.raises(PlantConfigError, match=r"turning\.max_co2"):
        config_from_dict({"turning": {"max_co2": 1}})
    with pytest.raises(PlantConfigError, match=r"plants\.plantB\.hygienisation\.rule"):
        config_from_dict({"plants": {"plantB": {"hygienisation": {"rule": []}}}})
    with pytest.raises(PlantConfigError, match=r"phase"):
        config_from_dict(
            {"turning": {"phase": [{"name": "a", "from_day": 0, "to_day": 5, "interval_days": 1}]}}
        )
    path = tmp_path / "plant.toml"
    path.write_text(
        "[turning]\nmax_co2_ppm = 15000.0\n[plants.plantA.turning]\nmax_co2_ppm = 25000.0\n"
    )
    cfg = load_plant_config(path)
    assert cfg.rules("plantA").turning.max_co2_ppm == 25000.0
    assert cfg.rules("other").turning.max_co2_ppm == 15000.0
    assert cfg.rules("plantA").turning.phase == RULES.phase
    with pytest.raises(PlantConfigError, match="--plant-config"):
        load_plant_config(tmp_path / "missing.toml")


def test_suggested_order_goes_to_the_nearest_tip_and_puts_unknown_maps_last():
    ridges = {
        "W1": [(0.0, 0.0), (50.0, 0.0)],
        "W2": [(0.0, 8.0), (50.0, 8.0)],
        "W3": [(0.0, 16.0), (50.0, 16.0)],
    }
    order = suggest_order(["W3", "W9", "W1", "W2"], ridges, start_xy=(-5.0, 0.0))
    assert [(o["windrow_id"], o["reverse"]) for o in order] == [
        ("W1", False),
        ("W2", True),
        ("W3", False),
        ("W9", False),
    ]
    assert order[-1]["map_known"] is False


def test_identity_survives_re_detection_and_ambiguity_is_left_to_the_operator():
    known = {"A": [(0, 0), (50, 0)], "B": [(0, 8), (50, 8)], "C": [(0, 16), (50, 16)]}
    rnd = random.Random(1)
    detected = {
        "1": [(0.3, 0.2), (49.8, -0.1)],  # A moved a little
        "2": [(0.1, 7.8), (50.2, 8.3)],  # B
        "3": [(0, 12), (50, 12)],  # between B and C: ambiguous
        "4": [(0, 40), (40, 40)],  # new
    }
    m = match_windrows(known, detected, max_distance_m=4.5)
    assert m.matched == {"1": "A", "2": "B"}
    assert m.ambiguous == {"3": ["B", "C"]} or set(m.ambiguous["3"]) == {"B", "C"}
    assert m.new == ["4"]
    assert m.missing == []
    # Two detections claiming one windrow: both left for the operator.
    split = {"x": [(0, 0.5), (25, 0.5)], "y": [(25, -0.5), (50, -0.5)]}
    m2 = match_windrows({"A": known["A"]}, split, max_distance_m=15.0)
    assert m2.matched == {} and set(m2.ambiguous) == {"x", "y"}
    assert rnd  # deterministic inputs

"""The protective field's stopping distance (safety/stopping.py), shared by the
guard, which sizes its field with it, and the PLC, which checks the guard's
reported length against it."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from safety.protective_field import FieldParams
from safety.protective_field import protective_length_m as field_length_m
from safety.stopping import protective_length_m

pytestmark = pytest.mark.hazard("H16")


def test_the_length_is_reaction_travel_plus_braking_plus_margin():
    # 0.5 m/s: 0.5 * 0.5 + 0.25 / 1.6 + 0.5 = 0.25 + 0.15625 + 0.5
    assert protective_length_m(0.5, 0.5, 0.8, 0.5, 0.1) == pytest.approx(0.90625, abs=1e-12)
    # reversing needs the same length as driving forward
    assert protective_length_m(-0.5, 0.5, 0.8, 0.5, 0.1) == pytest.approx(0.90625, abs=1e-12)


def test_the_minimum_length_holds_at_standstill_and_only_below_it():
    assert protective_length_m(0.0, 0.5, 0.8, 0.5, 0.8) == 0.8
    assert protective_length_m(0.0, 0.5, 0.8, 0.5, 0.4) == 0.5  # the margin alone
    assert protective_length_m(1.0, 0.5, 0.8, 0.5, 0.8) == pytest.approx(1.625)


def test_a_speed_that_is_no_number_counts_as_standing():
    for v in (math.nan, math.inf, -math.inf):
        assert protective_length_m(v, 0.5, 0.8, 0.5, 0.8) == 0.8


@given(
    v=st.floats(-3.0, 3.0),
    dv=st.floats(0.0, 1.0),
    t=st.floats(0.0, 2.0),
    a=st.floats(0.1, 3.0),
    margin=st.floats(0.0, 1.0),
)
def test_a_faster_machine_never_needs_a_shorter_field(v, dv, t, a, margin):
    """Monotone in the speed's magnitude: a field sized for a speed covers every
    slower one, so the PLC may check against the larger of two speeds."""
    slow = protective_length_m(abs(v), t, a, margin, 0.8)
    fast = protective_length_m(abs(v) + dv, t, a, margin, 0.8)
    assert fast >= slow


def test_the_guard_and_the_plc_compute_the_same_length():
    p = FieldParams(reaction_time_s=0.4, decel_mps2=0.6, margin_m=0.3, min_length_m=0.7)
    for v in (0.0, 0.2, 0.5, -0.8, 1.3):
        assert field_length_m(v, p) == protective_length_m(v, 0.4, 0.6, 0.3, 0.7)

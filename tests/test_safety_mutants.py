"""Tests written to kill mutants that survived mutation testing of safety/
(benchmarks/mutation.py); each names the mutant it kills. The ones that cannot be
killed are in results/2026-12-21/safety/equivalent_mutants.md."""

from __future__ import annotations

import math

import pytest

from safety.limiter import MotionLimiter, limit_body
from safety.params import Limits, Machine, MotionLimits

OFF = MotionLimits(
    max_linear_mps=1.0,
    max_reverse_mps=1.0,
    max_angular_radps=1.0,
    max_track_speed_mps=2.0,
    linear_accel_mps2=0.5,
    linear_decel_mps2=1.0,
    angular_accel_radps2=0.2,
    angular_decel_radps2=0.4,
    track_accel_mps2=1.0,
    track_decel_mps2=1.0,
)


@pytest.mark.hazard("H3")
def test_limit_body_zero_dt_keeps_the_previous_command_and_inf_dt_is_refused():
    """limit_body__mutmut_3 (0 < dt), _4 (dt <= inf), _5 (message without the dt)."""
    assert limit_body((0.3, 0.1), (1.0, 0.5), OFF, 0.0) == (0.3, 0.1)
    with pytest.raises(ValueError, match="got inf"):
        limit_body((0.0, 0.0), (1.0, 0.0), OFF, math.inf)
    with pytest.raises(ValueError, match="got inf"):  # no rate_limit call refuses it then
        limit_body((0.3, 0.1), (0.3, 0.1), OFF, math.inf)


@pytest.mark.hazard("H3")
def test_limit_body_brakes_omega_through_zero_from_its_own_previous_value():
    """limit_body__mutmut_18 (w + pw) and _34 (no angular decel): omega
    brakes from +0.4 toward -0.4 at angular_decel, V stays."""
    v, w = limit_body((0.0, 0.4), (0.0, -0.4), OFF, 0.1)
    assert v == 0.0
    assert w == pytest.approx(0.4 - OFF.angular_decel_radps2 * 0.1, abs=1e-12)


@pytest.mark.hazard("H3")
def test_limit_body_is_bound_by_the_slower_axis_and_keeps_the_curvature():
    """limit_body__mutmut_42 (s = None): the angular rate binds, so both
    move by omega's fraction and the curvature of the target is kept."""
    v, w = limit_body((0.0, 0.0), (0.5, 0.5), OFF, 0.1)
    assert w == pytest.approx(OFF.angular_accel_radps2 * 0.1, abs=1e-12)
    assert v == pytest.approx(w, abs=1e-12)  # the target's V / omega = 1


def _limiter(**drum_on) -> MotionLimiter:
    on = OFF.model_copy(update={"max_linear_mps": 0.5, "max_track_speed_mps": 0.5, **drum_on})
    return MotionLimiter(Limits(drum_off=OFF, drum_on=on, standstill_mps=0.01), Machine())


@pytest.mark.hazard("H1")
def test_limiter_standstill_needs_both_tracks_inside_the_threshold_inclusive():
    """MotionLimiter.standstill__mutmut_3 (or), _5 / _8 (-eps excluded),
    and the +eps boundary."""
    lim = _limiter()
    lim.start_from(0.0, 0.5)
    assert not lim.standstill()
    lim.start_from(0.5, 0.0)
    assert not lim.standstill()
    for left, right in ((-0.01, -0.01), (0.01, 0.01), (-0.01, 0.01)):
        lim.start_from(left, right)
        assert lim.standstill(), (left, right)
    lim.start_from(0.0, 0.0100001)
    assert not lim.standstill()


@pytest.mark.hazard("H4")
def test_safe_stop_with_the_drum_on_brakes_at_the_drum_on_decel():
    """MotionLimiter.safe_stop__mutmut_2 (drum_on ignored)."""
    lim = _limiter(track_decel_mps2=2.0, track_accel_mps2=2.0)
    lim.start_from(0.4, 0.4)
    cmd = lim.safe_stop(True, 0.1)
    assert cmd.left_mps == pytest.approx(0.4 - 2.0 * 0.1, abs=1e-12)
    lim.start_from(0.4, 0.4)
    assert lim.safe_stop(False, 0.1).left_mps == pytest.approx(0.4 - 1.0 * 0.1, abs=1e-12)

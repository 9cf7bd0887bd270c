"""Tests that kill mutants of safety/limiter.py which survived mutation testing
(brief: survivors-limiter2). Each docstring states the limiter's rule and names
the mutants it kills; the expected numbers are worked out from the rule."""

from __future__ import annotations

import math

import pytest

from safety.limiter import (
    MotionLimiter,
    _bound,
    _fraction,
    clamp_body,
    limit_body,
    limit_drum,
    limit_tracks,
    rate_limit,
    safe_stop_step,
    scale_tracks_to_limit,
)
from safety.params import Limits, Machine, MotionLimits

INF = math.inf
NAN = math.nan
OFF = MotionLimits()


# --- rate_limit -------------------------------------------------------------


def test_rate_limit_errors_name_the_bad_value():
    """A refused dt or previous is named in the message (rate_limit__mutmut_5)."""
    with pytest.raises(ValueError, match=r"dt_s must be finite and >= 0, got inf"):
        rate_limit(0.0, 1.0, 0.3, 0.6, INF)
    with pytest.raises(ValueError, match=r"got -0\.01"):
        rate_limit(0.0, 1.0, 0.3, 0.6, -0.01)
    with pytest.raises(ValueError, match=r"previous must be finite, got nan"):
        rate_limit(NAN, 1.0, 0.3, 0.6, 0.1)


def test_rate_limit_a_one_second_step_is_an_ordinary_step():
    """Only dt == 0 means "no change": dt = 1 s accelerates by accel * 1 s
    (rate_limit__mutmut_12)."""
    assert rate_limit(0.0, 1.0, 0.3, 0.6, 1.0) == pytest.approx(0.3)
    assert rate_limit(0.0, -1.0, 0.3, 0.6, 1.0) == pytest.approx(-0.3)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_rate_limit_a_target_within_one_braking_step_is_reached_exactly(sign):
    """Braking from 0.5 toward 0.45 (same side of zero) may shrink |v| by
    decel*dt = 0.06, so the target itself is returned, not 0.44
    (rate_limit__mutmut_26)."""
    assert rate_limit(sign * 0.5, sign * 0.45, 0.3, 0.6, 0.1) == sign * 0.45


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_rate_limit_braking_exactly_to_zero_ends_on_zero(sign):
    """A step whose braking covers |previous| (decel*dt >= |previous|) brakes
    to 0 and never spends a negative remainder accelerating the wrong way: with
    previous = decel*dt the result is exactly 0.0 (rate_limit__mutmut_45 and
    _80; dt - previous/decel rounds to -1.7e-18 here)."""
    decel, dt = 0.233, 0.015
    previous = sign * (decel * dt)
    assert rate_limit(previous, -sign * 1.0, 0.2, decel, dt) == 0.0


# --- clamp_body -------------------------------------------------------------


def test_clamp_body_infinite_yaw_with_finite_speed_gives_pure_rotation():
    """An infinite component dominates: (0.2, inf) -> (0, max_angular), the
    finite V becomes 0.0 (clamp_body__mutmut_34 and _40)."""
    assert clamp_body(0.2, INF, OFF) == (0.0, OFF.max_angular_radps)
    assert clamp_body(-0.2, -INF, OFF) == (0.0, -OFF.max_angular_radps)


EDGE = MotionLimits(max_linear_mps=1.302, max_reverse_mps=1.302, max_angular_radps=1.302)


@pytest.mark.parametrize(
    "cmd", [(1.302, 0.413), (-1.302, -0.413), (0.413, 1.302), (-0.413, -1.302)]
)
def test_clamp_body_a_command_exactly_on_the_envelope_passes_unchanged(cmd):
    """|V| == its limit or |omega| == its limit is inside the envelope: the
    command is returned bit for bit, not rescaled (1.302 * (0.413 / 1.302) is
    not 0.413 in floats) (clamp_body__mutmut_28, _29)."""
    assert clamp_body(*cmd, EDGE) == cmd


V_BINDS = MotionLimits(max_linear_mps=1.12, max_angular_radps=1.421)
W_BINDS = MotionLimits(max_linear_mps=0.465, max_reverse_mps=0.465, max_angular_radps=1.53)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_clamp_body_the_other_axis_never_passes_its_limit_by_rounding(sign):
    """Scaled by one factor, the binding axis lands on its limit and the other
    never beyond its own, even where the scaling rounds one ulp over:
    V binding, 1.12 * (5.30033 / 4.1776) = 1.4210000000000003 -> 1.421;
    omega binding, 1.53 * (1.5996000000000001 / 5.2632) = 0.4650000000000001
    -> 0.465
    (clamp_body__mutmut_62, _65, _66, _75, _78, _79)."""
    assert clamp_body(4.1776, sign * 5.30033, V_BINDS) == (1.12, sign * 1.421)
    assert clamp_body(sign * 1.5996000000000001, 5.2632, W_BINDS) == (sign * 0.465, 1.53)


# --- limit_body / limit_tracks ----------------------------------------------

FAST = MotionLimits(
    max_angular_radps=1.0,
    linear_decel_mps2=10.0,
    angular_decel_radps2=10.0,
    track_decel_mps2=10.0,
)


@pytest.mark.parametrize(
    ("prev", "target"),
    [((0.9, 0.0), (0.09, 0.0)), ((0.0, 0.9), (0.0, 0.09)), ((-0.5, -0.9), (-0.05, -0.09))],
)
def test_limit_body_a_reachable_target_is_returned_exactly(prev, target):
    """When the whole change fits in one step (decel*dt = 1.0 here) the target
    itself is output, not prev + 1.0*(target - prev), which rounds
    (0.9 + (0.09 - 0.9) != 0.09) (limit_body__mutmut_43, _44)."""
    assert limit_body(prev, target, FAST, 0.1) == target


def test_limit_tracks_infinite_dt_is_refused_even_without_change():
    """dt must be finite, also when prev == target (limit_tracks__mutmut_4, _5)."""
    with pytest.raises(ValueError, match=r"got inf"):
        limit_tracks((0.3, 0.3), (0.3, 0.3), OFF, INF)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_limit_tracks_a_reachable_target_is_returned_exactly(sign):
    """Braking 0.9 -> 0.09 fits in one step (track_decel*dt = 1.0): both tracks
    land exactly on the target (limit_tracks__mutmut_44, _45)."""
    t = (sign * 0.09, sign * 0.09)
    assert limit_tracks((sign * 0.9, sign * 0.9), t, FAST, 0.1) == t


# --- scale_tracks_to_limit --------------------------------------------------


@pytest.mark.parametrize(
    ("left", "right", "expected"),
    [
        (0.9, 0.6, (0.5, 0.6 * 0.5 / 0.9)),
        (0.6, 0.9, (0.6 * 0.5 / 0.9, 0.5)),
        (0.9, 0.0, (0.5, 0.0)),
        (0.0, 0.9, (0.0, 0.5)),
    ],
)
def test_scaling_uses_the_faster_track_below_one_mps(left, right, expected):
    """The faster track's |v| (here 0.9, under 1 m/s) sets the factor and lands
    on the 0.5 limit; the other keeps the ratio
    (scale_tracks_to_limit__mutmut_11, _17)."""
    assert scale_tracks_to_limit(left, right, 0.5) == pytest.approx(expected)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_scaling_an_infinite_right_track_zeroes_the_finite_left(sign):
    """An infinite track dominates: (3, inf) -> (0, limit), the finite track
    becomes 0.0 (scale_tracks_to_limit__mutmut_26, _33)."""
    assert scale_tracks_to_limit(sign * 3.0, sign * INF, 1.0) == (0.0, sign * 1.0)


# --- private helpers: their documented contracts ----------------------------


@pytest.mark.parametrize(
    ("previous", "delta"),
    [(0.0, 0.01), (0.0, 5.0), (-0.2, 0.1), (0.0, -0.01), (0.2, -0.01), (0.2, -0.1), (0.0, -5.0)],
)
def test_fraction_is_never_above_one(previous, delta):
    """_fraction is "the largest s in [0, 1]": a change that fits in the step
    gives exactly 1.0, one that does not gives reach/delta (_fraction__mutmut_16,
    _19, _36, _39). Public callers treat any s >= 1 alike, so only the helper's
    own contract shows these."""
    s = _fraction(previous, delta, 0.3, 0.6, 0.1)
    reach = rate_limit(previous, math.copysign(INF, delta), 0.3, 0.6, 0.1) - previous
    expected = 1.0 if abs(delta) <= abs(reach) else reach / delta
    assert s == pytest.approx(expected)
    assert 0.0 <= s <= 1.0


def test_fraction_of_no_change_is_one():
    """No change needs no time: s = 1.0 (_fraction__mutmut_40)."""
    assert _fraction(0.4, 0.0, 0.3, 0.6, 0.1) == 1.0


@pytest.mark.parametrize(
    ("value", "previous", "expected"),
    [(-0.6, 0.2, -0.5), (0.6, -0.2, 0.5), (-0.9, -0.8, -0.8), (0.3, 0.1, 0.3)],
)
def test_bound_keeps_a_track_within_the_larger_of_limit_and_previous(value, previous, expected):
    """_bound clips to +-max(limit, |previous|) on both sides (here limit 0.5):
    below -bound gives -bound, not +bound (_bound__mutmut_10). Only a rounding
    ulp reaches this branch through limit_tracks / step."""
    assert _bound(value, previous, 0.5) == expected


# --- safe_stop_step ---------------------------------------------------------


def test_safe_stop_zero_dt_changes_nothing_and_infinite_dt_is_refused():
    """dt = 0 keeps the tracks; dt must be finite (its value named)
    (safe_stop_step__mutmut_3, _4, _5)."""
    assert safe_stop_step((0.5, -0.2), 0.8, 0.0) == (0.5, -0.2)
    with pytest.raises(ValueError, match=r"got inf"):
        safe_stop_step((0.5, -0.2), 0.8, INF)


@pytest.mark.parametrize("prev", [(-INF, 0.2), (0.2, -INF), (0.2, INF), (INF, 0.2)])
def test_safe_stop_of_an_infinite_track_is_zero_at_once(prev):
    """A non-finite previous on either track, of either sign, gives (0, 0)
    (safe_stop_step__mutmut_10, _13, _14)."""
    assert safe_stop_step(prev, 0.8, 0.1) == (0.0, 0.0)


# --- limit_drum -------------------------------------------------------------


def test_drum_targets_below_one_rps_are_kept():
    """Only targets below 0 (or NaN) become 0: 0.5 rev/s is held, and 0.9 is
    approached at drum_accel (1.0 rev/s^2 * 0.1 s) (limit_drum__mutmut_5)."""
    limits = Limits()
    assert limit_drum(0.5, 0.5, limits, 0.1) == 0.5
    assert limit_drum(0.5, 0.9, limits, 0.1) == pytest.approx(0.6)


# --- MotionLimiter ----------------------------------------------------------


def _limiter(drum_off: MotionLimits = OFF) -> MotionLimiter:
    return MotionLimiter(Limits(drum_off=drum_off), Machine())


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_start_from_counts_a_non_finite_measured_track_as_zero(bad):
    """A non-finite measured speed is 0.0 on that track only; the other is kept
    (start_from__mutmut_3, _5, _6, _7, _10, _12, _13, _14)."""
    lim = _limiter()
    cmd = lim.start_from(bad, 0.2)
    assert (cmd.left_mps, cmd.right_mps) == (0.0, 0.2)
    cmd = lim.start_from(0.2, bad)
    assert (cmd.left_mps, cmd.right_mps) == (0.2, 0.0)


def test_at_zero_needs_both_tracks_exactly_zero():
    """at_zero is true only with both setpoints 0.0 (at_zero__mutmut_2)."""
    lim = _limiter()
    lim.start_from(0.0, 0.3)
    assert not lim.at_zero()
    lim.start_from(0.3, 0.0)
    assert not lim.at_zero()
    lim.start_from(0.0, 0.0)
    assert lim.at_zero()


def test_active_picks_the_set_of_the_drum_state():
    """Drum on: drum_on limits; drum off: drum_off limits (active__mutmut_1, _2)."""
    limits = Limits()
    lim = MotionLimiter(limits, Machine())
    assert lim.active(True) == limits.drum_on
    assert lim.active(False) == limits.drum_off
    assert lim.active(True) != lim.active(False)


def test_step_refuses_infinite_dt_even_without_change():
    """dt must be finite, also at standstill with a zero command, and the
    message names it (MotionLimiter.step__mutmut_4, _5)."""
    with pytest.raises(ValueError, match=r"got inf"):
        _limiter().step(0.0, 0.0, False, INF)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_step_a_reachable_target_is_output_exactly(sign):
    """When every limit lets the whole change happen in one scan (decel*dt =
    1.0 at track and body level), the tracks land exactly on the target,
    0.9 -> 0.09, not 0.9 + 1.0*(0.09 - 0.9) (MotionLimiter.step__mutmut_81, _82)."""
    lim = _limiter(FAST)
    lim.start_from(sign * 0.9, sign * 0.9)
    cmd = lim.step(sign * 0.09, 0.0, False, 0.1)
    assert (cmd.left_mps, cmd.right_mps) == (sign * 0.09, sign * 0.09)

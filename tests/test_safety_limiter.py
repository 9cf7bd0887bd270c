"""The motion limiter: kinematics, rate limits, speed scaling, safe stop."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety.kinematics import (
    body_to_tracks,
    sprocket_radps_to_track_speed,
    track_speed_to_sprocket_radps,
    tracks_to_body,
)
from safety.limiter import (
    MotionCommand,
    MotionLimiter,
    clamp_body,
    feasible_tracks,
    limit_body,
    limit_drum,
    limit_tracks,
    rate_limit,
    safe_stop_step,
    scale_tracks_to_limit,
)
from safety.params import Limits, Machine, MotionLimits
from tests.safety_budget import examples
from tests.strategies import commands, scan_dt_s, valid_limits, valid_machines, valid_motion_limits

TOL = 1e-9
NAN, INF = math.nan, math.inf
DEFAULT = Limits()
OFF = DEFAULT.drum_off

# --- kinematics ---------------------------------------------------------------


def test_inverse_kinematics_matches_the_paper():
    # omega_R = (V + w b/2)/r, omega_L = (V - w b/2)/r, tracks here in m/s.
    left, right = body_to_tracks(0.5, 0.2, 3.3)
    assert left == pytest.approx(0.5 - 0.2 * 1.65)
    assert right == pytest.approx(0.5 + 0.2 * 1.65)
    assert track_speed_to_sprocket_radps(right, 0.3) == pytest.approx((0.5 + 0.33) / 0.3)
    assert sprocket_radps_to_track_speed(2.0, 0.3) == pytest.approx(0.6)


def test_positive_yaw_rate_turns_left():
    left, right = body_to_tracks(0.0, 0.1, 3.3)
    assert right > 0 > left


@given(
    st.floats(-5, 5),
    st.floats(-5, 5),
    st.floats(0.5, 6.0),
)
@settings(max_examples=200)
def test_kinematics_round_trip(v, w, gauge):
    """Forward kinematics undoes the inverse kinematics (to float precision)."""
    back = tracks_to_body(*body_to_tracks(v, w, gauge), gauge)
    assert back == pytest.approx((v, w), abs=1e-12)


# --- rate_limit ---------------------------------------------------------------

A, D = 0.3, 0.6  # accel, decel


@pytest.mark.hazard("H3")
def test_forward_accelerates_at_accel_and_brakes_at_decel():
    assert rate_limit(0.0, 1.0, A, D, 0.1) == pytest.approx(0.03)
    assert rate_limit(0.8, 0.0, A, D, 0.1) == pytest.approx(0.74)


@pytest.mark.hazard("H3")
def test_reverse_braking_uses_decel():
    """-0.8 -> 0 is braking: |v| shrinks at decel, not at accel (ros2 bug class)."""
    assert rate_limit(-0.8, 0.0, A, D, 0.1) == pytest.approx(-0.74)


@pytest.mark.hazard("H3")
def test_reverse_speeding_up_uses_accel():
    assert rate_limit(0.0, -0.8, A, D, 0.1) == pytest.approx(-0.03)
    assert rate_limit(-0.5, -0.8, A, D, 0.1) == pytest.approx(-0.53)


def test_target_is_reached_exactly_and_never_overshot():
    assert rate_limit(0.99, 1.0, A, D, 0.1) == 1.0
    assert rate_limit(-0.01, 0.0, A, D, 0.1) == 0.0
    assert rate_limit(0.5, 0.5, A, D, 0.1) == 0.5


@pytest.mark.hazard("H3")
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_zero_crossing_brakes_then_accelerates(sign):
    # 0.03 m/s at decel 0.6 takes 0.05 s; the other 0.05 s accelerate at 0.3.
    assert rate_limit(sign * 0.03, -sign * 1.0, A, D, 0.1) == pytest.approx(-sign * 0.015)
    # Not enough time to reach zero: only braking, no sign change.
    assert rate_limit(sign * 0.5, -sign * 1.0, A, D, 0.1) == pytest.approx(sign * 0.44)
    # Braking ends exactly at zero: no tiny negative residue.
    assert rate_limit(sign * 0.06, -sign * 1.0, A, D, 0.1) == pytest.approx(0.0, abs=1e-15)


def test_zero_dt_changes_nothing():
    assert rate_limit(0.4, -3.0, A, D, 0.0) == 0.4


def test_nan_target_means_stop():
    assert rate_limit(0.5, NAN, A, D, 0.1) == pytest.approx(0.44)
    assert rate_limit(0.01, NAN, A, D, 0.1) == 0.0


def test_infinite_target_is_just_a_large_one():
    assert rate_limit(0.0, INF, A, D, 0.1) == pytest.approx(0.03)
    assert rate_limit(0.0, -INF, A, D, 0.1) == pytest.approx(-0.03)


@pytest.mark.parametrize("dt", [-0.01, NAN, INF])
def test_bad_dt_is_refused(dt):
    with pytest.raises(ValueError, match="dt_s"):
        rate_limit(0.0, 1.0, A, D, dt)


@pytest.mark.parametrize("previous", [NAN, INF, -INF])
def test_corrupt_previous_is_refused(previous):
    with pytest.raises(ValueError, match="previous"):
        rate_limit(previous, 1.0, A, D, 0.01)


def _time_used(p: float, r: float, accel: float, decel: float) -> float:
    """Seconds that going from p to r takes at exactly accel / decel."""
    if p * r >= 0.0 and p != r:  # same side of zero (or touching it)
        if abs(r) >= abs(p):
            return (abs(r) - abs(p)) / accel
        return (abs(p) - abs(r)) / decel
    if p == r:
        return 0.0
    return abs(p) / decel + abs(r) / accel


rates = st.tuples(st.floats(0.01, 20.0), st.floats(0.01, 20.0)).map(sorted)
speeds = st.floats(-1e3, 1e3)


@pytest.mark.hazard("H3")
@given(speeds, st.one_of(speeds, commands()), rates, scan_dt_s())
@settings(max_examples=examples(5, cap=12_000))
@pytest.mark.safety
def test_rate_limit_spends_at_most_one_step(p, t, ad, dt):
    """Going from the previous value to the output at exactly accel (|v|
    growing) and decel (|v| shrinking) takes no more than dt; the output lies
    between previous and target; and unless the target is reached it uses the
    whole step (the limit is not stricter than asked)."""
    a, d = ad
    r = rate_limit(p, t, a, d, dt)
    t_eff = 0.0 if math.isnan(t) else t
    assert math.isfinite(r)
    assert min(p, t_eff) <= r <= max(p, t_eff)
    used = _time_used(p, r, a, d)
    slack = TOL / a + TOL / d + 4 * abs(p) * 2.2e-16 / a
    assert used <= dt + slack
    if r != t_eff:
        assert used >= dt - slack


@given(speeds, rates, st.floats(1e-4, 0.2))
@settings(max_examples=300)
def test_braking_never_flips_sign(p, ad, dt):
    """Braking toward 0 never goes past 0."""
    r = rate_limit(p, 0.0, ad[0], ad[1], dt)
    assert r * p >= 0.0


# --- clamp_body and limit_body ------------------------------------------------


def test_clamp_body_within_envelope_is_unchanged():
    assert clamp_body(0.4, -0.2, OFF) == (0.4, -0.2)


def test_clamp_body_forward_reverse_and_yaw():
    assert clamp_body(5.0, 0.0, OFF) == (OFF.max_linear_mps, 0.0)
    assert clamp_body(-5.0, 0.0, OFF) == (-OFF.max_reverse_mps, 0.0)
    assert clamp_body(0.0, -5.0, OFF) == (0.0, -OFF.max_angular_radps)


def test_clamp_body_keeps_curvature():
    # 2 m/s with 0.5 rad/s is a 4 m radius: slowed to 1 m/s it stays 4 m.
    v, w = clamp_body(2.0, 0.5, OFF)
    assert (v, w) == pytest.approx((1.0, 0.25))
    v, w = clamp_body(0.2, 2.0, OFF)  # yaw binding
    assert (v, w) == pytest.approx((0.05, 0.5))


def test_clamp_body_nan_and_inf():
    assert clamp_body(NAN, NAN, OFF) == (0.0, 0.0)
    assert clamp_body(INF, 0.1, OFF) == (OFF.max_linear_mps, 0.0)
    assert clamp_body(-INF, -INF, OFF) == (-OFF.max_reverse_mps, -OFF.max_angular_radps)


@pytest.mark.hazard("H2")
@given(commands(), commands(), valid_motion_limits())
@settings(max_examples=examples(3, cap=12_000))
@pytest.mark.safety
def test_clamp_body_lands_in_the_envelope(v, w, limits):
    """Whatever the command, the clamped (V, omega) is finite and inside the
    envelope, and when both are finite and non-zero the curvature is kept."""
    cv, cw = clamp_body(v, w, limits)
    assert -limits.max_reverse_mps <= cv <= limits.max_linear_mps
    assert abs(cw) <= limits.max_angular_radps
    if math.isfinite(v) and math.isfinite(w) and v and w and cv and cw:
        assert cw / cv == pytest.approx(w / v, rel=1e-9)


def test_limit_body_moves_both_by_one_fraction():
    # From standstill toward (0.5, 0.3): V needs 0.5/0.3 s, omega 0.3/0.5 s;
    # both ramp together so the curvature 0.6 1/m holds from the first step.
    v, w = limit_body((0.0, 0.0), (0.5, 0.3), OFF, 0.1)
    assert v == pytest.approx(OFF.linear_accel_mps2 * 0.1)
    assert w / v == pytest.approx(0.6)


def test_limit_body_reverse_uses_decel_to_stop():
    v, _ = limit_body((-0.4, 0.0), (0.0, 0.0), OFF, 0.1)
    assert v == pytest.approx(-0.4 + OFF.linear_decel_mps2 * 0.1)


# --- track speed scaling ------------------------------------------------------


def test_scaling_keeps_the_ratio_and_never_clips_one_track():
    assert scale_tracks_to_limit(0.5, 2.0, 1.0) == pytest.approx((0.25, 1.0))
    assert scale_tracks_to_limit(-3.0, 1.5, 1.0) == pytest.approx((-1.0, 0.5))
    assert scale_tracks_to_limit(0.3, -0.9, 1.0) == (0.3, -0.9)


def test_scaling_nan_and_inf():
    assert scale_tracks_to_limit(NAN, 0.5, 1.0) == (0.0, 0.0)
    assert scale_tracks_to_limit(INF, 3.0, 1.0) == (1.0, 0.0)
    assert scale_tracks_to_limit(-INF, INF, 1.0) == (-1.0, 1.0)


@pytest.mark.hazard("H2")
@given(commands(), commands(), st.floats(0.01, 10.0))
@settings(max_examples=examples(5, cap=12_000))
@pytest.mark.safety
def test_scaling_respects_the_limit_and_keeps_curvature(left, right, limit):
    """After scaling, |track| <= limit exactly; when scaling applied to finite
    tracks, left/right is unchanged (the turn radius is kept) and the faster
    track sits on the limit."""
    sl, sr = scale_tracks_to_limit(left, right, limit)
    assert abs(sl) <= limit and abs(sr) <= limit
    finite = math.isfinite(left) and math.isfinite(right)
    if finite and max(abs(left), abs(right)) > limit:
        assert max(abs(sl), abs(sr)) == limit
        # cross product sl*right == sr*left, on normalised values (no overflow)
        n = max(abs(left), abs(right))
        assert abs((sl / limit) * (right / n) - (sr / limit) * (left / n)) <= 1e-12
    elif finite:
        assert (sl, sr) == (left, right)


@pytest.mark.hazard("H2")
def test_limit_tracks_scales_jointly():
    lim = MotionLimits(track_accel_mps2=0.4, track_decel_mps2=0.8, max_track_speed_mps=1.0)
    # Right would change by 0.04 (its accel limit), left only needs 0.02: both
    # move the same fraction of the way, left is not rate limited on its own.
    left, right = limit_tracks((0.0, 0.0), (0.5, 1.0), lim, 0.1)
    assert right == pytest.approx(0.04)
    assert left == pytest.approx(0.02)


def test_limit_tracks_scales_target_first():
    lim = MotionLimits(track_accel_mps2=0.4, track_decel_mps2=0.8, max_track_speed_mps=1.0)
    assert limit_tracks((0.25, 1.0), (0.5, 2.0), lim, 0.1) == pytest.approx((0.25, 1.0))


@given(
    st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    st.tuples(commands(), commands()),
    valid_motion_limits(),
    scan_dt_s(),
)
@settings(max_examples=examples(4, cap=12_000))
@pytest.mark.safety
def test_limit_tracks_respects_speed_and_rate(prev, target, limits, dt):
    """Each track's change obeys rate_limit with track accel/decel (+1e-9),
    |track| never exceeds max(limit, |previous|), and both tracks move the
    same fraction of the way to the scaled target."""
    m = limits.max_track_speed_mps
    prev = (max(-m, min(m, prev[0] * m)), max(-m, min(m, prev[1] * m)))
    out = limit_tracks(prev, target, limits, dt)
    a, d = limits.track_accel_mps2, limits.track_decel_mps2
    for p, o in zip(prev, out, strict=True):
        assert math.isfinite(o)
        assert abs(o) <= m
        lo, hi = rate_limit(p, -INF, a, d, dt), rate_limit(p, INF, a, d, dt)
        assert lo - TOL <= o <= hi + TOL
    goal = scale_tracks_to_limit(*target, m)
    dl, dr = goal[0] - prev[0], goal[1] - prev[1]
    # same fraction s: (out - prev) is parallel to (goal - prev)
    cross = (out[0] - prev[0]) * dr - (out[1] - prev[1]) * dl
    assert abs(cross) <= 1e-9 * (1 + abs(dl) + abs(dr))


# --- safe stop ----------------------------------------------------------------


@pytest.mark.hazard("H4")
def test_safe_stop_faster_track_at_decel_other_proportional():
    left, right = safe_stop_step((0.2, 0.8), 0.6, 0.1)
    assert right == pytest.approx(0.74)
    assert left == pytest.approx(0.2 * 0.74 / 0.8)


@pytest.mark.hazard("H4")
def test_safe_stop_ends_on_exact_zero():
    assert safe_stop_step((0.03, -0.05), 0.6, 0.1) == (0.0, 0.0)


def test_safe_stop_of_corrupt_state_is_zero():
    assert safe_stop_step((NAN, 0.5), 0.6, 0.1) == (0.0, 0.0)
    assert safe_stop_step((INF, 0.5), 0.6, 0.1) == (0.0, 0.0)


@given(
    st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    st.floats(0.2, 20.0),
    st.floats(0.01, 0.2),
)
@pytest.mark.hazard("H4")
@settings(max_examples=examples(3, cap=12_000), deadline=None)
@pytest.mark.safety
def test_safe_stop_reaches_zero_in_bounded_steps(prev, decel, dt):
    """From any speed v the ramp reaches exactly (0, 0) within
    ceil(v/decel/dt)+1 steps, no track ever changes sign, the faster track
    never brakes harder than decel*dt, and left/right stays in ratio."""
    v = max(abs(prev[0]), abs(prev[1]))
    bound = math.ceil(v / decel / dt) + 1
    state = prev
    for _ in range(bound):
        nxt = safe_stop_step(state, decel, dt)
        for before, after in zip(state, nxt, strict=True):
            assert after * before >= 0.0  # no sign flip
            assert abs(after) <= abs(before)
            assert abs(before) - abs(after) <= decel * dt + TOL
        assert abs(nxt[0] * prev[1] - nxt[1] * prev[0]) <= 1e-9 * (1 + v * v)
        state = nxt
        if state == (0.0, 0.0):
            break
    assert state == (0.0, 0.0)


# --- drum ---------------------------------------------------------------------


@pytest.mark.hazard("H12")
def test_drum_clamps_and_ramps():
    assert limit_drum(0.0, 10.0, DEFAULT, 0.1) == pytest.approx(DEFAULT.drum_accel_rps2 * 0.1)
    assert limit_drum(3.5, 10.0, DEFAULT, 0.1) == DEFAULT.max_drum_speed_rps
    assert limit_drum(3.0, 0.0, DEFAULT, 0.1) == pytest.approx(3.0 - DEFAULT.drum_decel_rps2 * 0.1)
    assert limit_drum(1.0, -5.0, DEFAULT, 0.1) == pytest.approx(0.85)
    assert limit_drum(0.1, NAN, DEFAULT, 0.1) == 0.0


@pytest.mark.hazard("H12")
@given(st.floats(0, 10), commands(), valid_limits(), scan_dt_s())
@settings(max_examples=300)
def test_drum_stays_in_range(prev, target, limits, dt):
    """The drum setpoint is finite, within [0, max] once the previous one is,
    and changes by at most decel*dt (decel >= accel)."""
    prev = min(prev, limits.max_drum_speed_rps)
    out = limit_drum(prev, target, limits, dt)
    assert 0.0 <= out <= limits.max_drum_speed_rps
    assert abs(out - prev) <= limits.drum_decel_rps2 * dt + TOL


# --- MotionLimiter ------------------------------------------------------------


def _limiter(limits: Limits = DEFAULT) -> MotionLimiter:
    return MotionLimiter(limits, Machine())


def test_limiter_starts_at_zero_and_ramps_straight():
    lim = _limiter()
    assert lim.previous == MotionCommand(0.0, 0.0, 0.0, 0.0)
    assert lim.standstill() and lim.at_zero()
    cmd = lim.step(1.0, 0.0, drum_on=False, dt_s=0.01)
    # binding rate: track accel 0.4 vs linear accel 0.3 -> 0.003 m/s per 10 ms
    assert cmd.left_mps == cmd.right_mps == pytest.approx(0.003)
    assert cmd.linear_mps == pytest.approx(0.003) and cmd.angular_radps == 0.0
    assert lim.previous is cmd


def test_limiter_converges_to_the_feasible_target_with_its_curvature():
    lim = _limiter()
    for _ in range(1000):
        cmd = lim.step(1.0, 0.3, drum_on=False, dt_s=0.01)
    goal = feasible_tracks(1.0, 0.3, OFF, Machine().track_gauge_m)
    assert (cmd.left_mps, cmd.right_mps) == goal
    assert cmd.right_mps == OFF.max_track_speed_mps
    assert cmd.angular_radps / cmd.linear_mps == pytest.approx(0.3)


def test_limiter_holds_curvature_while_ramping_up():
    lim = _limiter()
    for _ in range(50):
        cmd = lim.step(0.5, 0.2, drum_on=False, dt_s=0.01)
        assert cmd.angular_radps / cmd.linear_mps == pytest.approx(0.4)


@pytest.mark.hazard("H2")
def test_limiter_drum_on_is_tighter():
    lim = _limiter()
    for _ in range(1000):
        cmd = lim.step(1.0, 0.0, drum_on=True, dt_s=0.01)
    assert cmd.linear_mps == pytest.approx(DEFAULT.drum_on.max_linear_mps)


def test_limiter_drum_switched_on_at_speed_brakes_at_decel():
    lim = _limiter()
    for _ in range(1000):
        lim.step(1.0, 0.0, drum_on=False, dt_s=0.01)
    on = DEFAULT.drum_on
    cmd = lim.step(1.0, 0.0, drum_on=True, dt_s=0.01)
    # Not cut to 0.5 in one scan: braked at the binding decel of the drum-on set.
    assert cmd.linear_mps == pytest.approx(
        1.0 - min(on.linear_decel_mps2, on.track_decel_mps2) * 0.01
    )
    for _ in range(200):
        cmd = lim.step(1.0, 0.0, drum_on=True, dt_s=0.01)
    assert cmd.linear_mps == pytest.approx(on.max_linear_mps)


@pytest.mark.hazard("H3")
def test_limiter_reverse_uses_accel_out_and_decel_back():
    lim = _limiter()
    cmd = lim.step(-1.0, 0.0, drum_on=False, dt_s=0.1)
    assert cmd.linear_mps == pytest.approx(-OFF.linear_accel_mps2 * 0.1)
    for _ in range(100):
        lim.step(-1.0, 0.0, drum_on=False, dt_s=0.1)
    assert lim.previous.linear_mps == -OFF.max_reverse_mps
    cmd = lim.step(0.0, 0.0, drum_on=False, dt_s=0.1)
    brake = min(OFF.linear_decel_mps2, OFF.track_decel_mps2) * 0.1
    assert cmd.linear_mps == pytest.approx(-OFF.max_reverse_mps + brake)


@pytest.mark.hazard("H7")
def test_limiter_nan_command_brakes_to_zero():
    lim = _limiter()
    for _ in range(100):
        lim.step(0.5, 0.0, drum_on=False, dt_s=0.01)
    before = lim.previous.linear_mps
    cmd = lim.step(NAN, NAN, drum_on=False, dt_s=0.01)
    assert 0.0 < cmd.linear_mps < before


def test_limiter_safe_stop_and_reset():
    lim = _limiter()
    for _ in range(300):
        lim.step(1.0, 0.2, drum_on=False, dt_s=0.01)
    start = lim.previous
    steps = 0
    while not lim.at_zero():
        cmd = lim.safe_stop(drum_on=False, dt_s=0.01)
        steps += 1
        assert cmd.left_mps * start.left_mps >= 0 and cmd.right_mps * start.right_mps >= 0
    fastest = max(abs(start.left_mps), abs(start.right_mps))
    assert steps <= math.ceil(fastest / OFF.track_decel_mps2 / 0.01) + 1
    assert lim.previous == MotionCommand(0.0, 0.0, 0.0, 0.0)
    lim.step(1.0, 0.0, drum_on=False, dt_s=0.5)
    assert not lim.standstill()
    lim.reset()
    assert lim.at_zero()


def test_limiter_standstill_is_a_threshold():
    limits = Limits(standstill_mps=0.01)
    lim = _limiter(limits)
    lim.step(1.0, 0.0, drum_on=False, dt_s=0.02)  # 0.006 m/s
    assert lim.standstill() and not lim.at_zero()


def test_limiter_zero_dt_repeats_and_negative_dt_is_refused():
    lim = _limiter()
    first = lim.step(1.0, 0.0, drum_on=False, dt_s=0.01)
    assert lim.step(-1.0, 0.5, drum_on=True, dt_s=0.0) is first
    with pytest.raises(ValueError):
        lim.step(1.0, 0.0, drum_on=False, dt_s=-0.01)


scan = st.tuples(commands(), commands(), st.booleans(), scan_dt_s())


@pytest.mark.hazard("H2", "H3")
@given(valid_limits(), valid_machines(), st.lists(scan, min_size=1, max_size=60))
@settings(max_examples=examples(3, cap=12_000), deadline=None)
@pytest.mark.safety
def test_limiter_obeys_every_limit(limits, machine, scans):
    """Over any command sequence (NaN, inf, huge), drum toggles and scan
    times, with any valid configuration: the output is finite; each track and
    V and omega change per scan within rate_limit's reach for the active set's
    accel/decel (+1e-9); no track exceeds the active max unless it was already
    above it (drum just switched on), and then it does not grow; V and omega
    stay inside the drum-off envelope; (V, omega) is tracks_to_body(tracks)."""
    lim = MotionLimiter(limits, machine)
    b = machine.track_gauge_m
    for v_cmd, w_cmd, drum_on, dt in scans:
        p = lim.previous
        out = lim.step(v_cmd, w_cmd, drum_on, dt)
        ml = limits.drum_on if drum_on else limits.drum_off
        values = (out.linear_mps, out.angular_radps, out.left_mps, out.right_mps)
        assert all(math.isfinite(x) for x in values)
        assert (out.linear_mps, out.angular_radps) == tracks_to_body(out.left_mps, out.right_mps, b)
        checks = (
            (p.left_mps, out.left_mps, ml.track_accel_mps2, ml.track_decel_mps2),
            (p.right_mps, out.right_mps, ml.track_accel_mps2, ml.track_decel_mps2),
            (p.linear_mps, out.linear_mps, ml.linear_accel_mps2, ml.linear_decel_mps2),
            (p.angular_radps, out.angular_radps, ml.angular_accel_radps2, ml.angular_decel_radps2),
        )
        for before, after, a, d in checks:
            lo, hi = rate_limit(before, -INF, a, d, dt), rate_limit(before, INF, a, d, dt)
            assert lo - TOL <= after <= hi + TOL
        m = ml.max_track_speed_mps
        for before, after in ((p.left_mps, out.left_mps), (p.right_mps, out.right_mps)):
            assert abs(after) <= max(m, abs(before))
        off = limits.drum_off
        assert -off.max_reverse_mps - TOL <= out.linear_mps <= off.max_linear_mps + TOL
        assert abs(out.angular_radps) <= off.max_angular_radps + TOL


@pytest.mark.hazard("H2")
@given(valid_limits(), valid_machines(), st.booleans(), st.lists(scan, max_size=60))
@settings(max_examples=200, deadline=None)
def test_limiter_with_fixed_drum_state_never_exceeds_track_limit(limits, machine, drum_on, scans):
    """With the drum state held, |track setpoint| <= max_track_speed_mps of
    that set in every scan, exactly (no tolerance), whatever the commands."""
    lim = MotionLimiter(limits, machine)
    m = (limits.drum_on if drum_on else limits.drum_off).max_track_speed_mps
    for v_cmd, w_cmd, _, dt in scans:
        out = lim.step(v_cmd, w_cmd, drum_on, dt)
        assert abs(out.left_mps) <= m and abs(out.right_mps) <= m


@given(
    valid_limits(),
    valid_machines(),
    st.floats(-20, 20),
    st.floats(-5, 5),
    st.booleans(),
)
@settings(max_examples=200, deadline=None)
def test_limiter_settles_on_the_commanded_curvature(limits, machine, v_cmd, w_cmd, drum_on):
    """Held long enough, a finite command ends exactly on feasible_tracks: the
    largest speed within every limit that keeps the commanded turn radius."""
    lim = MotionLimiter(limits, machine)
    ml = limits.drum_on if drum_on else limits.drum_off
    # One scan of 1000 s reaches any speed up to 10 m/s at >= 0.01 m/s^2.
    out = lim.step(v_cmd, w_cmd, drum_on, 2000.0)
    goal = feasible_tracks(v_cmd, w_cmd, ml, machine.track_gauge_m)
    assert (out.left_mps, out.right_mps) == goal
    # The ratio is only meaningful where V is not float noise of the track sum.
    if abs(v_cmd) > 1e-6 and w_cmd and abs(out.linear_mps) > 1e-9 and out.angular_radps:
        assert out.angular_radps / out.linear_mps == pytest.approx(w_cmd / v_cmd, rel=1e-6)


# --- layering -----------------------------------------------------------------


def test_safety_package_imports_no_io_layer():
    """safety/ is pure logic: nothing from plc, nav, gateway or bench, no I/O libraries."""
    forbidden = {
        "plc",
        "nav",
        "gateway",
        "sim",
        "guard",
        "bench",
        "can",
        "asyncua",
        "socket",
        "time",
        "os",
    }
    for path in (Path(__file__).parents[1] / "safety").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] not in forbidden, f"{path.name} imports {name}"

"""A blind or dirty LiDAR is no clear field (safety/protective_field.py's
``min_returns``, ``min_range_m`` and ``blocked_share``), and broken frame
times never move the blind-zone memory.

Synthetic frames in the body frame, straight ahead unless said otherwise
(curvature 0: arc coordinates are body x and y); at standstill the field's
region runs from the front (2.5 m) to the warning field's 3 m plus the 4 m
look-ahead (9.5 m), 2.5625 m to each side: binary-exact bounds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety.protective_field import (
    FieldParams,
    ObjectMemory,
    Verdict,
    curvature_1pm,
    field_half_width_m,
    from_arc,
    judge,
    warning_length_m,
)

pytestmark = pytest.mark.hazard("H16")

P = FieldParams()
FRONT = P.front_x_m
FAR = FRONT + warning_length_m(0.0, P) + P.lookahead_m
HALF = field_half_width_m(P)
NAN_ROW = np.array([[math.nan, math.nan, math.nan]])


def region(n: int, x0: float = 3.0, x1: float = 9.0) -> np.ndarray:
    """n returns on flat ground inside the field's region."""
    x = np.linspace(x0, x1, n)
    y = np.resize(np.linspace(-2.0, 2.0, 9), n)
    return np.column_stack([x, y, np.zeros(n)])


def behind(n: int) -> np.ndarray:
    """Returns off the machine itself, behind its front."""
    return np.column_stack([np.linspace(0.5, 2.4, n), np.zeros(n), np.full(n, 0.5)])


def at_window(n: int, p: FieldParams = P, r_m: float = 0.05) -> np.ndarray:
    """Returns r_m in front of the sensor's window (mud on it), spread over its beams."""
    a = np.linspace(-0.4, 0.4, n)
    d = np.column_stack([np.cos(a), np.sin(a), np.full(n, -0.3)])
    d /= np.linalg.norm(d, axis=1)[:, None]
    return np.array([p.sensor_x_m, p.sensor_y_m, p.sensor_z_m]) + r_m * d


# ------------------------------------------------------------ what counts as a return
def test_a_frame_of_nan_points_is_blind():
    """5000 rows that are no number are no returns: FAULT, not CLEAR."""
    frame = np.full((5000, 3), math.nan)
    fv = judge(frame, 0.5, 0.0, P)
    assert fv.verdict is Verdict.FAULT
    assert (fv.returns, fv.field_returns) == (5000, 0)
    with_few = np.vstack([frame, region(P.min_returns - 1)])
    assert judge(with_few, 0.5, 0.0, P).verdict is Verdict.FAULT
    assert judge(np.vstack([frame, region(P.min_returns)]), 0.5, 0.0, P).verdict is Verdict.CLEAR


def test_a_row_with_one_coordinate_no_number_is_no_return():
    """A row is a return only with all three coordinates finite."""
    for col in range(3):
        broken = region(1)
        broken[0, col] = math.nan
        frame = np.vstack([region(P.min_returns - 1), broken])
        fv = judge(frame, 0.0, 0.0, P)
        assert fv.verdict is Verdict.FAULT and fv.field_returns == P.min_returns - 1


def test_returns_behind_the_front_do_not_make_up_the_count():
    """The machine's own returns (behind the front) say nothing about the
    field ahead: with too few returns in the field's region, FAULT."""
    fv = judge(np.vstack([behind(5000), region(P.min_returns - 1)]), 0.5, 0.0, P)
    assert fv.verdict is Verdict.FAULT and fv.field_returns == P.min_returns - 1
    fv = judge(np.vstack([behind(5000), region(P.min_returns)]), 0.5, 0.0, P)
    assert fv.verdict is Verdict.CLEAR and fv.field_returns == P.min_returns


@pytest.mark.parametrize(
    ("x", "y", "counts"),
    [
        (FRONT, 0.0, True),  # the front itself is in the region
        (np.nextafter(FRONT, 0.0), 0.0, False),
        (np.nextafter(FAR, 0.0), 0.0, True),
        (FAR, 0.0, False),  # the region's far end is beyond it
        (5.0, HALF, True),  # its side edges are in it
        (5.0, -HALF, True),
        (5.0, np.nextafter(HALF, 9.0), False),
        (5.0, -np.nextafter(HALF, 9.0), False),
        (FAR, HALF, False),
        (np.nextafter(FRONT, 0.0), -HALF, False),
        (FAR + 1.0, 0.5, False),
        (2.0, 0.5, False),
        (5.0, 3.0, False),
    ],
)
@pytest.mark.parametrize(("linear", "angular"), [(0.0, 0.0), (0.5, 0.25)])
def test_the_field_s_region_is_the_corridor_to_the_warning_field_and_the_look_ahead(
    x, y, counts, linear, angular
):
    """A return counts for ``min_returns`` when it lies from the front up to
    (not including) the warning field's end plus the look-ahead along the
    path, and within the field's half width across it (edges included); the
    same bounds straight ahead on a tight curve (0.5 / m, where these places
    are off the arc's corridor)."""
    frame = np.vstack([region(P.min_returns - 1), [[x, y, 0.0]]])
    fv = judge(frame, linear, angular, P)
    assert fv.field_returns == P.min_returns - 1 + counts
    assert fv.verdict is (Verdict.CLEAR if counts else Verdict.FAULT)


def test_the_region_follows_the_path_s_curvature():
    """On a curve the region is the arc's corridor (and the corridor straight
    ahead): returns along the arc count where the straight corridor misses
    them; on the mirrored curve they are in neither."""
    v, w = 0.5, 0.05  # curvature 0.1 / m
    k = curvature_1pm(v, w, P)
    s = np.linspace(8.0, 9.4, P.min_returns)
    on_arc = np.column_stack([from_arc(s, np.zeros_like(s), k), np.zeros_like(s)])
    assert np.all(on_arc[:, 1] > HALF)  # outside the straight corridor
    assert judge(on_arc, v, w, P).verdict is Verdict.CLEAR
    assert judge(on_arc, v, -w, P).verdict is Verdict.FAULT


def test_on_a_tight_curve_the_ground_straight_ahead_counts():
    """At the tightest curvature the arc's corridor lies in the blind zone
    near the machine; the returns on the ground straight ahead (the sensor's
    view) keep the frame judged, while the same returns beside are not enough."""
    v, w = 0.5, 0.25  # curvature 0.5 / m: a radius of 2 m
    ahead = region(P.min_returns, 6.0, 9.4)
    assert judge(ahead, v, w, P).verdict is Verdict.CLEAR
    assert judge(ahead, v, 0.0, P).verdict is Verdict.CLEAR
    beside = ahead + [0.0, 6.0, 0.0]
    assert judge(beside, v, w, P).verdict is Verdict.FAULT


def test_the_region_grows_with_the_warning_field():
    """Faster, the warning field (and with it the region) reaches further."""
    v = 1.0
    far = FRONT + warning_length_m(v, P) + P.lookahead_m
    beyond_standing = region(P.min_returns, FAR + 0.1, far - 0.1)
    assert judge(beyond_standing, 0.0, 0.0, P).verdict is Verdict.FAULT
    assert judge(beyond_standing, v, 0.0, P).verdict is Verdict.CLEAR


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, P.min_returns - 1),
    st.integers(0, 3000),
    st.integers(0, 3000),
    st.integers(0, 3000),
    st.floats(0.0, 1.2),
    st.floats(-0.1, 0.1),
    st.booleans(),
    st.randoms(use_true_random=False),
)
def test_a_frame_with_too_few_returns_in_the_field_is_never_judged(
    n_in, n_nan, n_behind, n_outside, linear, curvature, person, rnd
):
    """Any frame in which fewer than ``min_returns`` finite returns reach the
    field's region (its corridor along the path or straight ahead) is FAULT:
    never CLEAR, WARNING or PROTECTIVE_STOP, however many rows are no number,
    lie behind the front, beside or beyond the field, and even with a person
    standing in it. (Curvatures up to 0.1 / m: the
    returns placed beyond the field stay within half a turn, where arc
    coordinates are one to one.)"""
    angular = curvature * linear
    rng = np.random.default_rng(rnd.randrange(2**32))
    k = curvature_1pm(linear, angular, P)
    far = FRONT + warning_length_m(linear, P) + P.lookahead_m
    half = field_half_width_m(P)
    s_in = rng.uniform(FRONT, far, n_in)
    d_in = rng.uniform(-half, half, n_in)
    if person and n_in:
        d_in[: min(n_in, 40)] = 0.0  # a tall column of returns: an object
    z_in = np.where(np.abs(d_in) == 0.0, rng.uniform(0.0, 1.75, n_in), 0.0)
    inside = np.column_stack([from_arc(s_in, d_in, k), z_in])
    s_out = rng.uniform(far + 1e-6, far + 10.0, n_outside)
    d_out = rng.choice([-1.0, 1.0], n_outside) * rng.uniform(half + 1e-3, 8.0, n_outside)
    along = rng.random(n_outside) < 0.5
    s_out = np.where(along, s_out, rng.uniform(FRONT, far, n_outside))
    d_out = np.where(along, rng.uniform(-half, half, n_outside), d_out)
    outside = np.column_stack([from_arc(s_out, d_out, k), np.zeros(n_outside)])
    x, y = outside[:, 0], outside[:, 1]
    ahead = (x >= FRONT) & (x < far) & (np.abs(y) <= half)  # the corridor straight ahead
    outside = outside[~ahead]
    frame = np.vstack([inside, outside, behind(n_behind), np.repeat(NAN_ROW, n_nan, axis=0)])
    frame = frame[rng.permutation(len(frame))]
    fv = judge(frame, linear, angular, P, ObjectMemory(), 0.0)
    assert fv.verdict is Verdict.FAULT


# ------------------------------------------------------------------ a dirty window
def test_mud_on_the_window_is_a_fault():
    """5000 returns 5 cm in front of the window (with the ground still seen
    through the rest of it): FAULT, not CLEAR."""
    frame = np.vstack([at_window(5000), region(3000)])
    fv = judge(frame, 0.5, 0.0, P)
    assert fv.verdict is Verdict.FAULT
    assert fv.near_returns == 5000
    assert judge(region(3000), 0.5, 0.0, P).verdict is Verdict.CLEAR


def _near_params(sensor_y_m: float = 1.0) -> FieldParams:
    """A sensor at (2, sensor_y_m, 3), 0.5 m minimum range, half the frame's share."""
    return FieldParams(
        sensor_x_m=2.0, sensor_y_m=sensor_y_m, sensor_z_m=3.0, min_range_m=0.5, blocked_share=0.5
    )


def _near_frame(n_near: int, r_m: float, n_nan: int = 0) -> np.ndarray:
    """``min_returns`` on the ground ahead, n_near returns r_m above the sensor
    and n_nan rows no number (half of them in one coordinate only)."""
    up = np.tile([[2.0, 1.0, 3.0 + r_m]], (n_near, 1))
    bad = np.tile([[5.0, 0.0, 0.0]], (n_nan, 1))
    bad[: n_nan // 2] = math.nan
    bad[n_nan // 2 :, 2] = math.nan
    return np.vstack([region(P.min_returns), up, bad])


@pytest.mark.parametrize(
    ("n_near", "r_m", "verdict"),
    [
        (200, 0.25, Verdict.CLEAR),  # exactly the share (200 of 400) is not more
        (201, 0.25, Verdict.FAULT),
        (201, 0.5, Verdict.CLEAR),  # exactly min_range_m away is no longer at the window
        (201, 0.4375, Verdict.FAULT),
        (201, 0.0, Verdict.FAULT),
    ],
)
def test_more_than_the_blocked_share_within_the_minimum_range_is_a_fault(n_near, r_m, verdict):
    """More than ``blocked_share`` of a frame's finite returns nearer the
    sensor's origin (x, y and z) than ``min_range_m``: the window is blocked."""
    fv = judge(_near_frame(n_near, r_m), 0.0, 0.0, _near_params())
    assert fv.verdict is verdict
    assert fv.near_returns == (n_near if r_m < 0.5 else 0)


def test_rows_that_are_no_number_do_not_dilute_the_blocked_share():
    """The share is of the finite returns: NaN rows neither hide mud on the
    window nor count as near it."""
    fv = judge(_near_frame(201, 0.25, n_nan=5000), 0.0, 0.0, _near_params())
    assert fv.verdict is Verdict.FAULT and fv.near_returns == 201
    assert (
        judge(_near_frame(200, 0.25, n_nan=5000), 0.0, 0.0, _near_params()).verdict is Verdict.CLEAR
    )


def test_the_range_counts_from_the_sensor_s_origin_across_too():
    """Returns beside the sensor's origin by its offset across are near it
    only when measured from its own y."""
    off = _near_params(sensor_y_m=0.0)
    frame = _near_frame(201, 0.25)  # 0.25 m above (2.0, 1.0, 3.0)
    assert judge(frame, 0.0, 0.0, _near_params()).verdict is Verdict.FAULT
    assert judge(frame, 0.0, 0.0, off).verdict is Verdict.CLEAR


@settings(max_examples=40, deadline=None)
@given(st.integers(200, 3000), st.integers(0, 500), st.floats(0.0, 0.29))
def test_a_blocked_window_is_never_judged(m, extra, r_m):
    """Whatever the field shows, more than ``blocked_share`` of the frame's
    returns within ``min_range_m`` of the sensor is FAULT."""
    k = int(m * P.blocked_share / (1.0 - P.blocked_share)) + 1 + extra
    frame = np.vstack([region(m), at_window(k, P, r_m)])
    assert judge(frame, 0.5, 0.0, P).verdict is Verdict.FAULT


@pytest.mark.parametrize(
    ("kw", "ok"),
    [
        ({"min_range_m": 0.0}, True),
        ({"min_range_m": -0.01}, False),
        ({"min_range_m": math.nan}, False),
        ({"min_range_m": math.inf}, False),
        ({"blocked_share": 0.0}, True),
        ({"blocked_share": 0.99}, True),
        ({"blocked_share": 1.0}, False),
        ({"blocked_share": -0.01}, False),
        ({"blocked_share": math.nan}, False),
    ],
)
def test_the_blind_sensor_parameters_are_checked(kw, ok):
    """A minimum range below 0 or no number, a blocked share outside [0, 1):
    refused, naming the parameter."""
    if ok:
        FieldParams(**kw)
    else:
        with pytest.raises(ValueError, match=next(iter(kw))):
            FieldParams(**kw)


# ------------------------------------------------------------------ broken frame times
@pytest.mark.parametrize("dt", [math.nan, math.inf, -math.inf])
def test_the_memory_refuses_a_time_step_that_is_no_number(dt):
    """A time step that is no number (a broken capture time) cannot move the
    remembered places: refused with an error, the places kept as they were."""
    mem = ObjectMemory()
    mem.add(np.array([[5.0, 0.0]]), np.array([0.3]), 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        mem.move(0.5, 0.0, dt)
    with pytest.raises(ValueError, match="dt_s"):
        mem.move(0.5, 0.2, dt)  # turning: the path that divided by zero
    assert mem.xy_m.tolist() == [[5.0, 0.0]]

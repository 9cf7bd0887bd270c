"""The protective field (safety/protective_field.py): geometry and the detector.

Synthetic point clouds in the body frame (plain numpy: the detector's input
is points, whoever made them); the LiDAR-based check against the real ray
caster is in test_guard_scene's frames.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from safety.protective_field import (
    NO_OBJECT_M,
    FieldParams,
    ObjectMemory,
    Verdict,
    arc_coordinates,
    curvature_1pm,
    from_arc,
    judge,
    protective_length_m,
    warning_length_m,
)

pytestmark = pytest.mark.hazard("H16")

P = FieldParams()


def ground(x0=2.6, x1=12.0, half=3.0, step=0.05, z=lambda x, y: 0.0 * x) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(-half, half, step))
    x, y = xs.ravel(), ys.ravel()
    return np.column_stack([x, y, z(x, y)])


def box(x, y, length, width, height, base=0.0, step=0.04) -> np.ndarray:
    """The surface points a sensor ahead-above would see: the top and the near face."""
    xs, ys = np.meshgrid(
        np.arange(x, x + length, step), np.arange(y - width / 2, y + width / 2, step)
    )
    top = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, base + height)])
    zs, ys2 = np.meshgrid(
        np.arange(base, base + height, step), np.arange(y - width / 2, y + width / 2, step)
    )
    face = np.column_stack([np.full(zs.size, x), ys2.ravel(), zs.ravel()])
    return np.vstack([top, face])


def windrow(x, y):
    """A windrow 1.6 m high, 2.8 m at the base, along x under the machine."""
    u = np.clip(np.abs(y) / 1.4, 0, 1)
    return 1.6 * (1 - u**1.5)


def test_length_is_the_stopping_distance_plus_margin():
    v = 0.8
    expected = v * P.reaction_time_s + v * v / (2 * P.decel_mps2) + P.margin_m
    assert protective_length_m(v, P) == pytest.approx(expected)
    assert protective_length_m(0.0, P) == P.min_length_m
    assert warning_length_m(v, P) >= protective_length_m(v, P) + v * P.warning_time_s - 1e-9
    assert protective_length_m(float("nan"), P) == P.min_length_m


@given(st.floats(0.0, 1.5), st.floats(0.0, 1.5))
def test_length_grows_with_speed(a, b):
    """A faster machine never gets a shorter protective or warning field."""
    lo, hi = sorted((a, b))
    assert protective_length_m(lo, P) <= protective_length_m(hi, P)
    assert warning_length_m(lo, P) <= warning_length_m(hi, P)


@given(st.floats(-0.5, 0.5), st.floats(0.0, 8.0), st.floats(-2.0, 2.0))
def test_arc_coordinates_invert(k, s, d):
    """Arc coordinates and back give the same body point, on any curvature,
    up to half a turn along the arc (a field never reaches further)."""
    if abs(k) > 1e-9:
        s = min(s, 0.95 * math.pi / abs(k))
        d = max(min(d, 0.9 / abs(k)), -0.9 / abs(k))
    xy = from_arc(np.array([s]), np.array([d]), k)
    s2, d2 = arc_coordinates(xy, k)
    assert s2[0] == pytest.approx(s, abs=1e-6) and d2[0] == pytest.approx(d, abs=1e-6)


def test_flat_ground_and_a_windrow_are_clear():
    for z in (lambda x, y: 0.0 * x, lambda x, y: 0.03 * x, windrow):
        fv = judge(ground(z=z), 0.5, 0.0, P)
        assert fv.verdict is Verdict.CLEAR, fv


def test_person_standing_in_the_field_stops_and_beyond_it_warns():
    person = box(3.2, 0.0, 0.35, 0.5, 1.75)
    fv = judge(np.vstack([ground(), person]), 0.5, 0.0, P)
    assert fv.verdict is Verdict.PROTECTIVE_STOP
    assert fv.object_distance_m == pytest.approx(0.7, abs=0.3)
    far = box(2.5 + protective_length_m(0.5, P) + 1.0, 0.0, 0.35, 0.5, 1.75)
    assert judge(np.vstack([ground(), far]), 0.5, 0.0, P).verdict is Verdict.WARNING


def test_person_lying_on_the_windrow_is_an_object():
    lying = box(5.0, 0.0, 0.5, 1.8, 0.3, base=1.6)
    fv = judge(np.vstack([ground(z=windrow), lying]), 0.5, 0.0, P)
    assert fv.verdict in (Verdict.WARNING, Verdict.PROTECTIVE_STOP)
    assert fv.object_distance_m == pytest.approx(2.5, abs=0.3)


def test_object_beside_the_field_is_ignored_and_the_field_follows_the_curvature():
    beside = box(4.0, 3.6, 0.5, 0.5, 1.75)  # 3.6 m left: outside the 2.5 m half width
    assert judge(np.vstack([ground(half=5.0), beside]), 0.5, 0.0, P).verdict is Verdict.CLEAR
    # Turning left hard (radius 2.5 m), the same object is on the path.
    fv = judge(np.vstack([ground(half=5.0), beside]), 0.5, 0.2, P)
    assert fv.curvature_1pm == pytest.approx(0.4)
    assert fv.verdict is not Verdict.CLEAR


def test_dust_returns_are_no_object():
    rng = np.random.default_rng(3)
    dust = np.column_stack(
        [rng.uniform(2.6, 8, 60), rng.uniform(-2.5, 2.5, 60), rng.uniform(0.3, 2.5, 60)]
    )
    mem = ObjectMemory()
    for i in range(5):
        fv = judge(
            np.vstack([ground(), dust + rng.normal(0, 0.3, dust.shape)]), 0.5, 0.0, P, mem, i * 0.1
        )
        assert fv.verdict is Verdict.CLEAR


def test_too_few_returns_is_a_fault():
    assert judge(np.zeros((10, 3)), 0.5, 0.0, P).verdict is Verdict.FAULT


def test_memory_needs_two_frames_and_keeps_an_object_in_the_blind_zone():
    """A low object seen ahead is remembered once it enters the zone the lowest
    beam passes above, and moves with the machine into the protective field."""
    mem = ObjectMemory()
    lying = box(5.2, 0.0, 0.5, 1.8, 0.3)
    first = judge(np.vstack([ground(), lying]), 0.5, 0.0, P, mem, 0.0)
    assert first.verdict is Verdict.CLEAR  # one frame is not enough
    second = judge(np.vstack([ground(), lying]), 0.5, 0.0, P, mem, 0.1)
    assert second.verdict is Verdict.WARNING
    for t in (0.2, 0.3):  # min_sightings frames in a row before it is carried
        judge(np.vstack([ground(), lying]), 0.5, 0.0, P, mem, t)
    # The machine drives 2 m on; the sensor no longer sees the object (only ground beyond).
    t = 0.3
    for _ in range(20):
        mem.move(1.0, 0.0, 0.1)
        t += 0.1
        fv = judge(ground(x0=6.5), 0.5, 0.0, P, mem, t)
    assert fv.verdict is Verdict.PROTECTIVE_STOP
    assert fv.remembered_cells > 0
    assert fv.object_distance_m == pytest.approx(5.2 - 2.0 - 2.5, abs=0.3)


@pytest.mark.hazard("H16")
def test_a_cell_seen_in_two_frames_as_it_passes_out_of_view_is_not_carried():
    """An object cell that only the last frames before it passes out of view
    saw (fewer than ``min_sightings`` frames at its place) is judged in those frames and
    then dropped: carried on, it would stop the machine for nothing (the bench's
    false stop on the windrow: a cell first seen at the blind zone's edge,
    confirmed once, then only remembered into the protective field). Seen in
    ``min_sightings`` frames, the same cell is carried. Fails before the rule:
    the two-frame cell is carried into a PROTECTIVE_STOP."""
    lying = box(5.2, 0.0, 0.5, 1.8, 0.3)
    for frames_seen in (P.min_sightings - 2, P.min_sightings - 1, P.min_sightings):
        mem = ObjectMemory()
        t = 0.0
        seen = []
        for i in range(frames_seen + 1):  # one frame beyond the ones that saw it
            cloud = np.vstack([ground(), lying]) if i else ground()
            seen.append(judge(cloud, 0.5, 0.0, P, mem, t).verdict)
            t += 0.1
        verdicts = []
        for _ in range(20):
            mem.move(1.0, 0.0, 0.1)
            verdicts.append(judge(ground(x0=6.5), 0.5, 0.0, P, mem, t).verdict)
            t += 0.1
        if frames_seen < P.min_sightings:
            assert Verdict.PROTECTIVE_STOP not in verdicts, frames_seen
            assert set(verdicts) == {Verdict.CLEAR}, frames_seen
        else:
            assert verdicts[-1] is Verdict.PROTECTIVE_STOP
        if frames_seen >= 2:  # in view it counts from its second frame on
            assert seen[-1] is Verdict.WARNING


@pytest.mark.hazard("H16")
def test_a_low_object_lit_up_now_and_then_on_the_approach_is_carried():
    """A low object far ahead is an object cell in some frames and not in
    others; reaching the blind zone's edge it may be seen in a single pair of
    frames. The frames that saw it at its place count, in a row or not: seen
    in ``min_sightings`` frames with gaps between them, it is carried into the
    protective field and stops the machine."""
    lying = box(5.2, 0.0, 0.5, 1.8, 0.3)
    mem = ObjectMemory()
    t = 0.0
    pattern = [True, True, False, False, True, False, True, True]  # 5 frames saw it
    assert sum(pattern) > P.min_sightings
    for seen in pattern:
        cloud = np.vstack([ground(), lying]) if seen else ground(x0=6.5)
        judge(cloud, 0.5, 0.0, P, mem, t)
        t += 0.1
    verdicts = []
    for _ in range(20):
        mem.move(1.0, 0.0, 0.1)
        verdicts.append(judge(ground(x0=6.5), 0.5, 0.0, P, mem, t).verdict)
        t += 0.1
    assert verdicts[-1] is Verdict.PROTECTIVE_STOP


def test_params_refuse_nonsense():
    with pytest.raises(ValueError):
        FieldParams(decel_mps2=0.0)
    with pytest.raises(ValueError):
        FieldParams(reaction_time_s=math.inf)


SENSOR_X_M, SENSOR_Z_M = P.sensor_x_m, P.sensor_z_m


def _occluded(pts: np.ndarray, x0, x1, y0, y1, top) -> np.ndarray:
    """Points whose ray from the sensor passes through the box (x0..x1, y0..y1,
    below top): the box's shadow, which a real scan never returns."""
    t = np.linspace(0.0, 1.0, 60)[:, None]
    rx = SENSOR_X_M + t * (pts[:, 0] - SENSOR_X_M)
    ry = t * pts[:, 1]
    rz = SENSOR_Z_M + t * (pts[:, 2] - SENSOR_Z_M)
    inside = (rx > x0 + 1e-6) & (rx < x1 - 1e-6) & (ry > y0) & (ry < y1) & (rz < top - 1e-6)
    return inside[:-1].any(axis=0)  # the end point itself is the return


def scan(slope=0.05, box_xyz=None) -> np.ndarray:
    """What the bench's LiDAR returns (32 beams over +-22.5 deg, tilted 15 deg
    down, 512 columns over the front half, from (2.2, 0, 3.0)) off a ground
    rising ``slope`` ahead (as a yard's undulation does in the body frame) and
    an optional box (x0, x1, y0, y1, height on the ground at x0): ray cast."""
    el = np.radians(np.linspace(-22.5, 22.5, 32)) - math.radians(15.0)
    az = np.linspace(-math.pi / 2, math.pi / 2, 512)
    e, a = (g.ravel() for g in np.meshgrid(el, az))
    d = np.column_stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    o = np.array([SENSOR_X_M, 0.0, SENSOR_Z_M])
    ground0 = -5.0 * slope  # z = slope * (x - 5)
    den = d[:, 2] - slope * d[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(den < 0, (ground0 + slope * o[0] - o[2]) / den, np.inf)
        if box_xyz is not None:
            x0, x1, y0, y1, h = box_xyz
            lo = np.array([x0, y0, slope * (x0 - 5.0)])
            hi = np.array([x1, y1, slope * (x0 - 5.0) + h])
            t1, t2 = (lo - o) / d, (hi - o) / d
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            t = np.where((tn <= tf) & (tn > 0) & (tn < t), tn, t)
    pts = o + d * t[:, None]
    ok = np.isfinite(t) & (pts[:, 0] > 2.5) & (pts[:, 0] < 14.0)
    return pts[ok]


def lying(x: float) -> tuple[float, float, float, float, float]:
    """A person lying across the path, 0.5 m along, 1.8 m across, 0.3 m high."""
    return (x, x + 0.5, -0.9, 0.9, 0.3)


def test_a_low_object_in_its_own_shadow_is_an_object():
    """guard_hidden's case: the ground beyond a lying person is seen
    only past its shadow and the rings' gap, and the slope allowance over that
    stretch raised the reference from that side to the person's top. Failed
    before the fix (CLEAR)."""
    fv = judge(scan(box_xyz=lying(6.2)), 0.8, 0.0, P)
    assert fv.verdict is Verdict.WARNING
    # Its far part, the cell that casts the shadow: 6.2 .. 6.7 m, front at 2.5 m.
    assert 6.2 - 2.5 - 0.1 <= fv.object_distance_m <= 6.7 - 2.5 + P.cell_m
    assert judge(scan(), 0.8, 0.0, P).verdict is Verdict.CLEAR


def test_a_windrow_face_and_crest_ahead_cast_no_shadow_that_counts():
    """Entering a windrow: its face rises, its crest follows at about its
    height; the rings' gaps on the crest are no shadow: clear."""

    def entry(x, y):
        r = np.clip(np.hypot(np.maximum(6.0 - x, 0.0), y) / 1.4, 0, 1)
        return 1.5 * (1 - r**1.6)

    pts = ground(z=entry)
    rng = np.random.default_rng(1)
    pts = pts[rng.random(len(pts)) < 0.5]  # sparse, as rings far out are
    assert judge(pts, 0.5, 0.0, P).verdict is Verdict.CLEAR


def test_a_lying_person_approached_is_stopped_for_before_it_is_reached():
    """The machine drives at 0.5 m/s towards a person lying 8 m ahead: the
    protective field is violated before the person reaches the front. At the
    edge of the view only the person's far half is seen, referenced to its
    near half; the memory must hold it into the blind zone (before the fix it
    dropped it as seen and the person was never stopped for)."""
    mem = ObjectMemory()
    x, t, stopped_at = 8.0, 0.0, None
    while x > 2.5 and stopped_at is None:
        fv = judge(scan(box_xyz=lying(x)), 0.5, 0.0, P, mem, t)
        if fv.verdict is Verdict.PROTECTIVE_STOP:
            stopped_at = x - 2.5
        mem.move(0.5, 0.0, 0.1)
        x, t = x - 0.05, t + 0.1
    assert stopped_at is not None
    assert stopped_at >= protective_length_m(0.5, P) - 0.3


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(2.8, 6.5),
    y=st.floats(-1.8, 1.8),
    length=st.floats(0.3, 1.0),
    width=st.floats(0.4, 1.8),
    height=st.floats(0.5, 1.8),
    slope=st.floats(-0.05, 0.05),
)
def test_an_object_seen_in_the_warning_field_is_never_clear(x, y, length, width, height, slope):
    """A box at least 0.5 m high standing on the ground inside the warning
    field (0.8 m/s: 4.5 m from the front), whose near top edge the lowest beam
    reaches, as the LiDAR sees it (its shadow and the rings' gaps included),
    is never reported CLEAR, whatever its size, place and the ground's slope.
    (Lower down the blind zone hides it from a single frame: the memory's job.)"""
    beam_z = SENSOR_Z_M - (x - SENSOR_X_M) * P.beam_down_slope
    assume(height + slope * (x - 5.0) > beam_z + 0.1)
    assume(x + 0.25 <= 2.5 + warning_length_m(0.8, P))
    pts = scan(slope, (x, x + length, y - width / 2, y + width / 2, height))
    fv = judge(pts, 0.8, 0.0, P)
    assert fv.verdict is not Verdict.CLEAR, fv


@pytest.mark.parametrize("y", [0.0, 2.4, 2.56, -2.56])
def test_a_remembered_object_counts_across_the_same_width_as_a_seen_one(y):
    """An object the sensor saw in the field stays in it from memory once the
    sensor can no longer see it, at the field's side edge as in its middle: the
    live frame and the memory judge the same width."""
    mem = ObjectMemory()
    obj = box(4.0, y, 0.3, 0.1, 0.3)
    times = [0.1 * i for i in range(P.min_sightings)]
    seen = [judge(np.vstack([ground(), obj]), 0.5, 0.0, P, mem, t) for t in times]
    assert seen[1].verdict is not Verdict.CLEAR  # seen twice: in the field
    hidden = judge(ground(x0=7.0), 0.5, 0.0, P, mem, 0.1 * P.min_sightings)
    assert hidden.remembered_cells > 0
    assert hidden.verdict is seen[-1].verdict


@pytest.mark.parametrize(
    ("linear", "angular"), [(math.nan, 0.0), (math.inf, 0.0), (0.5, math.nan), (-math.inf, 0.1)]
)
def test_a_speed_that_is_no_number_cannot_size_the_field(linear, angular):
    """The field's length comes from the speed: with a speed or turn rate that
    is no number the field cannot be sized, and the verdict is FAULT (the PLC
    stops), never the shortest field's CLEAR."""
    frame = ground()
    for memory in (None, ObjectMemory()):
        fv = judge(frame, linear, angular, P, memory, 0.0)
        assert fv.verdict is Verdict.FAULT
        # The rest says what was judged: nothing, with the field the speed gave.
        assert fv.object_distance_m == NO_OBJECT_M
        assert fv.protective_length_m == protective_length_m(linear, P)
        assert fv.warning_length_m == warning_length_m(linear, P)
        assert fv.curvature_1pm == curvature_1pm(linear, angular, P) == 0.0
        assert (fv.object_cells, fv.remembered_cells, fv.returns) == (0, 0, len(frame))

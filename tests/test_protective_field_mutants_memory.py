"""Tests written to kill mutants that survived mutation testing of
safety/protective_field.py: the parameters' checks, the lengths and the
curvature at their edges, the shadow test (``hides_beyond``) and the
blind-zone memory (``ObjectMemory``: move, confirm, forget, add). Each
docstring names the rule, the comment after it the mutants it kills (function
+ mutmut numbers)."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest

from safety.protective_field import (
    Cells,
    FieldParams,
    ObjectMemory,
    Verdict,
    _kth_highest,
    arc_coordinates,
    curvature_1pm,
    from_arc,
    hides_beyond,
    judge,
    object_cells,
    protective_length_m,
    visible,
    warning_length_m,
)

P = FieldParams()
INF = math.inf


def _exact(message: str) -> str:
    """A match= pattern for exactly this message."""
    return "^" + re.escape(message) + "$"


def ground(x0=2.6, x1=12.0, half=3.0, step=0.05) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(-half, half, step))
    return np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])


def box(x, y, length, width, height, step=0.04) -> np.ndarray:
    """The top and the near face of a box on flat ground."""
    xs, ys = np.meshgrid(
        np.arange(x, x + length, step), np.arange(y - width / 2, y + width / 2, step)
    )
    top = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, height)])
    zs, ys2 = np.meshgrid(
        np.arange(0.0, height, step), np.arange(y - width / 2, y + width / 2, step)
    )
    face = np.column_stack([np.full(zs.size, x), ys2.ravel(), zs.ravel()])
    return np.vstack([top, face])


# ------------------------------------------------------------------ FieldParams
POSITIVE = ("reaction_time_s", "decel_mps2", "min_length_m", "cell_m", "envelope_m")


@pytest.mark.parametrize("name", POSITIVE)
@pytest.mark.parametrize("value", [0.0, -0.5, math.inf, math.nan])
def test_each_positive_parameter_must_be_finite_and_above_zero(name, value):
    """reaction_time_s, decel_mps2, min_length_m, cell_m and envelope_m must
    each be finite and > 0; a bad one is refused naming it and its value."""
    # __post_init___5 .. _10 (a checked name misspelt), _16 (check inverted), _21 (message)
    with pytest.raises(ValueError, match=_exact(f"{name} must be finite and > 0, got {value!r}")):
        FieldParams(**{name: value})


@pytest.mark.parametrize("name", POSITIVE)
def test_a_positive_parameter_below_one_is_accepted(name):
    """Any finite positive value is legal, also one below 1 (0.5 s, 0.25 m)."""
    # __post_init___20 (> 1)
    for value in (0.5, 0.25):
        assert getattr(FieldParams(**{name: value}), name) == value


@pytest.mark.parametrize(
    "kw",
    [
        {"half_width_m": 0.0},
        {"half_width_m": -1.0},
        {"min_points": 0},
        {"margin_m": -0.1},
    ],
)
def test_width_points_and_margin_out_of_range_are_refused_each_alone(kw):
    """half_width_m > 0, min_points >= 1 and margin_m >= 0 are each checked on
    their own (one bad value is enough), with the one message naming all three."""
    # __post_init___22 / _23 (or -> and), _24 (half width 0 accepted), _30 .. _32 (message)
    with pytest.raises(
        ValueError, match=_exact("half_width_m must be > 0, min_points >= 1, margin_m >= 0")
    ):
        FieldParams(**kw)


def test_width_points_and_margin_at_their_bounds_are_accepted():
    """A half width of 1 m (or less), a single point per cell and no margin are legal."""
    # __post_init___25 (half width <= 1 refused), _26 / _27 (min_points 1 refused),
    # _28 / _29 (margin 0 refused)
    assert FieldParams(half_width_m=1.0).half_width_m == 1.0
    assert FieldParams(half_width_m=0.5).half_width_m == 0.5
    assert FieldParams(min_points=1).min_points == 1
    assert FieldParams(margin_m=0.0).margin_m == 0.0


# ------------------------------------------------------------ lengths, curvature
@pytest.mark.parametrize("speed", [math.inf, -math.inf, math.nan])
def test_a_speed_that_is_no_number_gives_the_shortest_fields(speed):
    """The lengths alone take a non-finite speed as standing (min_length_m,
    warning_min_m), never infinite; ``judge`` itself refuses such a speed with
    FAULT before it sizes a field (tests/test_protective_field.py)."""
    # protective_length_m_3 (inf -> inf), warning_length_m_3 (inf), _6 (nan as 1 m/s)
    assert protective_length_m(speed, P) == P.min_length_m
    assert warning_length_m(speed, P) == P.warning_min_m


@pytest.mark.parametrize("linear", [0.0, 0.01, -0.049])
def test_nearly_standing_the_field_runs_straight(linear):
    """Below 0.05 m/s the field is straight (curvature 0): a turn on the spot
    sweeps no field ahead."""
    # curvature_1pm_1 (or -> and), _9 (1.0 instead of 0)
    assert curvature_1pm(linear, 0.3, P) == 0.0
    assert curvature_1pm(linear, -0.3, P) == 0.0


def test_at_five_centimetres_per_second_the_field_follows_the_turn():
    """From |V| = 0.05 m/s on, the field follows omega / V."""
    # curvature_1pm_7 (<= 0.05)
    assert curvature_1pm(0.05, 0.01, P) == pytest.approx(0.2)
    assert curvature_1pm(-0.05, 0.01, P) == pytest.approx(-0.2)


@pytest.mark.parametrize(
    ("linear", "angular"),
    [(1.0, math.nan), (1.0, math.inf), (math.nan, 0.3), (math.inf, 0.3), (math.nan, math.nan)],
)
def test_a_motion_that_is_no_number_gives_a_straight_field(linear, angular):
    """A non-finite speed or turn rate (either one) gives curvature 0, not the
    clamp's maximum."""
    # curvature_1pm_1 (or -> and), _3 (and -> or)
    assert curvature_1pm(linear, angular, P) == 0.0


@pytest.mark.parametrize("k", [1e-6, -1e-6])
def test_the_gentlest_curvature_that_counts_bends_the_field(k):
    """Curvatures below 1e-6 1/m are straight; 1e-6 itself is an arc: a point
    20 m straight ahead lies k s^2 / 2 (0.2 mm) outside it, and the arc's point
    20 m along lies that far to the side of the straight line."""
    # arc_coordinates_5, from_arc_2 (<= 1e-6)
    s, d = arc_coordinates(np.array([[20.0, 0.0]]), k)
    assert s[0] == pytest.approx(20.0)
    assert d[0] == pytest.approx(-k * 20.0**2 / 2, rel=1e-3)
    xy = from_arc(np.array([20.0]), np.array([0.0]), k)
    assert xy[0, 1] == pytest.approx(k * 20.0**2 / 2, rel=1e-3)


# ------------------------------------------------------------------ visible
# A lowest beam falling 0.5 m per metre from (2, 3): at x = 4 m it is at 2.0 m.
BEAM = FieldParams(sensor_x_m=2.0, sensor_z_m=3.0, beam_down_slope=0.5)


def test_an_object_is_seen_where_its_top_is_more_than_a_decimetre_above_the_lowest_beam():
    """The lowest beam falls with the distance from the sensor; an object's
    top counts as in view only where it is more than 0.1 m above that beam
    (exactly 0.1 m above is not enough)."""
    # visible_2 (beam rises), _7 (>=), _8 (- 0.1), _9 (+ 1.1)
    beam = 2.0
    tops = np.array([beam - 0.05, beam + 0.1, beam + 0.15, beam + 1.0])
    assert visible(np.full(4, 4.0), tops, BEAM).tolist() == [False, False, True, True]
    # Further out the beam is lower: a 1.2 m top is seen at 6 m (beam at 1.0 m).
    assert visible(np.array([6.0, 3.0]), np.array([1.2, 1.2]), BEAM).tolist() == [True, False]


# ------------------------------------------------------------------ Cells.empty
def test_an_empty_judgement_has_no_cells_and_no_surface():
    """Cells.empty(): no object cells (s, d, top), no trusted surface (x, y
    pairs and z), no bases, shadows or hiding cells."""
    # Cells.empty_1 .. _21
    c = Cells.empty()
    for a in (c.s_m, c.d_m, c.top_z_m, c.surface_z_m, c.base_z_m):
        assert isinstance(a, np.ndarray) and a.shape == (0,) and a.dtype == float
    assert c.surface_xy_m.shape == (0, 2) and c.surface_xy_m.dtype == float
    assert c.hiding_xy_m.shape == (0, 2)
    assert c.shadow.shape == (0,) and c.shadow.dtype == bool


def test_a_frame_with_every_return_behind_the_front_is_clear_with_and_without_memory():
    """Returns only behind the front (the machine itself) leave no cell to
    judge: the sensor sees nothing where the machine goes (FAULT); with the
    count of returns off (``min_returns`` 0) clear, frame after frame, and the
    memory trusts no surface."""
    # Cells.empty_1 .. _21 (through object_cells' early return)
    behind = ground(x0=0.5, x1=2.4)
    assert len(behind) >= P.min_returns
    assert judge(behind, 0.5, 0.0, P).verdict is Verdict.FAULT
    uncounted = FieldParams(min_returns=0)
    assert object_cells(behind, 0.0, 3.0, P).s_m.shape == (0,)
    assert judge(behind, 0.5, 0.0, uncounted).verdict is Verdict.CLEAR
    mem = ObjectMemory()
    for i in range(3):
        fv = judge(behind, 0.5, 0.0, uncounted, mem, 0.1 * i)
        assert fv.verdict is Verdict.CLEAR and fv.object_cells == 0
        assert fv.objects_xy_m.shape == (0, 2)
    assert mem.surface_xy_m.shape == (0, 2) and mem.surface_z_m.shape == (0,)
    assert mem.xy_m.shape == (0, 2) and mem.candidates_xy_m.shape == (0, 2)


# ------------------------------------------------------------------ hides_beyond
S0 = P.front_x_m


def _x_far(i: int, p: FieldParams = P) -> float:
    """The horizontal distance from the sensor to cell i's far edge."""
    return S0 + (i + 1) * p.cell_m - p.sensor_x_m


def _top_casting(shadow_m: float, i: int, z_next: float, p: FieldParams = P) -> float:
    """The top height in cell i whose ray from the sensor over it meets the
    height z_next shadow_m beyond the cell's far edge (similar triangles)."""
    x = _x_far(i, p)
    return p.sensor_z_m - x * (p.sensor_z_m - z_next) / (x + shadow_m)


def _hides(low, top, p: FieldParams = P) -> list[bool]:
    out = hides_beyond(np.array([low], dtype=float), np.array([top], dtype=float), S0, p)
    return out[0].tolist()


@pytest.mark.parametrize(
    ("shadow_m", "expected"), [(0.2, False), (0.35, True), (0.8, True), (0.95, True), (1.6, False)]
)
def test_a_shadow_counts_from_min_shadow_m_while_half_of_it_is_unseen(shadow_m, expected):
    """A cell whose top casts a shadow on the next surface seen beyond it hides
    what lies there when the shadow is at least min_shadow_m long and at least
    half of it falls on unseen cells (here one unseen cell: up to 1 m)."""
    # hides_beyond_37 (gap / c), _38 (gap + 1), _40 (gap - 2), _60 (x_far + sensor_x),
    # _63 / _64 (x_far of the cell before / after), _65 (x_far at least 1.1), _75 (over >= 1.1)
    low = [0.0, INF, 0.0, 0.0, 0.0, 0.0]
    top = [_top_casting(shadow_m, 0, 0.0), -INF, -INF, -INF, -INF, -INF]
    assert _hides(low, top) == [expected] + [False] * 5


@pytest.mark.parametrize(("shadow_m", "expected"), [(0.8, True), (1.6, False)])
def test_the_unseen_stretch_is_counted_from_the_casting_cell_itself(shadow_m, expected):
    """The unseen stretch behind a cell further along the path is the cells
    between it and the next seen one (here one), not more; the last cell can
    be the surface the shadow falls on."""
    # hides_beyond_39 (nxt + i), _53 (the next seen cell clamped one short)
    low = [0.0, 0.0, 0.0, INF, 0.5]
    top = [-INF, -INF, _top_casting(shadow_m, 2, 0.5), -INF, -INF]
    assert _hides(low, top) == [False, False, expected, False, False]


def test_the_shadow_is_measured_down_to_the_height_of_the_surface_beyond():
    """The shadow's length is where the ray over the top meets the height of
    the next surface seen (0.5 m here), not the ground's zero."""
    # hides_beyond_80 (sensor_z + z_next)
    low = [0.0, INF, 0.5, 0.5, 0.5]
    top = [_top_casting(0.8, 0, 0.5), -INF, -INF, -INF, -INF]
    assert _hides(low, top) == [True, False, False, False, False]


def test_a_cell_with_nothing_seen_beyond_it_casts_no_shadow():
    """A cell with no surface seen beyond it along the path (the last one)
    casts no shadow, whatever its top: there is nothing for it to fall on."""
    # hides_beyond_35 (beyond always), _89 / _90 (& -> |)
    low = [0.0, 0.0, 0.0, 0.0]
    top = [-INF, -INF, -INF, _top_casting(0.4, 3, 0.0)]
    assert _hides(low, top) == [False] * 4


def test_seen_cells_without_a_top_and_unseen_cells_hide_nothing():
    """Cells with fewer than min_points returns (no top) and unseen cells cast
    no shadow, however long the unseen stretches between seen cells."""
    # hides_beyond_92 (1 m default shadow)
    low = [0.0, INF, INF, 0.0, 0.0, INF, 0.0]
    assert _hides(low, [-INF] * 7) == [False] * 7


def test_a_shadow_exactly_min_shadow_m_long_and_exactly_half_unseen_counts():
    """Both bounds are inclusive: a shadow exactly min_shadow_m long, exactly
    twice the unseen stretch behind the cell, hides what lies beyond."""
    # hides_beyond_94 (> min_shadow_m), _96 (> half the shadow)
    # Exact in binary: the far edge 0.5 m from the sensor, the top 1 m below
    # it: the ray meets the ground 1 m beyond; one unseen cell (0.25 m) + 0.25.
    p = FieldParams(sensor_x_m=2.25, sensor_z_m=3.0, min_shadow_m=1.0)
    assert _hides([0.0, INF, 0.0, 0.0], [2.0, -INF, -INF, -INF], p) == [True, False, False, False]


def test_a_frame_with_unseen_stretches_raises_no_numpy_warning():
    """Unseen cells (inf lowest return) and cells without a top (-inf) are
    legal input: judging them warns about nothing."""
    # hides_beyond_66 (errstate(invalid=None): 'invalid value' warnings)
    low = np.array([[0.0, 0.0, INF, INF], [INF, 0.0, 0.0, INF]])
    top = np.array([[1.0, -INF, -INF, -INF], [-INF, -INF, -INF, -INF]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = hides_beyond(low, top, S0, P)
    assert not out.any()


# ------------------------------------------------------------------ _kth_highest
def test_a_cell_with_exactly_min_points_returns_casts_a_shadow():
    """A cell's top for the shadow test is its min_points-th highest return: a
    cell with exactly min_points returns has one and casts its shadow (on the
    ground 0.4 m beyond, past an unseen cell), seen in object_cells' hiding cells."""
    # _kth_highest_17 (counts > k)
    flat = ground(x0=2.5, x1=3.0, half=2.6)
    beyond = ground(x0=3.5, x1=9.0, half=2.6)
    t = _top_casting(0.4, 2, 0.0)  # the cell 3.0 .. 3.25 m ahead is i = 2
    y = 0.0625  # a cell's centre across (cells of 0.125 m from -2.625 m)
    caster = np.array([[3.05 + 0.05 * j, y, t] for j in range(P.min_points)])
    cells = object_cells(np.vstack([flat, caster, beyond]), 0.0, 3.0, P)
    assert cells.hiding_xy_m.shape == (1, 2)
    assert cells.hiding_xy_m[0] == pytest.approx([3.125, y])
    fewer = object_cells(np.vstack([flat, caster[1:], beyond]), 0.0, 3.0, P)
    assert fewer.hiding_xy_m.shape == (0, 2)


def test_kth_highest_is_minus_infinity_for_cells_with_fewer_values():
    """Per cell the k-th highest value, -inf where a cell has fewer than k (so
    no cell of too few returns ever gets a top). Private helper: through
    object_cells its result feeds only hides_beyond, which ignores every
    non-finite top, so +inf and -inf cannot be told apart from outside."""
    # _kth_highest_15 (+inf), _16 (every cell), _17 (exactly k: none)
    z = np.array([5.0, 1.0, 3.0, 2.0, 9.0, 7.0, 8.0, 4.0])
    cell = np.array([0, 0, 0, 2, 3, 3, 3, 3])
    out = _kth_highest(z, cell, 5, 3)
    assert out.tolist() == [1.0, -INF, -INF, 7.0, -INF]


# ------------------------------------------------------------------ move
def _memory(xy, top=None, now_s=0.0, base=None, held=None) -> ObjectMemory:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    top = np.full(len(xy), 0.1) if top is None else np.asarray(top, dtype=float)
    mem = ObjectMemory()
    mem.add(xy, top, now_s, None if base is None else np.asarray(base, dtype=float), held=held)
    return mem


PLACES = np.array([[5.0, 0.0], [4.0, 1.5], [7.5, -2.0], [3.2, 0.7]])


def _loaded() -> ObjectMemory:
    mem = _memory(PLACES)
    mem.candidates_xy_m = PLACES + 0.25
    mem.surface_xy_m, mem.surface_z_m = PLACES - 0.5, np.zeros(len(PLACES))
    return mem


@pytest.mark.parametrize(
    ("linear", "angular", "dt"),
    [
        (1.0, 0.0, 0.0),
        (1.0, 0.3, -0.1),
        (math.nan, 0.0, 0.1),
        (math.inf, 0.2, 0.1),
        (0.5, math.nan, 0.1),
        (0.5, -math.inf, 0.1),
    ],
)
def test_no_time_or_a_motion_that_is_no_number_moves_nothing(linear, angular, dt):
    """No time passed (or negative) or a non-finite speed or turn rate leaves
    every remembered place where it was."""
    # move_1 (or -> and), _5 (and -> or)
    mem = _loaded()
    mem.move(linear, angular, dt)
    assert mem.xy_m.tolist() == PLACES.tolist()
    assert mem.candidates_xy_m.tolist() == (PLACES + 0.25).tolist()
    assert mem.surface_xy_m.tolist() == (PLACES - 0.5).tolist()


def _expected_after(xy: np.ndarray, linear: float, angular: float, dt: float) -> np.ndarray:
    """Where world-fixed places appear in the body frame after driving V, omega
    for dt: straight, they come nearer by V dt; turning, they turn about the
    turn's centre (0, V / omega) by -omega dt."""
    if angular == 0.0:
        return xy - [linear * dt, 0.0]
    centre = np.array([0.0, linear / angular])
    a = -angular * dt
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return centre + (xy - centre) @ rot.T


@pytest.mark.parametrize(
    ("linear", "angular", "dt"),
    [
        (1.0, 0.0, 0.5),
        (1.0, 0.5, 0.2),
        (0.8, -0.3, 0.1),
        (-0.5, 0.4, 0.25),
        (0.6, 0.05, 1.0),
        (0.3, 1.2, 2.0),
    ],
)
def test_remembered_places_stay_in_the_world_while_the_body_moves(linear, angular, dt):
    """move() carries every remembered place (object cells, candidates and the
    trusted surface alike) into the new body frame: on a turn they rotate
    about the turn's centre by the yaw the body turned."""
    # move_9 (omega / dt), _12 (arcs up to 1 rad as straight), _16 .. _24 (the arc's
    # offset), _31 (y + dy), _34 / _36 / _37 / _38 / _39 (the rotation), _45 (surface lost)
    mem = _loaded()
    mem.move(linear, angular, dt)
    assert mem.xy_m == pytest.approx(_expected_after(PLACES, linear, angular, dt), abs=1e-9)
    assert mem.candidates_xy_m == pytest.approx(
        _expected_after(PLACES + 0.25, linear, angular, dt), abs=1e-9
    )
    assert mem.surface_xy_m == pytest.approx(
        _expected_after(PLACES - 0.5, linear, angular, dt), abs=1e-9
    )
    assert mem.surface_z_m.tolist() == [0.0] * len(PLACES)


def test_a_point_at_the_turns_centre_stays_put():
    """Driving a circle, its centre is fixed in the body frame; a full circle
    in small steps brings every place back to where it was."""
    # move_9, _17, _19 .. _24, _34 .. _39 (the arc and the rotation)
    linear, angular = 0.5, 0.25  # radius 2 m
    mem = _memory([[0.0, 2.0], [5.0, 0.0]])
    steps = 40
    for _ in range(steps):
        mem.move(linear, angular, 2 * math.pi / angular / steps)
    assert mem.xy_m == pytest.approx(np.array([[0.0, 2.0], [5.0, 0.0]]), abs=1e-9)


# ------------------------------------------------------------------ confirm
def test_a_single_cell_seen_twice_in_the_same_place_is_confirmed():
    """One cell in this frame with one at its place in the frame before is
    confirmed; this frame's cells become the candidates of the next."""
    # confirm_4 (a single cell never confirmed)
    mem = ObjectMemory()
    first = np.array([[5.0, 0.0]])
    assert mem.confirm(first, P.confirm_m).tolist() == [False]
    assert mem.confirm(np.array([[5.1, 0.0]]), P.confirm_m).tolist() == [True]
    assert mem.candidates_xy_m.tolist() == [[5.1, 0.0]]


def test_a_cell_is_confirmed_only_within_the_radius_in_any_direction():
    """A cell is confirmed by a candidate within radius (the bound included),
    not by one metres before, beside or after it."""
    # confirm_13 (* 2), _15 (** 3), _19 (<), _20 (radius / radius)
    mem = ObjectMemory()
    mem.candidates_xy_m = np.array([[5.0, 0.0]])
    cells = np.array([[3.0, 0.0], [5.0, -2.0], [4.0, -1.0], [5.8, 0.0], [5.5, 0.0], [5.0, 0.3]])
    assert mem.confirm(cells, 0.5).tolist() == [False, False, False, False, True, True]
    mem.candidates_xy_m = np.array([[5.0, 0.0]])
    assert mem.confirm(np.array([[5.8, 0.0], [5.3, 0.0]]), 0.4).tolist() == [False, True]


def test_sightings_count_the_frames_that_saw_an_object_cell_at_a_place():
    """A cell's sightings are one more than the most of the places near it,
    whether the frame before saw it or an earlier one (a low object far ahead
    is an object in some frames, not in others); the cell takes those places
    over, and a place behind the front or unseen for sighting_keep_s is forgotten."""
    mem = ObjectMemory()
    here, beside = np.array([[5.0, 0.0]]), np.array([[5.0, 2.0]])
    assert [int(mem.sightings(here, t, P)[0]) for t in (0.0, 0.1, 0.2)] == [1, 2, 3]
    assert mem.sightings(beside, 0.3, P).tolist() == [1]  # a frame that missed it
    both = np.vstack([here + 0.1, beside])
    assert mem.sightings(both, 0.4, P).tolist() == [4, 2]
    assert len(mem.places_xy_m) == 2 and mem.places_n.tolist() == [4, 2]
    assert mem.sightings(here, 0.4 + P.sighting_keep_s, P).tolist() == [5]  # the bound included
    late = 0.4 + 2 * P.sighting_keep_s + 0.1
    assert mem.sightings(here, late, P).tolist() == [1]  # unseen too long: forgotten
    mem.move(3.5, 0.0, 1.0)  # the place falls behind the front
    assert mem.sightings(here, late + 0.1, P).tolist() == [1]
    assert mem.places_xy_m.tolist() == here.tolist()


def test_only_cells_to_carry_enter_the_memory():
    """``add`` with ``carry`` keeps only those cells, each with its own top,
    surface and held flag."""
    mem = ObjectMemory()
    xy = np.array([[4.0, 0.0], [5.0, 0.0], [6.0, 0.0]])
    mem.add(
        xy,
        np.array([0.3, 0.4, 0.5]),
        1.0,
        np.array([0.0, 0.1, 0.2]),
        np.array([True, False, True]),
        np.array([False, True, True]),
    )
    assert mem.xy_m.tolist() == xy[1:].tolist()
    assert mem.top_z_m.tolist() == [0.4, 0.5] and mem.base_z_m.tolist() == [0.1, 0.2]
    assert mem.held.tolist() == [False, True] and mem.seen_s.tolist() == [1.0, 1.0]


# ------------------------------------------------------------------ forget
def test_cells_fallen_half_a_metre_behind_the_front_are_dropped():
    """Cells out of view are kept from half a metre behind the front on (the
    bound included); further behind they are gone; nothing else is dropped."""
    # forget_1 (nothing forgotten), _41 (| ~again), _42 (>), _43 (front + 0.5),
    # _44 (front - 1.5), _46 (= age only), _47 (|= age)
    xs = [1.0, 1.5, 1.99, 2.0, 2.5, 4.0]
    mem = _memory([[x, 0.0] for x in xs], top=np.full(len(xs), 0.1))
    mem.forget(0.0, P, 30.0)
    assert mem.xy_m[:, 0].tolist() == [2.0, 2.5, 4.0]
    assert len(mem.top_z_m) == len(mem.seen_s) == len(mem.base_z_m) == len(mem.held) == 3


def test_a_single_remembered_cell_behind_the_front_is_dropped():
    """The memory's last cell is dropped like any other."""
    # forget_2 (a single cell never forgotten)
    mem = _memory([[1.0, 0.0]])
    mem.forget(0.0, P, 30.0)
    assert mem.xy_m.shape == (0, 2) and mem.held.shape == (0,)


def test_a_cell_the_sensor_sees_again_is_left_to_the_current_frame():
    """A cell whose top is in view again is dropped (the current frame decides
    there); one in the blind zone stays."""
    # forget_15 (hiding_xy_m None: TypeError), _46
    mem = _memory([[8.0, 0.0], [4.0, 1.0]], top=[0.3, 0.1])
    mem.forget(0.0, P, 30.0)
    assert mem.xy_m.tolist() == [[4.0, 1.0]]


@pytest.mark.parametrize(
    ("now_s", "seen_s", "keep_s", "kept"),
    [(20.0, 15.0, 10.0, True), (10.0, 5.0, 5.0, True), (10.0, 4.0, 5.0, False)],
)
def test_a_cell_is_kept_for_keep_s_after_it_was_seen(now_s, seen_s, keep_s, kept):
    """A cell in the blind zone is kept while now - seen <= keep_s (the bound
    included), then dropped."""
    # forget_48 (now + seen), _49 (<)
    mem = _memory([[4.0, 0.0]], now_s=seen_s)
    mem.forget(now_s, P, keep_s)
    assert len(mem.xy_m) == (1 if kept else 0)


# A held cell in view at 5 m (top 1.5 m; the lowest beam passes at 0.85 m there)
# on a surface at 0 m: 0.5 m before it the beam passes at 1.24 m, above that
# surface (not judged anew); on a surface at 1.5 m it would be judged anew.
HELD_XY = [5.0, 0.0]


@pytest.mark.parametrize(
    ("hiding", "base", "kept"),
    [
        ([[5.1, 0.0]], 0.0, True),  # shadowed, its surface before not seen: held
        ([[5.8, 0.0]], 0.0, False),  # the shadow-casting cell 0.8 m off: no shadow here
        ([[3.0, 0.0]], 0.0, False),  # one 2 m before it: no shadow here
        ([[5.0, -2.0]], 0.0, False),  # one 2 m beside it
        ([[5.1, 0.0]], 1.5, False),  # shadowed, but the surface before it is seen
        (np.empty((0, 2)), 0.0, False),  # no shadow-casting cell in this frame
        (None, 0.0, False),  # none given
    ],
)
def test_a_held_cell_in_view_is_kept_only_in_a_shadow_with_its_surface_before_unseen(
    hiding, base, kept
):
    """A held cell (a low object found in its own shadow) in view stays while
    the frame sees a shadow-casting cell within confirm_m of it and does not
    see the surface judged_before_m before it; otherwise the frame decides."""
    # forget_16 (or: no hiding cells), _20 / _22 (* 2, ** 3), _28 (confirm / confirm),
    # _37 (None: always held), _38 (judged & ~shadowed)
    mem = _memory([HELD_XY], top=[1.5], base=[base], held=np.array([True]))
    assert visible(np.array([5.0]), np.array([1.5]), P).all()
    mem.forget(0.0, P, 30.0, None if hiding is None else np.asarray(hiding, dtype=float))
    assert len(mem.xy_m) == (1 if kept else 0)


def test_a_held_cell_exactly_confirm_m_from_a_shadow_is_held():
    """The shadow-casting cell may be exactly confirm_m away."""
    # forget_27 (<)
    p = FieldParams(confirm_m=0.5)
    mem = _memory([HELD_XY], top=[1.5], base=[0.0], held=np.array([True]))
    mem.forget(0.0, p, 30.0, np.array([[5.5, 0.0]]))
    assert mem.xy_m.tolist() == [HELD_XY]


def test_only_held_cells_near_a_shadow_are_held_others_in_view_go():
    """Each held cell is judged by the shadow at its own place: one beside it
    2 m across does not hold it; a cell not held goes as soon as it is in view,
    even in a shadow."""
    # forget_14 (held | again), _25 (min over all held cells)
    mem = _memory(
        [[5.0, 0.0], [5.0, 2.0], [5.0, -1.0]],
        top=[1.5, 1.5, 1.5],
        base=[0.0, 0.0, 0.0],
        held=np.array([True, True, False]),
    )
    mem.forget(0.0, P, 30.0, np.array([[5.1, 0.0], [5.1, -1.0]]))
    assert mem.xy_m.tolist() == [[5.0, 0.0]]
    assert mem.held.tolist() == [True]


# ------------------------------------------------------------------ add
def test_added_cells_default_to_their_top_as_base_and_to_not_held():
    """add() without base_z_m records each cell's top as its base, without
    held records the cells as not held (bool); both given, they are kept."""
    # add_14 / _16 (base None), _15 (given base ignored), _19 / _21 / _23 (held None),
    # _22 / _24 (held not bool)
    mem = ObjectMemory()
    mem.add(np.array([[4.0, 0.0], [5.0, 1.0]]), np.array([0.3, 0.4]), 1.0)
    assert mem.base_z_m.tolist() == [0.3, 0.4]
    assert mem.held.dtype == bool and mem.held.tolist() == [False, False]
    assert mem.seen_s.tolist() == [1.0, 1.0]
    mem.add(np.array([[6.0, 0.0]]), np.array([0.5]), 2.0, np.array([0.1]), np.array([True]))
    assert mem.base_z_m.tolist() == [0.3, 0.4, 0.1]
    assert mem.held.dtype == bool and mem.held.tolist() == [False, False, True]
    mem.forget(2.0, P, 30.0, np.array([[6.0, 0.0]]))  # usable: held & visible works
    assert len(mem.xy_m) == 3

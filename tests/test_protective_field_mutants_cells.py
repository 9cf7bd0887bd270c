"""Tests written to kill mutants of safety/protective_field.py (object_cells and
judge) that survived mutation testing; each docstring names the rule, the
comment after it the mutants it kills.

Most scenes are synthetic cells rather than a ray-cast scan: returns placed in
chosen cells of the grid (0.25 m along the path from the front, 0.125 m
across it from ``-wide``), straight ahead (curvature 0, so arc coordinates are
body x and y), to pin one rule at a time.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from safety.protective_field import (
    NO_OBJECT_M,
    FieldParams,
    ObjectMemory,
    Verdict,
    judge,
    object_cells,
    protective_length_m,
    warning_length_m,
)

P = FieldParams()
# A sparse synthetic frame is judged as it is: the count of returns in the
# field (``min_returns``) has tests of its own (test_protective_field_blind.py).
SPARSE = FieldParams(min_returns=1)
S0, C, CA = P.front_x_m, P.cell_m, P.cell_across_m
WIDE = P.half_width_m + P.cell_across_m  # the field's cells reach this far across
ROW = 21  # the row of cells across from d = 0 to d = 0.125
G = P.surface_slope * P.cell_m  # the surface's rise allowed per cell


def s_of(i: int, p: FieldParams = P) -> float:
    """The centre along the path of cell column i."""
    return p.front_x_m + (i + 0.5) * p.cell_m


def d_of(j: int) -> float:
    """The centre across the path of cell row j."""
    return (j + 0.5) * CA - WIDE


def cell(i: int, z, row: int = ROW, n: int = 4, p: FieldParams = P) -> np.ndarray:
    """n returns inside cell (column i, row) at heights z (one or n values)."""
    x = p.front_x_m + (i + (np.arange(n) + 0.5) / n) * p.cell_m
    zs = np.broadcast_to(np.asarray(z, dtype=float), (n,))
    return np.column_stack([x, np.full(n, d_of(row)), zs])


def cells(columns, z, rows=(ROW,), n: int = 4, p: FieldParams = P) -> np.ndarray:
    """The same returns in each of these cells."""
    return np.vstack([cell(i, z, row, n, p) for i in columns for row in rows])


def ground(x0=2.6, x1=12.0, half=3.0, step=0.05, z=0.0) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(-half, half, step))
    return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])


def post(x, y, height=1.75, width=0.08, step=0.04) -> np.ndarray:
    """A thin upright post (its near face and top) standing on the ground at x."""
    ys = np.arange(y - width / 2, y + width / 2 - 1e-9, step)
    zs = np.arange(0.0, height, 0.1)
    face = np.array([(x, yy, zz) for yy in ys for zz in zs])
    top = np.array([(x + dx, yy, height) for yy in ys for dx in (0.04, 0.08, 0.12)])
    return np.vstack([face, top])


def behind_front(n=200) -> np.ndarray:
    """Returns off the machine itself (behind its front): never judged, and
    they count for no frame's ``min_returns``."""
    return np.column_stack([np.linspace(1.0, 2.0, n), np.zeros(n), np.full(n, 0.5)])


def rows_of(xy: np.ndarray) -> set[tuple[float, float]]:
    return {(round(float(x), 9), round(float(y), 9)) for x, y in xy}


# ------------------------------------------------------------------ the input
def test_a_float32_cloud_is_judged_as_its_values():
    """A LiDAR driver may deliver float32 points: they are judged as the
    values they are (in float64), not in float32 arithmetic. A post whose
    returns lie 1e-7 m right of the path's centre is in the cell right of it."""
    # object_cells_3 / _5 (no dtype=float: the cell across computed in float32)
    pts = np.vstack([ground(), post(3.5, 0.0)]).astype(np.float32)
    pts[len(ground()) :, 1] = np.float32(-1e-7)
    fv32 = judge(pts, 0.5, 0.0, P)
    fv64 = judge(pts.astype(np.float64), 0.5, 0.0, P)
    assert fv32.verdict is fv64.verdict is Verdict.WARNING
    assert rows_of(fv32.objects_xy_m) == rows_of(fv64.objects_xy_m) == {(s_of(4), d_of(20))}


@pytest.mark.parametrize("machine_returns", [0, 300])
def test_a_frame_with_one_return_ahead_keeps_the_remembered_surface(machine_returns):
    """One return ahead (with or without returns off the machine behind the
    front) is judged like any frame: the remembered surface where no side
    behind is in view is carried on."""
    # object_cells_7 (a single return: empty), _33 (a single one in the field: empty)
    pts = np.vstack([behind_front(machine_returns), cell(8, 0.0, n=1)])
    sample = np.array([[s_of(2), d_of(ROW)]])
    out = object_cells(pts, 0.0, 3.0, P, sample, np.array([0.4]))
    assert rows_of(out.surface_xy_m) == rows_of(sample)
    assert out.surface_z_m.tolist() == [0.4]


# ------------------------------------------------------------- the field's extent
@pytest.mark.parametrize(
    ("y", "row"), [(2.56, 41), (-2.56, 0), (2.45, 40), (-2.45, 1), (0.05, ROW)]
)
def test_an_object_at_the_field_s_side_edge_is_seen_in_its_own_cell(y, row):
    """The field's cells reach one cell (0.125 m) beyond its half width on each
    side; an object there is reported at its own cell's centre across."""
    # object_cells_21 (cells narrower), _44 (the outer rows folded inwards), _74
    # (row 0 folded into row 1), _480 / _481 / _482 (the cell's d), _490 / _491 (the
    # outer rows dropped)
    fv = judge(np.vstack([ground(), post(3.5, y)]), 0.5, 0.0, P)
    assert fv.verdict is Verdict.WARNING
    assert rows_of(fv.objects_xy_m) == {(s_of(4), d_of(row))}


def test_returns_behind_the_front_are_the_machine_itself():
    """Returns behind the front (the machine's own drum and frame, however
    tall) are no object, inside the field's width or not."""
    # object_cells_23 / _24 / _25 (a return behind the front let in)
    drum = np.vstack([post(x, y) for x in (1.6, 2.0, 2.4) for y in (-2.0, 0.0, 2.0)])
    assert judge(np.vstack([ground(), drum]), 0.5, 0.0, P).verdict is Verdict.CLEAR


def test_a_face_right_at_the_front_is_an_object():
    """A face standing exactly at the front (s = front) is inside the field:
    nothing at or after the front is dropped."""
    # object_cells_26 (s > front)
    plate = np.array(
        [(S0, y, z) for y in np.arange(-0.2, 0.2, 0.04) for z in np.arange(0, 1.7, 0.1)]
    )
    fv = judge(np.vstack([ground(), plate]), 0.5, 0.0, P)
    assert fv.verdict is Verdict.PROTECTIVE_STOP
    assert fv.object_distance_m == pytest.approx(0.5 * C)


def test_a_return_at_the_envelope_s_end_is_beyond_it():
    """The envelope ends at ``front + length + envelope_m``, open: a return
    exactly there is not seen. (A low object whose only surface beyond is a
    return there would otherwise cast a shadow on it and count as an object.)"""
    # object_cells_27 (s <= far)
    far = S0 + 5.0 + P.envelope_m
    pts = np.vstack([cells(range(19), 0.0), cell(19, 0.22), [[far, d_of(ROW), -0.5]]])
    assert len(object_cells(pts, 0.0, 5.0, P).s_m) == 0
    # Just short of the end it is seen, and the low object does cast its shadow on it.
    pts[-1, 0] = far - 0.01
    out = object_cells(pts, 0.0, 5.0, P)
    assert out.s_m.tolist() == [s_of(19)] and out.shadow.tolist() == [True]


def test_the_field_s_cells_across_are_half_open():
    """Across, the field's cells run from ``-wide`` (in the first cell) to
    ``+wide`` (beyond the last one kept): a face exactly at ``-wide`` is an
    object in the outermost right-hand cell, one exactly at ``+wide`` lies in
    no kept cell."""
    # object_cells_29 (|d| < wide), _76 (+wide folded inwards), _492 / _493 (a cell
    # beyond the outermost kept)
    right = np.array([(3.5, -WIDE, z) for z in np.arange(0, 1.7, 0.1)])
    fv = judge(np.vstack([ground(), right]), 0.5, 0.0, P)
    assert rows_of(fv.objects_xy_m) == {(s_of(4), d_of(0))}
    left = right * np.array([1.0, -1.0, 1.0])
    assert judge(np.vstack([ground(), left]), 0.5, 0.0, P).verdict is Verdict.CLEAR


def test_an_object_cell_centred_at_the_field_s_end_is_in_it():
    """The field ends at ``front + length``, closed: a cell centred there is
    reported."""
    # object_cells_487 (hs < front + length)
    length = s_of(12) - S0
    pts = np.vstack([cells(range(12), 0.0), cell(12, [0.0, 1.0, 1.0, 1.0, 1.0], n=5)])
    assert object_cells(pts, 0.0, length, P).s_m.tolist() == [s_of(12)]
    assert len(object_cells(pts, 0.0, length - 0.01, P).s_m) == 0


def test_the_trusted_surface_reaches_the_envelope_s_last_cell():
    """The surface a frame trusts is every cell it sees with a side behind in
    view, up to the envelope's last cell."""
    # object_cells_37 (the last cells folded into one)
    out = object_cells(cells(range(28), 0.0), 0.0, 3.0, P)
    assert max(out.surface_xy_m[:, 0]) == pytest.approx(s_of(27))


def test_a_return_just_short_of_the_envelope_s_end_keeps_a_cell_of_its_own():
    """With cells of 0.3 m the envelope's end can round onto a cell's edge: a
    return just short of it still gets the cell after that edge (the grid has
    room for it), it is not merged into the one before."""
    # object_cells_63 (the last cell folded into the one before)
    p = FieldParams(cell_m=0.3, front_x_m=3.1, envelope_m=3.0)
    far = p.front_x_m + 6.9 + p.envelope_m
    last = np.nextafter(far, 0.0)
    assert int((last - p.front_x_m) / p.cell_m) == int(np.ceil((far - p.front_x_m) / p.cell_m))
    pts = np.vstack([cells(range(33), 0.0, p=p), [[last, d_of(ROW), 0.0]] * 4])
    out = object_cells(pts, 0.0, 6.9, p)
    assert max(out.surface_xy_m[:, 0]) == pytest.approx(s_of(33, p))


# ------------------------------------------------------------ the remembered surface
def test_the_remembered_surface_is_carried_only_inside_the_looked_at_stretch():
    """A remembered surface sample in a cell with no side behind in view is
    carried on unchanged, from the front itself to the end of the grid; one
    behind the front, at or beyond the grid's end or at its edge across is
    forgotten."""
    # object_cells_216 / _217 / _218 (the front's end of the stretch), _219 / _221 /
    # _41 / _42 (its far end), _223 (its edge across), _220 / _244 / _246 (nothing or
    # the wrong samples carried)
    n_s = int(np.ceil((3.0 + P.envelope_m) / C)) + 1
    kept = [(s_of(0), d_of(ROW)), (S0, d_of(ROW)), (S0 + 28.4 * C, d_of(ROW))]
    dropped = [(2.4, d_of(ROW)), (S0 + n_s * C, d_of(ROW)), (S0 + 29.2 * C, d_of(ROW)), (3.0, WIDE)]
    samples = np.array(kept + dropped)
    out = object_cells(cells(range(5, 9), 0.0), 0.0, 3.0, P, samples, np.arange(len(samples)) + 0.5)
    trusted = {(s_of(i), d_of(ROW)) for i in (6, 7, 8)}
    assert rows_of(out.surface_xy_m) == trusted | rows_of(np.array(kept))
    assert sorted(out.surface_z_m.tolist())[-3:] == [0.5, 1.5, 2.5]


def crest_end(at=4, z=1.0):
    """A windrow's crest ending at cell column ``at`` seen from on the windrow:
    the cell's returns at the crest's height, the ground seen from the next
    column on, nothing before it."""
    return np.vstack([cell(at, z), cells(range(at + 1, at + 9), 0.0, rows=(20, 21, 22))])


@pytest.mark.parametrize(
    ("offset", "hidden"),
    [
        (None, False),
        ((0, 0), True),
        ((0, -1), True),
        ((0, 1), True),
        ((-1, 0), True),
        ((1, 0), True),
        ((0, 2), False),
        ((2, 0), False),
    ],
)
def test_the_remembered_surface_stands_in_for_the_unseen_side_behind(offset, hidden):
    """A crest's end seen from on the windrow has no side behind in view; the
    surface remembered in its cell, or in a neighbouring cell (along or
    across), is its reference there, and it is no object. A sample two cells
    away fills nothing: without one in or next to its cell the crest's end
    stands out of the ground ahead."""
    # object_cells_220 / _225 / _228 / _229 / _231 / _232 (the sample in the wrong
    # cell), _260 / _277 / _279 / _281 / _283 (the wrong neighbours), _264 / _266
    # (filled from anywhere)
    if offset is None:
        samples, zs = np.empty((0, 2)), np.empty(0)
    else:
        samples, zs = np.array([[s_of(4 + offset[1]), d_of(ROW + offset[0])]]), np.array([1.0])
    out = object_cells(crest_end(), 0.0, 3.0, P, samples, zs)
    assert out.s_m.tolist() == ([] if hidden else [s_of(4)])


def test_a_sample_is_its_cell_s_reference_as_it_is():
    """A remembered sample in the cell itself is used as it is (only a hole is
    filled from the neighbours): a crest's end 0.3 m above its own sample is an
    object, however high the sample beside it."""
    # object_cells_287 (every cell raised to its neighbours' highest)
    samples = np.array([[s_of(4), d_of(ROW)], [s_of(5), d_of(ROW)]])
    out = object_cells(crest_end(z=1.3), 0.0, 3.0, P, samples, np.array([1.0, 1.5]))
    assert out.s_m.tolist() == [s_of(4)]


def test_the_remembered_surface_is_no_reference_where_the_side_behind_is_seen():
    """Where the side behind a cell is in view, the remembered surface is no
    reference: a stale, higher memory does not hide a low object on ground
    seen all round."""
    # object_cells_295 (the remembered surface everywhere)
    pts = np.vstack([cells(range(12), 0.0), cell(5, 0.3)])
    samples = np.array([[s_of(i), d_of(ROW)] for i in range(12)])
    out = object_cells(pts, 0.0, 3.0, P, samples, np.full(12, 0.6))
    assert out.s_m.tolist() == [s_of(5)]


def test_judge_hands_the_remembered_surface_to_the_frame():
    """With a memory, the frame is judged against the surface the frame before
    trusted: a crest's end seen from on the windrow stays clear frame after
    frame."""
    # judge_45 (the remembered surface not passed on)
    mem = ObjectMemory()
    mem.surface_xy_m, mem.surface_z_m = np.array([[s_of(4), d_of(ROW)]]), np.array([1.0])
    pts = np.vstack([behind_front(), crest_end()])
    for t in (0.0, 0.1, 0.2):
        assert judge(pts, 0.5, 0.0, SPARSE, mem, t).verdict is Verdict.CLEAR
    assert (s_of(4), d_of(ROW)) in rows_of(mem.surface_xy_m)


# ------------------------------------------------------------- references along the path
def test_a_low_object_in_the_first_cell_is_judged_against_the_ground_ahead():
    """The first cell after the front has no side behind and, without a
    remembered surface, no other reference than the ground ahead: a 0.3 m bump
    there is an object, on ground below the machine's own level too."""
    # object_cells_256 / _259 / _261 (the grid's border as a remembered surface),
    # _61 (the first cell folded into the second)
    pts = np.vstack([cell(0, -0.2), cells(range(1, 10), -0.5, rows=(20, 21, 22))])
    out = object_cells(pts, 0.0, 3.0, P)
    assert out.s_m.tolist() == [s_of(0)]


def test_with_an_envelope_of_one_cell_only_the_neighbours_are_references():
    """``envelope_m`` of one cell: a cell's references are its neighbours along
    the path alone, so a plateau three cells long is no object."""
    # object_cells_102 (at least two cells)
    p = FieldParams(envelope_m=0.25)
    pts = np.vstack([cells((0, 1, 5, 6, 7), 0.0), cells((2, 3, 4), 0.4)])
    assert len(object_cells(pts, 0.0, 3.0, p).s_m) == 0
    assert len(object_cells(pts, 0.0, 3.0, FieldParams(envelope_m=0.5)).s_m) == 1


def test_the_neighbouring_cells_are_references():
    """The ground seen in the cells right behind and right ahead is a
    reference; with nothing else seen a 0.3 m bump between them stands out."""
    # object_cells_122 (the sliding minima from two cells on)
    pts = np.vstack([cell(3, 0.0), cell(4, 0.3), cell(5, 0.0)])
    assert object_cells(pts, 0.0, 3.0, P).s_m.tolist() == [s_of(4)]


@pytest.mark.parametrize(("reference", "is_object"), [(2, False), (1, True)])
def test_the_references_reach_exactly_the_envelope(reference, is_object):
    """A cell's reference looks ``envelope_m`` (16 cells) behind it, no further:
    ground 16 cells behind raises it by 16 times the slope allowance (0.8 m),
    ground 17 cells behind is no reference and the cell is judged by its own
    lowest return."""
    # object_cells_123 (14 cells), _124 (17 cells)
    pts = np.vstack([cell(reference, 0.0), cell(18, [0.0, 0.5, 0.5, 0.5, 0.5], n=5)])
    out = object_cells(pts, 0.0, 8.0, P)
    assert out.s_m.tolist() == ([s_of(18)] if is_object else [])


def test_the_slope_allowance_grows_with_the_distance_to_the_reference():
    """The surface may rise ``surface_slope`` per metre: ground seen two cells
    behind (or ahead) allows 2 x 0.05 m, so a 0.27 m bump beyond a one-cell gap
    is no object on either side."""
    # object_cells_130 (behind: falling), _132 (behind: g / k), _141 (ahead: g / k)
    last = np.vstack([cells(range(6), 0.0), cell(7, 0.27)])  # nothing ahead of it
    first = np.vstack([cell(2, 0.27), cells(range(4, 11), 0.0)])  # nothing behind it
    assert len(object_cells(last, 0.0, 3.0, P).s_m) == 0
    assert len(object_cells(first, 0.0, 3.0, P).s_m) == 0
    last[-4:, 2] = first[:4, 2] = 0.31
    assert object_cells(last, 0.0, 3.0, P).s_m.tolist() == [s_of(7)]
    assert object_cells(first, 0.0, 3.0, P).s_m.tolist() == [s_of(2)]


# ------------------------------------------------------------- what the frame trusts
def test_the_trusted_surface_is_the_seen_cells_with_a_side_behind():
    """The surface a frame hands on is the centres of the cells it sees with a
    side behind in view (not the first one seen, not the unseen ones), at
    their lowest return."""
    # object_cells_306 / _389 / _390 / _391 (which cells), _399 .. _408 (their centres)
    rows = (19, 20, 21, 22)
    out = object_cells(cells(range(10), 0.0, rows=rows), 0.0, 3.0, P)
    assert rows_of(out.surface_xy_m) == {(s_of(i), d_of(j)) for i in range(1, 10) for j in rows}
    assert len(out.surface_xy_m) == 9 * len(rows)
    assert out.surface_z_m.tolist() == [0.0] * (9 * len(rows))


def shadow_scene(height):
    """Ground up to column 13, a bump ``height`` high in column 14 (rows 20 to
    22), nothing seen for two columns, the ground again from column 17."""
    rows = (20, 21, 22)
    return np.vstack(
        [
            cells(range(14), 0.0, rows=rows),
            cells([14], height, rows=rows),
            cells(range(17, 26), 0.0, rows=rows),
        ]
    )


def test_a_cell_casting_a_shadow_is_reported_where_it_is():
    """A cell whose top hides the surface beyond it is reported (for the
    memory's held cells) at its own cell's centre."""
    # object_cells_429 / _434 / _435 / _436 (the hiding cells' centres)
    out = object_cells(shadow_scene(0.3), 0.0, 5.0, P)
    assert rows_of(out.hiding_xy_m) == {(s_of(14), d_of(j)) for j in (20, 21, 22)}


def test_a_low_object_in_its_own_shadow_counts_at_the_shadow_height():
    """A cell that hides the surface beyond it is an object at
    ``shadow_object_height_m`` (0.12 m) above the side behind, not
    ``min_object_height_m`` (0.2 m): 0.22 m high is enough."""
    # object_cells_354 (always min_object_height_m)
    out = object_cells(shadow_scene(0.22), 0.0, 5.0, P)
    assert out.s_m.tolist() == [s_of(14)] * 3
    assert out.shadow.tolist() == [True] * 3


def test_a_row_seen_alone_has_no_flank_allowance():
    """A cell whose neighbours across are both unseen spans no height across
    it: no flank allowance, a bump of 0.3 m with ``min_points`` returns on the
    ground is an object. The count of returns above is exactly
    ``min_points``."""
    # object_cells_343 / _346 / _352 (posinf: an allowance), _386 (more than min_points),
    # _440 (a single object cell dropped)
    pts = np.vstack([cells(range(10), 0.0), cell(5, 0.3, n=P.min_points)])
    assert object_cells(pts, 0.0, 3.0, P).s_m.tolist() == [s_of(5)]


def test_judging_a_sparse_frame_raises_no_floating_point_warning():
    """Unseen cells next to each other (inf - inf across the path) are part of
    every frame: judging one warns about nothing."""
    # object_cells_316 (errstate(invalid=None))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fv = judge(np.vstack([behind_front(), crest_end()]), 0.5, 0.0, SPARSE)
    assert fv.verdict is Verdict.WARNING


def test_a_return_exactly_at_the_threshold_is_not_above_it():
    """A return counts when it is *more* than the height threshold above the
    reference, at exactly the threshold it does not (binary-exact numbers:
    slope allowance 0.125 m per cell, height 0.25 m)."""
    # object_cells_368 (>=)
    p = FieldParams(surface_slope=0.5, min_object_height_m=0.25)
    pts = np.vstack([cells(range(10), 0.0), cell(5, 0.375)])
    assert len(object_cells(pts, 0.0, 3.0, p).s_m) == 0
    pts[-4:, 2] = 0.376
    assert object_cells(pts, 0.0, 3.0, p).s_m.tolist() == [s_of(5)]


@pytest.mark.parametrize(("face_z", "is_object"), [(P.face_m, False), (0.68, True)])
def test_a_vertical_face_needs_min_points_returns_more_than_face_m_up(face_z, is_object):
    """In a dip between higher ground (so no return is above the reference),
    ``min_points`` returns more than ``face_m`` above the cell's lowest are a
    vertical face, an object; exactly ``face_m`` above is none."""
    # object_cells_370 (>= face_m), _387 (more than min_points faces)
    pts = np.vstack(
        [cells([i for i in range(20) if i != 5], 0.45), cell(5, [0.0] + [face_z] * 4, n=5)]
    )
    out = object_cells(pts, 0.0, 3.0, P)
    assert out.s_m.tolist() == ([s_of(5)] if is_object else [])


# ------------------------------------------------------------------------ judge
def test_a_frame_of_exactly_min_returns_is_judged():
    """``min_returns`` returns are enough (fewer: FAULT)."""
    # judge_20 (<=)
    pts = cells(range(25), 0.0, rows=(20, 21), n=4)
    assert len(pts) == P.min_returns
    assert judge(pts, 0.5, 0.0, P).verdict is Verdict.CLEAR
    assert judge(pts[1:], 0.5, 0.0, P).verdict is Verdict.FAULT


def test_a_blind_frame_s_fault_verdict_reports_the_fields_and_nothing_seen():
    """FAULT (too few returns): no object (the distance is NO_OBJECT_M), the
    fields' lengths and curvature as for any frame, the returns counted."""
    # judge_22 .. _28, _37, _38 (its fields)
    fv = judge(np.zeros((150, 3)), 0.5, 0.1, P)
    assert fv.verdict is Verdict.FAULT
    assert fv.object_distance_m == NO_OBJECT_M
    assert fv.protective_length_m == protective_length_m(0.5, P)
    assert fv.warning_length_m == warning_length_m(0.5, P)
    assert fv.curvature_1pm == pytest.approx(0.2)
    assert (fv.object_cells, fv.remembered_cells, fv.returns) == (0, 0, 150)


def test_a_clear_verdict_reports_the_fields_and_the_cells_seen_beyond_them():
    """CLEAR: no object in the fields (the distance is NO_OBJECT_M), the
    fields' lengths, curvature and returns; with a memory the object cells
    seen beyond the warning field (the look-ahead the memory keeps) are
    reported, for the frame after."""
    # judge_127 .. _145 (its fields)
    pts = np.vstack([ground(), post(7.0, 0.0)])
    mem = ObjectMemory()
    judge(pts, 0.5, 0.02, P, mem, 0.0)
    fv = judge(pts, 0.5, 0.02, P, mem, 0.1)
    assert fv.verdict is Verdict.CLEAR
    assert fv.object_distance_m == NO_OBJECT_M
    assert fv.protective_length_m == protective_length_m(0.5, P)
    assert fv.warning_length_m == warning_length_m(0.5, P)
    assert fv.curvature_1pm == pytest.approx(0.04)
    assert (fv.object_cells, fv.remembered_cells, fv.returns) == (0, 0, len(pts))
    assert fv.objects_xy_m.shape[0] >= 1 and fv.objects_xy_m.shape[1] == 2
    assert np.all(fv.objects_xy_m[:, 0] > 6.5)


def test_an_object_verdict_reports_the_fields_and_the_cells():
    """STOP / WARNING: the nearest object's distance, the fields' lengths,
    curvature, the object cells' count (none remembered without a memory),
    the returns and the cells' places."""
    # judge_72 / _73 (remembered without a memory), _156 .. _171 (its fields)
    pts = np.vstack([ground(), post(3.2, 0.0)])
    fv = judge(pts, 0.5, 0.1, P)
    assert fv.verdict is Verdict.PROTECTIVE_STOP
    assert fv.object_distance_m == pytest.approx(s_of(1) - S0)  # on the arc: s < x
    assert fv.protective_length_m == protective_length_m(0.5, P)
    assert fv.warning_length_m == warning_length_m(0.5, P)
    assert fv.curvature_1pm == pytest.approx(0.2)
    assert fv.remembered_cells == 0 and fv.returns == len(pts)
    assert fv.object_cells == len(fv.objects_xy_m) >= 1
    assert fv.objects_xy_m.shape[1] == 2


@pytest.mark.parametrize(
    ("xy", "verdict"),
    [
        ((S0, 0.0), Verdict.PROTECTIVE_STOP),  # at the front
        ((S0 + 3.0, 0.0), Verdict.WARNING),  # at the warning field's end (3.0 m at 0.5 m/s)
        ((4.0, P.half_width_m), Verdict.WARNING),  # at its side edge
        ((2.2, 0.0), Verdict.CLEAR),  # behind the front
        ((S0 + 3.1, 0.0), Verdict.CLEAR),  # beyond the field
        ((4.0, P.half_width_m + 0.1), Verdict.CLEAR),  # beside it
    ],
)
def test_a_remembered_cell_counts_inside_the_fields_edges_included(xy, verdict):
    """A cell the memory keeps (in the blind zone) counts where it lies in the
    warning field, its edges included: from the front to the warning field's
    end, out to the half width."""
    # judge_97 / _98 (behind the front let in), _99 / _100 / _103 (edges), _121
    # (the field's end)
    assert warning_length_m(0.5, P) == 3.0
    mem = ObjectMemory()
    mem.add(np.array([xy]), np.array([0.3]), 0.0)
    fv = judge(ground(), 0.5, 0.0, P, mem, 0.1)
    assert fv.verdict is verdict
    if verdict is not Verdict.CLEAR:
        assert (fv.object_cells, fv.remembered_cells) == (1, 1)
        assert fv.object_distance_m == pytest.approx(xy[0] - S0)


@pytest.mark.parametrize(("seen_s", "verdict"), [(-30.0, Verdict.WARNING), (-30.5, Verdict.CLEAR)])
def test_without_a_time_the_frame_is_at_zero_and_keeps_cells_30_s(seen_s, verdict):
    """judge's defaults: the frame at t = 0 and a remembered cell kept for 30 s
    after it was seen (30 s: still kept)."""
    # judge_1 (now_s 1.0), judge_2 (keep_s 31.0)
    mem = ObjectMemory()
    mem.add(np.array([[4.0, 0.0]]), np.array([0.3]), seen_s)
    assert judge(ground(), 0.5, 0.0, P, mem).verdict is verdict


def test_the_memory_keeps_the_surface_under_each_object_cell():
    """The memory keeps each confirmed object cell with the surface under it
    (its reference), not its top: a post on the ground has its base near the
    ground."""
    # judge_113 (base None: the top)
    pts = np.vstack([ground(), post(4.0, 0.0)])
    mem = ObjectMemory()
    for i in range(P.min_sightings):
        judge(pts, 0.5, 0.0, P, mem, 0.1 * i)
    assert len(mem.xy_m) >= 1
    assert np.all(mem.top_z_m > 1.5)
    assert np.all(mem.base_z_m < 0.2)


def test_an_object_exactly_at_the_protective_length_stops():
    """The protective field includes its end: an object cell whose distance
    is exactly the protective length is a PROTECTIVE_STOP."""
    # judge_153 (dist < lp)
    p = FieldParams(min_length_m=s_of(4) - S0)  # 1.125 m, the 5th cell's centre
    pts = np.vstack([ground(), post(S0 + 4 * C + 0.05, 0.0)])
    fv = judge(pts, 0.0, 0.0, p)
    assert fv.protective_length_m == fv.object_distance_m == 1.125
    assert fv.verdict is Verdict.PROTECTIVE_STOP

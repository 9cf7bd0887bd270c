"""The protective field: what a safety laser scanner checks, on a 3D LiDAR frame.

Pure and deterministic: points in the body frame (x forward, y left, z up,
origin on the ground between the tracks under the drum) and the machine's
motion in, a verdict out. No clock, no I/O; the guard process
(guard/) does the wiring. A frame is first cut to the box that holds every
region the rules below look at (``region_box_m``; the guard cuts it in the
sensor frame, before the transform): a full VLP-32C frame is ~57 600
returns, of which a few thousand lie there, and the rest change no count
and no cell.

Geometry. The field lies ahead of the machine's front along the arc of the
commanded curvature (omega / V), as wide as the machine plus a margin each
side. Its length is the stopping distance at the current speed,
``v * t_react + v^2 / (2 * a_stop) + margin`` (never below ``min_length_m``);
the warning field continues beyond it (``warning_time_s`` of travel, at least
``warning_min_m``). Points are judged in arc coordinates: ``s`` along the
path from the front, ``d`` across it.

What counts as an object. The ground and the windrow being turned both run
*along* the path, while a person or a loader is a bump on whatever it stands
or lies on. In each column of cells along the path (0.25 m across) the
surface reference of a cell is the larger of the lowest return within
``envelope_m`` behind it and the lowest within ``envelope_m`` ahead of it (a
one-sided opening): a slope, a windrow's rising or falling end, a dip, all
give a reference at the surface itself, and only something that rises and
falls again within a few metres along the path (a person, a wheel, a
heap crossed sideways) stands above it. A cell with at least ``min_points``
returns more than ``min_object_height_m`` above its reference is an object;
single stray returns (dust) never are. Nor is a lone return the side
behind of the cells beyond it: a cell is that only with
``min_surface_points`` returns (a ring crossing the surface leaves several
in a cell; the drum's dust comes back from the air nearer than the surface,
one return here and there, and over a shadow it would lift the reference
of the low object hiding there). A cell
with ``min_points`` returns more than ``face_m`` above its own lowest
return is a vertical face (a person standing, a loader), whatever is seen
beyond it: a windrow's end rises over metres, never that steeply within
one cell.

Shadows. A cell whose top casts a shadow on the surface seen beyond it
(the ray over its top meets that surface at least ``min_shadow_m`` further,
and nothing is seen in most of that stretch) hides what lies right behind
it: the surface falls away there, out of sight. The side ahead is then no
reference for the cell (only the side behind and the frames before are),
and it is an object at ``shadow_object_height_m`` above that side. A person
lying on the ground casts such a shadow; the ground seen beyond it, raised
by the slope allowance over the shadow's length, would otherwise hide the
low object (the guard_hidden scenario). A windrow's face or crest seen from
before it casts none (the next ring meets it at about its height); the end
of the crest seen from on the windrow does, but rises over nothing behind.
The cell's top for this is its ``min_points``-th highest return, so a few
dust returns above a surface cast no shadow.

Blind zone. A LiDAR mounted high and tilted sees the ground only some metres
ahead of the front; a low object that was seen there is still there when it
enters the protective field unseen. ``ObjectMemory`` keeps object cells seen
in the frames before (with their top) and moves them with the machine's
measured motion while the lowest beam passes above their top (``visible``);
where the sensor sees them, the current frame alone decides. The surface
the frames before trusted is kept the same way, sample by sample, until a
frame trusts its cell anew (a cell between two rings keeps it). An object cell
also needs one near it in the frame before (``confirm_m``): noise and dust
that light up one frame are no object. And the memory carries out of view
only a cell at a place where ``min_sightings`` frames (in a row or not: a
low object far ahead is an object in some frames, not in others) saw an
object cell (``ObjectMemory.sightings``): at the blind zone's
edge nothing before a cell is in view, so its reference there is the
remembered surface alone, and a ring that just reaches a windrow's top can
make a cell of it an object for a frame or two as it passes out of view
(carried on, it would stop the machine on the windrow for nothing). A low
object the machine approaches is in view for metres before it passes out of
view, an object cell in dozens of frames.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from safety import stopping

NO_OBJECT_M = 40.95  # Guard_Status.ObjectDistance when nothing is in either field


class Verdict(enum.IntEnum):
    """Values of Guard_Status.GuardState (dbc/turner.dbc)."""

    CLEAR = 0
    WARNING = 1
    PROTECTIVE_STOP = 2
    FAULT = 3


@dataclass(frozen=True)
class FieldParams:
    reaction_time_s: float = 0.5
    decel_mps2: float = 0.8
    margin_m: float = 0.5
    min_length_m: float = 0.8
    half_width_m: float = 2.5  # machine outer width / 2 + margin
    front_x_m: float = 2.5  # the machine's front in the body frame
    warning_time_s: float = 4.0
    warning_min_m: float = 3.0
    min_object_height_m: float = 0.2
    min_points: int = 4
    min_surface_points: int = 2  # returns a cell needs to be the side behind of others
    face_m: float = 0.6  # returns this far above their cell's lowest: a vertical face
    cell_m: float = 0.25  # along the path
    cell_across_m: float = 0.125  # across it (a windrow's flank spans less height in one)
    confirm_m: float = 0.4  # an object cell needs one within this in the frame before
    min_sightings: int = 4  # frames that saw an object cell at a place before memory carries it
    sighting_keep_s: float = 3.0  # a place no frame saw an object cell at for this long: forgotten
    lookahead_m: float = 4.0  # objects are looked for (and remembered) this far beyond
    envelope_m: float = 4.0
    sensor_x_m: float = 2.2  # the LiDAR in the body frame ...
    sensor_z_m: float = 3.0
    beam_down_slope: float = 0.767  # ... and its lowest beam straight ahead: drop per metre
    surface_slope: float = 0.2  # the surface may rise or fall this much along the path
    max_flank_m: float = 0.4  # the most a cell's flank may add to the height threshold
    max_curvature_1pm: float = 0.5
    judged_before_m: float = (
        0.5  # a frame judges a held cell anew seeing the surface this far before
    )
    min_shadow_m: float = 0.3  # a cell's top hiding this much of the surface beyond: a shadow
    shadow_object_height_m: float = 0.12  # above the surface behind, for a cell that hides beyond
    min_returns: int = 200  # fewer finite returns in the field's region: blind (FAULT)
    sensor_y_m: float = 0.0  # the LiDAR's origin across, for its range to a return
    min_range_m: float = 0.3  # a return this near the sensor: its window is dirty or blocked
    blocked_share: float = 0.1  # more of the frame's finite returns that near: FAULT

    def __post_init__(self) -> None:
        for name in ("reaction_time_s", "decel_mps2", "min_length_m", "cell_m", "envelope_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.sighting_keep_s) and self.sighting_keep_s > 0):
            raise ValueError(
                f"sighting_keep_s must be finite and > 0, got {self.sighting_keep_s!r}"
            )
        if self.min_sightings < 2:
            raise ValueError(f"min_sightings must be >= 2 (confirmed), got {self.min_sightings!r}")
        if self.half_width_m <= 0 or self.min_points < 1 or self.margin_m < 0:
            raise ValueError("half_width_m must be > 0, min_points >= 1, margin_m >= 0")
        if not (math.isfinite(self.min_range_m) and self.min_range_m >= 0):
            raise ValueError(f"min_range_m must be finite and >= 0, got {self.min_range_m!r}")
        if not (0.0 <= self.blocked_share < 1.0):
            raise ValueError(f"blocked_share must be in [0, 1), got {self.blocked_share!r}")


def protective_length_m(speed_mps: float, p: FieldParams) -> float:
    """Stopping distance plus margin at this speed (the protective field's length;
    the PLC checks the reported length with the same function)."""
    return stopping.protective_length_m(
        speed_mps, p.reaction_time_s, p.decel_mps2, p.margin_m, p.min_length_m
    )


def warning_length_m(speed_mps: float, p: FieldParams) -> float:
    """Protective plus warning field, from the front."""
    v = abs(speed_mps) if math.isfinite(speed_mps) else 0.0
    return max(p.warning_min_m, protective_length_m(v, p) + v * p.warning_time_s)


def curvature_1pm(linear_mps: float, angular_radps: float, p: FieldParams) -> float:
    """The path's curvature the field follows (0 when nearly standing: a turn on
    the spot sweeps no field ahead), clamped to ``max_curvature_1pm``."""
    if not (math.isfinite(linear_mps) and math.isfinite(angular_radps)) or abs(linear_mps) < 0.05:
        return 0.0
    k = angular_radps / linear_mps
    return max(-p.max_curvature_1pm, min(p.max_curvature_1pm, k))


def field_half_width_m(p: FieldParams) -> float:
    """How far across a cell's centre may lie and the cell still count: every
    cell that reaches into the half width. One bound for the cells seen now and
    the cells remembered, so an object at the edge does not drop out of the
    field when it passes into the blind zone."""
    return p.half_width_m + 0.5 * p.cell_across_m


CROP_PAD_M = 0.01  # the crop's box is this much larger than the regions it holds


def region_box_m(k: float, length_m: float, p: FieldParams) -> tuple[float, float, float, float]:
    """The body-frame box (x_lo, x_hi, y_lo, y_hi) that holds every return a
    frame's judgement with a region ``length_m`` beyond the front looks at:
    ``object_cells``' region along the arc of curvature k (and the envelope
    beyond it), the straight corridor ``returns_in_field`` counts too, and the
    ball of ``min_range_m`` around the sensor (``returns_near_sensor``).
    Returns outside it change no count and no cell, so the frame is cut to it
    before any per-return arithmetic; ``CROP_PAD_M`` on every side keeps a
    return that rounding puts on a region's edge inside."""
    front = p.front_x_m
    far = front + length_m + p.envelope_m
    wide = p.half_width_m + p.cell_across_m  # object_cells' width, wider than the count's
    r_near = p.min_range_m
    xs = [front, front + length_m, p.sensor_x_m - r_near, p.sensor_x_m + r_near]
    ys = [-wide, wide, p.sensor_y_m - r_near, p.sensor_y_m + r_near]
    pad = CROP_PAD_M
    if abs(k) < 1e-6:
        xs.append(far)
    else:
        # The region is an annulus' sector about the turn centre (0, r): radii
        # r -+ wide, angles from front / r to far / r (arctan2 stops at pi).
        r = 1.0 / abs(k)
        t0, t1 = front / r, min(far / r, math.pi)
        angles = [t0, t1] + ([0.5 * math.pi] if t0 < 0.5 * math.pi < t1 else [])
        if t0 <= math.pi:
            for rho in (max(0.0, r - wide), r + wide):
                for th in angles:
                    y = r - rho * math.cos(th)
                    xs.append(rho * math.sin(th))
                    ys.append(y if k > 0 else -y)
        pad += 1e-9 * (r + wide + min(far, 10.0 * r))
    return min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad


@dataclass(frozen=True)
class FrameReturns:
    """A frame cut to ``region_box_m``: its rows, its finite returns (over the
    whole frame, for the blocked share) and the finite returns in the box
    (body frame, float64, in the frame's order)."""

    rows: int
    finite: int
    points_body_m: np.ndarray


def crop(points_body_m: np.ndarray, box: tuple[float, float, float, float]) -> FrameReturns:
    """A body-frame frame cut to ``box`` (``region_box_m``)."""
    pts = np.asarray(points_body_m, dtype=float).reshape(-1, 3)
    x_lo, x_hi, y_lo, y_hi = box
    x, y = pts[:, 0], pts[:, 1]
    fin = np.isfinite(pts).all(axis=1)
    keep = fin & (x >= x_lo) & (x <= x_hi) & (y >= y_lo) & (y <= y_hi)
    return FrameReturns(len(points_body_m), int(np.count_nonzero(fin)), pts[keep])


def arc_coordinates(xy: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """(s, d) of body-frame points on the arc of curvature k through the body
    origin, heading +x: s along it (arc length), d across it (+ left)."""
    x, y = xy[:, 0], xy[:, 1]
    if abs(k) < 1e-6:
        return x.copy(), y.copy()
    r = 1.0 / abs(k)
    ym = y if k > 0 else -y  # mirror a right turn onto a left one
    dx, dy = x, r - ym  # from the turn centre (0, r) to the point, seen rotated
    theta = np.arctan2(dx, dy)
    s = r * theta
    d = r - np.hypot(dx, dy)
    return s, (d if k > 0 else -d)


def from_arc(s: np.ndarray, d: np.ndarray, k: float) -> np.ndarray:
    """Body-frame (x, y) of arc coordinates (the inverse of ``arc_coordinates``)."""
    if abs(k) < 1e-6:
        return np.column_stack([s, d])
    r = 1.0 / abs(k)
    dm = d if k > 0 else -d
    theta = s / r
    rho = r - dm
    x = rho * np.sin(theta)
    y = r - rho * np.cos(theta)
    return np.column_stack([x, y if k > 0 else -y])


@dataclass
class FieldVerdict:
    verdict: Verdict
    object_distance_m: float  # nearest object in either field, from the front along the path
    protective_length_m: float
    warning_length_m: float
    curvature_1pm: float
    object_cells: int  # cells judged an object in this frame (either field)
    remembered_cells: int  # of which from the blind-zone memory
    returns: int  # rows in the frame, whatever they are
    objects_xy_m: np.ndarray = field(repr=False, default_factory=lambda: np.empty((0, 2)))
    field_returns: int = 0  # finite returns in the field's region (``returns_in_field``)
    near_returns: int = 0  # finite returns within ``min_range_m`` of the sensor


def returns_in_field(points_body_m: np.ndarray, k: float, length_m: float, p: FieldParams) -> int:
    """How many finite returns lie in the field's region: from the front to
    ``length_m`` beyond it (the warning field and the look-ahead), within the
    field's half width, along the path's arc or straight ahead. Only these
    show that the sensor sees where the machine goes; NaN rows, the machine
    itself behind the front and what lies beside or far beyond say nothing
    about it. Straight ahead counts too: on a tight curve the arc's corridor
    runs through the blind zone near the machine, where the sensor sees no
    ground by design (the blind-zone memory covers it), while the ground ahead
    is always in its view."""
    pts = np.asarray(points_body_m, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return 0
    return _in_field(pts, *arc_coordinates(pts[:, :2], k), length_m, p)


def _in_field(
    pts: np.ndarray, s: np.ndarray, d: np.ndarray, length_m: float, p: FieldParams
) -> int:
    """``returns_in_field`` of finite returns whose arc coordinates are known."""
    front, half = p.front_x_m, field_half_width_m(p)

    def corridor(s: np.ndarray, d: np.ndarray) -> np.ndarray:
        return (s >= front) & (s < front + length_m) & (np.abs(d) <= half)

    return int(np.count_nonzero(corridor(s, d) | corridor(pts[:, 0], pts[:, 1])))


def returns_near_sensor(points_body_m: np.ndarray, p: FieldParams) -> tuple[int, int]:
    """(finite returns, of which closer than ``min_range_m`` to the sensor's
    origin): mud or a cover on the window returns right in front of it."""
    pts = np.asarray(points_body_m, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    return len(pts), _near(pts, p)


def _near(pts: np.ndarray, p: FieldParams) -> int:
    """Of these finite returns, how many lie within ``min_range_m`` of the sensor
    (the rule on those within that of it along x, the same numbers row by row)."""
    pts = pts[np.abs(pts[:, 0] - p.sensor_x_m) <= p.min_range_m + CROP_PAD_M]
    rel = pts - np.array([p.sensor_x_m, p.sensor_y_m, p.sensor_z_m])
    return int(np.count_nonzero((rel * rel).sum(axis=1) < p.min_range_m * p.min_range_m))


def blocked(finite: int, near: int, p: FieldParams) -> bool:
    """More than ``blocked_share`` of the finite returns right at the window."""
    return near > p.blocked_share * finite


def visible(x_m: np.ndarray, top_z_m: np.ndarray, p: FieldParams) -> np.ndarray:
    """True where the lowest beam passes below an object's top at x: the
    current frame sees it (or its absence) there."""
    beam_z = p.sensor_z_m - (np.asarray(x_m) - p.sensor_x_m) * p.beam_down_slope
    return np.asarray(top_z_m) > beam_z + 0.1


@dataclass
class Cells:
    """One frame's judgement: object cells (arc s, d and top z) and the surface
    it trusts (body x, y, z: cells with a reference from behind or remembered)."""

    s_m: np.ndarray
    d_m: np.ndarray
    top_z_m: np.ndarray
    surface_xy_m: np.ndarray
    surface_z_m: np.ndarray
    base_z_m: np.ndarray = field(default_factory=lambda: np.empty(0))  # the surface under each
    shadow: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))  # hides beyond
    hiding_xy_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # all such cells

    @classmethod
    def empty(cls) -> Cells:
        return cls(np.empty(0), np.empty(0), np.empty(0), np.empty((0, 2)), np.empty(0))


def hides_beyond(
    low_z_m: np.ndarray, top_z_m: np.ndarray, s0_m: float, p: FieldParams
) -> np.ndarray:
    """Per cell (rows across, columns along the path from ``s0_m``; lowest and
    top return, inf / -inf where none): True where the cell's top casts a
    shadow of at least ``min_shadow_m`` on the next surface seen beyond it
    along the path, and at least half of that shadow is unseen."""
    n_s = low_z_m.shape[1]
    c = p.cell_m
    seen = np.isfinite(low_z_m)
    i = np.arange(n_s)
    idx = np.where(seen, i[None, :], n_s)
    nearest = np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]
    nxt = np.full_like(idx, n_s)
    nxt[:, :-1] = nearest[:, 1:]  # the next seen cell along the path
    beyond = nxt < n_s
    gap_m = (nxt - i[None, :] - 1) * c
    z_next = np.take_along_axis(low_z_m, np.minimum(nxt, n_s - 1), axis=1)
    x_far = np.maximum(s0_m + (i + 1) * c - p.sensor_x_m, 0.1)[None, :]
    with np.errstate(invalid="ignore"):
        # The ray from the sensor over the top meets the height z_next this far on.
        over = np.maximum(p.sensor_z_m - top_z_m, 0.1)
        shadow_m = x_far * ((p.sensor_z_m - z_next) / over - 1.0)
        shadow_m = np.where(seen & beyond & np.isfinite(top_z_m), shadow_m, 0.0)
    return (shadow_m >= p.min_shadow_m) & (gap_m + c >= 0.5 * shadow_m)


def _kth_highest(z: np.ndarray, cell: np.ndarray, n: int, k: int) -> np.ndarray:
    """Per cell the k-th highest of its values (-inf with fewer than k).
    Sorted by value, then stably by cell (a radix sort while the cells fit in
    16 bits): the order of a cell's values up to equal ones (0.0 and -0.0
    among them, which nothing downstream tells apart)."""
    counts = np.bincount(cell, minlength=n)
    ok = counts >= k
    out = np.full(n, -np.inf)
    if not ok.any():
        return out
    mine = ok[cell]  # only the values of cells that have k
    z, cell = z[mine], cell[mine]
    counts = np.where(ok, counts, 0)
    by_z = np.argsort(z)
    key = cell.astype(np.uint16) if n <= 1 << 16 else cell
    order = by_z[np.argsort(key[by_z], kind="stable")]
    end = np.cumsum(counts)
    out[ok] = z[order][end[ok] - k]
    return out


def _sliding_minima(
    low: np.ndarray, w: int, g: float, low_behind: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per cell (rows across, columns along the path) the lowest of
    ``low_behind[j] + g * |i - j|`` over the ``w`` cells behind it and of
    ``low[j] + g * |i - j|`` over the ``w`` ahead of it (inf where none):
    one-sided sliding minima along the path (``low_behind`` defaults to
    ``low``). Worked along the path as rows (contiguous blocks)."""
    lt = np.ascontiguousarray(low.T)
    lb = lt if low_behind is None else np.ascontiguousarray(low_behind.T)
    n_s = len(lt)
    behind, ahead, tmp = np.full_like(lt, np.inf), np.full_like(lt, np.inf), np.empty_like(lt)
    for k_shift in range(1, min(w, n_s - 1) + 1):
        t = tmp[: n_s - k_shift]
        np.add(lb[:-k_shift], g * k_shift, out=t)
        np.minimum(behind[k_shift:], t, out=behind[k_shift:])
        np.add(lt[k_shift:], g * k_shift, out=t)
        np.minimum(ahead[:-k_shift], t, out=ahead[:-k_shift])
    return np.ascontiguousarray(behind.T), np.ascontiguousarray(ahead.T)


def object_cells(
    points_body_m: np.ndarray,
    k: float,
    length_m: float,
    p: FieldParams,
    surface_xy_m: np.ndarray | None = None,
    surface_z_m: np.ndarray | None = None,
) -> Cells:
    """The object cells within ``length_m`` ahead of the front and the field's
    width (see the module doc). ``surface_*``: the surface the frame before
    trusted (moved to this pose); it stands in for the side behind a cell
    that the sensor cannot see (a windrow's end seen from on the windrow)."""
    pts = np.asarray(points_body_m, dtype=float)
    if len(pts) == 0:
        return Cells.empty()
    s, d = arc_coordinates(pts[:, :2], k)
    return _object_cells(s, d, pts[:, 2], k, length_m, p, surface_xy_m, surface_z_m)


def _object_cells(
    s: np.ndarray,
    d: np.ndarray,
    z: np.ndarray,
    k: float,
    length_m: float,
    p: FieldParams,
    surface_xy_m: np.ndarray | None = None,
    surface_z_m: np.ndarray | None = None,
) -> Cells:
    """``object_cells`` of returns whose arc coordinates (s, d) are known."""
    front = p.front_x_m
    far = front + length_m + p.envelope_m  # the envelope looks beyond the field
    wide = p.half_width_m + p.cell_across_m
    # Nothing behind the front: the machine itself is there.
    roi = (s >= front) & (s < far) & (np.abs(d) <= wide) & np.isfinite(z)
    s, d, z = s[roi], d[roi], z[roi]
    if len(s) == 0:
        return Cells.empty()
    c, ca = p.cell_m, p.cell_across_m
    s0 = front
    n_s = int(math.ceil((far - s0) / c)) + 1
    n_d = int(math.ceil(2 * wide / ca)) + 1
    i_s = np.clip(((s - s0) / c).astype(np.int64), 0, n_s - 1)
    i_d = np.clip(((d + wide) / ca).astype(np.int64), 0, n_d - 1)
    cell = i_d * n_s + i_s  # columns along the path are contiguous
    low = np.full(n_s * n_d, np.inf)
    np.minimum.at(low, cell, z)
    low = low.reshape(n_d, n_s)
    # A cell is the side behind of the cells beyond it only with
    # ``min_surface_points`` returns: the drum's dust comes back from the air
    # between the sensor and the surface, nearer than it, one return here and
    # there, and over a shadow it would lift the low object's reference.
    n_ret = np.bincount(cell, minlength=n_s * n_d).reshape(n_d, n_s)
    low_behind = np.where(n_ret >= p.min_surface_points, low, np.inf)
    w = max(1, int(round(p.envelope_m / c)))
    g = p.surface_slope * c  # the surface may rise or fall this much per cell
    behind, ahead = _sliding_minima(low, w, g, low_behind)
    # What lies beyond a cell's shadow is no reference for the cell.
    top_k = _kth_highest(z, cell, n_s * n_d, p.min_points).reshape(n_d, n_s)
    hides = hides_beyond(low, top_k, s0, p)
    ahead = np.where(hides, np.inf, ahead)
    ref = np.maximum(
        np.where(np.isfinite(behind), behind, -np.inf), np.where(np.isfinite(ahead), ahead, -np.inf)
    )
    seen_behind = np.isfinite(behind)
    trusted = seen_behind & np.isfinite(low)
    known = np.full(n_s * n_d, -np.inf)
    carried_xy, carried_z = np.empty((0, 2)), np.empty(0)
    if surface_xy_m is not None and len(surface_xy_m):
        ks, kd = arc_coordinates(surface_xy_m, k)
        inside = (ks >= s0) & (ks < s0 + n_s * c) & (np.abs(kd) < wide)
        ki = ((kd[inside] + wide) / ca).astype(np.int64) * n_s + ((ks[inside] - s0) / c).astype(
            np.int64
        )
        np.maximum.at(known, ki, surface_z_m[inside])
        # A remembered sample is carried on, unchanged, until this frame
        # trusts its cell anew (never re-derived from itself: it cannot
        # creep); a cell between two rings, with no return of its own, keeps it.
        keep = np.zeros(len(ks), dtype=bool)
        keep[np.flatnonzero(inside)] = ~trusted.ravel()[ki]
        carried_xy, carried_z = surface_xy_m[keep], surface_z_m[keep]
    known = known.reshape(n_d, n_s)
    # Fill a hole in the remembered surface from its neighbours (the cells of
    # two frames do not line up).
    pad = np.full((n_d + 2, n_s + 2), -np.inf)
    pad[1:-1, 1:-1] = known
    around = pad[:n_d, :n_s].copy()
    for i in range(3):
        for j in range(3):
            np.maximum(around, pad[i : i + n_d, j : j + n_s], out=around)
    known = np.where(np.isfinite(known), known, around)
    # The remembered surface stands in only for a side behind that is not seen.
    ref = np.where(seen_behind, ref, np.maximum(ref, known))
    ref = np.where(np.isfinite(ref), ref, low)  # a lone cell: its own lowest return
    # A cell on a flank (a windrow's side) spans a height across it: allow the
    # smaller of the steps to its neighbours across the path.
    with np.errstate(invalid="ignore"):
        step = np.abs(np.diff(low, axis=0))
    up = np.vstack([step, np.full((1, n_s), np.nan)])
    down = np.vstack([np.full((1, n_s), np.nan), step])
    allow = np.fmin(up, down)  # >= 0, inf or NaN: those allow nothing
    allow = np.where(np.isfinite(allow), allow, 0.0)
    # A cell that hides the surface beyond it stands out of it: a lower rise
    # over the side behind makes it an object.
    height = np.where(hides, p.shadow_object_height_m, p.min_object_height_m)
    threshold = ref + height + np.minimum(allow, p.max_flank_m)
    above = z > threshold.ravel()[cell]
    # A vertical face (a person standing, a loader) stands out in its own cell
    # even where nothing beyond it is seen to show its far side.
    face = z > low.ravel()[cell] + p.face_m
    counts = np.bincount(cell[above], minlength=n_s * n_d)
    faces = np.bincount(cell[face], minlength=n_s * n_d)
    is_object = (counts >= p.min_points) | (faces >= p.min_points)
    ti = np.flatnonzero(trusted.ravel() & ~is_object)  # an object is no surface
    surface_xy = from_arc(s0 + (ti % n_s + 0.5) * c, (ti // n_s + 0.5) * ca - wide, k)
    # What this frame saw, never more: the lowest return bounds the surface.
    surface_z = np.minimum(ref, low).ravel()[ti]
    surface_xy = np.vstack([surface_xy, carried_xy])
    surface_z = np.concatenate([surface_z, carried_z])
    hi = np.flatnonzero(hides.ravel())
    hiding_xy = from_arc(s0 + (hi % n_s + 0.5) * c, (hi // n_s + 0.5) * ca - wide, k)
    hit = np.flatnonzero(is_object)
    if len(hit) == 0:
        empty = np.empty(0)
        return Cells(empty, empty, empty, surface_xy, surface_z, hiding_xy_m=hiding_xy)
    top = np.full(n_s * n_d, -np.inf)
    np.maximum.at(top, cell[above | face], z[above | face])
    hs = s0 + (hit % n_s + 0.5) * c
    hd = (hit // n_s + 0.5) * ca - wide
    keep = (hs >= front) & (hs <= front + length_m) & (np.abs(hd) <= field_half_width_m(p))
    base = ref.ravel()[hit][keep]
    shadow = hides.ravel()[hit][keep]
    return Cells(hs[keep], hd[keep], top[hit][keep], surface_xy, surface_z, base, shadow, hiding_xy)


@dataclass
class ObjectMemory:
    """What the frames before saw: object cells (body-frame x, y) kept while
    the sensor cannot see them, and the last frame's unconfirmed cells."""

    xy_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    top_z_m: np.ndarray = field(default_factory=lambda: np.empty(0))
    seen_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    base_z_m: np.ndarray = field(default_factory=lambda: np.empty(0))  # the surface under each
    held: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))  # a low object
    candidates_xy_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    places_xy_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))  # sightings ...
    places_n: np.ndarray = field(
        default_factory=lambda: np.empty(0, dtype=np.int64)
    )  # ... how many
    places_s: np.ndarray = field(default_factory=lambda: np.empty(0))  # ... the latest when
    surface_xy_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    surface_z_m: np.ndarray = field(default_factory=lambda: np.empty(0))

    def move(self, linear_mps: float, angular_radps: float, dt_s: float) -> None:
        """Carry the cells with the machine's motion over dt (they stay in the
        world, the body moves): the body advances by V dt and turns by omega dt."""
        if not math.isfinite(dt_s):
            # The frames' times are broken: moving by it would lose every place.
            raise ValueError(f"dt_s must be finite, got {dt_s!r}")
        if dt_s <= 0 or not (math.isfinite(linear_mps) and math.isfinite(angular_radps)):
            return
        dyaw = angular_radps * dt_s
        if abs(dyaw) < 1e-9:
            dx, dy = linear_mps * dt_s, 0.0
        else:
            r = linear_mps / angular_radps
            dx, dy = r * math.sin(dyaw), r * (1.0 - math.cos(dyaw))
        c, s = math.cos(dyaw), math.sin(dyaw)

        def moved(xy: np.ndarray) -> np.ndarray:
            px, py = xy[:, 0] - dx, xy[:, 1] - dy
            return np.column_stack([c * px + s * py, -s * px + c * py])

        if len(self.xy_m):
            self.xy_m = moved(self.xy_m)
        if len(self.candidates_xy_m):
            self.candidates_xy_m = moved(self.candidates_xy_m)
        if len(self.places_xy_m):
            self.places_xy_m = moved(self.places_xy_m)
        if len(self.surface_xy_m):
            self.surface_xy_m = moved(self.surface_xy_m)

    def confirm(self, xy_m: np.ndarray, radius_m: float) -> np.ndarray:
        """Which of this frame's cells the frame before saw too (within radius);
        this frame's become the next one's candidates."""
        cand, self.candidates_xy_m = self.candidates_xy_m, xy_m
        if len(xy_m) == 0 or len(cand) == 0:
            return np.zeros(len(xy_m), dtype=bool)
        d2 = ((xy_m[:, None, :] - cand[None, :, :]) ** 2).sum(axis=2)
        return d2.min(axis=1) <= radius_m * radius_m

    def sightings(self, xy_m: np.ndarray, now_s: float, p: FieldParams) -> np.ndarray:
        """Per cell of this frame, how many frames have seen an object cell at
        its place (within ``confirm_m``, in a row or not; 1: this frame only).
        Each cell takes over the places it is near; a place is forgotten once
        behind the front or when no frame saw one there for ``sighting_keep_s``
        (which also bounds the work: places near each other merge)."""
        radius_m = p.confirm_m
        n = np.ones(len(xy_m), dtype=np.int64)
        old_xy, old_n, old_s = self.places_xy_m, self.places_n, self.places_s
        live = (old_xy[:, 0] >= p.front_x_m - 0.5) & (now_s - old_s <= p.sighting_keep_s)
        old_xy, old_n, old_s = old_xy[live], old_n[live], old_s[live]
        keep = np.ones(len(old_xy), dtype=bool)
        if len(xy_m) and len(old_xy):
            d2 = ((xy_m[:, None, :] - old_xy[None, :, :]) ** 2).sum(axis=2)
            near = d2 <= radius_m * radius_m
            n += np.where(near, old_n[None, :], 0).max(axis=1)
            keep &= ~near.any(axis=0)
        self.places_xy_m = np.vstack([old_xy[keep], xy_m])
        self.places_n = np.concatenate([old_n[keep], n])
        self.places_s = np.concatenate([old_s[keep], np.full(len(xy_m), now_s)])
        return n

    def forget(
        self, now_s: float, p: FieldParams, keep_s: float, hiding_xy_m: np.ndarray | None = None
    ) -> None:
        """Drop what the sensor can see again (the current frame decides there),
        what fell behind the front, and what is older than keep_s. A ``held``
        cell (a low object found in its own shadow) in view is kept while the
        frame still sees a shadow-casting cell at its place (``hiding_xy_m``)
        unless it sees the surface ``judged_before_m`` before it: at the edge
        of the view only the object's far part is seen, and its near part
        looks like the surface behind it."""
        if len(self.xy_m) == 0:
            return
        x = self.xy_m[:, 0]
        again = visible(x, self.top_z_m, p)
        held = np.flatnonzero(self.held & again)
        if len(held) and hiding_xy_m is not None and len(hiding_xy_m):
            d2 = ((self.xy_m[held, None, :] - hiding_xy_m[None, :, :]) ** 2).sum(axis=2)
            shadowed = d2.min(axis=1) <= p.confirm_m * p.confirm_m
            judged = visible(x[held] - p.judged_before_m, self.base_z_m[held], p)
            again[held] = judged | ~shadowed
        keep = (x >= p.front_x_m - 0.5) & ~again
        keep &= now_s - self.seen_s <= keep_s
        self.xy_m, self.top_z_m, self.seen_s, self.base_z_m, self.held = (
            self.xy_m[keep],
            self.top_z_m[keep],
            self.seen_s[keep],
            self.base_z_m[keep],
            self.held[keep],
        )

    def add(
        self,
        seen_xy_m: np.ndarray,
        top_z_m: np.ndarray,
        now_s: float,
        base_z_m: np.ndarray | None = None,
        held: np.ndarray | None = None,
        carry: np.ndarray | None = None,
    ) -> None:
        """Object cells seen now; ``base_z_m`` the surface under them (default
        their top), ``held`` which are low objects in their own shadow, ``carry``
        which to keep (default all; the others are judged in this frame only)."""
        base_z_m = top_z_m if base_z_m is None else base_z_m
        held = np.zeros(len(seen_xy_m), bool) if held is None else held
        if carry is not None:
            seen_xy_m, top_z_m = seen_xy_m[carry], top_z_m[carry]
            base_z_m, held = base_z_m[carry], held[carry]
        n = len(seen_xy_m)
        self.xy_m = np.vstack([self.xy_m, seen_xy_m])
        self.top_z_m = np.concatenate([self.top_z_m, top_z_m])
        self.seen_s = np.concatenate([self.seen_s, np.full(n, now_s)])
        self.base_z_m = np.concatenate([self.base_z_m, base_z_m])
        self.held = np.concatenate([self.held, held])


def judge(
    points_body_m: np.ndarray,
    linear_mps: float,
    angular_radps: float,
    p: FieldParams,
    memory: ObjectMemory | None = None,
    now_s: float = 0.0,
    keep_s: float = 30.0,
) -> FieldVerdict:
    """One frame's verdict. ``linear_mps`` sets the length (use the larger of
    the commanded and the measured speed), ``angular_radps / linear_mps`` the
    curvature. With a ``memory`` (already moved to this frame's pose) an
    object cell counts only if the frame before had one near it, and object
    cells in the blind zone from earlier frames count too."""
    k = curvature_1pm(linear_mps, angular_radps, p)
    box = region_box_m(k, warning_length_m(linear_mps, p) + p.lookahead_m, p)
    return judge_returns(
        crop(points_body_m, box), linear_mps, angular_radps, p, memory, now_s, keep_s
    )


def judge_returns(
    frame: FrameReturns,
    linear_mps: float,
    angular_radps: float,
    p: FieldParams,
    memory: ObjectMemory | None = None,
    now_s: float = 0.0,
    keep_s: float = 30.0,
) -> FieldVerdict:
    """``judge`` of a frame already cut to ``region_box_m`` (of this motion's
    curvature and warning length plus the look-ahead): the same verdict as
    judging the whole frame, since the returns left out are in no region."""
    n = frame.rows
    k = curvature_1pm(linear_mps, angular_radps, p)
    lp, lw = protective_length_m(linear_mps, p), warning_length_m(linear_mps, p)
    pts = frame.points_body_m
    s, d = arc_coordinates(pts[:, :2], k)
    n_field = _in_field(pts, s, d, lw + p.lookahead_m, p)
    finite, n_near = frame.finite, _near(pts, p)
    # A blind sensor (too few returns where the machine goes, or a dirty
    # window), or a speed that is no number (the lengths would take it as
    # standing: the shortest fields, the unsafe side): the field cannot be judged.
    if (
        n_field < p.min_returns
        or blocked(finite, n_near, p)
        or not (math.isfinite(linear_mps) and math.isfinite(angular_radps))
    ):
        return FieldVerdict(
            Verdict.FAULT, NO_OBJECT_M, lp, lw, k, 0, 0, n, np.empty((0, 2)), n_field, n_near
        )
    if memory is not None:
        # Beyond the warning field too: what is seen there now may be in the
        # blind zone when it reaches the field.
        cells = _object_cells(
            s, d, pts[:, 2], k, lw + p.lookahead_m, p, memory.surface_xy_m, memory.surface_z_m
        )
        memory.surface_xy_m, memory.surface_z_m = cells.surface_xy_m, cells.surface_z_m
    elif len(pts):
        cells = _object_cells(s, d, pts[:, 2], k, lw, p)
    else:
        cells = Cells.empty()
    hs, hd, top, base, shadow = cells.s_m, cells.d_m, cells.top_z_m, cells.base_z_m, cells.shadow
    seen_xy = from_arc(hs, hd, k)
    remembered = 0
    if memory is not None:
        # Two frames in a row: a cell of noise or dust in one frame is no object.
        ok = memory.confirm(seen_xy, p.confirm_m)
        seen_n = memory.sightings(seen_xy, now_s, p)
        hs, hd, top, seen_xy = hs[ok], hd[ok], top[ok], seen_xy[ok]
        base, held, seen_n = base[ok], shadow[ok], seen_n[ok]
        memory.forget(now_s, p, keep_s, cells.hiding_xy_m)
        old = memory.xy_m
        if len(old):
            os_, od = arc_coordinates(old, k)
            inside = (
                (os_ >= p.front_x_m)
                & (os_ <= p.front_x_m + lw)
                & (np.abs(od) <= field_half_width_m(p))
            )
            remembered = int(inside.sum())
            hs = np.concatenate([hs, os_[inside]])
            hd = np.concatenate([hd, od[inside]])
        # Out of view only what ``min_sightings`` frames saw at its place: at
        # the blind zone's edge a cell's side behind is never in view, and a
        # ring that just reaches a windrow's top can make it an object for a
        # frame or two before it passes out of view (then it would be carried on).
        memory.add(seen_xy, top, now_s, base, held, seen_n >= p.min_sightings)
        in_field = hs <= p.front_x_m + lw
        hs, hd = hs[in_field], hd[in_field]
    if len(hs) == 0:
        return FieldVerdict(
            Verdict.CLEAR, NO_OBJECT_M, lp, lw, k, 0, 0, n, seen_xy, n_field, n_near
        )
    dist = float(np.min(hs)) - p.front_x_m
    verdict = Verdict.PROTECTIVE_STOP if dist <= lp else Verdict.WARNING
    return FieldVerdict(
        verdict,
        max(0.0, min(dist, NO_OBJECT_M)),
        lp,
        lw,
        k,
        len(hs),
        remembered,
        n,
        seen_xy,
        n_field,
        n_near,
    )

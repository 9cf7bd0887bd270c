"""The guard's fast path gives the verdicts of the code it replaced, bit for bit.

safety/protective_field.py's ``judge`` cuts a frame to the box of the field's
regions (``region_box_m``) before any per-return work, and guard/node.py's
``GuardNode.on_frame`` cuts it in the sensor frame before the transform to
the body frame. Below is the judge as it was before that (whole frames,
every rule counting over all returns; copied unchanged but for the ``ref_``
names and the rules changed since in both: a lone return is no side behind,
a remembered surface sample is kept until its cell is trusted anew), and the
node's frame path as it was; both run on the same frames
and every field of every verdict, the object places and the blind-zone
memory after each frame must be equal: caster frames of the demo plant with
a person standing, a person lying, a wheel loader, dust, NaN rows, a dirty
window, sparse frames, float32 frames, straight and curved fields; and
synthetic clouds with returns on the regions' very edges (hypothesis).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from guard.node import GuardNode, Motion
from safety.protective_field import (
    NO_OBJECT_M,
    Cells,
    FieldParams,
    FieldVerdict,
    ObjectMemory,
    Verdict,
    blocked,
    crop,
    curvature_1pm,
    field_half_width_m,
    judge,
    protective_length_m,
    region_box_m,
    warning_length_m,
)
from siteconf.config import SiteConfig

# -- the judge as it was (reference) ------------------------------------------------------


def ref_arc_coordinates(xy: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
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


def ref_from_arc(s: np.ndarray, d: np.ndarray, k: float) -> np.ndarray:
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


def ref_returns_in_field(
    points_body_m: np.ndarray, k: float, length_m: float, p: FieldParams
) -> int:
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
    front, half = p.front_x_m, field_half_width_m(p)

    def corridor(s: np.ndarray, d: np.ndarray) -> np.ndarray:
        return (s >= front) & (s < front + length_m) & (np.abs(d) <= half)

    on_path = corridor(*ref_arc_coordinates(pts[:, :2], k))
    return int((on_path | corridor(pts[:, 0], pts[:, 1])).sum())


def ref_returns_near_sensor(points_body_m: np.ndarray, p: FieldParams) -> tuple[int, int]:
    """(finite returns, of which closer than ``min_range_m`` to the sensor's
    origin): mud or a cover on the window returns right in front of it."""
    pts = np.asarray(points_body_m, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    rel = pts - np.array([p.sensor_x_m, p.sensor_y_m, p.sensor_z_m])
    near = (rel * rel).sum(axis=1) < p.min_range_m * p.min_range_m
    return len(pts), int(near.sum())


def ref_hides_beyond(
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


def ref_kth_highest(z: np.ndarray, cell: np.ndarray, n: int, k: int) -> np.ndarray:
    """Per cell the k-th highest of its values (-inf with fewer than k)."""
    order = np.lexsort((z, cell))
    counts = np.bincount(cell, minlength=n)
    end = np.cumsum(counts)
    out = np.full(n, -np.inf)
    ok = counts >= k
    out[ok] = z[order][end[ok] - k]
    return out


def ref_object_cells(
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
    s, d = ref_arc_coordinates(pts[:, :2], k)
    z = pts[:, 2]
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
    # A lone return (dust in the air) is no side behind of the cells beyond.
    n_ret = np.bincount(cell, minlength=n_s * n_d).reshape(n_d, n_s)
    low_behind = np.where(n_ret >= p.min_surface_points, low, np.inf)
    w = max(1, int(round(p.envelope_m / c)))
    g = p.surface_slope * c  # the surface may rise or fall this much per cell
    behind = np.full_like(low, np.inf)
    ahead = np.full_like(low, np.inf)
    for k_shift in range(1, w + 1):  # one-sided sliding minima along the path
        behind[:, k_shift:] = np.minimum(
            behind[:, k_shift:], low_behind[:, :-k_shift] + g * k_shift
        )
        ahead[:, :-k_shift] = np.minimum(ahead[:, :-k_shift], low[:, k_shift:] + g * k_shift)
    # What lies beyond a cell's shadow is no reference for the cell.
    top_k = ref_kth_highest(z, cell, n_s * n_d, p.min_points).reshape(n_d, n_s)
    hides = ref_hides_beyond(low, top_k, s0, p)
    ahead = np.where(hides, np.inf, ahead)
    ref = np.maximum(
        np.where(np.isfinite(behind), behind, -np.inf), np.where(np.isfinite(ahead), ahead, -np.inf)
    )
    seen_behind = np.isfinite(behind)
    trusted = seen_behind & np.isfinite(low)
    known = np.full(n_s * n_d, -np.inf)
    carried_xy, carried_z = np.empty((0, 2)), np.empty(0)
    if surface_xy_m is not None and len(surface_xy_m):
        ks, kd = ref_arc_coordinates(surface_xy_m, k)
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
    pad = np.pad(known, 1, constant_values=-np.inf)
    around = np.max(
        [pad[1 + i : 1 + i + n_d, 1 + j : 1 + j + n_s] for i in (-1, 0, 1) for j in (-1, 0, 1)],
        axis=0,
    )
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
    allow = np.nan_to_num(np.fmin(up, down), nan=0.0, posinf=0.0)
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
    surface_xy = ref_from_arc(s0 + (ti % n_s + 0.5) * c, (ti // n_s + 0.5) * ca - wide, k)
    # What this frame saw, never more: the lowest return bounds the surface.
    surface_z = np.minimum(ref, low).ravel()[ti]
    surface_xy = np.vstack([surface_xy, carried_xy])
    surface_z = np.concatenate([surface_z, carried_z])
    hi = np.flatnonzero(hides.ravel())
    hiding_xy = ref_from_arc(s0 + (hi % n_s + 0.5) * c, (hi // n_s + 0.5) * ca - wide, k)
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


def ref_judge(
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
    n = len(points_body_m)
    k = curvature_1pm(linear_mps, angular_radps, p)
    lp, lw = protective_length_m(linear_mps, p), warning_length_m(linear_mps, p)
    n_field = ref_returns_in_field(points_body_m, k, lw + p.lookahead_m, p)
    finite, n_near = ref_returns_near_sensor(points_body_m, p)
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
        cells = ref_object_cells(
            points_body_m, k, lw + p.lookahead_m, p, memory.surface_xy_m, memory.surface_z_m
        )
        memory.surface_xy_m, memory.surface_z_m = cells.surface_xy_m, cells.surface_z_m
    else:
        cells = ref_object_cells(points_body_m, k, lw, p)
    hs, hd, top, base, shadow = cells.s_m, cells.d_m, cells.top_z_m, cells.base_z_m, cells.shadow
    seen_xy = ref_from_arc(hs, hd, k)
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
            os_, od = ref_arc_coordinates(old, k)
            inside = (
                (os_ >= p.front_x_m)
                & (os_ <= p.front_x_m + lw)
                & (np.abs(od) <= field_half_width_m(p))
            )
            remembered = int(inside.sum())
            hs = np.concatenate([hs, os_[inside]])
            hd = np.concatenate([hd, od[inside]])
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


class ReferenceNode(GuardNode):
    """GuardNode.on_frame as it was: the whole frame to the body frame, then the
    reference judge."""

    def on_frame(self, counter: int, points_sensor_m: np.ndarray, now_s: float):
        from sensing.lidar_mount import Mount

        speed, v, w, mv, mw = self._motion(now_s)
        if self._last_frame_s is not None:
            self.memory.move(mv, mw, now_s - self._last_frame_s)
        self._last_frame_s = now_s
        body = Mount.from_config(self.config.lidar).to_body(points_sensor_m)
        scale = speed / abs(v) if abs(v) > 1e-6 else 0.0
        fv = ref_judge(
            body,
            speed if abs(v) <= 1e-6 else math.copysign(speed, v),
            w * scale if scale else 0.0,
            self.params,
            self.memory,
            now_s,
            self.config.guard.memory_s,
        )
        self.verdict = fv
        return fv, 0.0


# -- comparing ------------------------------------------------------------------------------

VERDICT_FIELDS = (
    "verdict",
    "object_distance_m",
    "protective_length_m",
    "warning_length_m",
    "curvature_1pm",
    "object_cells",
    "remembered_cells",
    "returns",
    "field_returns",
    "near_returns",
)
MEMORY_FIELDS = (
    "xy_m",
    "top_z_m",
    "seen_s",
    "base_z_m",
    "held",
    "candidates_xy_m",
    "surface_xy_m",
    "surface_z_m",
)


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def assert_same(new: FieldVerdict, old: FieldVerdict, what: str) -> None:
    for name in VERDICT_FIELDS:
        a, b = getattr(new, name), getattr(old, name)
        assert type(a) is type(b) and same_bits(a, b), f"{what}: {name} {a!r} != {b!r}"
    assert same_bits(new.objects_xy_m, old.objects_xy_m), f"{what}: objects_xy_m"


def assert_same_memory(new: ObjectMemory, old: ObjectMemory, what: str) -> None:
    for name in MEMORY_FIELDS:
        assert same_bits(getattr(new, name), getattr(old, name)), f"{what}: memory {name}"


# -- frames of the demo plant -----------------------------------------------------------------


@pytest.fixture(scope="module")
def world():
    from sensing.lidar_mount import Mount
    from sim.lidar import Lidar, LidarParams, Scene
    from sim.plants import generate

    cfg = SiteConfig()
    plant = generate(1, "demo")
    # The VLP-32C's fan (-25 .. +15 deg), fewer columns: a short test.
    params = LidarParams(beams=32, columns=1200, fov_down_deg=-25.0, fov_up_deg=15.0)
    lidar = Lidar(params, mount=Mount.from_config(cfg.lidar), seed=7)
    return cfg, plant, Scene(plant), lidar


def _ahead(x, y, yaw, ahead_m, side_m=0.0):
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * ahead_m - s * side_m, y + s * ahead_m + c * side_m


def drive(world, start, what: str, n: int, v_mps: float, w_radps: float, seed: int):
    """n frames (sensor frame) of the machine driving from ``start`` (x, y, yaw)
    with (v, w) for 0.1 s a frame, with ``what`` at a fixed place ahead."""
    from sim.guard_scene import PERSON_LYING, PERSON_STANDING, WHEEL_LOADER, dust
    from sim.lidar import MovingObject, pose_on_ground

    cfg, plant, scene, lidar = world
    rng = np.random.default_rng(seed)
    x, y, yaw = start
    objects = []
    if what != "none":
        mesh, ahead, side, turn = {
            "person": (PERSON_STANDING, 2.5 + 2.5, 0.3, 0.0),
            "lying": (PERSON_LYING, 2.5 + 4.5, 0.0, math.pi / 2),
            "loader": (WHEEL_LOADER, 2.5 + 4.0, -1.0, math.pi / 2),
        }[what]
        # On the arc the machine drives (and the field follows).
        bx, by = ref_from_arc(np.array([ahead]), np.array([side]), w_radps / v_mps)[0]
        ox, oy = _ahead(x, y, yaw, bx, by)
        turn += math.atan2(by, bx)
        z = float(plant.surface_height_m(np.array([ox]), np.array([oy]))[0])
        objects = [MovingObject(mesh, ox, oy, z, yaw + turn, what)]
    frames = []
    for _ in range(n):
        pos, att = pose_on_ground(plant, x, y, yaw)
        frames.append(dust(rng, lidar.scan(scene, pos, att, objects).points_m))
        if abs(w_radps) < 1e-9:
            x, y = _ahead(x, y, yaw, 0.1 * v_mps)
        else:
            r, dyaw = v_mps / w_radps, 0.1 * w_radps
            x += r * (math.sin(yaw + dyaw) - math.sin(yaw))
            y -= r * (math.cos(yaw + dyaw) - math.cos(yaw))
            yaw += dyaw
    return frames


def spoilt(frames: list[np.ndarray], seed: int) -> list[np.ndarray]:
    """The same frames as a faulty sensor or link would give them: NaN rows,
    one coordinate NaN, a dirty window, too few returns, all NaN, empty, float32,
    returns far off."""
    rng = np.random.default_rng(seed)
    out = []
    for i, f in enumerate(frames):
        g = np.array(f, dtype=float)
        kind = i % 9
        if kind == 0:  # a share of rows no number
            g[rng.random(len(g)) < 0.2] = np.nan
        elif kind == 1:  # one coordinate no number, an infinity
            g[rng.integers(0, len(g), 50), rng.integers(0, 3, 50)] = np.nan
            g[rng.integers(0, len(g), 5), 0] = np.inf
        elif kind == 2:  # mud on the window: a share at 5 cm
            m = rng.random(len(g)) < rng.choice([0.05, 0.3])
            g[m] = g[m] / np.linalg.norm(g[m], axis=1)[:, None] * 0.05
        elif kind == 3:  # sparse: a few hundred returns
            g = g[np.sort(rng.choice(len(g), rng.choice([150, 400, 1500]), replace=False))]
        elif kind == 4:
            g = np.full_like(g, np.nan)
        elif kind == 5:
            g = np.empty((0, 3))
        elif kind == 6:
            g = g.astype(np.float32)
        else:  # returns far off (the crop's own rounding bound, and beyond it)
            far = 999.0 if kind == 7 else 5e3
            g[rng.integers(0, len(g), 20)] = rng.uniform(-far, far, (20, 3))
            g[:8] = [[far, 0.0, 0.0], [0.0, far, 0.0], [0.0, 0.0, far], [-far, 0.0, -far]] * 2
        out.append(g)
    return out


def _sequences(world):
    cfg, plant, scene, lidar = world
    w2 = plant.windrow(2)
    c = w2.centreline_m
    k = len(c) // 3
    crest = (*c[k], math.atan2(*(c[k + 1] - c[k - 1])[::-1]))
    start = plant.start_pose
    return [
        ("crest person straight", drive(world, crest, "person", 10, 1.0, 0.0, 1), 1.0, 0.0),
        ("approach lying", drive(world, start, "lying", 5, 1.0, 0.0, 2), 1.0, 0.0),
        ("approach loader, right curve", drive(world, start, "loader", 6, 1.0, -0.4, 3), 1.0, -0.4),
        ("crest dust, nearly straight", drive(world, crest, "none", 3, 1.0, 2e-6, 4), 1.0, 2e-6),
        ("approach, left curve", drive(world, start, "person", 3, 0.6, 0.3, 5), 0.6, 0.3),
    ]


@pytest.fixture(scope="module")
def sequences(world):
    seqs = _sequences(world)
    faulty = spoilt([f for _, fr, _, _ in seqs for f in fr[:3]], 9)
    return seqs + [("faulty frames", faulty, 0.3, 0.05)]


def _set_motion(node: GuardNode, v: float, w: float, now_s: float) -> None:
    node.commanded = Motion(v, w, now_s)
    node.measured = Motion(0.9 * v, 0.9 * w, now_s)


def test_the_node_judges_caster_frames_as_before(world, sequences):
    """Frame by frame through GuardNode.on_frame (sensor frame in, the
    blind-zone memory carried): the same verdicts and memory as the old path."""
    cfg = world[0]
    kinds = set()
    # As the ray caster gives them (float64), and as a driver does (float32).
    runs = sequences + [
        (f"{n} float32", [f.astype(np.float32) for f in fr], v, w) for n, fr, v, w in sequences[:3]
    ]
    # A mount turned about every axis: each body coordinate from all three.
    turned = cfg.model_copy(
        update={
            "lidar": cfg.lidar.model_copy(
                update={"roll_deg": 2.0, "yaw_deg": -3.0, "lever_arm_y_m": 0.3}
            )
        }
    )
    runs = [(n, fr, v, w, cfg) for n, fr, v, w in runs]
    runs += [(f"{n} turned mount", fr, v, w, turned) for n, fr, v, w in sequences[:2]]
    for name, frames, v, w, cfg in runs:
        new, old = GuardNode(cfg), ReferenceNode(cfg)
        for i, pts in enumerate(frames):
            t = 0.1 * i
            _set_motion(new, v, w, t)
            _set_motion(old, v, w, t)
            fv_old, _ = old.on_frame(i, pts, t)
            fv_new, _ = new.on_frame(i, pts, t)
            assert_same(fv_new, fv_old, f"{name} frame {i}")
            assert_same_memory(new.memory, old.memory, f"{name} frame {i}")
            kinds.add(fv_old.verdict)
    # The frames reach every verdict the field gives.
    assert kinds == set(Verdict)


def test_the_judge_judges_body_frames_as_before(world, sequences):
    """``judge`` on body-frame clouds, with and without memory, over speeds
    (standing, slow, full, beyond, no number) and curvatures (straight,
    nearly, curves both ways, the clamp) and two sets of field parameters."""
    from guard.field import field_params
    from sensing.lidar_mount import Mount

    cfg = world[0]
    mount = Mount.from_config(cfg.lidar)
    p0 = field_params(cfg)
    p1 = FieldParams(sensor_x_m=2.2, sensor_y_m=0.8, sensor_z_m=3.0, min_range_m=0.5)
    motions = [
        (0.0, 0.0),
        (0.3, 0.0),
        (1.0, 1e-6),
        (1.0, 0.3),
        (0.5, -0.25),
        (0.2, 1.0),
        (-0.5, 0.1),
        (3.0, 0.0),
        (math.nan, 0.0),
        (0.5, math.inf),
    ]
    frames = [f for _, fr, _, _ in sequences for f in fr[::3]]
    for p in (p0, p1):
        for j, (v, w) in enumerate(motions):
            mem_new, mem_old = ObjectMemory(), ObjectMemory()
            for i, f in enumerate(frames):
                body = mount.to_body(f) if len(f) else np.empty((0, 3))
                if f.dtype == np.float32:
                    body = body.astype(np.float32)
                what = f"params {p is p1:d} motion {j} frame {i}"
                assert_same(judge(body, v, w, p), ref_judge(body, v, w, p), what)
                mem_new.move(v, w, 0.1)
                mem_old.move(v, w, 0.1)
                new = judge(body, v, w, p, mem_new, 0.1 * i)
                old = ref_judge(body, v, w, p, mem_old, 0.1 * i)
                assert_same(new, old, what + " (memory)")
                assert_same_memory(mem_new, mem_old, what)


def test_the_box_holds_every_region():
    """The crop's box holds each region's corners (straight, curves, beyond
    half a turn) and the sensor's ball."""
    p = FieldParams()
    for k in (0.0, 1e-6, 0.05, -0.2, 0.5, -0.5):
        for length in (3.0, 9.5, 40.0, math.inf):
            x_lo, x_hi, y_lo, y_hi = region_box_m(k, length, p)
            assert x_lo <= p.sensor_x_m - p.min_range_m and x_hi >= p.front_x_m + 1.0
            assert y_lo <= -field_half_width_m(p) and y_hi >= field_half_width_m(p)
            far = p.front_x_m + length + p.envelope_m
            wide = p.half_width_m + p.cell_across_m
            s = np.linspace(p.front_x_m, min(far, 60.0), 400)
            for d in (-wide, 0.0, wide):
                xy = ref_from_arc(s, np.full_like(s, d), k)
                ks, kd = ref_arc_coordinates(xy, k)
                inside = (ks >= p.front_x_m) & (ks < far) & (np.abs(kd) <= wide)
                xy = xy[inside]
                assert (xy[:, 0] >= x_lo).all() and (xy[:, 0] <= x_hi).all(), (k, length, d)
                assert (xy[:, 1] >= y_lo).all() and (xy[:, 1] <= y_hi).all(), (k, length, d)


@st.composite
def clouds(draw):
    """A synthetic body-frame cloud: ground, a few boxes, returns anywhere,
    returns on the regions' and the box's very edges, at the window, NaN rows."""
    seed = draw(st.integers(0, 2**31 - 1))
    k = draw(st.sampled_from([0.0, 1e-6, 0.02, -0.1, 0.35, -0.5]))
    v = draw(st.sampled_from([0.0, 0.2, 0.6, 1.0]))
    rng = np.random.default_rng(seed)
    p = FieldParams()
    lw = warning_length_m(v, p)
    parts = []
    xs, ys = np.meshgrid(np.arange(2.0, 20.0, 0.1), np.arange(-5.0, 5.0, 0.1))
    g = np.column_stack([xs.ravel(), ys.ravel(), 0.05 * rng.standard_normal(xs.size)])
    parts.append(g[rng.random(len(g)) < 0.5])
    for _ in range(rng.integers(0, 4)):  # boxes: a person, a heap, a low object
        x0, y0 = rng.uniform(2.5, 18.0), rng.uniform(-3.0, 3.0)
        h = rng.choice([0.15, 0.3, 1.75])
        n = 300
        parts.append(
            np.column_stack(
                [x0 + rng.uniform(0, 0.5, n), y0 + rng.uniform(0, 0.5, n), rng.uniform(0, h, n)]
            )
        )
    parts.append(rng.uniform(-40.0, 40.0, (500, 3)))
    # On the edges: the field's corridor straight and along the arc, the box.
    front, half = p.front_x_m, field_half_width_m(p)
    wide = p.half_width_m + p.cell_across_m
    L = lw + p.lookahead_m
    far = front + L + p.envelope_m
    s = np.array([front, front + L, far, np.nextafter(far, 0), front + 1.0])
    for d in (-wide, -half, half, wide, np.nextafter(half, 0)):
        xy = ref_from_arc(s, np.full_like(s, d), curvature_1pm(v, k * v, p))
        parts.append(np.column_stack([xy, np.zeros(len(xy))]))
        parts.append(np.column_stack([s, np.full_like(s, d), np.zeros(len(s))]))
    x_lo, x_hi, y_lo, y_hi = region_box_m(curvature_1pm(v, k * v, p), L, p)
    corners = np.array([[x_lo, y_lo], [x_hi, y_hi], [x_lo, y_hi], [x_hi, y_lo]])
    parts.append(np.column_stack([corners, np.zeros(4)]))
    sensor = np.array([p.sensor_x_m, p.sensor_y_m, p.sensor_z_m])
    u = rng.standard_normal((rng.integers(0, 60), 3))
    parts.append(
        sensor + u / np.linalg.norm(u, axis=1)[:, None] * rng.uniform(0.0, 0.6, (len(u), 1))
    )
    cloud = np.vstack(parts)
    cloud[rng.random(len(cloud)) < 0.03] = np.nan
    return cloud[rng.permutation(len(cloud))], v, k * v


@settings(max_examples=25, deadline=None)
@given(clouds())
def test_synthetic_clouds_are_judged_as_before(case):
    cloud, v, w = case
    p = FieldParams(min_returns=50)
    assert_same(judge(cloud, v, w, p), ref_judge(cloud, v, w, p), "no memory")
    mem_new, mem_old = ObjectMemory(), ObjectMemory()
    for i in range(2):
        new = judge(cloud, v, w, p, mem_new, 0.1 * i)
        old = ref_judge(cloud, v, w, p, mem_old, 0.1 * i)
        assert_same(new, old, f"memory frame {i}")
        assert_same_memory(mem_new, mem_old, f"frame {i}")


def test_crop_keeps_the_finite_returns_in_the_box_in_order():
    cloud = np.array([[3.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [30.0, 0.0, 0.0], [4.0, 1.0, np.inf]])
    fr = crop(cloud, (2.0, 10.0, -3.0, 3.0))
    assert fr.rows == 4 and fr.finite == 2
    assert fr.points_body_m.tolist() == [[3.0, 0.0, 0.0]]


@pytest.mark.parametrize(
    "return_mode, hall", [("strongest", True), ("dual", True), ("last", False)]
)
def test_the_node_judges_frames_from_packets_as_before(return_mode, hall):
    """The benchmark's frames (benchmarks/guard.py): cast, encoded to VLP-32C
    packets, decoded by the guard's decoder (float64, up to 115 000 returns)."""
    from benchmarks.guard import T0_UNIX, _feed, frame_packets
    from sensing.velodyne.decoder import Vlp32cDecoder

    cfg = SiteConfig()
    decoder = Vlp32cDecoder()
    new, old = GuardNode(cfg), ReferenceNode(cfg)
    judged = 0
    for i, items in enumerate(frame_packets(5, return_mode, cfg, hall)):
        frame = _feed(decoder, items, T0_UNIX + 0.1 * i)
        if frame is None:
            continue
        for node in (new, old):
            _set_motion(node, 1.0, 0.1 * (i % 3 - 1), 0.1 * i)
        fv_old, _ = old.on_frame(i, frame.points_sensor_m, 0.1 * i)
        fv_new, _ = new.on_frame(i, frame.points_sensor_m, 0.1 * i)
        assert_same(fv_new, fv_old, f"{return_mode} frame {i}")
        assert_same_memory(new.memory, old.memory, f"{return_mode} frame {i}")
        judged += 1
    assert judged >= 3

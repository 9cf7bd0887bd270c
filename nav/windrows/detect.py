"""Windrow detection in a georeferenced cloud (the paper's 2.3.3, made to scale and to slope).

Pipeline (each stage's time and counts land in ``Detection.stats``):

1. **Local origin and crop.** The cloud keeps its float64 map coordinates;
   processing subtracts a round origin (the median x, y to the metre) so
   everything works in metres near zero. An optional crop box (map coordinates).
2. **Ground** (nav/windrows/ground.py): a grid fit that follows a sloped,
   uneven yard, instead of the paper's single RANSAC plane. Every point gets
   its height above the ground; points more than ``max_height_m`` above it
   (dust, birds, noise) are dropped.
3. **Downsample, then cluster.** Points higher than ``min_height_m`` are
   reduced to voxel centroids (``voxel_m``, x, y and height above ground),
   isolated voxels are dropped (radius outlier removal) and DBSCAN clusters
   the voxels (both on a scipy k-d tree: open3d is not imported). DBSCAN on
   the raw cloud is quadratic in memory where points are dense (it fails
   past a few million points); on voxels it is the same clustering at a
   fixed, small size. The full cloud is assigned
   afterwards: every point above ``assign_min_height_m`` takes the label of
   its nearest windrow voxel within ``assign_radius_m`` in plan view (a
   raster and its distance transform), so the flanks down to their foot
   belong to their windrow.
4. **Shape.** Per cluster a provisional centreline (crest-weighted across
   position in 2 m bins along its main axis) gives length, width, height and
   the fill ratio (volume over length x width x height: 0.6 for a
   triangular section, 1 for a box). Pieces of one windrow split by a gap or
   an occlusion hole (end to end, aligned, windrow-like in section) are
   merged. A windrow is long, narrow and triangular: clusters outside the
   ranges of ``DetectParams`` are obstacles, each with the reason.
5. **Ridge** (nav/windrows/ridge.py) on the full points, its ends where the
   material ends (every point around the provisional ends, windrow and
   ground: the height along the crest line falls to the noise floor), base
   outline, figures, the turning line tip to tip with its coverage
   (nav/windrows/turning.py), and a confidence.

The cloud is never copied whole nor changed (a 20 M point cloud is 490 MB):
each stage takes the rows it needs, shifted to the local origin. Each
stage's wall and CPU seconds land in ``stats`` (``<stage>_s``, ``<stage>_cpu_s``).

Ids follow sensing.windrow_ids.number_windrows. Output coordinates are the
cloud's own (the origin added back in float64).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import MultiPoint, Polygon

from nav.windrows.fill import harmonic_fill
from nav.windrows.geometry import Stationing, arc_length
from nav.windrows.ground import GroundGrid, GroundParams, fit_ground
from nav.windrows.model import DetectedWindrow, Obstacle, WindrowError
from nav.windrows.ridge import fit_ridge
from nav.windrows.turning import turning_line
from sensing.cloud_io import validate
from sensing.windrow_ids import number_windrows

Progress = Callable[[str], None]
FIT_POINTS = 40_000  # per windrow, for the ridge and edges
END_BOX_M = 9.0  # the points within this of a provisional end say where the material ends
END_POINTS = 20_000  # per end, at most (an even share of them)
END_SCAN_POINTS = 5_000_000  # the ends are looked for in an even share of this many
ASSIGN_CELL_M = 0.2
GROUND_FIT_POINTS = 2_000_000  # the ground grid from an even share of the cloud
VOLUME_POINTS = 200_000  # per windrow, for its volume


@dataclass(frozen=True)
class DetectParams:
    voxel_m: float = 0.2
    ground: GroundParams = field(default_factory=GroundParams)
    min_height_m: float = 0.3  # voxels above this are clustered
    assign_min_height_m: float = 0.05  # full-cloud points above this join their windrow
    assign_radius_m: float = 0.6
    max_height_m: float = 8.0
    outlier_radius_m: float = 0.5
    outlier_min_neighbours: int = 4
    dbscan_eps_m: float = 0.8
    dbscan_min_points: int = 5
    min_cluster_voxels: int = 40
    # what a windrow looks like
    min_length_m: float = 8.0
    min_elongation: float = 3.5
    base_width_m: tuple[float, float] = (1.5, 4.5)
    height_m: tuple[float, float] = (0.6, 3.0)
    fill: tuple[float, float] = (0.3, 0.82)
    # pieces of one windrow
    merge_gap_m: float = 7.0
    merge_angle_deg: float = 20.0
    merge_offset_m: float = 1.5  # neighbouring windrows lie 5 m and more apart
    # the turning line
    clear_width_m: float = 3.6
    curve_min_radius_m: float = 150.0
    crop: tuple[float, float, float, float] | None = None  # xmin, ymin, xmax, ymax (map)


@dataclass
class Detection:
    origin_xy: tuple[float, float]
    windrows: list[DetectedWindrow]
    obstacles: list[Obstacle]
    ground: GroundGrid
    stats: dict


@dataclass
class _Cluster:
    voxels: np.ndarray  # indices into the voxel arrays
    xy: np.ndarray
    h: np.ndarray
    centreline: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    length_m: float = 0.0
    width_m: float = 0.0
    height_m: float = 0.0
    fill: float = 0.0
    ends: tuple = ()  # ((point, outward direction), (point, outward direction))


def _voxelise(p: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Centroids of the occupied voxels of (N, 3) points and each point's voxel."""
    q = np.floor(p / voxel).astype(np.int64)
    q -= q.min(axis=0)
    key = (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    cent = np.column_stack([np.bincount(inverse, weights=p[:, k]) / counts for k in range(3)])
    return cent, inverse


def _cluster_voxels(vox: np.ndarray, p: DetectParams) -> tuple[np.ndarray, np.ndarray]:
    """(kept voxels, DBSCAN label per kept voxel, -1 noise) on a scipy k-d tree.

    Radius outlier removal first (a voxel with fewer than
    ``outlier_min_neighbours`` others within ``outlier_radius_m`` is dropped),
    then DBSCAN (eps ``dbscan_eps_m``, ``dbscan_min_points`` including the
    voxel itself, as open3d counts them): core voxels linked within eps form
    the clusters, a border voxel takes the label of a core voxel within eps.
    The same clustering as open3d's, without importing open3d (a second of
    start-up and a few hundred MB)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(vox) == 0:
        return vox, np.zeros(0, dtype=np.int64)
    tree = cKDTree(vox)
    count = tree.query_ball_point(vox, p.outlier_radius_m, return_length=True, workers=1)
    vox = vox[count - 1 >= p.outlier_min_neighbours]
    if len(vox) == 0:
        return vox, np.zeros(0, dtype=np.int64)
    tree = cKDTree(vox)
    pairs = tree.query_pairs(p.dbscan_eps_m, output_type="ndarray")
    n = len(vox)
    degree = np.bincount(pairs.ravel(), minlength=n) + 1
    core = degree >= p.dbscan_min_points
    both = core[pairs[:, 0]] & core[pairs[:, 1]]
    cp = pairs[both]
    graph = coo_matrix((np.ones(len(cp), dtype=np.int8), (cp[:, 0], cp[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    labels = np.full(n, -1, dtype=np.int64)
    core_idx = np.flatnonzero(core)
    # Clusters numbered 0.. over the core voxels' components.
    _, dense = np.unique(comp[core_idx], return_inverse=True)
    labels[core_idx] = dense
    # Border voxels: the label of a core neighbour.
    one = pairs[core[pairs[:, 0]] ^ core[pairs[:, 1]]]
    if len(one):
        c_side = np.where(core[one[:, 0]], one[:, 0], one[:, 1])
        b_side = np.where(core[one[:, 0]], one[:, 1], one[:, 0])
        labels[b_side] = labels[c_side]
    return vox, labels


def _assign(
    xy: np.ndarray,
    h: np.ndarray,
    vox: np.ndarray,
    vox_label: np.ndarray,
    radius_m: float,
) -> np.ndarray:
    """The label of the nearest windrow voxel column within ``radius_m`` of each
    point (-1: none), in plan view, for points no higher than ``radius_m``
    above that column's top voxel (a stray return above a windrow is not the
    windrow's): a 0.2 m raster of the voxels' labels and tops, its distance
    transform (scipy, with the nearest labelled cell), one lookup per point.
    Millions of points at the cost of a gather, not of a tree query each."""
    from scipy import ndimage

    cell = ASSIGN_CELL_M
    vox_xy = vox[:, :2]
    lo = vox_xy.min(axis=0) - radius_m - 2 * cell
    hi = vox_xy.max(axis=0) + radius_m + 2 * cell
    nx, ny = (np.ceil((hi - lo) / cell).astype(np.int64) + 1).tolist()
    grid = np.full((ny, nx), -1, dtype=np.int32)
    top = np.full((ny, nx), -np.inf, dtype=np.float32)
    vi = ((vox_xy - lo) / cell).astype(np.int64)
    grid[vi[:, 1], vi[:, 0]] = vox_label
    np.maximum.at(top, (vi[:, 1], vi[:, 0]), vox[:, 2].astype(np.float32))
    dist, (ii, jj) = ndimage.distance_transform_edt(grid < 0, return_indices=True)
    near = np.where(dist * cell <= radius_m, grid[ii, jj], -1).astype(np.int32)
    top = top[ii, jj] + np.float32(radius_m)
    del dist, ii, jj
    out = np.full(len(xy), -1, dtype=np.int64)
    pi = np.floor((xy - lo) / cell).astype(np.int64)
    inside = np.flatnonzero((pi[:, 0] >= 0) & (pi[:, 0] < nx) & (pi[:, 1] >= 0) & (pi[:, 1] < ny))
    r, c = pi[inside, 1], pi[inside, 0]
    ok = h[inside] <= top[r, c]
    out[inside[ok]] = near[r[ok], c[ok]]
    return out


def _centreline(xy: np.ndarray, h: np.ndarray, bin_m: float = 2.0) -> np.ndarray:
    """Crest-weighted across position in bins along the main axis."""
    mean = xy.mean(axis=0)
    d = xy - mean
    _, vecs = np.linalg.eigh(np.cov(d.T))
    axis = vecs[:, -1]
    if axis[0] < 0 or (axis[0] == 0 and axis[1] < 0):
        axis = -axis
    nrm = np.array([-axis[1], axis[0]])
    u, v = d @ axis, d @ nrm
    lo, hi = float(u.min()), float(u.max())
    n_bins = max(2, int(np.ceil((hi - lo) / bin_m)))
    idx = np.minimum(((u - lo) / bin_m).astype(np.int64), n_bins - 1)
    w = np.clip(h, 0.0, None) ** 2 + 1e-6
    sw = np.bincount(idx, weights=w, minlength=n_bins)
    sv = np.bincount(idx, weights=w * v, minlength=n_bins)
    su = np.bincount(idx, weights=w * u, minlength=n_bins)
    ok = sw > 1e-3
    if ok.sum() < 2:
        ub = np.array([lo, hi])
        vb = np.zeros(2)
    else:
        ub, vb = su[ok] / sw[ok], sv[ok] / sw[ok]
        if len(vb) >= 3:
            vb = np.convolve(np.pad(vb, 1, mode="edge"), np.ones(3) / 3, mode="valid")
        # To the ends along the line of the last bins (a bend there is the bins' noise).
        if len(vb) >= 3:
            head = np.polyval(np.polyfit(ub[:3], vb[:3], 1), lo)
            tail = np.polyval(np.polyfit(ub[-3:], vb[-3:], 1), hi)
        else:
            head, tail = vb[0], vb[-1]
        ub = np.concatenate(([lo], ub, [hi]))
        vb = np.concatenate(([head], vb, [tail]))
    return mean + ub[:, None] * axis + vb[:, None] * nrm


def _describe_shape(c: _Cluster, cell_m: float = 0.3) -> None:
    c.centreline = _centreline(c.xy, c.h)
    st = Stationing(c.centreline, extend_m=3.0)
    s, n = st.project(c.xy)
    ok = np.isfinite(s)
    s, n, h = s[ok], n[ok], c.h[ok]
    c.length_m = float(np.percentile(s, 99.5) - np.percentile(s, 0.5)) if len(s) else 0.0
    # Across a windrow the points spread about evenly: the 5-95 % span is 0.9
    # of the width, and a few stray points (a wall's ends) cannot widen it.
    c.width_m = float(np.percentile(n, 95) - np.percentile(n, 5)) / 0.9 if len(n) else 0.0
    c.height_m = float(np.percentile(h, 98)) if len(h) else 0.0
    # Volume of the columns: the highest voxel per cell.
    cells = np.floor(c.xy / cell_m).astype(np.int64)
    cells -= cells.min(axis=0)
    key = cells[:, 0] * (cells[:, 1].max() + 1) + cells[:, 1]
    top = np.zeros(key.max() + 1)
    np.maximum.at(top, key, c.h)
    volume = float(top.sum()) * cell_m * cell_m
    box = c.length_m * c.width_m * c.height_m
    c.fill = volume / box if box > 0 else 0.0
    line = c.centreline
    t0 = line[0] - line[min(2, len(line) - 1)]
    t1 = line[-1] - line[max(-3, -len(line))]
    c.ends = (
        (line[0], t0 / max(np.hypot(*t0), 1e-9)),
        (line[-1], t1 / max(np.hypot(*t1), 1e-9)),
    )


def _sectionlike(c: _Cluster, p: DetectParams) -> bool:
    """Windrow-like across (width, height), whatever its length: a piece may be short."""
    return (
        p.base_width_m[0] * 0.7 <= c.width_m <= p.base_width_m[1]
        and p.height_m[0] <= c.height_m <= p.height_m[1]
    )


def _reject_reason(c: _Cluster, p: DetectParams) -> str | None:
    if c.length_m < p.min_length_m:
        return f"too short for a windrow ({c.length_m:.1f} m < {p.min_length_m:g} m)"
    if c.width_m <= 0 or c.length_m / c.width_m < p.min_elongation:
        return f"not elongated ({c.length_m:.1f} m x {c.width_m:.1f} m)"
    # The width here is measured at min_height_m above the ground, a little narrower than the base.
    if not p.base_width_m[0] * 0.7 <= c.width_m <= p.base_width_m[1]:
        return f"width {c.width_m:.2f} m outside a windrow's"
    if not p.height_m[0] <= c.height_m <= p.height_m[1]:
        return f"height {c.height_m:.2f} m outside a windrow's"
    if not p.fill[0] <= c.fill <= p.fill[1]:
        shape = "box-like" if c.fill > p.fill[1] else "too hollow"
        return f"section not triangular ({shape}: fill ratio {c.fill:.2f})"
    return None


def _axis(c: _Cluster) -> np.ndarray:
    d = c.centreline[-1] - c.centreline[0]
    return d / max(float(np.hypot(*d)), 1e-9)


def _mergeable(a: _Cluster, b: _Cluster, p: DetectParams) -> bool:
    """B continues A (or lies beside it along the same line, split by a hole):
    B's centreline runs within ``merge_offset_m`` of A's, extended straight by
    ``merge_gap_m`` beyond A's ends, and overlaps that extended stretch; the
    main axes agree within ``merge_angle_deg`` where both pieces have one."""
    cos_max = math.cos(math.radians(p.merge_angle_deg))
    # A short, roundish piece (the cap cut off by a hole) has no axis to compare.
    elongated = min(a.length_m / max(a.width_m, 1e-6), b.length_m / max(b.width_m, 1e-6)) > 2.0
    if elongated and abs(float(_axis(a) @ _axis(b))) < cos_max:
        return False
    long, short = (a, b) if a.length_m >= b.length_m else (b, a)
    st = Stationing(
        long.centreline, extend_m=p.merge_gap_m, end_tangent_m=min(6.0, 0.3 * long.length_m)
    )
    s, n = st.project(short.centreline, max_distance_m=p.merge_gap_m + p.merge_offset_m)
    ok = np.isfinite(s) & (s >= -p.merge_gap_m) & (s <= st.length_m + p.merge_gap_m)
    if not ok.any():
        return False
    # Where the pieces meet: the short piece's vertices nearest the joint (a
    # loader's line bends, so only the joint itself must line up).
    beyond = np.minimum(np.abs(s), np.abs(s - st.length_m))
    joint = ok & (beyond <= np.nanmin(np.where(ok, beyond, np.inf)) + 3.0)
    return float(np.median(np.abs(n[joint]))) <= p.merge_offset_m


def _merge_pieces(clusters: list[_Cluster], p: DetectParams) -> list[_Cluster]:
    merged = True
    while merged:
        merged = False
        for i in range(len(clusters)):
            for j in range(i + 1, len(clusters)):
                a, b = clusters[i], clusters[j]
                if _sectionlike(a, p) and _sectionlike(b, p) and _mergeable(a, b, p):
                    c = _Cluster(
                        np.concatenate([a.voxels, b.voxels]),
                        np.vstack([a.xy, b.xy]),
                        np.concatenate([a.h, b.h]),
                    )
                    _describe_shape(c)
                    clusters = [x for k, x in enumerate(clusters) if k not in (i, j)] + [c]
                    merged = True
                    break
            if merged:
                break
    return clusters


def _outline(ring: np.ndarray) -> Polygon:
    poly = shapely.make_valid(Polygon(ring))
    if poly.geom_type != "Polygon":
        parts = [g for g in getattr(poly, "geoms", [poly]) if g.geom_type == "Polygon"]
        poly = max(parts, key=lambda g: g.area) if parts else poly.convex_hull
    return poly


def _volume(xy: np.ndarray, h: np.ndarray, outline: Polygon, cell_m: float = 0.25) -> float:
    """Integral of the height over the outline: mean height per cell, empty cells
    (holes) interpolated from their neighbours."""
    minx, miny, maxx, maxy = outline.bounds
    nx = int((maxx - minx) / cell_m) + 1
    ny = int((maxy - miny) / cell_m) + 1
    ix = np.clip(((xy[:, 0] - minx) / cell_m).astype(np.int64), 0, nx - 1)
    iy = np.clip(((xy[:, 1] - miny) / cell_m).astype(np.int64), 0, ny - 1)
    key = iy * nx + ix
    sums = np.bincount(key, weights=h, minlength=nx * ny)
    cnt = np.bincount(key, minlength=nx * ny)
    gx, gy = np.meshgrid(
        minx + (np.arange(nx) + 0.5) * cell_m, miny + (np.arange(ny) + 0.5) * cell_m
    )
    inside = shapely.contains_xy(outline, gx.ravel(), gy.ravel())
    has = cnt > 0
    if not has.any():
        return 0.0
    # Outside the outline the height is 0; inside, a cell without points (a
    # hole) is bridged from around it.
    vals = np.where(has, sums / np.maximum(cnt, 1), np.where(inside, np.nan, 0.0))
    vals = harmonic_fill(vals.reshape(ny, nx)).ravel()
    vals = np.where(inside, vals, 0.0)
    return float(np.clip(vals, 0.0, None).sum() * cell_m * cell_m)


def _confidence(fit, c: _Cluster, p: DetectParams) -> tuple[float, dict]:
    """0..1 from: how much of the crest was seen, how tightly the apexes follow
    the smooth ridge, how typical the section is, and the length."""
    support = float(fit.support)
    tight = float(np.clip(1.0 - fit.apex_rms_m / 0.15, 0.0, 1.0))
    shape = float(np.clip(1.0 - abs(c.fill - 0.6) / 0.3, 0.0, 1.0))
    length = float(np.clip(c.length_m / (2.0 * p.min_length_m), 0.0, 1.0))
    conf = support * (0.5 + 0.5 * tight) * (0.5 + 0.5 * shape) * (0.5 + 0.5 * length)
    return round(conf, 3), {
        "crest_support": round(support, 3),
        "apex_rms_m": round(fit.apex_rms_m, 4),
        "fit_rms_m": round(fit.fit_rms_m, 4),
        "fill_ratio": round(c.fill, 3),
        "sections": fit.slices,
    }


class _Local:
    """The cloud in local metres without a copy of it: rows taken on demand
    (a slice or indices), shifted by the origin in float64."""

    def __init__(self, xyz: np.ndarray, origin: tuple[float, float]) -> None:
        self.xyz = xyz
        self.origin = origin

    def __len__(self) -> int:
        return len(self.xyz)

    def rows(self, idx) -> np.ndarray:
        out = np.array(self.xyz[idx], dtype=np.float64)
        out[:, 0] -= self.origin[0]
        out[:, 1] -= self.origin[1]
        return out


def _end_points(
    local: _Local,
    h: np.ndarray,
    centrelines: list[np.ndarray],
    ground: GroundGrid,
    air: np.ndarray,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per windrow, the points (windrow and ground; an even share of at most
    ``END_SCAN_POINTS`` of a big cloud) within
    ``END_BOX_M`` of its provisional ends: local xy and height above ground.
    One pass over the cloud through a 1 m raster of the boxes."""
    ny, nx = ground.z_m.shape
    cell = ground.cell_m
    xe, ye = ground.x0_m - 0.5 * cell, ground.y0_m - 0.5 * cell
    r = int(np.ceil(END_BOX_M / cell))
    wanted = np.zeros((ny, nx), dtype=bool)
    for line in centrelines:
        for e in (line[0], line[-1]):
            i = int((e[1] - ye) / cell)
            j = int((e[0] - xe) / cell)
            wanted[max(0, i - r) : max(0, i + r + 1), max(0, j - r) : max(0, j + r + 1)] = True
    # Tens of points per square metre are plenty for an end: big clouds are
    # read at a stride (the end finder's slices adapt to the density).
    stride = max(1, len(local) // END_SCAN_POINTS)
    parts = []
    step = 4_000_000
    for a in range(0, len(local), step * stride):
        part = local.rows(slice(a, a + step * stride, stride))
        ix = np.clip(((part[:, 0] - xe) / cell).astype(np.int32), 0, nx - 1)
        iy = np.clip(((part[:, 1] - ye) / cell).astype(np.int32), 0, ny - 1)
        keep = wanted[iy, ix] & ~air[a : a + step * stride : stride]
        parts.append(np.flatnonzero(keep) * stride + a)
    picked = np.concatenate(parts)
    pxy = local.rows(picked)[:, :2]
    out = []
    for line in centrelines:
        near = np.zeros(len(picked), dtype=bool)
        for e in (line[0], line[-1]):
            near |= (np.abs(pxy[:, 0] - e[0]) < END_BOX_M) & (np.abs(pxy[:, 1] - e[1]) < END_BOX_M)
        idx = picked[near]
        idx = idx[:: max(1, len(idx) // (2 * END_POINTS))]
        out.append((local.rows(idx)[:, :2], h[idx].astype(np.float64)))
    return out


def detect(
    xyz: np.ndarray,
    params: DetectParams | None = None,
    progress: Progress | None = None,
    in_place: bool = False,
    validated: bool = False,
) -> Detection:
    """Windrows and obstacles in a cloud (N, 3) float64 in map coordinates.

    The cloud is never copied whole nor changed: each stage takes the rows
    it needs, shifted to the local origin (``in_place`` is kept for callers;
    it changes nothing). ``validated``: the cloud
    comes from ``read_cloud`` (float64, finite, in range), not checked again.
    Raises WindrowError when no windrow is found (the message says what was
    found instead)."""
    p = params or DetectParams()
    say = progress or (lambda _msg: None)
    stats: dict = {"points": int(len(xyz))}
    timer, cpu = time.perf_counter(), time.process_time()

    def lap(name: str) -> None:
        """Wall and CPU seconds of a stage (on a busy machine the CPU time is the steadier)."""
        nonlocal timer, cpu
        now, now_cpu = time.perf_counter(), time.process_time()
        stats[f"{name}_s"] = round(now - timer, 3)
        stats[f"{name}_cpu_s"] = round(now_cpu - cpu, 3)
        timer, cpu = now, now_cpu

    if not validated:  # read_cloud has validated what it read
        xyz = validate(xyz)
    if p.crop is not None:
        x0, y0, x1, y1 = p.crop
        keep = (xyz[:, 0] >= x0) & (xyz[:, 0] <= x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] <= y1)
        xyz = xyz[keep]
        if not len(xyz):
            raise WindrowError(f"the crop box {p.crop} holds no point of the cloud")
    sample = xyz[:: max(1, len(xyz) // 100_000), :2]
    origin = (float(np.round(np.median(sample[:, 0]))), float(np.round(np.median(sample[:, 1]))))
    local = _Local(xyz, origin)
    lap("origin")
    say("ground model")
    ground = fit_ground(
        local.rows(slice(None, None, max(1, len(xyz) // GROUND_FIT_POINTS))), p.ground
    )
    h = ground.height_above_m(xyz, origin)
    air = h > p.max_height_m
    stats["ground_cells"] = int(ground.support.sum())
    stats["points_in_the_air"] = int(air.sum())
    lap("ground")
    say("voxel downsample")
    high = np.flatnonzero((h > p.min_height_m) & ~air)
    stats["points_above_ground"] = int(len(high))
    if len(high) < p.min_cluster_voxels:
        raise WindrowError(
            f"no windrow in the cloud: only {len(high)} points stand more than "
            f"{p.min_height_m:g} m above the ground"
        )
    pts = local.rows(high)
    pts[:, 2] = h[high]
    vox, _ = _voxelise(pts, p.voxel_m)
    del pts
    stats["voxels"] = int(len(vox))
    lap("voxels")
    say(f"clustering {len(vox)} voxels")
    vox, labels = _cluster_voxels(vox, p)
    stats["voxel_outliers"] = int(stats["voxels"] - len(vox))
    lap("dbscan")
    clusters: list[_Cluster] = []
    for lab in range(int(labels.max()) + 1 if len(labels) else 0):
        idx = np.flatnonzero(labels == lab)
        if len(idx) < p.min_cluster_voxels:
            continue
        c = _Cluster(idx, vox[idx, :2], vox[idx, 2])
        _describe_shape(c)
        clusters.append(c)
    stats["clusters"] = len(clusters)
    clusters = _merge_pieces(clusters, p)
    stats["clusters_after_merge"] = len(clusters)
    candidates, obstacles = [], []
    for c in clusters:
        reason = _reject_reason(c, p)
        if reason is None:
            candidates.append(c)
        else:
            obstacles.append((c, reason))
    lap("shape")
    say(f"assigning the cloud to {len(candidates)} candidate windrows")
    members: list[np.ndarray] = [np.zeros(0, dtype=np.int64) for _ in candidates]
    if candidates:
        vox_label = np.full(len(vox), -1, dtype=np.int64)
        for k, c in enumerate(candidates):
            vox_label[c.voxels] = k
        sel = np.flatnonzero(vox_label >= 0)
        cand = np.flatnonzero((h > p.assign_min_height_m) & ~air)
        labels_full = _assign(
            local.rows(cand)[:, :2], h[cand], vox[sel], vox_label[sel], p.assign_radius_m
        )
        order = np.argsort(labels_full, kind="stable")
        bounds = np.searchsorted(labels_full[order], np.arange(len(candidates) + 1))
        members = [cand[order[bounds[k] : bounds[k + 1]]] for k in range(len(candidates))]
        stats["points_assigned"] = int((labels_full >= 0).sum())
    lap("assign")
    say("ridges, outlines and turning lines")
    found = []
    ends_of = _end_points(local, h, [c.centreline for c in candidates], ground, air)
    for c, idx, (end_xy, end_h) in zip(candidates, members, ends_of, strict=True):
        # The shape needs a few hundred thousand points, not millions.
        fit_idx = idx[:: max(1, len(idx) // FIT_POINTS)]
        # The volume: a mean height per 0.25 m cell, tens of points per cell suffice.
        vol_idx = idx[:: max(1, len(idx) // VOLUME_POINTS)]
        xy = local.rows(fit_idx)[:, :2]
        hh = h[fit_idx].astype(np.float64)
        try:
            fit = fit_ridge(xy, hh, c.centreline, ground_xy=end_xy, ground_h=end_h)
        except ValueError as err:
            obstacles.append((c, f"no crest line ({err})"))
            continue
        tip0, tip1 = fit.ridge_xy[0], fit.ridge_xy[-1]
        outline = _outline(fit.outline_xy)
        tl = turning_line(outline, tip0, tip1, p.clear_width_m, p.curve_min_radius_m)
        conf, figures = _confidence(fit, c, p)
        figures["coverage_straight"] = round(tl.coverage_straight, 4)
        ridge_z = ground.height_m(fit.ridge_xy[:, 0], fit.ridge_xy[:, 1]) + fit.ridge_h
        length = float(arc_length(fit.ridge_xy)[-1])
        o = np.array(origin)
        found.append(
            dict(
                ridge=np.column_stack([fit.ridge_xy + o, ridge_z]),
                base_outline=np.asarray(outline.exterior.coords) + o,
                turning_line=tl.points + o,
                turning_line_kind=tl.kind,
                coverage=round(tl.coverage, 4),
                length_m=round(length, 3),
                base_width_m=round(fit.base_width_m, 3),
                height_m=round(fit.height_m, 3),
                volume_m3=round(
                    _volume(local.rows(vol_idx)[:, :2], h[vol_idx].astype(np.float64), outline),
                    2,
                ),
                confidence=conf,
                points=int(len(idx)),
                figures=figures,
            )
        )
    lap("ridges")
    ids = number_windrows([f["ridge"] for f in found])
    windrows = sorted(
        (DetectedWindrow(id=i, **f) for i, f in zip(ids, found, strict=True)), key=lambda w: w.id
    )
    obst = []
    for c, reason in obstacles:
        hull = MultiPoint(c.xy).convex_hull.buffer(0.2)
        ring = np.asarray(getattr(hull, "exterior", hull.envelope.exterior).coords) + np.array(
            origin
        )
        obst.append(Obstacle(ring, round(c.height_m, 2), reason, int(len(c.voxels))))
    stats["windrows"] = len(windrows)
    stats["obstacles"] = len(obst)
    if not windrows:
        what = "; ".join(f"{o.reason}" for o in obst[:5]) or "no cluster at all"
        raise WindrowError(f"no windrow in the cloud ({len(obst)} other objects: {what})")
    return Detection(origin, windrows, obst, ground, stats)

"""Synthetic compost plants with ground truth: what the LiDAR scans and detection must find.

A plant is the yard and everything on it, in *local metres* (x east, y north,
z up) around ``origin_xy``, the map (UTM-sized) coordinates of local (0, 0):
clouds written for the map are ``origin + local`` in float64, never float32.

* **Ground** (``Ground.height_m(x_m, y_m)``, vectorised): a tilted plane (the
  yard drains), slow undulation (tens of metres) and roughness (a random
  field, ~2 cm at metre scale), as sums of random Fourier modes. This is the
  one height function the vehicle plant (terrain under the tracks) and the
  LiDAR share.
* **Windrows** (``WindrowTruth``) with the paper's dimensions: base 2.5-3 m,
  height 1.2-2 m, 35-100 m long. The centreline bends and wanders as a wheel
  loader leaves it (a bow plus a few sinusoids, up to a few decimetres);
  the section is triangular with a rounded crest,
  ``h = H (1 - |n / w|^p)`` (w the half base, p = 1.6); the ends are half
  cones of the same profile, or (``EndShape``) tapers, rounded or steep
  ends. A windrow may have a *gap* (a metre or two with no compost, the
  loader's break): still one windrow.
* **Clutter** that is not a windrow: bunker walls and a loading station
  (boxes, also in the site map as obstacles), a parked wheel loader (boxes),
  a heap of finished compost (a dome).
* **Holes**: discs with no points in the direct-sampled cloud (occlusion
  shadows and dropouts); the LiDAR makes its own occlusion.

Truth: every windrow's crest line (the centreline, z the crest height),
its tips (the base's ends along the centreline: where the compost starts
and ends), base width, height, length tip to tip, volume, footprint.
Windrow ids follow sensing.windrow_ids.number_windrows, the rule detection
numbers by, so a detected id names the same windrow.

``generate(seed, layout)`` makes a plant; layouts: ``rows`` (one block of
parallel windrows), ``blocks`` (two blocks at different angles, mixed
lengths), ``demo`` (four 35-40 m windrows: the quick start's plant), ``short``
(two 12 m windrows: the bench test's plant, below the paper's lengths on
purpose, to keep the test short), ``tapered`` (six curved windrows 1-1.6 m
apart, ends of every ``EndShape``: linear tapers over 1-3 m to a low lip,
rounded, steep, one end lost in an occlusion hole; clutter as usual).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon

from sensing.windrow_ids import number_windrows

LAYOUTS = ("rows", "blocks", "demo", "short", "tapered")
PROFILE_EXPONENT = 1.6
CENTRELINE_SPACING_M = 0.05


# -- ground -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Ground:
    """z = z0 + gx x + gy y + sum_k a_k sin(kx_k x + ky_k y + phi_k) (local metres)."""

    z0_m: float
    slope_x: float  # dz/dx
    slope_y: float
    kx: np.ndarray = field(repr=False)
    ky: np.ndarray = field(repr=False)
    amp_m: np.ndarray = field(repr=False)
    phase: np.ndarray = field(repr=False)

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        slope: float = 0.03,
        undulation_m: float = 0.25,
        roughness_m: float = 0.02,
    ) -> Ground:
        """A yard sloping by ``slope`` in a random direction, undulating by about
        ``undulation_m`` over 25-80 m and rough by ``roughness_m`` (RMS) at 0.8-5 m."""
        direction = rng.uniform(0, 2 * math.pi)
        modes = []
        for n, (lo, hi), rms in ((6, (25.0, 80.0), undulation_m), (40, (0.8, 5.0), roughness_m)):
            wavelength = rng.uniform(lo, hi, n)
            angle = rng.uniform(0, 2 * math.pi, n)
            k = 2 * math.pi / wavelength
            # n modes of amplitude a: RMS a sqrt(n / 2)
            amp = np.full(n, rms * math.sqrt(2.0 / n))
            modes.append(
                (k * np.cos(angle), k * np.sin(angle), amp, rng.uniform(0, 2 * math.pi, n))
            )
        kx, ky, amp, phase = (np.concatenate(parts) for parts in zip(*modes, strict=True))
        return cls(
            z0_m=float(rng.uniform(380.0, 420.0)),
            slope_x=slope * math.cos(direction),
            slope_y=slope * math.sin(direction),
            kx=kx,
            ky=ky,
            amp_m=amp,
            phase=phase,
        )

    def height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Ground height at local (x, y), vectorised; any array shapes that broadcast."""
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        z = self.z0_m + self.slope_x * x + self.slope_y * y
        for kx, ky, a, ph in zip(self.kx, self.ky, self.amp_m, self.phase, strict=True):
            z = z + a * np.sin(kx * x + ky * y + ph)
        return z


# -- windrows ----------------------------------------------------------------------------


def profile(u: np.ndarray) -> np.ndarray:
    """Share of the crest height at |n| / w = u: 1 at the crest, 0 at the base edge."""
    u = np.abs(np.asarray(u, dtype=float))
    return np.where(u < 1.0, 1.0 - np.minimum(u, 1.0) ** PROFILE_EXPONENT, 0.0)


@dataclass(frozen=True)
class EndShape:
    """How a windrow ends beyond its last full-height section (``ds`` metres on).

    * ``cone``: the section's profile turned about the crest's end (the material
      ends a half base on, rounded in plan): the generator's first ends.
    * ``linear``: the crest falls straight over ``length_m`` to a ``lip_m`` high
      lip, then stops; the section narrows to 70 % on the way (a loader's taper).
    * ``rounded``: a half ellipsoid ``length_m`` long (height and width fall as
      sqrt(1 - (ds / L)^2)).
    * ``steep``: a cut face: full width, the crest falls to nothing over
      ``length_m`` (0.4-0.6 m: 70 degrees and more).

    The material ends ``length_m`` beyond the last full section (``cone``: the
    half base)."""

    kind: str = "cone"
    length_m: float = 0.0
    lip_m: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in END_KINDS:
            raise ValueError(f"end shape: one of {', '.join(END_KINDS)}, got {self.kind!r}")
        if self.kind != "cone" and self.length_m <= 0.0:
            raise ValueError(f"end shape {self.kind}: length_m must be > 0")

    def reach_m(self, half_base_m: float) -> float:
        return half_base_m if self.kind == "cone" else self.length_m

    def height(self, ds: np.ndarray, n: np.ndarray, height_m: float, w: float) -> np.ndarray:
        """Compost height at ``ds`` >= 0 beyond the last full section, ``n`` across."""
        if self.kind == "cone":
            return height_m * profile(np.hypot(ds, n) / w)
        L = self.length_m
        u = np.clip(ds / L, 0.0, 1.0)
        if self.kind == "linear":
            crest = self.lip_m + (height_m - self.lip_m) * (1.0 - u)
            width = w * (1.0 - 0.3 * u)
        elif self.kind == "rounded":
            q = np.sqrt(np.clip(1.0 - u * u, 0.0, 1.0))
            crest, width = height_m * q, w * np.maximum(q, 1e-6)
        else:  # steep
            crest, width = height_m * (1.0 - u), np.full(np.shape(u), w)
        return np.where(ds <= L, crest * profile(n / width), 0.0)

    def half_width(self, ds: np.ndarray, w: float) -> np.ndarray:
        """Half width of the base ``ds`` beyond the last full section (the footprint)."""
        L = self.reach_m(w)
        u = np.clip(ds / L, 0.0, 1.0)
        if self.kind == "cone":
            return np.sqrt(np.clip(w * w - ds * ds, 0.0, None))
        if self.kind == "linear":
            return w * (1.0 - 0.3 * u)
        if self.kind == "rounded":
            return w * np.sqrt(np.clip(1.0 - u * u, 0.0, 1.0))
        return np.full(np.shape(u), w)


END_KINDS = ("cone", "linear", "rounded", "steep")
CONE = EndShape()


@dataclass(frozen=True)
class WindrowTruth:
    """One windrow: dense crest line from the first to the last full-height
    section (s = 0 .. crest length), its profile, and where compost lies;
    ``ends`` says how it ends at s = 0 and at the crest length."""

    id: int
    centreline_m: np.ndarray = field(repr=False)  # (M, 2) local, uniform spacing
    base_width_m: float
    height_m: float
    pieces: tuple[tuple[float, float], ...]  # s intervals with compost at full height
    ends: tuple[EndShape, EndShape] = (CONE, CONE)
    _tree: cKDTree = field(init=False, repr=False, compare=False)
    _s: np.ndarray = field(init=False, repr=False, compare=False)
    _tangent: np.ndarray = field(init=False, repr=False, compare=False)
    _ext: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        c = self.centreline_m
        seg = np.hypot(*np.diff(c, axis=0).T)
        s = np.concatenate(([0.0], np.cumsum(seg)))
        t = np.gradient(c, axis=0)
        t /= np.hypot(t[:, 0], t[:, 1])[:, None]
        # The caps: the centreline extended straight along its end tangents.
        w = self.half_base_m
        reach = [max(w, e.reach_m(w)) for e in self.ends]
        n0 = int(math.ceil(reach[0] / CENTRELINE_SPACING_M)) + 2
        n1 = int(math.ceil(reach[1] / CENTRELINE_SPACING_M)) + 2
        d0 = CENTRELINE_SPACING_M * np.arange(n0, 0, -1)
        d1 = CENTRELINE_SPACING_M * np.arange(1, n1 + 1)
        head = c[0] - d0[:, None] * t[0]
        tail = c[-1] + d1[:, None] * t[-1]
        ext = np.vstack([head, c, tail])
        ext_s = np.concatenate([-d0, s, s[-1] + d1])
        ext_t = np.vstack([np.repeat(t[:1], n0, 0), t, np.repeat(t[-1:], n1, 0)])
        object.__setattr__(self, "_tree", cKDTree(ext))
        object.__setattr__(self, "_s", ext_s)
        object.__setattr__(self, "_tangent", ext_t)
        object.__setattr__(self, "_ext", ext)

    @property
    def half_base_m(self) -> float:
        return 0.5 * self.base_width_m

    @property
    def crest_length_m(self) -> float:
        """The full-height part's length (the centreline's)."""
        return float(np.hypot(*np.diff(self.centreline_m, axis=0).T).sum())

    @property
    def end_reach_m(self) -> tuple[float, float]:
        """How far the material runs beyond the first and the last full section."""
        w = self.half_base_m
        return self.ends[0].reach_m(w), self.ends[1].reach_m(w)

    @property
    def length_m(self) -> float:
        """Tip to tip along the centreline (crest length plus the two ends)."""
        return self.crest_length_m + sum(self.end_reach_m)

    def tips_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Start and end of the material along the centreline (local x, y)."""
        c, t = self.centreline_m, self._tangent
        r0, r1 = self.end_reach_m
        return c[0] - r0 * t[0], c[-1] + r1 * t[-1]

    def ridge_m(self, spacing_m: float = 0.1) -> np.ndarray:
        """The crest line tip to tip, (K, 2) local, uniform spacing."""
        a, b = self.tips_m()
        pts = np.vstack([a, self.centreline_m, b])
        seg = np.hypot(*np.diff(pts, axis=0).T)
        s = np.concatenate(([0.0], np.cumsum(seg)))
        su = np.linspace(0.0, s[-1], max(2, int(s[-1] / spacing_m) + 1))
        return np.column_stack([np.interp(su, s, pts[:, 0]), np.interp(su, s, pts[:, 1])])

    def station(
        self, x_m: np.ndarray, y_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, n, distance to the extended centreline) of local points."""
        pts = np.column_stack([np.ravel(x_m), np.ravel(y_m)])
        dist, idx = self._tree.query(pts, distance_upper_bound=self.half_base_m + 0.5)
        near = np.isfinite(dist)
        s = np.full(len(pts), np.nan)
        n = np.full(len(pts), np.nan)
        i = idx[near]
        d = pts[near] - self._ext[i]
        t = self._tangent[i]
        s[near] = self._s[i] + d[:, 0] * t[:, 0] + d[:, 1] * t[:, 1]
        n[near] = -d[:, 0] * t[:, 1] + d[:, 1] * t[:, 0]
        return s, n, dist

    def height_sn(self, s: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Compost height at stations ``s`` (along the extended centreline) and
        offsets ``n``: each piece at full height, its outer ends by ``ends``,
        the ends at a gap as cones."""
        s, n = np.asarray(s, dtype=float), np.asarray(n, dtype=float)
        h = np.zeros(np.broadcast(s, n).shape)
        w = self.half_base_m
        last = len(self.pieces) - 1
        for k, (a, b) in enumerate(self.pieces):
            head = self.ends[0] if k == 0 else CONE
            tail = self.ends[1] if k == last else CONE
            inside = (s >= a) & (s <= b)
            part = np.where(inside, self.height_m * profile(n / w), 0.0)
            part = np.where(s < a, head.height(a - s, n, self.height_m, w), part)
            part = np.where(s > b, tail.height(s - b, n, self.height_m, w), part)
            h = np.maximum(h, part)
        return h

    def height_above_ground_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Compost height above the ground at local (x, y) (0 off the windrow)."""
        shape = np.shape(x_m)
        s, n, _ = self.station(x_m, y_m)
        h = np.zeros(len(s))
        ok = np.isfinite(s)
        h[ok] = self.height_sn(s[ok], n[ok])
        return h.reshape(shape)

    def point_sn(self, s: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Local (x, y) of stations along the extended centreline and offsets across."""
        s = np.asarray(s, dtype=float)
        n = np.asarray(n, dtype=float)
        px = np.interp(s, self._s, self._ext[:, 0])
        py = np.interp(s, self._s, self._ext[:, 1])
        tx = np.interp(s, self._s, self._tangent[:, 0])
        ty = np.interp(s, self._s, self._tangent[:, 1])
        norm = np.hypot(tx, ty)
        tx, ty = tx / norm, ty / norm
        return np.stack([px - n * ty, py + n * tx], axis=-1)

    def footprint(self) -> Polygon:
        """The base outline (local), ends included: each piece's two edges at
        the half base, run round its ends by the end shapes' half widths."""
        w = self.half_base_m
        parts = []
        last = len(self.pieces) - 1
        for k, (a, b) in enumerate(self.pieces):
            head = self.ends[0] if k == 0 else CONE
            tail = self.ends[1] if k == last else CONE
            r0, r1 = head.reach_m(w), tail.reach_m(w)
            s = np.concatenate(
                [
                    a - r0 * (1.0 - np.sin(np.linspace(0.0, 0.5 * np.pi, 24))),
                    np.linspace(a, b, max(2, int((b - a) / 0.25) + 1))[1:-1],
                    b + r1 * np.sin(np.linspace(0.0, 0.5 * np.pi, 24)),
                ]
            )
            half = np.where(
                s < a, head.half_width(a - s, w), np.where(s > b, tail.half_width(s - b, w), w)
            )
            left = self.point_sn(s, half)
            right = self.point_sn(s[::-1], -half[::-1])
            ring = np.vstack([left, right, left[:1]])
            parts.append(shapely.make_valid(Polygon(ring)).buffer(0))
        return shapely.unary_union(parts).simplify(0.01)

    def volume_m3(self, cell_m: float = 0.1) -> float:
        """Compost volume by integration on a grid over the footprint."""
        minx, miny, maxx, maxy = self.footprint().bounds
        xs = np.arange(minx, maxx + cell_m, cell_m)
        ys = np.arange(miny, maxy + cell_m, cell_m)
        total = 0.0
        for y0 in range(0, len(ys), 200):
            gx, gy = np.meshgrid(xs, ys[y0 : y0 + 200])
            total += float(self.height_above_ground_m(gx, gy).sum())
        return total * cell_m * cell_m


def _wandering_centreline(
    rng: np.random.Generator,
    start: np.ndarray,
    heading_rad: float,
    crest_length_m: float,
    wander_m: float,
) -> np.ndarray:
    """A crooked line as a loader leaves it: a bow (sagitta up to ``wander_m``)
    plus three sinusoids along the main axis, resampled uniformly."""
    n = int(crest_length_m / 0.01) + 1
    u = np.linspace(0.0, crest_length_m, n)
    lateral = (
        rng.uniform(-1.0, 1.0) * wander_m * 4.0 * (u / crest_length_m) * (1.0 - u / crest_length_m)
    )
    for _ in range(3):
        wavelength = rng.uniform(12.0, 45.0)
        lateral += (
            rng.uniform(0.05, 0.3)
            * wander_m
            * np.sin(2 * math.pi * u / wavelength + rng.uniform(0, 2 * math.pi))
        )
    lateral -= lateral[0]
    tx, ty = math.cos(heading_rad), math.sin(heading_rad)
    pts = np.column_stack([start[0] + u * tx - lateral * ty, start[1] + u * ty + lateral * tx])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    # Trim to the wanted arc length and resample at the centreline spacing.
    m = int(crest_length_m / CENTRELINE_SPACING_M) + 1
    su = np.linspace(0.0, min(crest_length_m, s[-1]), m)
    return np.column_stack([np.interp(su, s, pts[:, 0]), np.interp(su, s, pts[:, 1])])


# -- clutter ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Box:
    """A box standing on the ground: wall, loading station, part of a wheel loader."""

    kind: str  # "wall" | "loading_station" | "wheel_loader"
    centre_m: tuple[float, float]
    length_m: float  # along yaw
    width_m: float
    height_m: float
    yaw_rad: float
    base_z_m: float  # where a level box stands (the ground at its highest corner)
    lift_m: float = 0.0  # bottom above base (a loader's body above its wheels)

    def polygon(self) -> Polygon:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        hl, hw = 0.5 * self.length_m, 0.5 * self.width_m
        corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
        return Polygon(
            [
                (self.centre_m[0] + c * a - s * b, self.centre_m[1] + s * a + c * b)
                for a, b in corners
            ]
        )

    @property
    def follows_ground(self) -> bool:
        """A long wall is built on the sloping yard: its base and top follow the
        ground. A compact box (station, machine) stands level, on its highest corner."""
        return self.kind == "wall"

    def top_z(self, ground: Ground, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        if self.follows_ground:
            return ground.height_m(x_m, y_m) + self.height_m
        return np.full(np.shape(x_m), self.base_z_m + self.lift_m + self.height_m)

    def bottom_z(self, ground: Ground, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Where a vertical face starts: on the ground (the model is a solid box)."""
        return ground.height_m(x_m, y_m)


@dataclass(frozen=True)
class Heap:
    """A dome of finished compost: h = H (1 - (r / R)^2)^0.7."""

    centre_m: tuple[float, float]
    radius_m: float
    height_m: float

    def height_above_ground_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        r = np.hypot(np.asarray(x_m) - self.centre_m[0], np.asarray(y_m) - self.centre_m[1])
        q = np.clip(1.0 - (r / self.radius_m) ** 2, 0.0, None)
        return self.height_m * q**0.7

    def polygon(self) -> Polygon:
        return shapely.Point(self.centre_m).buffer(self.radius_m, quad_segs=16)


# -- the plant --------------------------------------------------------------------------


@dataclass(frozen=True)
class CompostPlant:
    name: str
    seed: int
    layout: str
    origin_xy: tuple[float, float]  # map coordinates (UTM-sized) of local (0, 0)
    ground: Ground
    windrows: tuple[WindrowTruth, ...]
    boxes: tuple[Box, ...]
    heaps: tuple[Heap, ...]
    boundary_m: np.ndarray = field(repr=False)  # (K, 2) local, the yard's edge
    holes: tuple[tuple[float, float, float], ...]  # (x, y, radius) with no points
    start_pose: tuple[float, float, float]  # where the turner waits (local, yaw)
    park_pose: tuple[float, float, float]  # where it goes after the job

    def height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """The ground (local metres): the shared height function."""
        return self.ground.height_m(x_m, y_m)

    def compost_height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Compost above the ground (windrows and heaps) at local (x, y)."""
        h = np.zeros(np.shape(x_m))
        for w in self.windrows:
            h = np.maximum(h, w.height_above_ground_m(x_m, y_m))
        for hp in self.heaps:
            h = np.maximum(h, hp.height_above_ground_m(x_m, y_m))
        return h

    def surface_height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Ground plus compost (the boxes are separate solids)."""
        return self.height_m(x_m, y_m) + self.compost_height_m(x_m, y_m)

    def boundary(self) -> Polygon:
        return Polygon(self.boundary_m)

    def windrow(self, windrow_id: int) -> WindrowTruth:
        for w in self.windrows:
            if w.id == windrow_id:
                return w
        raise KeyError(windrow_id)

    def to_map(self, xy_m: np.ndarray) -> np.ndarray:
        return np.asarray(xy_m, dtype=float) + np.asarray(self.origin_xy)

    def site_obstacles(self) -> list[Polygon]:
        """Fixed structures a site map knows: walls and the loading station."""
        return [b.polygon() for b in self.boxes if b.kind in ("wall", "loading_station")]

    # -- files ----------------------------------------------------------------------
    def site_geojson(self) -> dict:
        """The site map for route planning, in map coordinates: the yard's
        boundary and the fixed structures inside it (walls, loading station)."""
        ox, oy = self.origin_xy

        def ring(poly: Polygon) -> list[list[float]]:
            return [[round(x + ox, 4), round(y + oy, 4)] for x, y in poly.exterior.coords]

        feats = [
            {
                "type": "Feature",
                "properties": {"kind": "boundary", "name": self.name},
                "geometry": {"type": "Polygon", "coordinates": [ring(self.boundary())]},
            }
        ]
        for i, poly in enumerate(self.site_obstacles()):
            feats.append(
                {
                    "type": "Feature",
                    "properties": {"kind": "obstacle", "name": f"structure {i + 1}"},
                    "geometry": {"type": "Polygon", "coordinates": [ring(poly)]},
                }
            )
        x, y, yaw = self.park_pose
        feats.append(
            {
                "type": "Feature",
                "properties": {"kind": "park", "yaw_rad": yaw},
                "geometry": {"type": "Point", "coordinates": [x + ox, y + oy]},
            }
        )
        return {"type": "FeatureCollection", "features": feats}

    def truth(self) -> dict:
        """Ground truth in map coordinates (JSON-ready)."""
        ox, oy = self.origin_xy
        out = []
        for w in self.windrows:
            ridge = w.ridge_m(0.5)
            z = self.height_m(ridge[:, 0], ridge[:, 1]) + w.height_m
            a, b = w.tips_m()
            out.append(
                {
                    "id": w.id,
                    "ridge": [[x + ox, y + oy, zz] for (x, y), zz in zip(ridge, z, strict=True)],
                    "start": [float(a[0] + ox), float(a[1] + oy)],
                    "end": [float(b[0] + ox), float(b[1] + oy)],
                    "length_m": w.length_m,
                    "base_width_m": w.base_width_m,
                    "height_m": w.height_m,
                    "volume_m3": w.volume_m3(),
                    "gaps": [
                        [w.pieces[i][1], w.pieces[i + 1][0]] for i in range(len(w.pieces) - 1)
                    ],
                }
            )
        clutter = [
            {"kind": b.kind, "centre": [b.centre_m[0] + ox, b.centre_m[1] + oy]} for b in self.boxes
        ]
        clutter += [
            {"kind": "heap", "centre": [h.centre_m[0] + ox, h.centre_m[1] + oy]} for h in self.heaps
        ]
        return {
            "name": self.name,
            "seed": self.seed,
            "layout": self.layout,
            "origin_xy": list(self.origin_xy),
            "windrows": out,
            "clutter": clutter,
            "start_pose": [self.start_pose[0] + ox, self.start_pose[1] + oy, self.start_pose[2]],
            "park_pose": [self.park_pose[0] + ox, self.park_pose[1] + oy, self.park_pose[2]],
        }

    def write(self, folder: str | Path) -> dict[str, Path]:
        """site.geojson (boundary, structures, park) and truth.json into ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        files = {"site": folder / "site.geojson", "truth": folder / "truth.json"}
        for key, data in (("site", self.site_geojson()), ("truth", self.truth())):
            tmp = files[key].with_suffix(".tmp")
            tmp.write_text(json.dumps(data, indent=1) + "\n")
            tmp.replace(files[key])
        return files


# -- generation -------------------------------------------------------------------------


@dataclass(frozen=True)
class _LayoutSpec:
    blocks: tuple[tuple[int, float], ...]  # (windrows in the block, angle offset)
    length_m: tuple[float, float]
    spacing_m: tuple[float, float]  # centre to centre
    wander_m: float
    gaps: int  # windrows that get a gap
    clutter: bool = True
    windrow_holes: bool = True
    tapered: bool = False  # ends of every shape (EndShape), lanes of lane_m between the bases
    lane_m: tuple[float, float] = (1.0, 1.6)


_SPECS = {
    "rows": _LayoutSpec(((5, 0.0),), (35.0, 60.0), (6.0, 7.0), 0.45, 1),
    "blocks": _LayoutSpec(((3, 0.0), (3, math.radians(70))), (35.0, 100.0), (6.0, 7.0), 0.5, 1),
    "demo": _LayoutSpec(((4, 0.0),), (35.0, 40.0), (6.5, 7.0), 0.4, 0),
    "short": _LayoutSpec(((2, 0.0),), (12.0, 12.0), (7.0, 7.0), 0.15, 0, windrow_holes=False),
    "tapered": _LayoutSpec(((6, 0.0),), (30.0, 60.0), (0.0, 0.0), 0.4, 1, tapered=True),
}


def _tapered_ends(rng: np.random.Generator, count: int) -> list[tuple[EndShape, EndShape]]:
    """Ends of every shape at a start and at an end: linear over 1, 2 and 3 m
    (lips of 4-12 cm, one without), rounded, steep; the shapes at the ends run
    the list backwards, so each kind meets both directions."""
    kinds = [
        lambda: EndShape("linear", rng.uniform(0.9, 1.3), rng.uniform(0.06, 0.12)),
        lambda: EndShape("linear", rng.uniform(1.8, 2.2), rng.uniform(0.04, 0.10)),
        lambda: EndShape("linear", rng.uniform(2.7, 3.0), 0.0),
        lambda: EndShape("rounded", rng.uniform(1.5, 2.5)),
        lambda: EndShape("steep", rng.uniform(0.4, 0.6)),
        lambda: EndShape("linear", rng.uniform(1.8, 2.2), rng.uniform(0.06, 0.12)),
    ]
    heads = [kinds[i % len(kinds)]() for i in range(count)]
    tails = [kinds[(len(kinds) - 1 - i) % len(kinds)]() for i in range(count)]
    return list(zip(heads, tails, strict=True))


def generate(seed: int = 0, layout: str = "rows") -> CompostPlant:
    """A plant from ``seed`` and ``layout`` (one of LAYOUTS); the same inputs
    give the same plant."""
    if layout not in _SPECS:
        raise ValueError(f"layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    spec = _SPECS[layout]
    rng = np.random.default_rng([seed, LAYOUTS.index(layout)])
    ground = Ground.random(rng, slope=rng.uniform(0.015, 0.05))
    main = rng.uniform(-math.pi, math.pi)
    raw: list[tuple[np.ndarray, float, float, tuple[tuple[float, float], ...]]] = []
    main_t = np.array([math.cos(main), math.sin(main)])
    gap_budget = spec.gaps
    for count, offset in spec.blocks:
        heading = main + offset
        t = np.array([math.cos(heading), math.sin(heading)])
        nrm = np.array([-t[1], t[0]])
        block: list[tuple[np.ndarray, float, float, tuple[tuple[float, float], ...]]] = []
        across = 0.0
        prev_base = 0.0
        for i in range(count):
            if i and not spec.tapered:
                across += rng.uniform(*spec.spacing_m)
            length = rng.uniform(*spec.length_m)
            base = rng.uniform(2.5, 3.0)
            height = rng.uniform(1.2, 2.0)
            stagger = rng.uniform(-3.0, 3.0)
            lane = rng.uniform(*spec.lane_m) if spec.tapered else 0.0
            if i and spec.tapered:
                across += 0.5 * (prev_base + base) + lane
            prev_base = base
            start = nrm * across + t * stagger - t * 0.5 * length
            crest = max(length - base, 4.0)
            line = _wandering_centreline(rng, start, heading, crest, spec.wander_m)
            if i and spec.tapered:  # the wander may not close the lane
                prev_line = block[-1][0]
                gap = shapely.LineString(line).distance(shapely.LineString(prev_line))
                short = 0.5 * (block[-1][1] + base) + lane - gap
                if short > 0:
                    line = line + nrm * short
                    across += short
            pieces: tuple[tuple[float, float], ...] = ((0.0, crest),)
            if gap_budget and i == count // 2 and crest > 20.0:
                g0 = rng.uniform(0.35, 0.55) * crest
                pieces = ((0.0, g0), (g0 + base + rng.uniform(1.0, 2.0), crest))
                gap_budget -= 1
            block.append((line, base, height, pieces))
        if raw:  # the next block beyond the previous ones along the main axis, a yard between
            prev = np.vstack([c for c, *_ in raw]) @ main_t
            here = np.vstack([c for c, *_ in block]) @ main_t
            shift = main_t * (prev.max() - here.min() + 28.0)
            block = [(line + shift, *rest) for line, *rest in block]
        raw += block
    # Number them as detection will (sensing.windrow_ids.number_windrows).
    order = number_windrows([line for line, *_ in raw])
    ends = _tapered_ends(rng, len(raw)) if spec.tapered else [(CONE, CONE)] * len(raw)
    windrows = tuple(
        WindrowTruth(order[k], line, base, height, pieces, ends[k])
        for k, (line, base, height, pieces) in enumerate(raw)
    )
    windrows = tuple(sorted(windrows, key=lambda w: w.id))
    field_poly = shapely.unary_union([w.footprint() for w in windrows])
    # Orientation of the main block for the yard's rectangle.
    t = np.array([math.cos(main), math.sin(main)])
    nrm = np.array([-t[1], t[0]])
    pts = np.asarray(field_poly.convex_hull.exterior.coords)
    along, across = pts @ t, pts @ nrm
    headland, side = 18.0, 16.0
    a0, a1 = along.min() - headland, along.max() + headland
    c0, c1 = across.min() - side, across.max() + side

    def at(a: float, c: float) -> np.ndarray:
        return t * a + nrm * c

    boundary = np.array([at(a0, c0), at(a1, c0), at(a1, c1), at(a0, c1), at(a0, c0)])
    boxes: list[Box] = []
    heaps: list[Heap] = []

    def level(box: Box) -> Box:
        corners = np.asarray(box.polygon().exterior.coords)
        top = float(ground.height_m(corners[:, 0], corners[:, 1]).max())
        return Box(
            box.kind,
            box.centre_m,
            box.length_m,
            box.width_m,
            box.height_m,
            box.yaw_rad,
            top,
            box.lift_m,
        )

    holes: list[tuple[float, float, float]] = []
    if spec.clutter:
        gz = ground.height_m
        # A bunker wall along the far side, inside the yard.
        wl = 0.6 * (a1 - a0)
        wc = at(0.5 * (a0 + a1), c1 - 1.5)
        boxes.append(Box("wall", (wc[0], wc[1]), wl, 0.4, 2.8, main, float(gz(*wc))))
        # A loading station (a roofed box) near the near side's end, a heap of
        # finished compost in the middle of the near side, a parked wheel
        # loader (body on its wheels and the bucket) near the other end;
        # nothing overlaps (a small yard moves the loader along).
        lc = at(a1 - 9.0, c0 + 6.0)
        boxes.append(level(Box("loading_station", (lc[0], lc[1]), 6.0, 4.0, 4.0, main, 0.0)))
        hc = at(0.5 * (a0 + a1) + rng.uniform(-3, 3), c0 + 7.5)
        heap = Heap((hc[0], hc[1]), rng.uniform(4.0, 5.5), rng.uniform(2.5, 3.2))
        heaps.append(heap)
        taken = shapely.unary_union([boxes[-1].polygon(), heap.polygon()]).buffer(2.0)
        yaw = main + rng.uniform(-0.5, 0.5)
        for along in np.arange(a0 + 14.0, a1 - 6.0, 1.0):
            wlc = at(along, c0 + 6.5)
            body = level(Box("wheel_loader", (wlc[0], wlc[1]), 6.5, 2.6, 2.2, yaw, 0.0, 0.5))
            bk = wlc + 3.8 * np.array([math.cos(yaw), math.sin(yaw)])
            bucket = level(Box("wheel_loader", (bk[0], bk[1]), 1.2, 2.8, 1.0, yaw, 0.0))
            if not taken.intersects(shapely.unary_union([body.polygon(), bucket.polygon()])):
                boxes += [body, bucket]
                break
        # Holes: on two windrows and on the ground.
        on_windrows = min(2, len(windrows)) if spec.windrow_holes else 0
        for w in rng.choice(len(windrows), size=on_windrows, replace=False):
            line = windrows[int(w)].centreline_m
            p = line[int(rng.uniform(0.2, 0.8) * len(line))]
            holes.append((float(p[0]), float(p[1] + 0.0), float(rng.uniform(0.6, 1.2))))
        for _ in range(3):
            p = at(rng.uniform(a0 + 3, a1 - 3), rng.uniform(c0 + 2, c0 + 12))
            holes.append((float(p[0]), float(p[1]), float(rng.uniform(1.0, 2.5))))
        if spec.tapered:  # an end lost in an occlusion hole: the lip and the taper's last 0.6 m
            w = next(w for w in windrows if w.ends[0].kind == "linear" and w.ends[0].length_m > 1.5)
            c = w.point_sn(np.array([-w.end_reach_m[0]]), np.array([0.0]))[0]
            holes.append((float(c[0]), float(c[1]), 0.6))
    start = at(a0 + 8.0, c0 + 12.0 if spec.clutter else c0 + 8.0)
    start_yaw = main
    park = at(a1 - 9.0, c0 + 11.5) if spec.clutter else at(a1 - 8.0, c0 + 8.0)
    if layout == "short":  # the bench test: waiting in line behind windrow 1, a short approach
        a, b = windrows[0].tips_m()
        u = (b - a) / np.hypot(*(b - a))
        start, start_yaw = a - 12.0 * u, math.atan2(u[1], u[0])
    park_yaw = main + math.pi
    if layout == "demo":  # the quick start: waiting in the headland by windrow 2, parking by 4
        ends = [min(w.tips_m(), key=lambda p: float(p @ t)) for w in windrows]
        start, start_yaw = ends[1] - 14.0 * t, main
        park, park_yaw = ends[3] - 12.0 * t, main + math.pi
    origin = (
        float(np.round(rng.uniform(400_000.0, 700_000.0), 3)),
        float(np.round(rng.uniform(5_200_000.0, 5_500_000.0), 3)),
    )
    return CompostPlant(
        name=f"{layout}-{seed}",
        seed=seed,
        layout=layout,
        origin_xy=origin,
        ground=ground,
        windrows=windrows,
        boxes=tuple(boxes),
        heaps=tuple(heaps),
        boundary_m=boundary,
        holes=tuple(holes),
        start_pose=(float(start[0]), float(start[1]), float(start_yaw)),
        park_pose=(float(park[0]), float(park[1]), float(park_yaw)),
    )


# -- a cloud straight from the surfaces ----------------------------------------------------


def sample_cloud(
    plant: CompostPlant,
    n_points: int | None = None,
    points_per_m2: float = 40.0,
    noise_m: float = 0.015,
    outlier_share: float = 1e-4,
    seed: int = 0,
    chunk: int = 1_000_000,
    holes: bool = True,
) -> np.ndarray:
    """A georeferenced cloud (N, 3) float64 in map coordinates, sampled from
    the surfaces: uniform in plan view over the yard (ground, compost, box
    tops), the boxes' walls too, range noise ``noise_m``, no points in the
    holes, a few stray points in the air (dust, birds). ``n_points`` (about)
    overrides the density."""
    rng = np.random.default_rng(seed)
    boundary = plant.boundary()
    area = boundary.area
    if n_points is not None:
        points_per_m2 = n_points / area
    total = int(points_per_m2 * area)
    minx, miny, maxx, maxy = boundary.bounds
    shapely.prepare(boundary)
    box_polys = [b.polygon() for b in plant.boxes]
    for p in box_polys:
        shapely.prepare(p)
    out = []
    made = 0
    ox, oy = plant.origin_xy
    while made < total:
        m = min(chunk, total - made)
        # Oversample the bounding box, keep what is inside the yard.
        k = int(m * (maxx - minx) * (maxy - miny) / area) + 16
        x = rng.uniform(minx, maxx, k)
        y = rng.uniform(miny, maxy, k)
        inside = shapely.contains_xy(boundary, x, y)
        x, y = x[inside][:m], y[inside][:m]
        if holes and plant.holes:
            keep = np.ones(len(x), dtype=bool)
            for hx, hy, r in plant.holes:
                keep &= np.hypot(x - hx, y - hy) > r
            x, y = x[keep], y[keep]
        z = plant.surface_height_m(x, y)
        for b, poly in zip(plant.boxes, box_polys, strict=True):
            on = shapely.contains_xy(poly, x, y)
            z[on] = b.top_z(plant.ground, x[on], y[on])
        z += rng.normal(0.0, noise_m, len(z))
        out.append(np.column_stack([x + ox, y + oy, z]))
        made += m
    # The boxes' vertical faces.
    for b in plant.boxes:
        perimeter = 2 * (b.length_m + b.width_m)
        n = int(points_per_m2 * perimeter * (b.height_m + b.lift_m) * 0.5)
        ring = np.asarray(b.polygon().exterior.coords)
        seg = np.diff(ring, axis=0)
        lens = np.hypot(seg[:, 0], seg[:, 1])
        pick = rng.choice(4, size=n, p=lens / lens.sum())
        f = rng.uniform(0, 1, n)
        xy = ring[pick] + f[:, None] * seg[pick]
        lo = b.bottom_z(plant.ground, xy[:, 0], xy[:, 1])
        hi = b.top_z(plant.ground, xy[:, 0], xy[:, 1])
        zz = lo + rng.uniform(0, 1, n) * (hi - lo)
        xy += rng.normal(0, noise_m, xy.shape)
        out.append(np.column_stack([xy[:, 0] + ox, xy[:, 1] + oy, zz]))
    cloud = np.vstack(out)
    n_out = int(outlier_share * len(cloud))
    if n_out:
        idx = rng.choice(len(cloud), n_out, replace=False)
        cloud[idx, 2] += rng.uniform(3.0, 15.0, n_out)
    return cloud


def truth_ridges(truth: dict) -> list[np.ndarray]:
    """The truth file's ridge lines (map x, y), in id order."""
    return [np.asarray(w["ridge"])[:, :2] for w in sorted(truth["windrows"], key=lambda w: w["id"])]


def plant_summary(plant: CompostPlant) -> list[str]:
    lines = [f"plant {plant.name}: {len(plant.windrows)} windrows, origin {plant.origin_xy}"]
    for w in plant.windrows:
        gaps = " (with a gap)" if len(w.pieces) > 1 else ""
        lines.append(
            f"  windrow {w.id}: {w.length_m:.1f} m long, base {w.base_width_m:.2f} m, "
            f"height {w.height_m:.2f} m{gaps}"
        )
    return lines

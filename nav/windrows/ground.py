"""The yard's ground under the windrows: a grid fit that follows slopes and bumps.

The paper removes the ground with one RANSAC plane. A real yard slopes (it
drains), sags and is rough, so a plane leaves decimetres of ground in the
windrow clusters at one end and cuts the windrow's foot at the other. Here
the ground is a grid (1 m cells):

1. the lowest point per cell, despiked (a cell far below its neighbours'
   median is a stray return, not a pit);
2. a morphological opening (the progressive morphological filter's idea,
   Zhang et al. 2003) with a window wider than any windrow: every object
   narrower than the window disappears, a slope survives exactly (erosion
   and dilation of a plane with a flat window cancel);
3. the points within ``threshold_m`` of that surface are ground; the final
   surface is their mean per cell, with the cells under the windrows (no
   ground points) filled by linear interpolation between their neighbours.

``height_m`` evaluates the grid bilinearly; ``height_above_m`` gives every
point's height above the ground, in chunks so 20 M points stay cheap. The
grid is fitted on an even share of at most ``FIT_POINTS`` points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from nav.windrows.fill import harmonic_fill

CHUNK = 2_000_000
FIT_POINTS = 2_000_000  # the grid is fitted on at most about this many points


@dataclass(frozen=True)
class GroundParams:
    cell_m: float = 1.0
    window_m: float = 7.0  # wider than a windrow's base (3 m) and a parked machine
    threshold_m: float = 0.15  # ground points lie within this of the opened surface
    despike_m: float = 0.3  # a cell minimum this far below its neighbours' median is a stray


@dataclass(frozen=True)
class GroundGrid:
    """z of the ground on a regular grid of cell centres (local metres)."""

    x0_m: float  # centre of cell (0, 0)
    y0_m: float
    cell_m: float
    z_m: np.ndarray  # (ny, nx)
    support: np.ndarray  # (ny, nx) bool: cell had ground points

    def height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Bilinear ground height at local (x, y); clamped at the grid's edge."""
        ny, nx = self.z_m.shape
        x = np.asarray(x_m, dtype=float)
        fx = np.clip((x - self.x0_m) / self.cell_m, 0.0, nx - 1.0)
        fy = np.clip((np.asarray(y_m, dtype=float) - self.y0_m) / self.cell_m, 0.0, ny - 1.0)
        z = ndimage.map_coordinates(self.z_m, [fy.ravel(), fx.ravel()], order=1, mode="nearest")
        return z.reshape(np.shape(fx))

    def height_above_m(
        self, xyz: np.ndarray, origin_xy: tuple[float, float] = (0.0, 0.0)
    ) -> np.ndarray:
        """z minus the ground for every point (float32 is plenty for a height).

        The same bilinear surface as ``height_m``, vectorised for tens of
        millions of points: per cell the four coefficients of z = a + b wx +
        c wy + d wx wy (float32, relative to the grid's median height), one
        gather per point, in chunks. ``origin_xy``: subtracted from x, y first
        (a cloud in map coordinates against a grid in local metres)."""
        ny, nx = self.z_m.shape
        zref = float(np.median(self.z_m))
        zp = np.pad(self.z_m - zref, ((0, 1), (0, 1)), mode="edge")
        a = zp[:-1, :-1]
        coef = np.stack(
            [a, zp[:-1, 1:] - a, zp[1:, :-1] - a, zp[1:, 1:] - zp[:-1, 1:] - zp[1:, :-1] + a], -1
        ).reshape(-1, 4)
        coef = coef.astype(np.float32)
        out = np.empty(len(xyz), dtype=np.float32)
        for lo in range(0, len(xyz), CHUNK):
            p = xyz[lo : lo + CHUNK]
            x0, y0 = self.x0_m + origin_xy[0], self.y0_m + origin_xy[1]
            fx = np.clip((p[:, 0] - x0) / self.cell_m, 0.0, nx - 1.0).astype(np.float32)
            fy = np.clip((p[:, 1] - y0) / self.cell_m, 0.0, ny - 1.0).astype(np.float32)
            ix = fx.astype(np.int32)
            iy = fy.astype(np.int32)
            fx -= ix
            fy -= iy
            q = coef[iy * nx + ix]
            z = q[:, 0] + fx * (q[:, 1] + fy * q[:, 3]) + fy * q[:, 2]
            out[lo : lo + CHUNK] = (p[:, 2] - zref).astype(np.float32) - z
        return out


def _cells(xyz: np.ndarray, x0: float, y0: float, cell: float, nx: int) -> np.ndarray:
    ix = ((xyz[:, 0] - x0) / cell).astype(np.int64)
    iy = ((xyz[:, 1] - y0) / cell).astype(np.int64)
    return iy * nx + ix


def fit_ground(xyz: np.ndarray, params: GroundParams | None = None) -> GroundGrid:
    """The ground grid of a local cloud (N, 3), float64 metres."""
    p = params or GroundParams()
    cell = p.cell_m
    # 1 m cells need tens of points each, not thousands: an even share of a
    # big cloud gives the same grid at a fraction of the cost (points beyond
    # its edge take the edge's height: height_m clamps).
    xyz = xyz[:: max(1, len(xyz) // FIT_POINTS)]
    lo = xyz[:, :2].min(axis=0)
    hi = xyz[:, :2].max(axis=0)
    nx = int((hi[0] - lo[0]) / cell) + 1
    ny = int((hi[1] - lo[1]) / cell) + 1
    x_edge, y_edge = float(lo[0]), float(lo[1])
    zmin = np.full(nx * ny, np.inf)
    for a in range(0, len(xyz), CHUNK):
        part = xyz[a : a + CHUNK]
        np.minimum.at(zmin, _cells(part, x_edge, y_edge, cell, nx), part[:, 2])
    zmin = zmin.reshape(ny, nx)
    empty = ~np.isfinite(zmin)
    # 1. despike: stray low returns would become pits as wide as the window.
    filled = np.where(empty, np.nanmedian(np.where(empty, np.nan, zmin)), zmin)
    med = ndimage.median_filter(filled, size=3, mode="nearest")
    zmin = np.where(empty, np.inf, np.maximum(zmin, med - p.despike_m))
    # 2. opening with a flat square window (empty cells ignored).
    k = max(3, int(round(p.window_m / cell)) | 1)
    eroded = ndimage.minimum_filter(zmin, size=k, mode="nearest")
    opened = ndimage.maximum_filter(
        np.where(np.isfinite(eroded), eroded, -np.inf), size=k, mode="nearest"
    )
    opened = np.where(np.isfinite(opened) & ~empty, opened, np.nan)
    coarse = _fill(opened, x_edge, y_edge, cell)
    # 3. ground points -> mean per cell -> fill the rest.
    zsum = np.zeros(nx * ny)
    count = np.zeros(nx * ny)
    for a in range(0, len(xyz), CHUNK):
        part = xyz[a : a + CHUNK]
        h = part[:, 2] - coarse.height_m(part[:, 0], part[:, 1])
        g = np.abs(h) < p.threshold_m
        idx = _cells(part[g], x_edge, y_edge, cell, nx)
        zsum += np.bincount(idx, weights=part[g, 2], minlength=nx * ny)
        count += np.bincount(idx, minlength=nx * ny)
    support = (count >= 3).reshape(ny, nx)
    z = np.where(support, zsum.reshape(ny, nx) / np.maximum(count.reshape(ny, nx), 1), np.nan)
    grid = _fill(z, x_edge, y_edge, cell)
    return GroundGrid(grid.x0_m, grid.y0_m, cell, grid.z_m, support)


def _fill(z: np.ndarray, x_edge: float, y_edge: float, cell: float) -> GroundGrid:
    """Cells without a value get one by membrane interpolation (nav/windrows/fill.py)."""
    ok = np.isfinite(z)
    if not ok.any():
        raise ValueError("no ground found in the cloud")
    return GroundGrid(x_edge + 0.5 * cell, y_edge + 0.5 * cell, cell, harmonic_fill(z), ok)

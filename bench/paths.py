"""Target paths of the bench scenarios as dense polylines sampled by arc length.

This is the bench's independent oracle of the path, written apart from
navigation's own (nav/path.py) on purpose: the metrics measure the machine
against this one, so an error in navigation's path cannot hide itself in
the figures. Keep the two separate; a test compares them
(tests/test_follow.py::test_plan_path_is_the_bench_path).

A path carries, per vertex, its arc length, heading and signed curvature
(positive = turning left), so the command script can read the curvature at
the distance driven and the metrics can measure how far the machine is from
the path. Sampling is uniform in arc length, not in the curve parameter: the
lemniscate's speed along t varies by a factor of about two, and points
bunched up in t would weight its ends in every metric.

Paths live in the plant's world frame (ENU, m, yaw from east); the circle
starts at the origin heading east, the lemniscate at (a, 0) heading north
(t = 0), so the start pose follows from the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

DEFAULT_SPACING_M = 0.01
_FINE_SAMPLES = 200_000  # parameter samples behind the arc-length inversion
_NEIGHBOURS = 8  # nearest vertices whose segments a projection examines


@dataclass(frozen=True)
class TargetPath:
    """A polyline with per-vertex arc length ``s_m``, ``heading_rad`` and
    ``curvature_1pm`` (1/m, signed). ``closed``: its end meets its start."""

    name: str
    xy_m: np.ndarray  # (N, 2)
    s_m: np.ndarray  # (N,)
    heading_rad: np.ndarray  # (N,)
    curvature_1pm: np.ndarray  # (N,)
    closed: bool = False
    _tree: cKDTree = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tree", cKDTree(self.xy_m))

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_rad) at the path's start."""
        return float(self.xy_m[0, 0]), float(self.xy_m[0, 1]), float(self.heading_rad[0])

    def curvature_at(self, s_m: float | np.ndarray) -> np.ndarray:
        """Curvature (1/m) at arc length ``s_m`` (clipped to the path)."""
        return np.interp(np.clip(s_m, 0.0, self.length_m), self.s_m, self.curvature_1pm)

    def point_at(self, s_m: float | np.ndarray) -> np.ndarray:
        """Point(s) at arc length ``s_m``, shape (..., 2)."""
        s = np.clip(np.asarray(s_m, dtype=float), 0.0, self.length_m)
        return np.stack(
            [np.interp(s, self.s_m, self.xy_m[:, 0]), np.interp(s, self.s_m, self.xy_m[:, 1])],
            axis=-1,
        )

    def project(self, points_m: np.ndarray) -> Projection:
        """Nearest point on the polyline for each of ``points_m`` (M, 2).

        The k nearest vertices (cKDTree) give candidate segments; each point is
        projected onto all of them and the closest foot wins (the segments of
        the single nearest vertex are not always the nearest ones). This is
        the distance to the path as a set: near the lemniscate's crossing it
        may be the other branch; ``project_along`` follows a trajectory."""
        pts = np.atleast_2d(np.asarray(points_m, dtype=float))
        n = len(self.xy_m)
        k = min(_NEIGHBOURS, n)
        _, idx = self._tree.query(pts, k=k)
        idx = np.asarray(idx).reshape(len(pts), k)
        # Segment i runs from vertex i to i+1; a vertex touches segments i-1 and i.
        seg = np.concatenate([idx - 1, idx], axis=1).clip(0, n - 2)
        return self._project_onto(pts, seg)

    def track_progress(
        self, points_m: np.ndarray, step_m: float = 0.05, window_m: float = 0.5
    ) -> np.ndarray:
        """Arc length reached along the path for a trajectory ``points_m``
        (M, 2) that starts at the path's start: each point is projected only
        onto the stretch around the progress so far, so the lemniscate's
        crossing or the meeting of a closed path's ends cannot make it jump.
        Evaluated every ``step_m`` of travel and interpolated between."""
        pts = np.atleast_2d(np.asarray(points_m, dtype=float))
        if len(pts) == 0:
            return np.zeros(0)
        travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        marks = np.searchsorted(travelled, np.arange(0.0, travelled[-1], step_m))
        picks = np.unique(np.concatenate([marks, [len(pts) - 1]]))
        progress = np.empty(len(picks))
        s_prev = 0.0
        for j, i in enumerate(picks):
            lo = np.searchsorted(self.s_m, s_prev - window_m, side="right") - 1
            hi = np.searchsorted(self.s_m, s_prev + window_m + 2 * step_m)
            lo, hi = max(lo, 0), min(max(hi, lo + 1), len(self.s_m) - 1)
            a = self.xy_m[lo:hi]
            d = self.xy_m[lo + 1 : hi + 1] - a
            len2 = np.einsum("kj,kj->k", d, d)
            u = np.einsum("kj,kj->k", pts[i] - a, d) / np.where(len2 > 0, len2, 1.0)
            u = u.clip(0.0, 1.0)
            dist = np.hypot(*(pts[i] - (a + u[:, None] * d)).T)
            k = int(dist.argmin())
            s_prev = float(self.s_m[lo + k] + u[k] * (self.s_m[lo + k + 1] - self.s_m[lo + k]))
            progress[j] = s_prev
        return np.interp(np.arange(len(pts)), picks, progress)

    def project_along(self, points_m: np.ndarray, window_m: float = 0.3) -> Projection:
        """Like ``project``, but each point of a trajectory is projected onto
        the stretch of path around its progress (``track_progress``): the
        error to the branch being driven, not to the other branch of the
        lemniscate where the two cross."""
        pts = np.atleast_2d(np.asarray(points_m, dtype=float))
        if len(pts) == 0:
            z = np.zeros(0)
            return Projection(z, z, z, np.zeros((0, 2)))
        progress = self.track_progress(pts)
        spacing = self.length_m / (len(self.s_m) - 1)
        w = max(2, int(math.ceil(window_m / spacing)))
        centre = np.searchsorted(self.s_m, progress).clip(0, len(self.s_m) - 2)
        seg = (centre[:, None] + np.arange(-w, w + 1)[None, :]).clip(0, len(self.s_m) - 2)
        return self._project_onto(pts, seg)

    def _project_onto(self, pts: np.ndarray, seg: np.ndarray) -> Projection:
        """Closest foot of each point on its candidate segments ``seg`` (M, K)."""
        a = self.xy_m[seg]  # (M, K, 2)
        d = self.xy_m[seg + 1] - a
        len2 = np.einsum("mkj,mkj->mk", d, d)
        rel = pts[:, None, :] - a
        u = np.einsum("mkj,mkj->mk", rel, d) / np.where(len2 > 0, len2, 1.0)
        u = u.clip(0.0, 1.0)
        foot = a + u[..., None] * d
        diff = pts[:, None, :] - foot
        dist = np.hypot(diff[..., 0], diff[..., 1])
        best = dist.argmin(axis=1)
        rows = np.arange(len(pts))
        seg_best, u_best = seg[rows, best], u[rows, best]
        d_best, diff_best = d[rows, best], diff[rows, best]
        cross = d_best[:, 0] * diff_best[:, 1] - d_best[:, 1] * diff_best[:, 0]
        distance = dist[rows, best]
        signed = np.where(cross >= 0, distance, -distance)
        s = self.s_m[seg_best] + u_best * (self.s_m[seg_best + 1] - self.s_m[seg_best])
        return Projection(distance_m=distance, cross_track_m=signed, s_m=s, foot_m=foot[rows, best])


@dataclass(frozen=True)
class Projection:
    """Result of ``TargetPath.project``: distance to the path (>= 0), signed
    cross-track distance (positive = left of the direction of travel), the
    arc length of the nearest point and that point."""

    distance_m: np.ndarray
    cross_track_m: np.ndarray
    s_m: np.ndarray
    foot_m: np.ndarray


def _n_samples(length_m: float, spacing_m: float) -> int:
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be finite and > 0, got {spacing_m}")
    return max(2, int(math.ceil(length_m / spacing_m)) + 1)


def circle(
    radius_m: float,
    laps: float = 1.0,
    direction: str = "left",
    spacing_m: float = DEFAULT_SPACING_M,
) -> TargetPath:
    """Circle through the origin, heading east at the start; ``direction``
    "left" (counter-clockwise, centre at (0, R), the paper's scenario 1) or
    "right" (clockwise, centre at (0, -R))."""
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be finite and > 0, got {radius_m}")
    if not (math.isfinite(laps) and laps > 0):
        raise ValueError(f"laps must be finite and > 0, got {laps}")
    if direction not in ("left", "right"):
        raise ValueError(f"direction must be 'left' or 'right', got {direction!r}")
    sign = 1.0 if direction == "left" else -1.0
    length = 2.0 * math.pi * radius_m * laps
    s = np.linspace(0.0, length, _n_samples(length, spacing_m))
    phi = s / radius_m  # angle travelled
    xy = np.column_stack([radius_m * np.sin(phi), sign * radius_m * (1.0 - np.cos(phi))])
    heading = sign * phi
    curvature = np.full_like(s, sign / radius_m)
    closed = abs(laps - round(laps)) < 1e-9
    return TargetPath(f"circle R={radius_m:g} m", xy, s, heading, curvature, closed)


def lemniscate_xy(a_m: float, t: np.ndarray) -> np.ndarray:
    """Bernoulli lemniscate x = a cos t / (1 + sin^2 t), y = a sin t cos t / (1 + sin^2 t)."""
    st, ct = np.sin(t), np.cos(t)
    den = 1.0 + st * st
    return np.column_stack([a_m * ct / den, a_m * st * ct / den])


def lemniscate(a_m: float, spacing_m: float = DEFAULT_SPACING_M) -> TargetPath:
    """One full lemniscate (t from 0 to 2 pi), the paper's scenario 2,
    resampled uniformly in arc length."""
    if not (math.isfinite(a_m) and a_m > 0):
        raise ValueError(f"a_m must be finite and > 0, got {a_m}")
    t = np.linspace(0.0, 2.0 * math.pi, _FINE_SAMPLES + 1)
    fine = lemniscate_xy(a_m, t)
    ds = np.hypot(*np.diff(fine, axis=0).T)
    s_fine = np.concatenate([[0.0], np.cumsum(ds)])
    length = float(s_fine[-1])
    s = np.linspace(0.0, length, _n_samples(length, spacing_m))
    t_at = np.interp(s, s_fine, t)
    xy = lemniscate_xy(a_m, t_at)
    xy[-1] = xy[0]  # exactly closed
    # Derivatives with respect to t on the fine grid, read at the resampled t.
    dx, dy = np.gradient(fine[:, 0], t, edge_order=2), np.gradient(fine[:, 1], t, edge_order=2)
    ddx, ddy = np.gradient(dx, t, edge_order=2), np.gradient(dy, t, edge_order=2)
    curv_fine = (dx * ddy - dy * ddx) / np.power(dx * dx + dy * dy, 1.5)
    heading_fine = np.unwrap(np.arctan2(dy, dx))
    heading = np.interp(t_at, t, heading_fine)
    curvature = np.interp(t_at, t, curv_fine)
    return TargetPath(f"lemniscate a={a_m:g} m", xy, s, heading, curvature, closed=True)

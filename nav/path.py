"""A path as a path: a dense polyline with arc length, heading and curvature.

The paper's navigation drove from one target point to the next, which makes
the machine weave between them (its figs. 16 and 18). Here a route is one
continuous curve: vertices ~1 cm apart, each with its arc length s, the
tangent heading and the signed curvature (positive turns left). Built from
waypoints (straight legs, corners optionally rounded to a radius the machine
can drive) or from a sampled parametric curve (the paper's circle and
Bernoulli lemniscate), resampled to uniform spacing so curvature is clean.

Projection finds the nearest point on the curve to a position. With a hint
(the last projection's s) it searches only a window around it, so a
self-crossing path such as the lemniscate never jumps to the other branch
at the crossing; without a hint it searches the whole path. Cross-track
error is signed: positive when the position is left of the path.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sensing.frames import angle_diff, wrap_angle, wrap_angles

DEFAULT_SPACING_M = 0.01


@dataclass(frozen=True, slots=True)
class PathPoint:
    s_m: float
    x_m: float
    y_m: float
    heading_rad: float
    curvature_1pm: float


@dataclass(frozen=True, slots=True)
class Projection:
    """The foot of a position on the path."""

    index: int  # segment [index, index + 1]
    s_m: float
    x_m: float
    y_m: float
    heading_rad: float
    curvature_1pm: float
    cross_track_m: float  # signed: + left of the path
    remaining_m: float
    past_end_m: float  # > 0: the position is beyond the path's end, along its last tangent


class Path:
    """Immutable polyline with per-vertex s, heading and curvature."""

    def __init__(self, points: np.ndarray | Sequence[Sequence[float]]) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points must be finite")
        # Drop repeated points: zero-length segments have no heading.
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-9
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a path needs at least two distinct points")
        self._xy = pts
        d = np.diff(pts, axis=0)
        seg_len = np.hypot(d[:, 0], d[:, 1])
        self._d = d
        self._seg_len = seg_len
        self._seg_len2 = seg_len * seg_len
        self._s = np.concatenate(([0.0], np.cumsum(seg_len)))
        seg_heading = np.arctan2(d[:, 1], d[:, 0])
        self._seg_heading = seg_heading
        heading = np.empty(len(pts))
        turn = wrap_angles(seg_heading[1:] - seg_heading[:-1])
        heading[1:-1] = wrap_angles(seg_heading[:-1] + 0.5 * turn)
        # End tangents: a sampled curve's chord is half a turn off the tangent.
        heading[0] = seg_heading[0] - (0.5 * turn[0] if len(turn) and abs(turn[0]) < 0.1 else 0.0)
        heading[-1] = seg_heading[-1] + (
            0.5 * turn[-1] if len(turn) and abs(turn[-1]) < 0.1 else 0.0
        )
        heading[0], heading[-1] = wrap_angle(heading[0]), wrap_angle(heading[-1])
        self._heading = heading
        curv = np.zeros(len(pts))
        if len(pts) > 2:
            # Turning angle over the mean of the adjacent segments (Menger-like).
            curv[1:-1] = turn / (0.5 * (seg_len[:-1] + seg_len[1:]))
            curv[0], curv[-1] = curv[1], curv[-2]
        self._curv = curv
        self._turn = wrap_angles(heading[1:] - heading[:-1])  # per-segment heading change

    # -- constructors -------------------------------------------------------------------
    @classmethod
    def from_curve(
        cls,
        fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        t0: float,
        t1: float,
        spacing_m: float = DEFAULT_SPACING_M,
        oversample: int = 20000,
    ) -> Path:
        """Sample a parametric curve (x(t), y(t)) at uniform arc length.

        The arc length s(t) comes from a dense sampling; the vertices are then
        evaluated on the curve itself at t(s), so they lie exactly on it (no
        chord sag, which would show up as curvature noise).
        """
        if not spacing_m > 0.0:
            raise ValueError("spacing_m must be > 0")
        t = np.linspace(t0, t1, max(oversample, 100))
        x, y = fn(t)
        s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
        n = max(2, int(math.ceil(s[-1] / spacing_m)) + 1)
        tu = np.interp(np.linspace(0.0, s[-1], n), s, t)
        xu, yu = fn(tu)
        return cls(np.column_stack([xu, yu]))

    @classmethod
    def resampled(cls, points: np.ndarray, spacing_m: float = DEFAULT_SPACING_M) -> Path:
        """A polyline resampled at uniform arc-length spacing (keeps both ends)."""
        if not spacing_m > 0.0:
            raise ValueError("spacing_m must be > 0")
        pts = np.asarray(points, dtype=float)
        seg = np.hypot(*np.diff(pts, axis=0).T)
        s = np.concatenate(([0.0], np.cumsum(seg)))
        keep = np.concatenate(([True], seg > 1e-12))
        pts, s = pts[keep], s[keep]
        n = max(2, int(math.ceil(s[-1] / spacing_m)) + 1)
        su = np.linspace(0.0, s[-1], n)
        return cls(np.column_stack([np.interp(su, s, pts[:, 0]), np.interp(su, s, pts[:, 1])]))

    @classmethod
    def from_waypoints(
        cls,
        waypoints: Sequence[Sequence[float]],
        corner_radius_m: float = 0.0,
        spacing_m: float = DEFAULT_SPACING_M,
    ) -> Path:
        """Straight legs between waypoints; corners rounded with arcs of ``corner_radius_m``.

        A radius too large for a short leg shrinks so the arc's tangent
        points stay within half of each adjacent leg.
        """
        wp = np.asarray(waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 2:
            raise ValueError("waypoints must have shape (N >= 2, 2)")
        if not (math.isfinite(corner_radius_m) and corner_radius_m >= 0.0):
            raise ValueError("corner_radius_m must be finite and >= 0")
        if corner_radius_m == 0.0 or len(wp) == 2:
            return cls.resampled(wp, spacing_m)
        out = [wp[0]]
        for i in range(1, len(wp) - 1):
            a, b, c = wp[i - 1], wp[i], wp[i + 1]
            u_in, u_out = b - a, c - b
            l_in, l_out = float(np.hypot(*u_in)), float(np.hypot(*u_out))
            if l_in < 1e-9 or l_out < 1e-9:
                continue
            u_in, u_out = u_in / l_in, u_out / l_out
            h_in, h_out = math.atan2(u_in[1], u_in[0]), math.atan2(u_out[1], u_out[0])
            phi = angle_diff(h_out, h_in)
            if abs(phi) < 1e-6 or abs(abs(phi) - math.pi) < 1e-6:
                out.append(b)  # straight on, or a reversal: no arc
                continue
            tan_half = math.tan(abs(phi) / 2.0)
            r = min(corner_radius_m, 0.5 * min(l_in, l_out) / tan_half)
            t = r * tan_half
            p_in = b - u_in * t
            side = 1.0 if phi > 0.0 else -1.0
            normal = np.array([-u_in[1], u_in[0]]) * side
            centre = p_in + normal * r
            start = math.atan2(p_in[1] - centre[1], p_in[0] - centre[0])
            n = max(2, int(math.ceil(abs(phi) * r / (0.25 * spacing_m))))
            ang = start + np.linspace(0.0, phi, n)
            out.extend(np.column_stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)]))
        out.append(wp[-1])
        return cls.resampled(np.array(out), spacing_m)

    @classmethod
    def circle(
        cls,
        radius_m: float,
        centre: tuple[float, float] = (0.0, 0.0),
        start_angle_rad: float = -math.pi / 2.0,
        laps: float = 1.0,
        ccw: bool = True,
        spacing_m: float = DEFAULT_SPACING_M,
    ) -> Path:
        """A circle (the paper's scenario 1), starting at ``start_angle_rad`` on it."""
        if not radius_m > 0.0 or not laps > 0.0:
            raise ValueError("radius_m and laps must be > 0")
        sign = 1.0 if ccw else -1.0
        cx, cy = centre

        def fn(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            a = start_angle_rad + sign * t
            return cx + radius_m * np.cos(a), cy + radius_m * np.sin(a)

        n = max(1000, int(laps * 2 * math.pi * radius_m / spacing_m) * 4)
        return cls.from_curve(fn, 0.0, 2.0 * math.pi * laps, spacing_m, oversample=n)

    @classmethod
    def lemniscate(
        cls,
        a_m: float,
        centre: tuple[float, float] = (0.0, 0.0),
        laps: float = 1.0,
        spacing_m: float = DEFAULT_SPACING_M,
    ) -> Path:
        """Bernoulli lemniscate x = a cos t/(1+sin^2 t), y = a sin t cos t/(1+sin^2 t).

        The paper's scenario 2: starts at (a, 0) heading north, crosses itself
        at the centre.
        """
        if not a_m > 0.0 or not laps > 0.0:
            raise ValueError("a_m and laps must be > 0")
        cx, cy = centre

        def fn(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            den = 1.0 + np.sin(t) ** 2
            return cx + a_m * np.cos(t) / den, cy + a_m * np.sin(t) * np.cos(t) / den

        n = max(2000, int(laps * 5.3 * a_m / spacing_m) * 4)
        return cls.from_curve(fn, 0.0, 2.0 * math.pi * laps, spacing_m, oversample=n)

    # -- properties -----------------------------------------------------------------------
    @property
    def length_m(self) -> float:
        return float(self._s[-1])

    @property
    def points(self) -> np.ndarray:
        return self._xy.copy()

    @property
    def s(self) -> np.ndarray:
        return self._s.copy()

    @property
    def headings(self) -> np.ndarray:
        return self._heading.copy()

    @property
    def curvatures(self) -> np.ndarray:
        return self._curv.copy()

    def __len__(self) -> int:
        return len(self._xy)

    # -- queries ---------------------------------------------------------------------------
    def _locate(self, s_m: float) -> tuple[int, float]:
        s = self._s
        if s_m <= 0.0:
            return 0, 0.0
        if s_m >= s[-1]:
            return len(s) - 2, 1.0
        i = int(np.searchsorted(s, s_m, side="right")) - 1
        i = min(max(i, 0), len(s) - 2)
        return i, (s_m - s[i]) / self._seg_len[i]

    def sample(self, s_m: float) -> PathPoint:
        """The path at arc length ``s_m`` (clamped to [0, length])."""
        i, t = self._locate(s_m)
        return self._at(i, t)

    def _at(self, i: int, t: float) -> PathPoint:
        p = self._xy[i] + t * self._d[i]
        heading = wrap_angle(float(self._heading[i] + t * self._turn[i]))
        curv = float(self._curv[i] + t * (self._curv[i + 1] - self._curv[i]))
        return PathPoint(
            float(self._s[i] + t * self._seg_len[i]), float(p[0]), float(p[1]), heading, curv
        )

    def curvature_at(self, s_m: float) -> float:
        i, t = self._locate(s_m)
        return float(self._curv[i] + t * (self._curv[i + 1] - self._curv[i]))

    def project(
        self,
        x_m: float,
        y_m: float,
        s_hint_m: float | None = None,
        window_back_m: float = 1.0,
        window_ahead_m: float = 2.0,
    ) -> Projection:
        """Nearest point of the path to (x, y); around ``s_hint_m`` if given."""
        n_seg = len(self._seg_len)
        if s_hint_m is None:
            lo, hi = 0, n_seg
        else:
            lo = int(np.searchsorted(self._s, s_hint_m - window_back_m, side="right")) - 1
            hi = int(np.searchsorted(self._s, s_hint_m + window_ahead_m, side="left")) + 1
            lo, hi = max(lo, 0), min(max(hi, lo + 1), n_seg)
        a = self._xy[lo:hi]
        d = self._d[lo:hi]
        px, py = x_m - a[:, 0], y_m - a[:, 1]
        t = (px * d[:, 0] + py * d[:, 1]) / self._seg_len2[lo:hi]
        np.clip(t, 0.0, 1.0, out=t)
        ex, ey = px - t * d[:, 0], py - t * d[:, 1]
        k = int(np.argmin(ex * ex + ey * ey))
        i, ti = lo + k, float(t[k])
        pp = self._at(i, ti)
        # Sign from the segment's own direction (exact for the foot point).
        dx, dy = self._d[i]
        rx, ry = x_m - pp.x_m, y_m - pp.y_m
        cross = (dx * ry - dy * rx) / self._seg_len[i]
        dist = math.hypot(rx, ry)
        cross_track = math.copysign(dist, cross) if dist > 0.0 else 0.0
        past_end = 0.0
        if i == n_seg - 1 and ti >= 1.0:
            past_end = max(0.0, (rx * dx + ry * dy) / self._seg_len[i])
            cross_track = cross  # beyond the end: the lateral part only
        return Projection(
            index=i,
            s_m=pp.s_m,
            x_m=pp.x_m,
            y_m=pp.y_m,
            heading_rad=pp.heading_rad,
            curvature_1pm=pp.curvature_1pm,
            cross_track_m=cross_track,
            remaining_m=self.length_m - pp.s_m,
            past_end_m=past_end,
        )

    def heading_error(self, yaw_rad: float, projection: Projection) -> float:
        """yaw minus the path's heading at the foot point, in (-pi, pi]."""
        return angle_diff(yaw_rad, projection.heading_rad)

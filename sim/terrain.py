"""The ground under the machine: a height function, and the attitude it gives the tracks.

Interface (shared with the synthetic compost plants (sim/plants.py), so a
plant's ground can replace this one): anything with

    height_m(x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray

in local ENU metres (``Ground``). ``Terrain`` is a plane (a slope, a few
per cent on a yard that drains) plus bumps: a stationary Gaussian random
field made by spectral synthesis (a sum of cosines with random directions,
wavenumbers drawn from a Gaussian spectrum and random phases), so the
height is exact and smooth at any point, vectorised, and the same for a
seed. Its RMS is ``bump_rms_m`` and its correlation length
``bump_length_m`` (covariance exp(-r^2 / (2 l^2))). ``soil_slip`` is a
second, coarser field of the same kind: how much more the tracks slip where
the ground is soft.

``track_attitude`` puts the machine on the ground: each track rests on
points along its length, a plane fitted through them gives roll and pitch
(body frame x forward, y left, z up; right-handed, so positive roll lifts
the left side and positive pitch lowers the nose) and the height of the
reference point between the tracks. Tracks average bumps shorter than
their length, as real ones do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Ground(Protocol):
    def height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray: ...


class Flat:
    """The ideal ground: z = 0 everywhere."""

    def height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        return np.zeros(np.broadcast(np.asarray(x_m), np.asarray(y_m)).shape)


@dataclass(frozen=True)
class TerrainParams:
    slope_east: float = 0.0  # dz/dx, rise per metre east
    slope_north: float = 0.0  # dz/dy
    bump_rms_m: float = 0.0
    bump_length_m: float = 2.0
    soil_slip_rms: float = 0.0  # extra slip ratio of soft ground (RMS)
    soil_length_m: float = 6.0
    components: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("slope_east", "slope_north"):
            v = getattr(self, name)
            if not (math.isfinite(v) and abs(v) < 0.5):
                raise ValueError(f"{name} must be finite with |slope| < 0.5, got {v!r}")
        for name in ("bump_rms_m", "soil_slip_rms"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("bump_length_m", "soil_length_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if self.components < 1:
            raise ValueError("components must be >= 1")


class RandomField:
    """A zero-mean stationary Gaussian field, Gaussian covariance (rms, length)."""

    def __init__(self, rms: float, length_m: float, components: int, rng: np.random.Generator):
        self.rms = rms
        # Wavevectors from the covariance's spectrum: N(0, 1 / l^2) per axis.
        self._k = rng.standard_normal((components, 2)) / length_m
        self._phase = rng.uniform(0.0, 2.0 * math.pi, components)
        self._amp = rms * math.sqrt(2.0 / components)

    def __call__(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        if self.rms == 0.0:
            return np.zeros(np.broadcast(x, y).shape)
        arg = x[..., None] * self._k[:, 0] + y[..., None] * self._k[:, 1] + self._phase
        return self._amp * np.cos(arg).sum(axis=-1)


class Terrain:
    """Slope plus bumps (``height_m``) and soft patches (``soil_slip``)."""

    def __init__(self, params: TerrainParams | None = None) -> None:
        self.params = p = params or TerrainParams()
        rng = np.random.default_rng(p.seed)
        self._bumps = RandomField(p.bump_rms_m, p.bump_length_m, p.components, rng)
        self._soil = RandomField(p.soil_slip_rms, p.soil_length_m, p.components, rng)

    def height_m(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        p = self.params
        return p.slope_east * x + p.slope_north * y + self._bumps(x, y)

    def soil_slip(self, x_m: float, y_m: float) -> float:
        """Extra slip ratio where the ground is soft (>= 0; 0 on hard ground)."""
        return max(0.0, float(self._soil(np.asarray(x_m), np.asarray(y_m))))


@dataclass(frozen=True, slots=True)
class Attitude:
    z_m: float  # ground height at the reference point
    roll_rad: float
    pitch_rad: float


def track_attitude(
    ground: Ground,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    track_gauge_m: float = 3.3,
    track_length_m: float = 2.5,
    points_per_track: int = 9,
) -> Attitude:
    """Roll, pitch and height of the machine standing at (x, y, yaw) on ``ground``."""
    fwd = np.linspace(-0.5 * track_length_m, 0.5 * track_length_m, points_per_track)
    left = np.concatenate(
        [np.full_like(fwd, 0.5 * track_gauge_m), np.full_like(fwd, -0.5 * track_gauge_m)]
    )
    fwd = np.concatenate([fwd, fwd])
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    px = x_m + fwd * c - left * s
    py = y_m + fwd * s + left * c
    z = np.asarray(ground.height_m(px, py), dtype=float)
    # z = z0 + gx * fwd + gy * left: least squares; both tracks symmetric, so closed form.
    z0 = float(z.mean())
    gx = float((fwd * (z - z0)).sum() / (fwd * fwd).sum())
    gy = float((left * (z - z0)).sum() / (left * left).sum())
    pitch = -math.atan(gx)  # nose up (z rising ahead) is negative pitch about y-left
    roll = math.atan(gy * math.cos(pitch))  # left side up: positive roll
    return Attitude(z0, roll, pitch)


def rotate_body_to_enu(
    lever_m: tuple[float, float, float], yaw_rad: float, roll_rad: float, pitch_rad: float
) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) applied to a body vector (fwd, left, up)."""
    a, b, h = lever_m
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    # Rx(roll)
    y1, z1 = b * cr - h * sr, b * sr + h * cr
    # Ry(pitch)
    x2, z2 = a * cp + z1 * sp, -a * sp + z1 * cp
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([x2 * cy - y1 * sy, x2 * sy + y1 * cy, z2])

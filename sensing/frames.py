"""Local ENU frame and angle helpers: the one place where coordinates change meaning.

Navigation works in a local east-north-up frame around a configurable origin
(the site's corner, say), so the filter and the tracker see metres of
moderate size. Geodetic <-> ENU goes through WGS84 ECEF in float64 and
subtracts the origin *in ECEF*: ECEF values are ~6.4e6 m, where float64
resolves ~1e-9 m, so a point 1 km from the origin round-trips to well below
a micrometre. (Doing the subtraction after a projection with float32, or
carrying UTM eastings of 5e6 m through a filter's covariance algebra, is
what loses millimetres.)

Angles: yaw is the ENU heading, counter-clockwise from east (x), in
(-pi, pi]. GNSS true heading (NMEA HDT) is clockwise from north in degrees;
``heading_deg_to_yaw`` converts. Every subtraction of two angles goes
through ``angle_diff`` so +-pi is never a jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
_EP2 = WGS84_E2 / (1.0 - WGS84_E2)

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]; exact for values already inside, NaN stays NaN."""
    if -math.pi < a <= math.pi:
        return a
    w = math.fmod(a + math.pi, _TWO_PI)
    if w <= 0.0:
        w += _TWO_PI
    return w - math.pi


def wrap_angles(a: np.ndarray) -> np.ndarray:
    """Vectorised ``wrap_angle`` for numpy arrays, into (-pi, pi]."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, _TWO_PI)
    w = np.where(w <= 0.0, w + _TWO_PI, w)
    return w - math.pi


def angle_diff(a: float, b: float) -> float:
    """a - b wrapped into (-pi, pi]: the short way round."""
    return wrap_angle(a - b)


def heading_deg_to_yaw(heading_deg: float) -> float:
    """True heading (clockwise from north, degrees) -> ENU yaw (CCW from east, rad)."""
    return wrap_angle(math.pi / 2.0 - math.radians(heading_deg))


def yaw_to_heading_deg(yaw_rad: float) -> float:
    """ENU yaw -> true heading in [0, 360) degrees."""
    h = math.degrees(math.pi / 2.0 - yaw_rad) % 360.0
    return 0.0 if h >= 360.0 else h


@dataclass(frozen=True, slots=True)
class Pose2D:
    """Planar pose in the local ENU frame."""

    x_m: float
    y_m: float
    yaw_rad: float


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
    """WGS84 geodetic (ellipsoidal height) -> ECEF metres."""
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return (
        (n + h_m) * cl * math.cos(lon),
        (n + h_m) * cl * math.sin(lon),
        (n * (1.0 - WGS84_E2) + h_m) * sl,
    )


def ecef_to_geodetic(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """ECEF -> WGS84 geodetic (lat deg, lon deg, ellipsoidal height m).

    Bowring's parametric latitude, refined by fixed-point iteration to
    float64 resolution (a few iterations near the surface).
    """
    lon = math.atan2(y_m, x_m)
    p = math.hypot(x_m, y_m)
    if p < 1e-9:  # on the polar axis
        lat = math.copysign(math.pi / 2.0, z_m)
        return math.degrees(lat), math.degrees(lon), abs(z_m) - WGS84_B_M
    beta = math.atan2(z_m, (1.0 - WGS84_F) * p)
    lat = 0.0
    for _ in range(8):
        sb, cb = math.sin(beta), math.cos(beta)
        lat_new = math.atan2(z_m + _EP2 * WGS84_B_M * sb**3, p - WGS84_E2 * WGS84_A_M * cb**3)
        beta_new = math.atan2((1.0 - WGS84_F) * math.sin(lat_new), math.cos(lat_new))
        done = abs(lat_new - lat) < 1e-15
        lat, beta = lat_new, beta_new
        if done:
            break
    sl = math.sin(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    # Height from the better-conditioned formula of the two (cos(lat) -> 0 at the poles).
    polar = abs(lat) >= math.radians(80.0)
    h = z_m / sl - n * (1.0 - WGS84_E2) if polar else p / math.cos(lat) - n
    return math.degrees(lat), math.degrees(lon), h


class LocalFrame:
    """East-north-up frame tangent to WGS84 at a geodetic origin."""

    __slots__ = ("lat0_deg", "lon0_deg", "h0_m", "_origin", "_rot")

    def __init__(self, lat0_deg: float, lon0_deg: float, h0_m: float = 0.0) -> None:
        for name, value in (("lat0_deg", lat0_deg), ("lon0_deg", lon0_deg), ("h0_m", h0_m)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if not -90.0 <= lat0_deg <= 90.0:
            raise ValueError(f"lat0_deg must be in [-90, 90], got {lat0_deg}")
        if not -180.0 <= lon0_deg <= 180.0:
            raise ValueError(f"lon0_deg must be in [-180, 180], got {lon0_deg}")
        self.lat0_deg, self.lon0_deg, self.h0_m = lat0_deg, lon0_deg, h0_m
        self._origin = np.array(geodetic_to_ecef(lat0_deg, lon0_deg, h0_m))
        lat, lon = math.radians(lat0_deg), math.radians(lon0_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # Rows: east, north, up expressed in ECEF.
        self._rot = np.array(
            [
                [-so, co, 0.0],
                [-sl * co, -sl * so, cl],
                [cl * co, cl * so, sl],
            ]
        )

    def __repr__(self) -> str:
        return f"LocalFrame({self.lat0_deg!r}, {self.lon0_deg!r}, {self.h0_m!r})"

    def ecef_to_enu(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        o = self._origin
        d = np.array((x_m - o[0], y_m - o[1], z_m - o[2]))  # subtract first: no lost digits
        e, n, u = self._rot @ d
        return float(e), float(n), float(u)

    def enu_to_ecef(self, e_m: float, n_m: float, u_m: float = 0.0) -> tuple[float, float, float]:
        d = self._rot.T @ np.array((e_m, n_m, u_m))
        o = self._origin
        return float(o[0] + d[0]), float(o[1] + d[1]), float(o[2] + d[2])

    def to_enu(self, lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
        """Geodetic -> (east, north, up) metres from the origin."""
        return self.ecef_to_enu(*geodetic_to_ecef(lat_deg, lon_deg, h_m))

    def to_geodetic(self, e_m: float, n_m: float, u_m: float = 0.0) -> tuple[float, float, float]:
        """(east, north, up) -> geodetic (lat deg, lon deg, ellipsoidal height m)."""
        return ecef_to_geodetic(*self.enu_to_ecef(e_m, n_m, u_m))

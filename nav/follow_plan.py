"""What navigation follows and with which sensors: the plan file, the origin, the sensors file.

The plan file: a TOML with a ``path`` table as in the bench scenarios
(``{kind = "circle", radius_m, speed_mps, laps, direction}``,
``{kind = "lemniscate", a_m, speed_mps}``, or ``{kind = "waypoints", points
= [[x, y], ...], corner_radius_m, speed_mps}``) and an optional ``drum =
{on_s, off_s}``; other keys (a whole scenario file) are ignored. Or a CSV of
``x_m,y_m`` points. Coordinates are local ENU metres around the origin.
Or a planned route: ``{kind = "route", file = "route.geojson", offset_xy_m =
[E, N], speed_mps}`` (nav/route/geojson.py; ``offset_xy_m``: the map
coordinates of the local origin): the drum is then requested on the route's
drum stretches, by arc length, and the speed is planned with the drum-on
limits over them (and the drum's ramp-down after them).

Parsing only: every bad value raises ``FollowError`` naming its key.
"""

from __future__ import annotations

import csv
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from nav.controller import CONTROLLERS
from nav.ekf import EkfParams
from nav.path import Path
from sensing.frames import LocalFrame
from sensing.nmea import FixQuality
from sensing.sensor_specs import ANTENNA_LEVER_M, HEADING_OFFSET_RAD


class FollowError(ValueError):
    """A plan or a setting that cannot be followed (the message names the key)."""


# -- the plan ---------------------------------------------------------------------------


@dataclass(frozen=True)
class FollowPlan:
    """What to follow: the path, its cruise speed, the drum phase (follow time)."""

    name: str
    path: Path
    speed_mps: float
    drum_on_s: float | None = None
    drum_off_s: float | None = None
    controller: str = "tracker"  # nav.controller.CONTROLLERS
    drum_s: tuple[tuple[float, float], ...] = ()  # a route's drum stretches (arc length)

    def drum_at(self, t_s: float) -> bool:
        if self.drum_on_s is None or t_s < self.drum_on_s:
            return False
        return self.drum_off_s is None or t_s < self.drum_off_s

    def drum_at_s(self, s_m: float) -> bool:
        """A route's drum request where the machine is on it (arc length)."""
        return any(a <= s_m < b for a, b in self.drum_s)


def _num(where: str, table: Mapping[str, Any], key: str, default: float | None = None) -> float:
    value = table.get(key, default)
    if value is None:
        raise FollowError(f"{where}.{key}: missing")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise FollowError(f"{where}.{key}: expected a finite number, got {value!r}")
    return float(value)


def _positive(where: str, table: Mapping[str, Any], key: str, default: float | None = None):
    value = _num(where, table, key, default)
    if value <= 0.0:
        raise FollowError(f"{where}.{key}: must be > 0, got {value!r}")
    return value


def path_from_spec(spec: Mapping[str, Any], where: str = "path") -> tuple[Path, float]:
    """(path, cruise speed) from a ``path`` table; the bench's geometry exactly:
    the circle starts at the origin heading east, the lemniscate at (a, 0) heading north."""
    kind = spec.get("kind")
    speed = _positive(where, spec, "speed_mps")
    try:
        if kind == "circle":
            r = _positive(where, spec, "radius_m")
            laps = _positive(where, spec, "laps", 1.0)
            direction = spec.get("direction", "left")
            if direction not in ("left", "right"):
                raise FollowError(f"{where}.direction: 'left' or 'right', got {direction!r}")
            left = direction == "left"
            centre = (0.0, r if left else -r)
            start = -math.pi / 2.0 if left else math.pi / 2.0
            return Path.circle(r, centre, start, laps, ccw=left), speed
        if kind == "lemniscate":
            a = _positive(where, spec, "a_m")
            return Path.lemniscate(a, laps=_positive(where, spec, "laps", 1.0)), speed
        if kind == "waypoints":
            points = spec.get("points")
            if not isinstance(points, list) or len(points) < 2:
                raise FollowError(f"{where}.points: a list of at least two [x, y] points")
            radius = _num(where, spec, "corner_radius_m", 0.0)
            return Path.from_waypoints(points, corner_radius_m=radius), speed
    except (ValueError, TypeError) as err:
        if isinstance(err, FollowError):
            raise
        raise FollowError(f"{where}: {err}") from None
    raise FollowError(f"{where}.kind: 'circle', 'lemniscate' or 'waypoints', got {kind!r}")


def load_plan(file: str | FilePath, speed_mps: float | None = None) -> FollowPlan:
    """A plan from a TOML (scenario or path file) or a CSV of ``x_m,y_m`` points."""
    file = FilePath(file)
    try:
        text = file.read_text()
    except OSError as err:
        raise FollowError(f"cannot read {file}: {err.strerror}") from None
    if file.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
        try:
            points = [(float(r["x_m"]), float(r["y_m"])) for r in rows]
        except (KeyError, TypeError, ValueError):
            raise FollowError(f"{file}: needs numeric columns x_m,y_m") from None
        if speed_mps is None:
            raise FollowError(f"{file}: a CSV path needs --speed-mps")
        try:
            path = Path.resampled(np.array(points, dtype=float))
        except ValueError as err:
            raise FollowError(f"{file}: {err}") from None
        return FollowPlan(file.stem, path, speed_mps)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise FollowError(f"{file}: not valid TOML: {err}") from None
    spec = data.get("path")
    if not isinstance(spec, dict):
        raise FollowError(f'{file}: path: missing (a table such as {{kind = "circle", ...}})')
    controller = data.get("controller", "tracker")
    if controller not in CONTROLLERS:
        raise FollowError(
            f"{file}: controller: expected one of {', '.join(CONTROLLERS)}, got {controller!r}"
        )
    name = str(data.get("name", file.stem))
    if spec.get("kind") == "route":
        path, speed, drum_s = route_from_spec(spec, file)
        return FollowPlan(name, path, speed_mps or speed, None, None, controller, drum_s)
    path, speed = path_from_spec(spec, f"{file}: path")
    drum = data.get("drum")
    on = off = None
    if drum is not None:
        if not isinstance(drum, dict):
            raise FollowError(f"{file}: drum: must be a table {{on_s, off_s}}")
        on = _num(f"{file}: drum", drum, "on_s")
        off = drum.get("off_s")
        off = None if off is None else _num(f"{file}: drum", drum, "off_s")
    return FollowPlan(name, path, speed_mps or speed, on, off, controller)


def route_from_spec(
    spec: Mapping[str, Any], plan_file: FilePath
) -> tuple[Path, float, tuple[tuple[float, float], ...]]:
    """A planned route (``turner route plan``'s route.geojson) as a path in the
    local frame: ``file`` (relative to the plan), ``offset_xy_m`` (the map
    coordinates of the local origin, subtracted), ``speed_mps``. The route's
    10 cm vertices lie on its lines and arcs; a cubic spline through them
    (scipy) gives the follower a smooth curvature, not spikes at the vertices."""
    from scipy.interpolate import CubicSpline

    from nav.route.geojson import read_route
    from nav.route.site import RouteError

    where = f"{plan_file}: path"
    speed = _positive(where, spec, "speed_mps")
    name = spec.get("file")
    if not isinstance(name, str) or not name:
        raise FollowError(f"{where}.file: the route.geojson to follow")
    offset = spec.get("offset_xy_m", [0.0, 0.0])
    if (
        not isinstance(offset, list)
        or len(offset) != 2
        or not all(isinstance(v, int | float) and math.isfinite(v) for v in offset)
    ):
        raise FollowError(f"{where}.offset_xy_m: expected [east, north] in metres")
    route_file = FilePath(name) if FilePath(name).is_absolute() else plan_file.parent / name
    try:
        route = read_route(route_file)
    except RouteError as err:
        raise FollowError(f"{where}.file: {err}") from None
    pts = route.points - np.asarray(offset, dtype=float)
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    keep = np.concatenate(([True], np.diff(s) > 1e-6))
    sx, sy = CubicSpline(s[keep], pts[keep, 0]), CubicSpline(s[keep], pts[keep, 1])
    path = Path.from_curve(
        lambda t: (sx(t), sy(t)), 0.0, float(s[-1]), oversample=int(s[-1] / 0.002) + 1000
    )
    return path, speed, route.drum_s


def parse_origin(text: str) -> tuple[float, float, float]:
    """'LAT,LON[,H]' -> (lat_deg, lon_deg, h_m); FollowError names the problem."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
        if len(values) not in (2, 3):
            raise ValueError
    except ValueError:
        raise FollowError(
            f"--origin: expected LAT,LON[,H] in degrees and metres, got {text!r}"
        ) from None
    if len(values) == 2:
        values.append(0.0)
    try:
        LocalFrame(*values)
    except ValueError as err:
        raise FollowError(f"--origin: {err}") from None
    return values[0], values[1], values[2]


NOISE_MODELS = ("correlated", "white")


@dataclass(frozen=True)
class SensorConfig:
    """Navigation's view of its sensors: where the antennas are, and how the filter
    models the GNSS and attitude errors ("correlated": Gauss-Markov states, the
    datasheet's errors as receivers make them; "white": the textbook receiver,
    the same sigmas as white noise)."""

    antenna_lever_m: tuple[float, float, float] = ANTENNA_LEVER_M
    heading_offset_rad: float = HEADING_OFFSET_RAD
    noise: str = "correlated"


def load_sensor_config(file: str | FilePath | None) -> SensorConfig:
    """A sensors file's ``[mounting]`` (antenna_lever_m = [fwd, left, up],
    heading_offset_deg) and ``[filter]`` (noise = "correlated" | "white") tables, at
    the top or under ``[sensors]``; None: the turner's own mounting, correlated."""
    if file is None:
        return SensorConfig()
    try:
        data = tomllib.loads(FilePath(file).read_text())
    except OSError as err:
        raise FollowError(f"cannot read {file}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise FollowError(f"{file}: not valid TOML: {err}") from None
    data = data.get("sensors", data)
    table = data.get("mounting", {})
    where = f"{file}: mounting"
    if not isinstance(table, dict):
        raise FollowError(f"{where}: expected a table")
    unknown = sorted(set(table) - {"antenna_lever_m", "heading_offset_deg"})
    if unknown:
        raise FollowError(f"{where}.{unknown[0]}: unknown key")
    lever = table.get("antenna_lever_m", list(ANTENNA_LEVER_M))
    ok = isinstance(lever, list) and len(lever) == 3
    if not ok or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in lever
    ):
        raise FollowError(f"{where}.antenna_lever_m: expected [fwd, left, up] in m")
    if lever[2] < 0:
        raise FollowError(f"{where}.antenna_lever_m: up must be >= 0")
    offset = _num(where, table, "heading_offset_deg", math.degrees(HEADING_OFFSET_RAD))
    filt = data.get("filter", {})
    if not isinstance(filt, dict) or sorted(set(filt) - {"noise"}):
        raise FollowError(f"{file}: filter: a table with the one key noise")
    noise = filt.get("noise", "correlated")
    if noise not in NOISE_MODELS:
        raise FollowError(
            f"{file}: filter.noise: expected one of {', '.join(NOISE_MODELS)}, got {noise!r}"
        )
    return SensorConfig(
        (float(lever[0]), float(lever[1]), float(lever[2])), math.radians(offset), noise
    )


def load_mounting(file: str | FilePath | None) -> tuple[tuple[float, float, float], float]:
    """(antenna lever arm fwd, left, up in m; heading offset in rad) of a sensors file."""
    cfg = load_sensor_config(file)
    return cfg.antenna_lever_m, cfg.heading_offset_rad


def ekf_params_for(sensors: SensorConfig | None = None) -> EkfParams:
    """The filter for this mounting and noise model; the figures are
    sensing/sensor_specs.py's: "correlated" as EkfParams' defaults, "white" the same
    datasheet sigmas as white noise (no Gauss-Markov states, no drum vibration)."""
    cfg = sensors or SensorConfig()
    lever = cfg.antenna_lever_m
    mounting = dict(
        antenna_offset_m=(lever[0], lever[1]),
        antenna_height_m=lever[2],
        heading_offset_rad=cfg.heading_offset_rad,
    )
    if cfg.noise == "correlated":
        return EkfParams(**mounting)
    d = EkfParams()
    gnss = math.sqrt(
        d.gnss_sigma_m[FixQuality.RTK_FIXED] ** 2 + d.gnss_short_sigma_m**2 + d.gnss_long_sigma_m**2
    )
    return EkfParams(
        **mounting,
        gnss_sigma_m={**d.gnss_sigma_m, FixQuality.RTK_FIXED: gnss, FixQuality.RTK_FLOAT: gnss},
        gnss_short_sigma_m=0.0,
        gnss_long_sigma_m=0.0,
        heading_sigma_rad=math.hypot(d.heading_sigma_rad, d.heading_wander_rad),
        heading_wander_rad=0.0,
        attitude_white_rad=math.hypot(d.attitude_white_rad, d.attitude_wander_rad),
        attitude_wander_rad=0.0,
        # The textbook receiver and IMU do not vibrate with the drum either.
        gyro_vibration_radps_rthz=0.0,
        attitude_vibration_rad=0.0,
        antenna_vibration_m=0.0,
    )

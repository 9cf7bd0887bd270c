"""Closed-loop navigation: sensors -> EKF -> path tracker -> (V, omega) to the PLC over OPC-UA.

The nav process of the design, as ``turner nav --follow PLAN``:

* Sensor input and fusion (nav/fusion.py): IMU_Motion, IMU_Attitude,
  MCU_Encoders and MCU_Status (the drum's speed) from the CAN bus (a
  listener: it never sends; the hub filters the four IDs for it), GNSS NMEA
  from the receiver's TCP port into a local ENU frame with a configurable
  origin, all applied to ``PoseEkf`` in time order.
* A control loop (50 Hz; 20 Hz for the MPC) steps the controller (nav.controller:
  ``PathTracker`` by default, ``MpcTracker`` with ``controller = "mpc"`` in the plan
  or ``--controller mpc``) on the pose brought forward to
  now and hands (V, omega, drum) to ``NavClient``, which sends it whole with
  its sequence number. Cross-track error is printed every second and logged per tick.

The antennas' mounting (lever arm forward, left, up; heading baseline offset)
and the filter's noise model come from ``--sensors FILE`` (its ``[mounting]``
and ``[filter]`` tables, as the bench writes them), else nav/sensor_specs.py's
turner mounting and the correlated (datasheet) error model.

Phases: wait for a fix and a heading (the filter initialises from them),
settle at standstill (the gyro bias is learned; meanwhile the operator arms
and the PLC reaches AUTO), then follow: ``SCRIPT START unix_s=...`` is printed
at that instant (the bench runner aligns its time axis on it, as for
``--script``). At the path's end the tracker holds zero; if the PLC leaves
AUTO while following (safe stop, disable, maintenance switch) navigation
stops following and commands zero: resuming is an operator act.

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
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import math
import signal
import sys
import time
import tomllib
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any, TextIO

import numpy as np

from nav.controller import CONTROLLER_RATE_HZ, CONTROLLERS, make_controller
from nav.ekf import EkfParams, PoseEkf
from nav.frames import LocalFrame
from nav.fusion import CanReader, Inbox, InputCounters, SensorFusion, read_gnss, sensor_filters
from nav.nmea import FixQuality, NmeaTcpSource
from nav.path import Path
from nav.sensor_specs import ANTENNA_LEVER_M, HEADING_OFFSET_RAD
from nav.tracker import TrackerParams, TrackerState, oscillation_metrics

# The bench site, the default local ENU origin (bench/mcu_sim.py has the same).
DEFAULT_ORIGIN = (48.2082, 16.3738, 171.0)
LOG_COLUMNS = (
    "t_s",
    "unix_s",
    "phase",
    "x_m",
    "y_m",
    "yaw_rad",
    "sigma_xy_m",
    "speed_mps",
    "gyro_bias_radps",
    "speed_scale",
    "cross_track_m",
    "heading_error_rad",
    "s_m",
    "curvature_1pm",
    "linear_mps",
    "angular_radps",
    "drum",
    "tracker",
    "plc_mode",
    "fix",
    "p_xx_m2",
    "p_xy_m2",
    "p_yy_m2",
    "nis",
)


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
    nav/sensor_specs.py's: "correlated" as EkfParams' defaults, "white" the same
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


# -- the follower ---------------------------------------------------------------------


@dataclass
class FollowSettings:
    plan: FollowPlan
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    gnss_host: str = "127.0.0.1"
    gnss_port: int = 0
    can_interface: str | None = None
    can_channel: str | None = None
    log_path: str | None = None
    settle_s: float = 2.0  # standstill before following: the gyro bias is learned
    init_timeout_s: float = 20.0  # no fix + heading within this: give up
    rate_hz: float | None = None  # None: the controller's own (CONTROLLER_RATE_HZ)
    quiet: bool = False
    tracker: TrackerParams = field(default_factory=TrackerParams)
    controller: str | None = None  # None: the plan's
    sensors: SensorConfig = field(default_factory=SensorConfig)
    compost_probe: bool = False  # read the compost probe on the bus, tag, forward
    compost_windrows: str | None = None  # detected windrows (GeoJSON) to name a reading's

    def __post_init__(self) -> None:
        if self.controller is not None and self.controller not in CONTROLLERS:
            raise FollowError(
                f"--controller: expected one of {', '.join(CONTROLLERS)}, got {self.controller!r}"
            )
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise FollowError(f"--control-rate-hz: must be finite and > 0, got {self.rate_hz!r}")

    @property
    def controller_kind(self) -> str:
        return self.controller or self.plan.controller

    @property
    def control_rate_hz(self) -> float:
        return self.rate_hz or CONTROLLER_RATE_HZ[self.controller_kind]


class FollowLog:
    """CSV of every control tick (a ``--log`` file), flushed every second."""

    def __init__(self, path: str | None) -> None:
        self._file: TextIO | None = None
        if path:
            FilePath(path).parent.mkdir(parents=True, exist_ok=True)
            self._file = open(path, "w", newline="")  # noqa: SIM115
            self._csv = csv.writer(self._file)
            self._csv.writerow(LOG_COLUMNS)
        self._last_flush = time.monotonic()

    def write(self, row: tuple[object, ...]) -> None:
        if self._file is None:
            return
        self._csv.writerow(row)
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class Follower:
    """The control loop's state: phases, tracker, what was last commanded."""

    def __init__(self, settings: FollowSettings, config: Any, fusion: SensorFusion) -> None:
        self.settings = settings
        self.plan = settings.plan
        self.tracker = make_controller(
            settings.controller_kind,
            self.plan.path,
            config.limits,
            config.machine.track_gauge_m,
            cruise_speed_mps=self.plan.speed_mps,
            tracker=settings.tracker,
        )
        # A route's drum stretches: the drum-on limits apply from each stretch's
        # start until the drum has ramped down after its end (the PLC keeps the
        # drum-on set while the drum turns), and the speed is planned for them.
        lim = config.limits
        ramp_down_m = lim.drum_on.max_linear_mps * lim.drum_speed_rps / lim.drum_decel_rps2
        self.drum_zones_s = tuple((a, b + 1.5 * ramp_down_m + 0.5) for a, b in self.plan.drum_s)
        if self.drum_zones_s:
            self.tracker.set_drum_zones(self.drum_zones_s)
        self.fusion = fusion
        self.phase = "wait_fix"  # wait_fix -> settle -> follow -> done | aborted
        self.start_unix: float | None = None
        self.start_requested = False
        self.plc_mode = ""
        self.seen_auto = False
        self.status = None
        self.command = (0.0, 0.0, False)
        self.reason = ""
        self.max_abs_cross_track_m = 0.0
        self._sum_e2 = 0.0
        self._n_e = 0

    @property
    def rms_cross_track_m(self) -> float:
        return math.sqrt(self._sum_e2 / self._n_e) if self._n_e else 0.0

    def tick(self, now: float, dt_s: float) -> tuple[float, float, bool]:
        """One control step at unix time ``now``: the command to send."""
        f = self.fusion
        if self.phase == "wait_fix" and f.ready:
            self.phase = "settle"
            f.standstill_s = 0.0
        if self.phase == "settle" and self.start_requested and self.can_start():
            self.phase = "follow"
            self.start_unix = now
            self.tracker.reset()
        if self.plc_mode == "AUTO":
            self.seen_auto = True
        left_auto = self.seen_auto and self.plc_mode not in ("AUTO", "")
        if self.phase in ("wait_fix", "settle", "follow") and left_auto:
            # A safe stop, a fault, a disable: resuming is an operator act.
            self.reason = f"PLC left AUTO ({self.plc_mode}) while {self.phase.replace('_', ' ')}"
            self.phase = "aborted"
        if self.phase != "follow":
            self.command = (0.0, 0.0, False)
            if f.ready and self.start_unix is None:  # before the start: where it stands
                self.status = self.tracker_status(now)
            return self.command
        t = now - (self.start_unix or now)
        if self.plan.drum_s:  # a route: by where the machine is on it
            s = float(getattr(self.status, "s_m", 0.0))
            drum = self.plan.drum_at_s(s)
            limits_on = any(a <= s < b for a, b in self.drum_zones_s)
        else:
            drum = limits_on = self.plan.drum_at(t)
        if limits_on != self.tracker.drum_on:
            self.tracker.set_drum(limits_on)
        v, w, status = self.tracker.step(f.pose_at(now), dt_s)
        self.status = status
        if status.state in (TrackerState.FOLLOWING, TrackerState.STOPPING):
            e = abs(status.cross_track_m)
            self.max_abs_cross_track_m = max(self.max_abs_cross_track_m, e)
            self._sum_e2 += e * e
            self._n_e += 1
        if status.state == TrackerState.DONE:
            self.phase = "done"
        elif status.state == TrackerState.OFF_PATH:
            self.phase = "aborted"
            self.reason = f"off the path ({status.cross_track_m:+.3f} m)"
        self.command = (v, w, drum and self.phase == "follow")
        return self.command

    def tracker_status(self, now: float):
        """Where the machine is on the path, without stepping the tracker."""
        pose = self.fusion.pose_at(now)
        return self.plan.path.project(pose.x_m, pose.y_m, 0.0, 0.5, 1.5)

    def can_start(self) -> bool:
        f = self.fusion
        return f.ready and f.standstill_s >= self.settings.settle_s and self.plc_mode == "AUTO"

    def log_row(self, now: float) -> tuple[object, ...]:
        f = self.fusion
        t = now - self.start_unix if self.start_unix is not None else float("nan")
        nan = float("nan")
        cov_row: tuple[object, ...] = (nan,) * 4
        if not f.ready:
            est_row: tuple[object, ...] = (nan,) * 7
        else:
            est = f.ekf.estimate()
            pose = f.pose_at(now)
            P = f.ekf.P
            nis = f.ekf.last_mahalanobis2
            cov_row = (
                f"{P[0, 0]:.4e}",
                f"{P[0, 1]:.4e}",
                f"{P[1, 1]:.4e}",
                f"{nis:.4f}" if nis is not None else nan,
            )
            est_row = (
                f"{pose.x_m:.5f}",
                f"{pose.y_m:.5f}",
                f"{pose.yaw_rad:.6f}",
                f"{math.hypot(est.sigma_x_m, est.sigma_y_m):.5f}",
                f"{est.speed_mps:.5f}",
                f"{est.gyro_bias_radps:.6f}",
                f"{est.speed_scale:.5f}",
            )
        st = self.status
        if st is None:
            path_row: tuple[object, ...] = ("", "", "", "")
            state = ""
        elif hasattr(st, "state"):
            path_row = (
                f"{st.cross_track_m:.5f}",
                f"{st.heading_error_rad:.6f}",
                f"{st.s_m:.4f}",
                f"{st.curvature_1pm:.5f}",
            )
            state = st.state.value
        else:  # a projection while not following
            path_row = (f"{st.cross_track_m:.5f}", "", f"{st.s_m:.4f}", f"{st.curvature_1pm:.5f}")
            state = ""
        v, w, drum = self.command
        return (
            f"{t:.4f}",
            f"{now:.6f}",
            self.phase,
            *est_row,
            *path_row,
            f"{v:.5f}",
            f"{w:.6f}",
            int(drum),
            state,
            self.plc_mode,
            f.fix_quality.name,
            *cov_row,
        )


class CompostTagging:
    """The compost probe inside the nav process: reader -> tagger -> forwarder."""

    def __init__(
        self,
        settings: FollowSettings,
        config: Any,
        fusion: SensorFusion,
        make_forwarder: Callable[[], Any] | None,
        out: Callable[..., None],
        flush_s: float = 0.1,
    ) -> None:
        from nav.compost import ProbeReader, ProbeTagger, WindrowMap

        if make_forwarder is None:
            raise FollowError("compost probe: no forwarder to the PLC")
        windrows = None
        if settings.compost_windrows:
            try:
                windrows = WindrowMap.load(settings.compost_windrows)
            except (OSError, ValueError, KeyError) as err:
                raise FollowError(f"--compost-windrows {settings.compost_windrows}: {err}") from err
        self.fusion = fusion
        self.forwarder = make_forwarder()
        self.tagger = ProbeTagger(self.forwarder.put, self._pose, windrows)
        self.bus = open_can(settings, config.can, [])
        self.reader = ProbeReader(
            self.bus, self.tagger.on_sample, on_drum_speed=self.tagger.on_drum_speed
        )
        self.flush_s = flush_s
        self.out = out
        self._tasks: list[asyncio.Task] = []

    def _pose(self):  # type: ignore[no-untyped-def]
        from nav.compost import pose_of
        from nav.ekf import YAW, X, Y

        ekf = self.fusion.ekf
        if not self.fusion.ready:
            return None
        return pose_of(ekf.x, ekf.P, X, Y, YAW)

    def start(self) -> None:
        self.reader.start()
        self._tasks = [
            asyncio.create_task(self.forwarder.run(), name="compost-forwarder"),
            asyncio.create_task(self._flush_loop(), name="compost-tagger"),
        ]

    async def _flush_loop(self) -> None:
        while True:
            self.tagger.flush()
            await asyncio.sleep(self.flush_s)

    async def stop(self, drain_s: float = 3.0) -> None:
        from gateway.can_bus import close_bus

        self.reader.stop()
        self.tagger.flush()
        await self.forwarder.drain(drain_s)
        self.forwarder.stop()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        close_bus(self.bus)

    def summary(self) -> str:
        t, f, r = self.tagger.counters, self.forwarder.stats, self.reader.counters
        return (
            f"compost: {r['samples']} samples ({r['ok']} ok), {t['tagged']} tagged "
            f"({t['in_windrow']} in a windrow, {t['drum_on']} drum on, {t['no_pose']} before "
            f"a pose), {f['submitted']} submitted, {self.forwarder.pending} waiting"
        )


def open_can(settings: FollowSettings, can_config: Any, filters: list[dict[str, Any]]):
    from gateway.can_bus import open_bus

    return open_bus(can_config, settings.can_interface, settings.can_channel, can_filters=filters)


async def run_follow(
    settings: FollowSettings,
    config: Any,
    make_client: Callable[[], Any],
    operator: Callable[[str], Awaitable[None]],
    arm: bool = False,
    reset: bool = False,
    disable: bool = False,
    wait_auto_s: float = 10.0,
    make_forwarder: Callable[[], Any] | None = None,
) -> int:
    """The nav process's closed loop; returns the exit code (0: followed to the end).

    With ``settings.compost_probe`` it also reads the compost probe (its own
    connection to the bus: canopen runs its own notifier), tags each sample with
    the fused pose and forwards it through ``make_forwarder()`` (a
    nav.compost.ReadingForwarder) to the PLC's compost method.
    """
    from gateway.can_bus import CanBusOpenError, close_bus

    out = (lambda *a: None) if settings.quiet else (lambda *a: print(*a, flush=True))
    counters = InputCounters()
    inbox = Inbox()
    frame = LocalFrame(*settings.origin)
    ekf = PoseEkf(ekf_params_for(settings.sensors))
    fusion = SensorFusion(ekf, frame, config.machine.sprocket_radius_m)
    follower = Follower(settings, config, fusion)
    plan = settings.plan
    log = FollowLog(settings.log_path)
    try:
        bus = open_can(settings, config.can, sensor_filters())
    except CanBusOpenError as err:
        print(f"turner nav: {err}", file=sys.stderr)
        return 1
    reader = CanReader(bus, inbox, counters)
    reader.start()
    compost = None
    if settings.compost_probe:
        try:
            compost = CompostTagging(settings, config, fusion, make_forwarder, out)
        except CanBusOpenError as err:
            reader.stop()
            close_bus(bus)
            print(f"turner nav: compost probe: {err}", file=sys.stderr)
            return 1
    source = NmeaTcpSource(settings.gnss_host, settings.gnss_port)
    gnss_task = asyncio.create_task(
        read_gnss(settings.gnss_host, settings.gnss_port, inbox, counters, source), name="gnss"
    )
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    nav = make_client()
    nav_task = nav.start()
    out(
        f"follow {plan.name}: {plan.path.length_m:.2f} m at up to {plan.speed_mps:.2f} m/s "
        f"with the {settings.controller_kind} at {settings.control_rate_hz:g} Hz; "
        f"GNSS {settings.gnss_host}:{settings.gnss_port}, origin {settings.origin}"
    )
    control = asyncio.create_task(_control_loop(settings, follower, inbox, nav, log, stop, out))
    if compost is not None:
        compost.start()
    rc = 0
    try:
        if not await _first(nav.wait_connected(10.0), stop, control):
            if nav_task.done() and nav_task.exception() is not None:
                raise nav_task.exception()  # type: ignore[misc]
            print(
                f"cannot connect to {nav.endpoint}: {nav.last_error or 'timeout'}", file=sys.stderr
            )
            return 1
        out(f"connected to {nav.endpoint}")
        await asyncio.sleep(0.2)
        if reset:
            await operator("reset")
        if arm:
            await operator("arm")
            if not await nav.wait_status("Mode", lambda m: m == "AUTO", wait_auto_s):
                print(f"warning: PLC not in AUTO after {wait_auto_s} s", file=sys.stderr)
        deadline = time.monotonic() + settings.init_timeout_s
        while not fusion.ready and not stop.is_set():
            if time.monotonic() > deadline:
                print(
                    f"turner nav: no GNSS fix and heading within {settings.init_timeout_s} s "
                    f"({counters.gga} GGA, {counters.hdt} HDT, {counters.imu_frames} IMU frames)",
                    file=sys.stderr,
                )
                return 1
            await asyncio.sleep(0.05)
        follower.start_requested = True
        while follower.phase in ("wait_fix", "settle") and not stop.is_set():
            if control.done():
                break
            await asyncio.sleep(0.01)
        if follower.start_unix is not None:
            est = fusion.ekf.estimate()
            out(
                f"following from x={est.x_m:+.3f} y={est.y_m:+.3f} m, "
                f"yaw={math.degrees(est.yaw_rad):+.2f} deg, gyro bias "
                f"{est.gyro_bias_radps * 1e3:+.3f} mrad/s"
            )
        done_at: float | None = None
        while not stop.is_set() and not control.done():
            if follower.phase in ("done", "aborted") and done_at is None:
                done_at = time.monotonic()
                out(_summary_line(follower))
                if disable and follower.phase == "done":
                    await asyncio.sleep(1.0)
                    await operator("disable")
            if done_at is not None and follower.plc_mode not in ("AUTO", "ARMING", ""):
                break  # disabled or stopped: nothing left to hold
            await asyncio.sleep(0.05)
        if control.done() and control.exception() is not None:
            raise control.exception()  # type: ignore[misc]
        rc = 0 if follower.phase == "done" else 1
    finally:
        stop.set()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await asyncio.wait_for(control, 2.0)
        if compost is not None:
            await compost.stop()
        gnss_task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await gnss_task
        await nav.stop()
        reader.stop()
        close_bus(bus)
        log.close()
        if compost is not None:
            out(compost.summary())
        c, e, n = counters, fusion.ekf.counters, source.parser.counters
        why = f" ({follower.reason})" if follower.reason else ""
        out(
            f"done: phase {follower.phase}{why};"
            f" {nav.stats['commands_ok']} commands ok, {nav.stats['commands_refused']} refused; "
            f"IMU {c.imu_frames}, encoders {c.encoder_frames}, bad frames {c.bad_frames}"
            f"{', CAN: ' + reader.error if reader.error else ''}; "
            f"GGA {c.gga}, HDT {c.hdt}, NMEA checksum errors {n.checksum_errors}, "
            f"malformed {n.malformed}; EKF position used {e.position_accepted}, gated "
            f"{e.position_gated}, heading used {e.heading_accepted}, gated {e.heading_gated}, "
            f"resets {e.resets}; stale fixes {fusion.counters.stale_fixes}, IMU gaps "
            f"{fusion.counters.imu_gaps}"
        )
    if nav.stats["commands_refused"]:
        rc = 1
    return rc


def _summary_line(f: Follower) -> str:
    where = f"FOLLOW {'DONE' if f.phase == 'done' else 'ABORTED: ' + f.reason}"
    return (
        f"{where}; cross-track error (estimated) max {f.max_abs_cross_track_m * 1e3:.1f} mm, "
        f"rms {f.rms_cross_track_m * 1e3:.1f} mm"
    )


async def _first(aw: Awaitable[bool], stop: asyncio.Event, control: asyncio.Task) -> bool:
    """``aw``'s result, or False when stopped (or the control loop failed) first."""
    task = asyncio.ensure_future(aw)
    stopper = asyncio.create_task(stop.wait())
    await asyncio.wait({task, stopper, control}, return_when=asyncio.FIRST_COMPLETED)
    stopper.cancel()
    if not task.done():
        task.cancel()
        return False
    return bool(task.result())


async def _control_loop(
    settings: FollowSettings,
    follower: Follower,
    inbox: Inbox,
    nav: Any,
    log: FollowLog,
    stop: asyncio.Event,
    out: Callable[..., None],
) -> None:
    """Drain the sensors into the filter, step the follower, hand the command on,
    at the controller's rate."""
    loop = asyncio.get_running_loop()
    period = 1.0 / settings.control_rate_hz
    deadline = loop.time()
    last = time.time()
    next_print = 0.0
    started = False
    fusion = follower.fusion
    while not stop.is_set():
        for sample in inbox.drain():
            fusion.apply(sample)
        now = time.time()
        follower.plc_mode = str(nav.status.get("Mode", "")) if nav.connected else follower.plc_mode
        try:
            v, w, drum = follower.tick(now, min(max(now - last, 1e-3), 0.1))
        except ValueError as err:  # a non-finite pose: never drive on it
            follower.phase, follower.reason = "aborted", f"bad estimate: {err}"
            v, w, drum = 0.0, 0.0, False
            follower.command = (v, w, drum)
        last = now
        nav.set_command(v, w, drum)
        if follower.start_unix is not None and not started:
            started = True
            # The bench aligns its time axis on this line (as for --script).
            print(f"SCRIPT START unix_s={follower.start_unix:.6f}", flush=True)
        log.write(follower.log_row(now))
        if follower.phase == "follow" and follower.start_unix is not None:
            t = now - follower.start_unix
            if t >= next_print:
                out(_progress(follower, t))
                next_print = math.floor(t) + 1.0
        deadline += period
        delay = deadline - loop.time()
        if delay < -period:  # far behind (a stalled process): no burst
            deadline = loop.time()
            delay = 0.0
        if delay > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), delay)
    nav.set_command(0.0, 0.0, False)


def _progress(f: Follower, t: float) -> str:
    st = f.status
    v, w, drum = f.command
    est = f.fusion.ekf.estimate()
    sigma = math.hypot(est.sigma_x_m, est.sigma_y_m)
    if st is None or not hasattr(st, "state"):
        return f"t={t:6.1f} s  {f.phase}"
    return (
        f"t={t:6.1f} s  s={st.s_m:6.2f}/{f.plan.path.length_m:.2f} m  "
        f"e_y={st.cross_track_m * 1e3:+6.1f} mm  e_psi={math.degrees(st.heading_error_rad):+6.2f} "
        f"deg  V={v:+.3f} m/s  w={w:+.4f} rad/s  drum={'on ' if drum else 'off'}  "
        f"sigma={sigma * 1e3:.1f} mm  fix={f.fusion.fix_quality.name}  PLC {f.plc_mode}"
    )


# -- the log, afterwards ------------------------------------------------------------------


def read_log(path: str | FilePath) -> dict[str, np.ndarray]:
    """The follow log's columns as arrays (numbers as float, the rest as str)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, np.ndarray] = {}
    text = {"phase", "tracker", "plc_mode", "fix"}
    for col in LOG_COLUMNS:
        values = [r.get(col, "") or "" for r in rows]
        if col in text:
            out[col] = np.array(values, dtype=str)
        else:
            out[col] = np.array([float(v) if v not in ("", "nan") else math.nan for v in values])
    return out


def follow_commands(log: Mapping[str, np.ndarray]) -> list[tuple[float, float, float, bool]]:
    """(t_s, V, omega, drum) of every tick from the follow start on."""
    t = log["t_s"]
    keep = np.isfinite(t) & (t >= 0.0)
    return [
        (float(a), float(b), float(c), bool(d))
        for a, b, c, d in zip(
            t[keep],
            log["linear_mps"][keep],
            log["angular_radps"][keep],
            log["drum"][keep] > 0,
            strict=True,
        )
    ]


def analyse_log(
    log: Mapping[str, np.ndarray],
    truth: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    dt_s: float = 1.0 / max(CONTROLLER_RATE_HZ.values()),  # the fastest loop's grid
    cruise_after_s: float = 5.0,
) -> dict[str, Any]:
    """Figures of a follow run from its log, for summary.json.

    ``oscillation``: nav.tracker.oscillation_metrics of the commanded omega
    against the path's own yaw rate (V * curvature at the machine), resampled
    to a uniform ``dt_s``, while cruising: from ``cruise_after_s`` after the
    start to the final stop ramp (the start's turn-in and the stop are
    transients, not a weave; the tracker's tests use the same window);
    ``angular_residual_rms_radps``: the RMS of that difference (noise);
    ``estimated_cross_track_*``: what the nav saw; ``completed``: it followed
    to the end; with ``truth`` (unix_s, x_m, y_m, yaw_rad arrays of the true
    pose), ``estimate_error_*`` and ``estimate_cross_track_error_*``: how far
    the filter's position was from the true one (in all, and across the
    track: along it, a few ms of clock offset between logs show as mm)."""
    following = np.isin(log["tracker"], ["following", "stopping"]) & (log["phase"] == "follow")
    out: dict[str, Any] = {
        "follow_ticks": int(following.sum()),
        "completed": bool(np.any(log["phase"] == "done")),
    }
    if following.sum() < 32:
        return out
    cruise = (log["tracker"] == "following") & (log["phase"] == "follow")
    cruise &= log["t_s"] >= cruise_after_s
    if cruise.sum() >= 32:
        t = log["t_s"][cruise]
        grid = np.arange(t[0], t[-1], dt_s)
        w = np.interp(grid, t, log["angular_radps"][cruise])
        ref = np.interp(grid, t, log["linear_mps"][cruise] * log["curvature_1pm"][cruise])
        out["oscillation"] = oscillation_metrics(w, ref, dt_s)
        resid = w - ref
        out["angular_residual_rms_radps"] = float(np.sqrt(np.mean((resid - resid.mean()) ** 2)))
    e = np.abs(log["cross_track_m"][following])
    out["estimated_cross_track_max_m"] = float(np.max(e))
    out["estimated_cross_track_rms_m"] = float(np.sqrt(np.mean(e * e)))
    late = np.diff(log["unix_s"][following])
    out["control_period_p99_s"] = float(np.percentile(late, 99)) if len(late) else None
    if truth is not None:
        tu, tx, ty, tyaw = (np.asarray(a, dtype=float) for a in truth)
        u = log["unix_s"][following]
        inside = (u >= tu[0]) & (u <= tu[-1])
        if inside.any():
            dx = log["x_m"][following][inside] - np.interp(u[inside], tu, tx)
            dy = log["y_m"][following][inside] - np.interp(u[inside], tu, ty)
            yaw = np.interp(u[inside], tu, np.unwrap(tyaw))
            d = np.hypot(dx, dy)
            cross = np.abs(-dx * np.sin(yaw) + dy * np.cos(yaw))
            out["estimate_error_max_m"] = float(np.max(d))
            out["estimate_error_rms_m"] = float(np.sqrt(np.mean(d * d)))
            out["estimate_error_p95_m"] = float(np.percentile(d, 95))
            out["estimate_cross_track_error_max_m"] = float(np.max(cross))
            out["estimate_cross_track_error_rms_m"] = float(np.sqrt(np.mean(cross * cross)))
            if "p_xx_m2" in log:
                sel = following.copy()
                sel[following] = inside
                pxx, pxy, pyy = (log[k][sel] for k in ("p_xx_m2", "p_xy_m2", "p_yy_m2"))
                det = pxx * pyy - pxy * pxy
                ok = np.isfinite(det) & (det > 0)
                nees = (dx * dx * pyy - 2 * dx * dy * pxy + dy * dy * pxx)[ok] / det[ok]
                if len(nees) >= 32:
                    out["nees"] = consistency_figures(nees, dof=2)
    if "nis" in log:
        nis = log["nis"][following]
        nis = nis[np.isfinite(nis)]
        fresh = np.concatenate([[True], np.diff(nis) != 0]) if len(nis) else nis.astype(bool)
        if fresh.sum() >= 32:
            out["nis"] = consistency_figures(nis[fresh], dof=2)
    return out


def integrated_correlation_time(x: np.ndarray, max_lag: int | None = None) -> float:
    """1 + 2 sum of the autocorrelation until it first drops below 0.05 (samples)."""
    x = np.asarray(x, dtype=float) - float(np.mean(x))
    n = len(x)
    var = float(np.dot(x, x)) / n
    if n < 4 or var == 0.0:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag or n // 4, n - 1)):
        rho = float(np.dot(x[:-lag], x[lag:])) / ((n - lag) * var)
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return tau


def consistency_figures(values: np.ndarray, dof: int) -> dict[str, float]:
    """Mean of a NEES or NIS series with its two-sided 95 % chi-square band for the
    series' effective number of independent samples (its length over its integrated
    correlation time: a run's errors are correlated, so the band is the honest one
    for a single run, wide when the errors are slow)."""
    from scipy.stats import chi2

    n = len(values)
    n_eff = max(1.0, n / integrated_correlation_time(values))
    lo, hi = chi2.ppf([0.025, 0.975], dof * n_eff) / n_eff
    return {
        "mean": float(np.mean(values)),
        "dof": dof,
        "samples": n,
        "effective_samples": float(n_eff),
        "band_lo": float(lo),
        "band_hi": float(hi),
    }

"""Pose filter: an EKF (filterpy) fusing gyro, track encoders, RTK position and GNSS heading.

State (local ENU frame, ``nav.frames``)::

    0 x_m, 1 y_m      reference point of the machine (between the track centres)
    2 yaw_rad         CCW from east, kept in (-pi, pi]
    3 v_mps           ground speed = k * encoder speed
    4 w_radps         yaw rate = gyro - bias
    5 b_radps         gyro bias (random walk)
    6 k               ground/encoder speed ratio: 1 - slip (random walk)

Prediction is odometry-driven: the gyro (bias-corrected) and the encoder
speed are inputs, integrated as a midpoint arc; their noise densities enter
the process noise through the input Jacobian, so the covariance grows the
way dead reckoning really drifts (speed noise ~sqrt(t), heading ~sqrt(t),
bias ~t, cross-track ~ v * t * heading error). During a GNSS outage nothing
else happens: the covariance grows and the gate widens with it.

Updates: GNSS position (the antenna, with an optional lever arm), with its
noise from the fix quality (RTK fixed ~1.5 cm, float ~0.3 m, single ~2 m,
invalid/estimated not used); HDT heading; a zero-rate update at standstill
(a tracked machine cannot yaw with both tracks stopped), which learns the
gyro bias while waiting. A measurement ``age_s`` old (receiver latency) is
compared with the state moved back along the current arc, so 50-100 ms of
latency cost nothing at these speeds. Each innovation is gated by its
Mahalanobis distance against the chi-square quantile (99.7 % by default,
2 dof for position, 1 for heading); rejections are counted. A run of
rejections (``max_consecutive_rejections``) means the filter, not the
receiver, is wrong (a long outage, a datum jump): the position is re-seeded
from the fix and counted as a reset.

Why a full-state EKF and not the paper's error-state EKF: the error-state
form pays off with a 3-D attitude, where the error is a minimal 3-vector
next to a quaternion nominal state and the reset step keeps the
linearisation small. In the plane the attitude group SO(2) is commutative:
yaw error composes additively (mod 2 pi), the reset Jacobian is the identity,
and the error-state filter with its nominal state reset after each update is
algebraically this filter. What it still demands, wrapping yaw in the
innovation and in the state, is done here at every step. So the same filter
with less code, on filterpy's tested update (Joseph form).

Cost (p50 on the 2-core dev machine): predict ~20 us, position update ~50 us,
heading update ~25 us; tests/test_ekf.py prints its figure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from nav.frames import wrap_angle
from nav.nmea import FixQuality

X, Y, YAW, V, W, BIAS, SCALE = range(7)
DIM_X = 7


def _default_gnss_sigma() -> dict[int, float]:
    return {
        FixQuality.RTK_FIXED: 0.015,
        FixQuality.RTK_FLOAT: 0.3,
        FixQuality.DGPS: 0.7,
        FixQuality.SINGLE: 2.0,
    }


@dataclass(frozen=True)
class EkfParams:
    """Noise figures and filter settings; densities are one-sigma per sqrt(Hz)."""

    gyro_noise_radps_rthz: float = 3e-4  # white noise density (angle random walk)
    gyro_bias_rw_radps_rts: float = 1e-5  # bias random walk
    speed_noise_mps_rthz: float = 2e-3  # encoder speed white noise density
    scale_rw_per_rts: float = 1e-3  # slip change
    gnss_sigma_m: Mapping[int, float] = field(default_factory=_default_gnss_sigma)
    heading_sigma_rad: float = math.radians(0.15)
    standstill_rate_sigma_radps: float = 1e-3
    antenna_offset_m: tuple[float, float] = (0.0, 0.0)  # position antenna, body (fwd, left)
    heading_offset_rad: float = 0.0  # baseline yaw minus body yaw (mounting)
    init_bias_sigma_radps: float = 0.01
    init_scale_sigma: float = 0.05
    gate_probability: float = 0.997
    max_consecutive_rejections: int = 20  # then re-seed the position from the fix

    def __post_init__(self) -> None:
        positive = (
            "gyro_noise_radps_rthz",
            "gyro_bias_rw_radps_rts",
            "speed_noise_mps_rthz",
            "scale_rw_per_rts",
            "heading_sigma_rad",
            "standstill_rate_sigma_radps",
            "init_bias_sigma_radps",
            "init_scale_sigma",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for q, s in self.gnss_sigma_m.items():
            if not (math.isfinite(s) and s > 0.0):
                raise ValueError(f"gnss_sigma_m[{q}] must be finite and > 0, got {s!r}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {self.gate_probability}")
        if self.max_consecutive_rejections < 1:
            raise ValueError("max_consecutive_rejections must be >= 1")


@dataclass(frozen=True, slots=True)
class NavEstimate:
    """What the filter believes; has x_m, y_m, yaw_rad like ``nav.frames.Pose2D``."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    yaw_rate_radps: float
    gyro_bias_radps: float
    speed_scale: float
    sigma_x_m: float
    sigma_y_m: float
    sigma_yaw_rad: float


@dataclass(slots=True)
class EkfCounters:
    predictions: int = 0
    position_accepted: int = 0
    position_gated: int = 0  # Mahalanobis gate: outliers dropped
    position_unused: int = 0  # no fix, or a quality without a noise figure
    heading_accepted: int = 0
    heading_gated: int = 0
    invalid: int = 0  # non-finite measurements refused
    resets: int = 0  # position re-seeded after a run of rejections
    standstill_updates: int = 0


class _Core(ExtendedKalmanFilter):
    """filterpy's EKF with the odometry arc as its (nonlinear) state prediction."""

    def predict_x(self, u=0):  # noqa: D102 - filterpy hook
        dt, gyro, speed = u
        x = self.x
        yaw, b, k = x[YAW, 0], x[BIAS, 0], x[SCALE, 0]
        w = gyro - b
        mid = yaw + 0.5 * w * dt
        d = k * speed * dt
        x[X, 0] += d * math.cos(mid)
        x[Y, 0] += d * math.sin(mid)
        x[YAW, 0] = wrap_angle(yaw + w * dt)
        x[V, 0] = k * speed
        x[W, 0] = w


class PoseEkf:
    """The navigation filter. Call ``initialize`` (or feed a fix and a heading) first."""

    def __init__(self, params: EkfParams | None = None) -> None:
        self.params = p = params or EkfParams()
        self.counters = EkfCounters()
        self._kf = _Core(dim_x=DIM_X, dim_z=2)
        self._gate2 = float(chi2.ppf(p.gate_probability, 2))
        self._gate1 = float(chi2.ppf(p.gate_probability, 1))
        self._rejected_in_row = 0
        self._pending_fix: tuple[float, float, float] | None = None
        self.initialized = False
        self.last_mahalanobis2: float | None = None

    # -- set-up -----------------------------------------------------------------
    def initialize(
        self,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        pos_sigma_m: float = 0.02,
        yaw_sigma_rad: float = math.radians(0.5),
        gyro_bias_radps: float = 0.0,
        speed_scale: float = 1.0,
    ) -> None:
        """Start from a known pose (of the reference point, not the antenna)."""
        for name, v in (("x_m", x_m), ("y_m", y_m), ("yaw_rad", yaw_rad)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        p = self.params
        kf = self._kf
        kf.x = np.array(
            [[x_m], [y_m], [wrap_angle(yaw_rad)], [0.0], [0.0], [gyro_bias_radps], [speed_scale]]
        )
        kf.P = np.diag(
            [
                pos_sigma_m**2,
                pos_sigma_m**2,
                yaw_sigma_rad**2,
                1e-4,
                p.init_bias_sigma_radps**2,
                p.init_bias_sigma_radps**2,
                p.init_scale_sigma**2,
            ]
        )
        # w = gyro - b: its initial uncertainty is the bias's, fully correlated.
        kf.P[W, BIAS] = kf.P[BIAS, W] = -(p.init_bias_sigma_radps**2)
        self._rejected_in_row = 0
        self.initialized = True

    # -- prediction -------------------------------------------------------------
    def predict(self, dt_s: float, gyro_radps: float, speed_mps: float) -> None:
        """Dead-reckon ``dt_s`` ahead with the gyro rate and the encoder speed."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        if not (math.isfinite(gyro_radps) and math.isfinite(speed_mps)):
            raise ValueError(f"non-finite input: gyro={gyro_radps!r} speed={speed_mps!r}")
        if not self.initialized:
            raise RuntimeError("PoseEkf.predict before initialize")
        if dt_s == 0.0:
            return
        p, kf = self.params, self._kf
        x = kf.x
        yaw, b, k = x[YAW, 0], x[BIAS, 0], x[SCALE, 0]
        w = gyro_radps - b
        mid = yaw + 0.5 * w * dt_s
        c, s = math.cos(mid), math.sin(mid)
        d = k * speed_mps * dt_s
        half = 0.5 * dt_s
        F = np.eye(DIM_X)
        F[X, YAW] = -d * s
        F[X, BIAS] = d * s * half
        F[X, SCALE] = speed_mps * dt_s * c
        F[Y, YAW] = d * c
        F[Y, BIAS] = -d * c * half
        F[Y, SCALE] = speed_mps * dt_s * s
        F[YAW, BIAS] = -dt_s
        F[V, V] = 0.0
        F[V, SCALE] = speed_mps
        F[W, W] = 0.0
        F[W, BIAS] = -1.0
        # Inputs' noise through their Jacobian: white densities q give
        # per-step variance q^2/dt on the sample, q^2*dt on its integral.
        gv = np.array([k * dt_s * c, k * dt_s * s, 0.0, k, 0.0, 0.0, 0.0])
        gg = np.array([-d * s * half, d * c * half, dt_s, 0.0, 1.0, 0.0, 0.0])
        var_v = p.speed_noise_mps_rthz**2 / dt_s
        var_g = p.gyro_noise_radps_rthz**2 / dt_s
        Q = var_v * np.outer(gv, gv) + var_g * np.outer(gg, gg)
        Q[BIAS, BIAS] += p.gyro_bias_rw_radps_rts**2 * dt_s
        Q[SCALE, SCALE] += p.scale_rw_per_rts**2 * dt_s
        kf.F, kf.Q = F, Q
        kf.predict(u=(dt_s, gyro_radps, speed_mps))
        self.counters.predictions += 1

    # -- updates ----------------------------------------------------------------
    def _antenna(self, x: np.ndarray, age_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Where the position antenna was ``age_s`` ago: (h(x), H)."""
        ax, ay = self.params.antenna_offset_m
        yaw, v, w = x[YAW, 0], x[V, 0], x[W, 0]
        L = age_s
        yp = yaw - w * L
        ym = yaw - 0.5 * w * L
        cm, sm, cp, sp = math.cos(ym), math.sin(ym), math.cos(yp), math.sin(yp)
        hx = x[X, 0] - v * L * cm + ax * cp - ay * sp
        hy = x[Y, 0] - v * L * sm + ax * sp + ay * cp
        H = np.zeros((2, DIM_X))
        H[0, X] = 1.0
        H[1, Y] = 1.0
        H[0, YAW] = v * L * sm - ax * sp - ay * cp
        H[1, YAW] = -v * L * cm + ax * cp - ay * sp
        H[0, V] = -L * cm
        H[1, V] = -L * sm
        H[0, W] = -0.5 * v * L * L * sm + L * (ax * sp + ay * cp)
        H[1, W] = 0.5 * v * L * L * cm - L * (ax * cp - ay * sp)
        return np.array([[hx], [hy]]), H

    def position_sigma_m(self, quality: FixQuality | int) -> float | None:
        """The noise used for a fix of this quality; None: not used."""
        return self.params.gnss_sigma_m.get(int(quality))

    def update_position(
        self,
        e_m: float,
        n_m: float,
        quality: FixQuality | int = FixQuality.RTK_FIXED,
        age_s: float = 0.0,
        sigma_m: float | None = None,
    ) -> bool:
        """Fuse a GNSS antenna position (local ENU). True if it was used."""
        c = self.counters
        if not (math.isfinite(e_m) and math.isfinite(n_m) and math.isfinite(age_s)):
            c.invalid += 1
            return False
        sigma = sigma_m if sigma_m is not None else self.position_sigma_m(quality)
        if sigma is None or not (math.isfinite(sigma) and sigma > 0.0):
            c.position_unused += 1
            return False
        if not self.initialized:
            self._pending_fix = (e_m, n_m, sigma)
            c.position_unused += 1
            return False
        kf = self._kf
        hx, H = self._antenna(kf.x, age_s)
        R = np.diag([sigma * sigma, sigma * sigma])
        z = np.array([[e_m], [n_m]])
        y = z - hx
        S = H @ kf.P @ H.T + R
        d2 = float((y.T @ np.linalg.solve(S, y))[0, 0])
        self.last_mahalanobis2 = d2
        if d2 > self._gate2:
            c.position_gated += 1
            self._rejected_in_row += 1
            if self._rejected_in_row >= self.params.max_consecutive_rejections:
                self._reseed_position(e_m, n_m, sigma)
                return True
            return False
        self._rejected_in_row = 0
        kf.update(z, lambda _x: H, lambda _x: hx, R=R)
        kf.x[YAW, 0] = wrap_angle(kf.x[YAW, 0])
        c.position_accepted += 1
        return True

    def _reseed_position(self, e_m: float, n_m: float, sigma: float) -> None:
        kf = self._kf
        ax, ay = self.params.antenna_offset_m
        yaw = kf.x[YAW, 0]
        kf.x[X, 0] = e_m - (ax * math.cos(yaw) - ay * math.sin(yaw))
        kf.x[Y, 0] = n_m - (ax * math.sin(yaw) + ay * math.cos(yaw))
        for i in (X, Y):
            kf.P[i, :] = 0.0
            kf.P[:, i] = 0.0
            kf.P[i, i] = sigma * sigma
        self._rejected_in_row = 0
        self.counters.resets += 1

    def update_heading(
        self, yaw_rad: float, age_s: float = 0.0, sigma_rad: float | None = None
    ) -> bool:
        """Fuse a dual-antenna heading given as ENU yaw of the baseline. True if used."""
        c = self.counters
        if not (math.isfinite(yaw_rad) and math.isfinite(age_s)):
            c.invalid += 1
            return False
        p = self.params
        body_yaw = wrap_angle(yaw_rad - p.heading_offset_rad)
        sigma = p.heading_sigma_rad if sigma_rad is None else sigma_rad
        if not self.initialized:
            if self._pending_fix is None:
                return False
            e, n, s = self._pending_fix
            ax, ay = p.antenna_offset_m
            cy, sy = math.cos(body_yaw), math.sin(body_yaw)
            self.initialize(
                e - (ax * cy - ay * sy), n - (ax * sy + ay * cy), body_yaw, s, max(sigma, 1e-4)
            )
            c.heading_accepted += 1
            return True
        kf = self._kf
        H = np.zeros((1, DIM_X))
        H[0, YAW] = 1.0
        H[0, W] = -age_s
        hx = kf.x[YAW, 0] - kf.x[W, 0] * age_s
        y = wrap_angle(body_yaw - hx)
        R = np.array([[sigma * sigma]])
        S = float((H @ kf.P @ H.T)[0, 0]) + sigma * sigma
        d2 = y * y / S
        if d2 > self._gate1:
            c.heading_gated += 1
            return False
        kf.update(
            np.array([[body_yaw]]),
            lambda _x: H,
            lambda _x: np.array([[hx]]),
            R=R,
            residual=lambda a, b: np.array([[wrap_angle(a[0, 0] - b[0, 0])]]),
        )
        kf.x[YAW, 0] = wrap_angle(kf.x[YAW, 0])
        c.heading_accepted += 1
        return True

    def update_standstill(self) -> None:
        """Both tracks stopped: the yaw rate is zero, which observes the gyro bias."""
        if not self.initialized:
            return
        kf = self._kf
        H = np.zeros((1, DIM_X))
        H[0, W] = 1.0
        r = self.params.standstill_rate_sigma_radps**2
        hx = np.array([[kf.x[W, 0]]])
        kf.update(np.array([[0.0]]), lambda _x: H, lambda _x: hx, R=np.array([[r]]))
        kf.x[YAW, 0] = wrap_angle(kf.x[YAW, 0])
        self.counters.standstill_updates += 1

    # -- read-out ---------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        """State vector (7,), a copy."""
        return self._kf.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariance (7, 7), a copy."""
        return self._kf.P.copy()

    def estimate(self) -> NavEstimate:
        if not self.initialized:
            raise RuntimeError("PoseEkf.estimate before initialize")
        x, P = self._kf.x, self._kf.P
        return NavEstimate(
            x_m=float(x[X, 0]),
            y_m=float(x[Y, 0]),
            yaw_rad=float(x[YAW, 0]),
            speed_mps=float(x[V, 0]),
            yaw_rate_radps=float(x[W, 0]),
            gyro_bias_radps=float(x[BIAS, 0]),
            speed_scale=float(x[SCALE, 0]),
            sigma_x_m=math.sqrt(P[X, X]),
            sigma_y_m=math.sqrt(P[Y, Y]),
            sigma_yaw_rad=math.sqrt(P[YAW, YAW]),
        )

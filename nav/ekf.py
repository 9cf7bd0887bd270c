"""Pose filter: an EKF (filterpy) fusing gyro, track encoders, RTK position, GNSS heading
and the IMU's attitude, with the GNSS and attitude errors' correlation in its state.

State (local ENU frame, ``sensing.frames``)::

    0 x_m, 1 y_m      reference point of the machine (between the tracks, on the ground)
    2 yaw_rad         CCW from east, kept in (-pi, pi]
    3 v_mps           ground speed = k * encoder speed
    4 w_radps         yaw rate = gyro - bias
    5 b_radps         gyro bias (random walk)
    6 k               ground/encoder speed ratio: 1 - slip (random walk)
    7, 8              RTK error, short Gauss-Markov part (east, north): multipath, ~2 min
    9, 10             RTK error, long Gauss-Markov part: atmosphere and network, ~17 min
    11, 12            float / single solution's own error (zero while RTK fixed)
    13                dual-antenna heading error (Gauss-Markov)
    14, 15            error of the IMU's roll and pitch (Gauss-Markov)

Prediction is odometry-driven: the gyro (bias-corrected) and the encoder
speed are inputs, integrated as a midpoint arc; their noise densities enter
the process noise through the input Jacobian, so the covariance grows the
way dead reckoning really drifts. During a GNSS outage nothing else
happens: the covariance grows and the gate widens with it.

**Coloured noise: state augmentation, not inflated covariance.** RTK error
is not white (sensing/sensor_specs.py: correlation times of 2 and 17 min). A
filter that treats it as white averages it away and believes its own error
shrinks with every fix, while the truth keeps the slow part: its NEES goes
far above its band (tests/test_ekf.py shows it). Inflating R by the
correlated variance keeps the filter humble but still wrong in shape: it
lets each fix pull as if independent, so the estimate follows the slow
error anyway and the covariance is at once too big for the fast part and
too small for the slow one. Augmenting the state with each Gauss-Markov
part (F = exp(-dt/tau), Q = sigma^2 (1 - exp(-2 dt/tau))) is exact for this
error model, costs nine more states (16 x 16 matrices, still well under a
millisecond per step) and keeps NEES and NIS inside their chi-square bands;
the slow parts are not observable from GNSS alone, so they stay at their
prior sigma: that is the honest accuracy of an RTK position.

Measurements:

* GNSS position of the antenna: the reference point, plus the lever arm
  (forward, left, *up*: the antenna is 2-3 m above the ground) turned by the
  IMU's roll and pitch and the yaw, plus the GNSS error states. The
  attitude error states take what the lever arm's tilt leaves; the IMU's
  white attitude noise enters R through the lever's Jacobian, and so does
  the mast's vibration while the drum turns. White noise by fix quality
  (``gnss_sigma_m``); a change of fix quality starts (float, single) or
  ends (fixed) the solution's own error state: the jump the receiver makes
  is expected, not gated.
* HDT heading: yaw + heading error state + white noise.
* Zero-rate update at standstill (a tracked machine cannot yaw with both
  tracks stopped), which learns the gyro bias while waiting.

A measurement ``age_s`` old (receiver latency) is compared with the state
moved back along the current arc. Each innovation is gated by its
Mahalanobis distance (NIS) against the chi-square quantile (99.7 %, 2 dof
for position, 1 for heading); rejections are counted. A run of rejections
(``max_consecutive_rejections``) means the filter, not the receiver, is
wrong (a long outage, a datum jump): the position is re-seeded from the fix.

Why a full-state EKF and not the paper's error-state EKF: the error-state
form pays off with a 3-D attitude, where the error is a minimal 3-vector
next to a quaternion nominal state. In the plane SO(2) is commutative: yaw
error composes additively (mod 2 pi), the reset Jacobian is the identity,
and the error-state filter with its reset is algebraically this filter.
Roll and pitch are not estimated here but taken from the IMU, whose own
filter does that job; only their slow error is.

Observability: gyro bias (at standstill and from the heading), speed scale
(from GNSS position while driving), heading error (GNSS course vs heading
while driving straight-ish) and attitude error (a lever-arm offset turns
with the machine, a GNSS error does not) are observable; no effective
track gauge is estimated, because the yaw comes from the gyro, not from the
track speed difference.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from sensing.frames import wrap_angle
from sensing.nmea import FixQuality
from sensing.sensor_specs import (
    ANTENNA_VIBRATION_M,
    DEFAULT_BASELINE_KM,
    FLOAT_SIGMA_M,
    FLOAT_TAU_S,
    HEADING_TAU_S,
    IMU_ATTITUDE_TAU_S,
    IMU_ATTITUDE_VIBRATION_RAD,
    IMU_ATTITUDE_WANDER_RAD,
    IMU_ATTITUDE_WHITE_RAD,
    IMU_GYRO_BIAS_RW_RADPS_RTS,
    IMU_GYRO_NOISE_RADPS_RTHZ,
    IMU_GYRO_VIBRATION_RADPS,
    NOMINAL_DRUM_RPS,
    SINGLE_SIGMA_M,
    SINGLE_TAU_S,
    heading_budget,
    rtk_budget,
)

X, Y, YAW, V, W, BIAS, SCALE = range(7)
GS, GL, GF = slice(7, 9), slice(9, 11), slice(11, 13)
HB, AR, AP = 13, 14, 15
DIM_X = 16
_FLOAT_QUALITIES = (FixQuality.RTK_FLOAT,)
_SINGLE_QUALITIES = (FixQuality.SINGLE, FixQuality.DGPS, FixQuality.PPS)

_RTK = rtk_budget(DEFAULT_BASELINE_KM)
_HEADING_WHITE, _HEADING_WANDER = heading_budget()


def _default_gnss_sigma() -> dict[int, float]:
    """White noise per fix quality; float and single add their own error state."""
    return {
        FixQuality.RTK_FIXED: _RTK.white_m,
        FixQuality.RTK_FLOAT: max(_RTK.white_m, 0.01),
        FixQuality.DGPS: 0.3,
        FixQuality.SINGLE: 0.5,
    }


def _gyro_vibration_density() -> float:
    """The chassis' rocking at the drum frequency as gyro white noise: a density
    whose integral over a heading epoch (0.1 s) is the rocking's yaw amplitude."""
    amplitude_rad = IMU_GYRO_VIBRATION_RADPS / (2.0 * math.pi * NOMINAL_DRUM_RPS)
    return amplitude_rad / math.sqrt(0.1)


@dataclass(frozen=True)
class EkfParams:
    """Noise figures and filter settings; densities are one-sigma per sqrt(Hz).

    Defaults: the published figures of sensing/sensor_specs.py. A Gauss-Markov
    sigma of 0 switches its state off (the white-noise filter of old)."""

    gyro_noise_radps_rthz: float = IMU_GYRO_NOISE_RADPS_RTHZ  # white noise density
    gyro_bias_rw_radps_rts: float = IMU_GYRO_BIAS_RW_RADPS_RTS  # bias random walk
    gyro_vibration_radps_rthz: float = field(default_factory=_gyro_vibration_density)
    speed_noise_mps_rthz: float = 2e-3  # encoder speed white noise density
    scale_rw_per_rts: float = 2e-3  # slip change (load, soil)
    gnss_sigma_m: Mapping[int, float] = field(default_factory=_default_gnss_sigma)
    gnss_short_sigma_m: float = _RTK.short_m
    gnss_short_tau_s: float = _RTK.short_tau_s
    gnss_long_sigma_m: float = _RTK.long_m
    gnss_long_tau_s: float = _RTK.long_tau_s
    float_sigma_m: float = FLOAT_SIGMA_M
    float_tau_s: float = FLOAT_TAU_S
    single_sigma_m: float = SINGLE_SIGMA_M
    single_tau_s: float = SINGLE_TAU_S
    heading_sigma_rad: float = _HEADING_WHITE
    heading_wander_rad: float = _HEADING_WANDER
    heading_tau_s: float = HEADING_TAU_S
    attitude_white_rad: float = IMU_ATTITUDE_WHITE_RAD
    attitude_wander_rad: float = IMU_ATTITUDE_WANDER_RAD
    attitude_tau_s: float = IMU_ATTITUDE_TAU_S
    attitude_vibration_rad: float = IMU_ATTITUDE_VIBRATION_RAD
    antenna_vibration_m: float = ANTENNA_VIBRATION_M
    standstill_rate_sigma_radps: float = 1e-3
    antenna_offset_m: tuple[float, float] = (0.0, 0.0)  # position antenna, body (fwd, left)
    antenna_height_m: float = 0.0  # position antenna above the reference point (body up)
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
            "gnss_short_tau_s",
            "gnss_long_tau_s",
            "float_tau_s",
            "single_tau_s",
            "heading_tau_s",
            "attitude_tau_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        non_negative = (
            "gyro_vibration_radps_rthz",
            "gnss_short_sigma_m",
            "gnss_long_sigma_m",
            "float_sigma_m",
            "single_sigma_m",
            "heading_wander_rad",
            "attitude_white_rad",
            "attitude_wander_rad",
            "attitude_vibration_rad",
            "antenna_vibration_m",
            "antenna_height_m",
        )
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for q, s in self.gnss_sigma_m.items():
            if not (math.isfinite(s) and s > 0.0):
                raise ValueError(f"gnss_sigma_m[{q}] must be finite and > 0, got {s!r}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {self.gate_probability}")
        if self.max_consecutive_rejections < 1:
            raise ValueError("max_consecutive_rejections must be >= 1")


@dataclass(frozen=True, slots=True)
class NavEstimate:
    """What the filter believes; has x_m, y_m, yaw_rad like ``sensing.frames.Pose2D``."""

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
    fix_changes: int = 0  # fixed <-> float <-> single: the solution's error state restarted


class _Core(ExtendedKalmanFilter):
    """filterpy's EKF with the odometry arc as its (nonlinear) state prediction."""

    decay = np.ones(DIM_X)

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
        x[7:, 0] *= self.decay[7:]


def _gm(sigma: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(decay, process variance) of a Gauss-Markov state over dt."""
    a = math.exp(-dt_s / tau_s)
    return a, sigma * sigma * (1.0 - a * a)


class PoseEkf:
    """The navigation filter. Call ``initialize`` (or feed a fix and a heading) first."""

    def __init__(self, params: EkfParams | None = None) -> None:
        self.params = p = params or EkfParams()
        self.counters = EkfCounters()
        self._kf = _Core(dim_x=DIM_X, dim_z=2)
        self._kf.decay = np.ones(DIM_X)
        self._gate2 = float(chi2.ppf(p.gate_probability, 2))
        self._gate1 = float(chi2.ppf(p.gate_probability, 1))
        self._rejected_in_row = 0
        self._pending_fix: tuple[float, float, float] | None = None
        self._pending_attitude = (0.0, 0.0)
        self.initialized = False
        self.last_mahalanobis2: float | None = None  # NIS of the last position fix
        self.last_heading_nis: float | None = None
        self.solution = "fixed"  # fixed | float | single: which error the fixes carry
        self.drum_on = False  # vibration: noisier gyro, attitude and antenna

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
        x = np.zeros((DIM_X, 1))
        x[X, 0], x[Y, 0], x[YAW, 0] = x_m, y_m, wrap_angle(yaw_rad)
        x[BIAS, 0], x[SCALE, 0] = gyro_bias_radps, speed_scale
        kf.x = x
        diag = np.zeros(DIM_X)
        diag[[X, Y]] = pos_sigma_m**2
        diag[YAW] = yaw_sigma_rad**2
        diag[V] = 1e-4
        diag[[W, BIAS]] = p.init_bias_sigma_radps**2
        diag[SCALE] = p.init_scale_sigma**2
        diag[GS] = p.gnss_short_sigma_m**2
        diag[GL] = p.gnss_long_sigma_m**2
        diag[HB] = p.heading_wander_rad**2
        diag[[AR, AP]] = p.attitude_wander_rad**2
        kf.P = np.diag(diag)
        # w = gyro - b: its initial uncertainty is the bias's, fully correlated.
        kf.P[W, BIAS] = kf.P[BIAS, W] = -(p.init_bias_sigma_radps**2)
        self._rejected_in_row = 0
        self.solution = "fixed"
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
        gv = np.zeros(DIM_X)
        gv[[X, Y, V]] = k * dt_s * c, k * dt_s * s, k
        gg = np.zeros(DIM_X)
        gg[[X, Y, YAW, W]] = -d * s * half, d * c * half, dt_s, 1.0
        var_v = p.speed_noise_mps_rthz**2 / dt_s
        q_gyro = p.gyro_noise_radps_rthz**2
        if self.drum_on:
            q_gyro += p.gyro_vibration_radps_rthz**2
        Q = var_v * np.outer(gv, gv) + (q_gyro / dt_s) * np.outer(gg, gg)
        Q[BIAS, BIAS] += p.gyro_bias_rw_radps_rts**2 * dt_s
        Q[SCALE, SCALE] += p.scale_rw_per_rts**2 * dt_s
        decay = np.ones(DIM_X)
        fl_sigma, fl_tau = self._solution_error()
        for idx, sigma, tau in (
            ((7, 8), p.gnss_short_sigma_m, p.gnss_short_tau_s),
            ((9, 10), p.gnss_long_sigma_m, p.gnss_long_tau_s),
            ((11, 12), fl_sigma, fl_tau),
            ((HB,), p.heading_wander_rad, p.heading_tau_s),
            ((AR, AP), p.attitude_wander_rad, p.attitude_tau_s),
        ):
            a, q = _gm(sigma, tau, dt_s)
            for i in idx:
                decay[i] = a
                F[i, i] = a
                Q[i, i] += q
        kf.decay = decay
        kf.F, kf.Q = F, Q
        kf.predict(u=(dt_s, gyro_radps, speed_mps))
        self.counters.predictions += 1

    def _solution_error(self) -> tuple[float, float]:
        """(sigma, tau) of the current solution's own error (0 while RTK fixed)."""
        p = self.params
        if self.solution == "float":
            return p.float_sigma_m, p.float_tau_s
        if self.solution == "single":
            return p.single_sigma_m, p.single_tau_s
        return 0.0, p.float_tau_s

    def _set_solution(self, quality: FixQuality | int) -> None:
        """A change of fix quality: the solution's own error starts afresh (or ends)."""
        q = int(quality)
        new = "float" if q in _FLOAT_QUALITIES else "single" if q in _SINGLE_QUALITIES else "fixed"
        if new == self.solution:
            return
        self.solution = new
        kf = self._kf
        sigma, _ = self._solution_error()
        kf.x[GF, 0] = 0.0
        kf.P[GF, :] = 0.0
        kf.P[:, GF] = 0.0
        for i in (11, 12):
            kf.P[i, i] = sigma * sigma
        self.counters.fix_changes += 1

    def inflate_speed_scale(self, sigma: float) -> None:
        """The load changed (drum on or off, a windrow): the slip may jump by ~sigma."""
        if self.initialized and sigma > 0.0:
            self._kf.P[SCALE, SCALE] += sigma * sigma

    # -- updates ----------------------------------------------------------------
    def _lever(self, roll_rad: float, pitch_rad: float) -> tuple[float, float, np.ndarray]:
        """Horizontal lever arm (heading frame) for this attitude, and its Jacobian
        d(u, v)/d(roll, pitch)."""
        p = self.params
        a, b = p.antenna_offset_m
        h = p.antenna_height_m
        cr, sr = math.cos(roll_rad), math.sin(roll_rad)
        cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
        z1 = b * sr + h * cr
        u = a * cp + z1 * sp
        v = b * cr - h * sr
        J = np.array(
            [
                [(b * cr - h * sr) * sp, -a * sp + z1 * cp],
                [-b * sr - h * cr, 0.0],
            ]
        )
        return u, v, J

    def _antenna(
        self, x: np.ndarray, age_s: float, roll_rad: float, pitch_rad: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the position antenna was ``age_s`` ago: (h(x), H, J_att) with J_att
        the ENU position's Jacobian w.r.t. the attitude (for R)."""
        roll = roll_rad - x[AR, 0]
        pitch = pitch_rad - x[AP, 0]
        u, v, J = self._lever(roll, pitch)
        yaw, vel, w = x[YAW, 0], x[V, 0], x[W, 0]
        L = age_s
        yp = yaw - w * L
        ym = yaw - 0.5 * w * L
        cm, sm, cp, sp = math.cos(ym), math.sin(ym), math.cos(yp), math.sin(yp)
        bias = x[GS, 0] + x[GL, 0] + x[GF, 0]
        hx = x[X, 0] - vel * L * cm + u * cp - v * sp + bias[0]
        hy = x[Y, 0] - vel * L * sm + u * sp + v * cp + bias[1]
        H = np.zeros((2, DIM_X))
        H[0, X] = 1.0
        H[1, Y] = 1.0
        H[0, YAW] = vel * L * sm - u * sp - v * cp
        H[1, YAW] = -vel * L * cm + u * cp - v * sp
        H[0, V] = -L * cm
        H[1, V] = -L * sm
        H[0, W] = -0.5 * vel * L * L * sm + L * (u * sp + v * cp)
        H[1, W] = 0.5 * vel * L * L * cm - L * (u * cp - v * sp)
        H[:, GS] = np.eye(2)
        H[:, GL] = np.eye(2)
        if self.solution != "fixed":
            H[:, GF] = np.eye(2)
        rot = np.array([[cp, -sp], [sp, cp]])
        J_att = rot @ J  # d(ENU)/d(roll, pitch)
        H[:, AR] = -J_att[:, 0]
        H[:, AP] = -J_att[:, 1]
        return np.array([[hx], [hy]]), H, J_att

    def position_sigma_m(self, quality: FixQuality | int) -> float | None:
        """The white noise used for a fix of this quality; None: not used."""
        return self.params.gnss_sigma_m.get(int(quality))

    def gst_white_sigma_m(
        self, sigma_m: float, quality: FixQuality | int, floor_m: float
    ) -> float | None:
        """The white noise of a fix whose receiver reports ``sigma_m`` (GST, one axis).

        GST's figure is the receiver's whole error; the filter's state already
        carries its correlated parts (the short and long Gauss-Markov errors, and
        the float or single solution's own), so only what the receiver reports
        beyond them is white: sqrt(sigma^2 - carried^2), at least ``floor_m``
        (``[sensors.gnss] min_sigma_m``: a receiver's estimate is never perfect).
        None for a quality the filter does not use."""
        q = int(quality)
        if q not in self.params.gnss_sigma_m or not (math.isfinite(sigma_m) and sigma_m >= 0.0):
            return None
        p = self.params
        carried2 = p.gnss_short_sigma_m**2 + p.gnss_long_sigma_m**2
        if q in _FLOAT_QUALITIES:
            carried2 += p.float_sigma_m**2
        elif q in _SINGLE_QUALITIES:
            carried2 += p.single_sigma_m**2
        return max(math.sqrt(max(sigma_m * sigma_m - carried2, 0.0)), floor_m)

    def update_position(
        self,
        e_m: float,
        n_m: float,
        quality: FixQuality | int = FixQuality.RTK_FIXED,
        age_s: float = 0.0,
        sigma_m: float | None = None,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        sigma_en_m: tuple[float, float] | None = None,
    ) -> bool:
        """Fuse a GNSS antenna position (local ENU) measured with the machine at
        (roll, pitch) (the IMU's). The white noise: ``sigma_en_m`` (east, north: the
        receiver's GST), else ``sigma_m``, else the table by quality. True if it was used."""
        c = self.counters
        values = (e_m, n_m, age_s, roll_rad, pitch_rad)
        if not all(math.isfinite(v) for v in values):
            c.invalid += 1
            return False
        if sigma_en_m is not None:
            se, sn = sigma_en_m
            if not all(math.isfinite(v) and v > 0.0 for v in (se, sn)):
                c.position_unused += 1
                return False
            sigma: float | None = max(se, sn)
        else:
            sigma = sigma_m if sigma_m is not None else self.position_sigma_m(quality)
            if sigma is None or not (math.isfinite(sigma) and sigma > 0.0):
                c.position_unused += 1
                return False
            se = sn = sigma
        if not self.initialized:
            # A float or single fix is uncertain by its solution's own error too: a
            # start on it must not be held to its white noise (the jump to the fix
            # when the corrections come would be gated, then re-seeded).
            q = int(quality)
            own = (
                self.params.float_sigma_m
                if q in _FLOAT_QUALITIES
                else self.params.single_sigma_m
                if q in _SINGLE_QUALITIES
                else 0.0
            )
            self._pending_fix = (e_m, n_m, math.hypot(sigma, own))
            self._pending_attitude = (roll_rad, pitch_rad)
            c.position_unused += 1
            return False
        self._set_solution(quality)
        p, kf = self.params, self._kf
        hx, H, J_att = self._antenna(kf.x, age_s, roll_rad, pitch_rad)
        att_white2 = p.attitude_white_rad**2
        white2 = np.array([se * se, sn * sn])
        if self.drum_on:
            att_white2 += p.attitude_vibration_rad**2
            white2 = white2 + p.antenna_vibration_m**2
        R = np.diag(white2) + att_white2 * (J_att @ J_att.T)
        z = np.array([[e_m], [n_m]])
        y = z - hx
        S = H @ kf.P @ H.T + R
        d2 = float((y.T @ np.linalg.solve(S, y))[0, 0])
        self.last_mahalanobis2 = d2
        if d2 > self._gate2:
            c.position_gated += 1
            self._rejected_in_row += 1
            if self._rejected_in_row >= self.params.max_consecutive_rejections:
                self._reseed_position(e_m, n_m, sigma, roll_rad, pitch_rad)
                return True
            return False
        self._rejected_in_row = 0
        kf.update(z, lambda _x: H, lambda _x: hx, R=R)
        kf.x[YAW, 0] = wrap_angle(kf.x[YAW, 0])
        c.position_accepted += 1
        return True

    def _reseed_position(
        self, e_m: float, n_m: float, sigma: float, roll_rad: float, pitch_rad: float
    ) -> None:
        kf = self._kf
        p = self.params
        u, v, _ = self._lever(roll_rad, pitch_rad)
        yaw = kf.x[YAW, 0]
        kf.x[X, 0] = e_m - (u * math.cos(yaw) - v * math.sin(yaw))
        kf.x[Y, 0] = n_m - (u * math.sin(yaw) + v * math.cos(yaw))
        kf.x[7:13, 0] = 0.0
        for i in (X, Y, 7, 8, 9, 10, 11, 12):
            kf.P[i, :] = 0.0
            kf.P[:, i] = 0.0
        for i in (X, Y):
            kf.P[i, i] = sigma * sigma
        for i, s in ((7, p.gnss_short_sigma_m), (9, p.gnss_long_sigma_m)):
            kf.P[i, i] = kf.P[i + 1, i + 1] = s * s
        fl, _ = self._solution_error()
        kf.P[11, 11] = kf.P[12, 12] = fl * fl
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
            roll, pitch = self._pending_attitude
            u, v, _ = self._lever(roll, pitch)
            cy, sy = math.cos(body_yaw), math.sin(body_yaw)
            self.initialize(
                e - (u * cy - v * sy),
                n - (u * sy + v * cy),
                body_yaw,
                max(s, math.hypot(p.gnss_short_sigma_m, p.gnss_long_sigma_m), 1e-3),
                max(math.hypot(sigma, p.heading_wander_rad), 1e-4),
            )
            c.heading_accepted += 1
            return True
        kf = self._kf
        H = np.zeros((1, DIM_X))
        H[0, YAW] = 1.0
        H[0, W] = -age_s
        H[0, HB] = 1.0
        hx = kf.x[YAW, 0] - kf.x[W, 0] * age_s + kf.x[HB, 0]
        y = wrap_angle(body_yaw - hx)
        R = np.array([[sigma * sigma]])
        S = float((H @ kf.P @ H.T)[0, 0]) + sigma * sigma
        d2 = y * y / S
        self.last_heading_nis = d2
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
        """State vector (16,), a copy."""
        return self._kf.x[:, 0].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariance (16, 16), a copy."""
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

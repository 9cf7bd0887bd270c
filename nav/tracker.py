"""Path follower: a Stanley-type heading law on the path's Frenet frame, with curvature feedforward.

The paper drove from target point to target point, so the machine weaves
(figs. 16, 18). Here the machine follows the continuous path:

    e_y   signed cross-track error (+ left of the path), e_psi heading error
    psi_d = -atan(k_y * e_y / v)                 the heading that closes e_y at rate k_y
    omega = v * kappa(s + v*T_lag) * cos(e_psi) / (1 - kappa * e_y)   feedforward, lag-previewed
            + d(psi_d)/dt                        known from e_y' = v sin(e_psi)
            + k_psi * (psi_d - e_psi)            heading loop

With the feedforward the path's own turning needs no error to happen, and
with d(psi_d)/dt the heading loop's error decays at k_psi exactly, so the
cross-track error decays at k_y (1/s) whatever the speed, without the
steady-state offset pure pursuit has on curves (L^2 / 2R) and without
overshoot (k_psi >~ 4 k_y, below the drive lag's bandwidth). The
feedforward curvature is read ``drive_lag_s`` ahead along the path, where
the machine will be when the drives have followed the command, and is
averaged over ``feedforward_window_m``: a curvature step (a straight leg
meeting an arc) becomes a ramp the drives can follow within their
acceleration limits, centred on the joint, instead of a late step.

Speed: a profile along the path, planned once: cruise speed, capped by the
lateral acceleration limit (v^2 |kappa| <= a_lat), the yaw-rate limit
(v |kappa| <= omega_max), the track speed limit through the kinematics
(v (1 + |kappa| b/2) <= v_track_max), the angular acceleration
(v^2 |dkappa/ds| <= alpha_max, and each track's share b/2 of it within the
track acceleration); then forward/backward passes so the
profile obeys the accel/decel limits and falls to 0 at the end. The last
metres use v = k_stop * remaining (critically damped with the drive lag for
k_stop <= 1/(4 T_lag)), so the machine stops on the end, not past it. Speed
falls with the heading error (cos), so a large heading error turns the
machine nearly in place instead of driving it off the path.

Limits: the command passes through ``safety.limiter.MotionLimiter`` (the
PLC's own limiter) with the PLC's limits reduced by margins (speeds 95 %,
accelerations 80 %), so the PLC sees commands already inside its envelope
and rarely needs to clip (in the tests it never does).

Pure and deterministic: ``step(pose, dt_s)`` depends only on its inputs and
the tracker's state (the last projection, the last command). No clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np

from nav.path import Path, Projection
from safety.limiter import MotionLimiter, rate_limit
from safety.params import Limits, Machine, MotionLimits
from sensing.frames import wrap_angle


class PoseLike(Protocol):
    x_m: float
    y_m: float
    yaw_rad: float


class TrackerState(Enum):
    FOLLOWING = "following"
    STOPPING = "stopping"  # within the final stop ramp
    DONE = "done"  # at the end, commanding zero
    OFF_PATH = "off_path"  # cross-track error beyond the bound: stopped, latched


@dataclass(frozen=True)
class TrackerParams:
    cruise_speed_mps: float = 0.4
    lateral_accel_mps2: float = 0.15
    k_cross_track_per_s: float = 0.5  # k_y: cross-track convergence rate
    k_heading_per_s: float = 2.0  # k_psi: heading loop rate
    drive_lag_s: float = 0.15  # time constant of the drives (feedforward preview)
    feedforward_window_m: float = 0.5  # curvature averaged over this: steps become ramps
    speed_floor_mps: float = 0.05  # v used in psi_d below this (no atan blow-up at start)
    speed_margin: float = 0.95  # share of the PLC's speed limits used
    accel_margin: float = 0.8  # share of the PLC's accel/decel limits used
    stop_gain_per_s: float = 1.2  # k_stop
    stop_tolerance_m: float = 0.005  # DONE within this of the end
    creep_speed_mps: float = 0.01  # least speed before DONE
    max_cross_track_m: float = 1.0  # beyond: OFF_PATH, stop
    window_back_m: float = 0.5
    window_ahead_m: float = 1.5

    def __post_init__(self) -> None:
        for name in (
            "cruise_speed_mps",
            "lateral_accel_mps2",
            "k_cross_track_per_s",
            "k_heading_per_s",
            "speed_floor_mps",
            "stop_gain_per_s",
            "stop_tolerance_m",
            "max_cross_track_m",
            "window_ahead_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("drive_lag_s", "creep_speed_mps", "window_back_m", "feedforward_window_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("speed_margin", "accel_margin"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {v!r}")


@dataclass(frozen=True, slots=True)
class TrackerStatus:
    state: TrackerState
    cross_track_m: float
    heading_error_rad: float
    s_m: float
    remaining_m: float
    profile_speed_mps: float  # what the speed profile allowed here
    curvature_1pm: float


def _scaled(limits: MotionLimits, speed: float, accel: float) -> MotionLimits:
    d = limits.model_dump()
    for k in d:
        d[k] *= speed if k.startswith("max_") else accel
    return MotionLimits(**d)


def _smooth(values: np.ndarray, n: int) -> np.ndarray:
    """Moving average over n samples (edges padded with the end values)."""
    if n <= 1:
        return values
    pad = np.concatenate([np.full(n // 2, values[0]), values, np.full(n - 1 - n // 2, values[-1])])
    return np.convolve(pad, np.ones(n) / n, mode="valid")


class PathTracker:
    """Follows one path to its end. ``step(pose, dt_s) -> (V, omega, status)``.

    ``limits`` are the PLC's (``TurnerConfig.limits``); ``drum_on`` selects
    the set in force, as in the PLC (``set_drum`` switches and re-plans).
    """

    def __init__(
        self,
        path: Path,
        limits: Limits,
        track_gauge_m: float,
        params: TrackerParams | None = None,
        drum_on: bool = False,
    ) -> None:
        if not (math.isfinite(track_gauge_m) and track_gauge_m > 0.0):
            raise ValueError("track_gauge_m must be finite and > 0")
        self.params = p = params or TrackerParams()
        self.path = path
        self._s = path.s
        spacing = path.length_m / max(1, len(self._s) - 1)
        self._kappa_ff = _smooth(path.curvatures, int(round(p.feedforward_window_m / spacing)))
        self.track_gauge_m = track_gauge_m
        self.limits = limits
        # The PLC's limiter on reduced limits: its output is inside the PLC's envelope.
        self._planned_limits = limits.model_copy(
            update={
                "drum_off": _scaled(limits.drum_off, p.speed_margin, p.accel_margin),
                "drum_on": _scaled(limits.drum_on, p.speed_margin, p.accel_margin),
            }
        )
        self._limiter = MotionLimiter(self._planned_limits, Machine(track_gauge_m=track_gauge_m))
        self._zones: tuple[tuple[float, float], ...] = ()
        self.set_drum(drum_on)
        self.reset()

    # -- set-up ---------------------------------------------------------------------
    def set_drum(self, drum_on: bool) -> None:
        """Switch the limit set in force (drum on / off) and re-plan the speed profile
        (with drum zones the profile already holds both: no re-plan)."""
        self.drum_on = bool(drum_on)
        self._active = self._limiter.active(self.drum_on)
        if not self._zones:
            self._profile = self._plan_profile()

    def reset(self, start_s_m: float = 0.0) -> None:
        """Start over at arc length ``start_s_m`` (the path's start), the machine standing.

        Projections search a window around the last one, from the start on, so
        a closed or self-crossing path (circle, lemniscate: start = end) never
        jumps to its end or to the other branch.
        """
        self._s_hint = float(start_s_m)
        self._limiter.reset()
        self._state = TrackerState.FOLLOWING

    @property
    def state(self) -> TrackerState:
        return self._state

    @property
    def active_limits(self) -> MotionLimits:
        """The limit set the tracker plans with (the PLC's, reduced by the margins)."""
        return self._active

    @property
    def speed_profile(self) -> np.ndarray:
        """Planned speed at each path vertex (m/s)."""
        return self._profile.copy()

    def set_drum_zones(self, zones_s: Sequence[tuple[float, float]]) -> None:
        """Plan the speed with the drum-on limits inside these arc-length intervals
        (a route's lead-ins, windrows and drum ramp-downs) and the drum-off ones
        elsewhere, so the machine slows down *before* the drum is asked for;
        ``set_drum`` then only switches the limit set the limiter applies."""
        self._zones = tuple((float(a), float(b)) for a, b in zones_s)
        self._profile = self._plan_profile()

    def _caps(self, ml: MotionLimits) -> np.ndarray:
        p = self.params
        s = self._s
        spacing = float(np.mean(np.diff(s)))
        # Caps from the curvature around each point, not just at it.
        curv = self.path.curvatures
        kappa = np.maximum(
            np.abs(self._kappa_ff), _smooth(np.abs(curv), max(1, int(0.2 / spacing)))
        )
        dk = np.abs(np.gradient(self._kappa_ff, s))
        b = self.track_gauge_m
        v = np.full(len(s), min(p.cruise_speed_mps, ml.max_linear_mps))
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.minimum(v, np.where(kappa > 0, np.sqrt(p.lateral_accel_mps2 / kappa), np.inf))
            v = np.minimum(v, np.where(kappa > 0, ml.max_angular_radps / kappa, np.inf))
            v = np.minimum(v, ml.max_track_speed_mps / (1.0 + 0.5 * b * kappa))
            # omega = v kappa changes at v^2 dkappa/ds: within the angular
            # accel, and each track's share (b/2) within the track accel.
            alpha = min(ml.angular_accel_radps2, ml.track_accel_mps2 / (0.5 * b))
            v = np.minimum(v, np.where(dk > 0, np.sqrt(alpha / dk), np.inf))
        return v

    def _plan_profile(self) -> np.ndarray:
        s = self._s
        ds = np.diff(s)
        zones = self._zones
        if zones:
            on, off = self._limiter.active(True), self._limiter.active(False)
            inside = np.zeros(len(s), dtype=bool)
            for a, b in zones:
                inside |= (s >= a) & (s <= b)
            v = np.where(inside, self._caps(on), self._caps(off))
            a_up = np.where(inside, on.linear_accel_mps2, off.linear_accel_mps2)
            a_dn = 0.5 * np.minimum(
                np.where(inside, on.linear_decel_mps2, off.linear_decel_mps2),
                np.where(np.roll(inside, -1), on.linear_decel_mps2, off.linear_decel_mps2),
            )
        else:
            ml = self._active
            v = self._caps(ml)
            a_up = np.full(len(s), ml.linear_accel_mps2)
            a_dn = np.full(len(s), 0.5 * ml.linear_decel_mps2)
        # Accel (forward) and decel (backward) passes, 0 at the end; half the
        # decel for the sqrt ramp, so the final linear law stays within decel.
        v[-1] = 0.0
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * a_dn[i] * ds[i]))
        for i in range(1, len(v)):
            v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * a_up[i - 1] * ds[i - 1]))
        return v

    # -- the control law ----------------------------------------------------------------
    def _profile_at(self, s_m: float) -> float:
        return float(np.interp(s_m, self._s, self._profile))

    def step(self, pose: PoseLike, dt_s: float) -> tuple[float, float, TrackerStatus]:
        """One control step: the (V, omega) to command now, and how it is going."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        x, y, yaw = float(pose.x_m), float(pose.y_m), float(pose.yaw_rad)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            raise ValueError(f"pose must be finite, got {(x, y, yaw)!r}")
        p = self.params
        proj = self.path.project(x, y, self._s_hint, p.window_back_m, p.window_ahead_m)
        self._s_hint = proj.s_m
        e_y = proj.cross_track_m
        e_psi = wrap_angle(yaw - proj.heading_rad)
        remaining = proj.remaining_m - proj.past_end_m
        profile = self._profile_at(proj.s_m)

        if self._state in (TrackerState.DONE, TrackerState.OFF_PATH):
            return self._out(0.0, 0.0, dt_s, proj, e_psi, profile)
        if abs(e_y) > p.max_cross_track_m:
            self._state = TrackerState.OFF_PATH
            return self._out(0.0, 0.0, dt_s, proj, e_psi, profile)
        if remaining <= p.stop_tolerance_m:
            self._state = TrackerState.DONE
            return self._out(0.0, 0.0, dt_s, proj, e_psi, profile)

        # Speed: profile, the final linear stop law, the heading regulation.
        v_stop = p.stop_gain_per_s * remaining
        self._state = TrackerState.STOPPING if v_stop < profile else TrackerState.FOLLOWING
        v_target = max(min(profile, v_stop), p.creep_speed_mps)
        prev = self._limiter.previous
        v_ref = max(prev.linear_mps, p.speed_floor_mps)
        psi_d = -math.atan(p.k_cross_track_per_s * e_y / v_ref)
        heading_err = wrap_angle(psi_d - e_psi)
        v_target *= max(0.0, math.cos(heading_err))
        ml = self._active
        v = rate_limit(prev.linear_mps, v_target, ml.linear_accel_mps2, ml.linear_decel_mps2, dt_s)
        v = max(v, 0.0)

        # Yaw rate: lag-previewed curvature feedforward + d(psi_d)/dt + heading loop.
        kappa_ff = float(np.interp(proj.s_m + v * p.drive_lag_s, self._s, self._kappa_ff))
        denom = 1.0 - proj.curvature_1pm * e_y
        denom = denom if denom > 0.1 else 0.1
        omega_ff = v * kappa_ff * math.cos(e_psi) / denom
        q = p.k_cross_track_per_s * e_y / v_ref
        dpsi_d = -p.k_cross_track_per_s * v * math.sin(e_psi) / v_ref / (1.0 + q * q)
        omega = omega_ff + dpsi_d + p.k_heading_per_s * heading_err
        return self._out(v, omega, dt_s, proj, e_psi, profile)

    def _out(
        self,
        v: float,
        omega: float,
        dt_s: float,
        proj: Projection,
        e_psi: float,
        profile: float,
    ) -> tuple[float, float, TrackerStatus]:
        cmd = self._limiter.step(v, omega, self.drum_on, dt_s)
        status = TrackerStatus(
            state=self._state,
            cross_track_m=proj.cross_track_m,
            heading_error_rad=e_psi,
            s_m=proj.s_m,
            remaining_m=proj.remaining_m - proj.past_end_m,
            profile_speed_mps=profile,
            curvature_1pm=proj.curvature_1pm,
        )
        return cmd.linear_mps, cmd.angular_radps, status


def _reversals(signal: np.ndarray, deadband: float) -> int:
    """Direction reversals, each counted once the signal has moved ``deadband`` back
    from its last extreme (hysteresis: wiggles smaller than the deadband don't count)."""
    if len(signal) == 0:
        return 0
    count, direction = 0, 0
    hi = lo = extreme = float(signal[0])
    for v in map(float, signal[1:]):
        if direction == 0:  # until the first move larger than the deadband
            hi, lo = max(hi, v), min(lo, v)
            if hi - lo > deadband:
                direction, extreme = (1 if v == hi else -1), v
        elif direction == 1:
            if v > extreme:
                extreme = v
            elif extreme - v > deadband:
                count, direction, extreme = count + 1, -1, v
        elif v < extreme:
            extreme = v
        elif v - extreme > deadband:
            count, direction, extreme = count + 1, 1, v
    return count


def oscillation_metrics(
    omega_radps: np.ndarray,
    omega_ref_radps: np.ndarray,
    dt_s: float,
    deadband_radps: float = 0.002,
    band_hz: tuple[float, float] = (0.05, 2.0),
) -> dict[str, float]:
    """How much the angular command weaves, beyond what the path itself asks.

    ``omega_ref_radps`` is the path's own yaw rate at the machine (v * kappa).
    Two measures, both on samples at ``dt_s``:

    - ``excess_reversals_per_s``: direction reversals of omega (hysteresis
      ``deadband_radps``) per second, minus those of the reference. A
      point-to-point follower reverses at every target point; a path
      follower only where the path's curvature does.
    - ``peak_amplitude_radps`` / ``peak_frequency_hz``: the largest spectral
      line of omega - omega_ref in ``band_hz`` (Hann window, amplitude
      corrected): a sustained oscillation is a line, noise is spread out.
    """
    w = np.asarray(omega_radps, dtype=float)
    r = np.asarray(omega_ref_radps, dtype=float)
    if w.shape != r.shape or len(w) < 16:
        raise ValueError("omega and omega_ref need the same length >= 16")
    duration = len(w) * dt_s
    rev = _reversals(w, deadband_radps) / duration
    rev_ref = _reversals(r, deadband_radps) / duration
    resid = (w - r) - np.mean(w - r)
    win = np.hanning(len(resid))
    spec = np.abs(np.fft.rfft(resid * win)) * 2.0 / win.sum()
    freq = np.fft.rfftfreq(len(resid), dt_s)
    band = (freq >= band_hz[0]) & (freq <= band_hz[1])
    k = int(np.argmax(np.where(band, spec, -1.0)))
    return {
        "reversals_per_s": rev,
        "ref_reversals_per_s": rev_ref,
        "excess_reversals_per_s": max(0.0, rev - rev_ref),
        "peak_amplitude_radps": float(spec[k]),
        "peak_frequency_hz": float(freq[k]),
    }

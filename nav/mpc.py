"""Model-predictive path follower: the MPC the paper tried first (its 2.3.5.1), made to run.

The paper's formulation: the kinematic model of the tracked vehicle

    x' = v cos(yaw),  y' = v sin(yaw),  yaw' = omega        (inputs v, omega)

and the cost J = sum_k x_k' Q x_k + u_k' R u_k over a receding horizon, with
the state error x_k = pose_k - reference_k and limits on speed and
acceleration. Here, beyond it:

- The model carries the drives' first-order lag (``drive_lag_s``; 0 drops
  it): the actual (v, omega) are states that follow the commanded ones, so
  the plan accounts for the 0.15 s the tracks need. The known command dead
  time (``command_delay_s``: PLC scan + CAN) is bridged by predicting the
  pose forward over it with the commands already on their way, so the plan
  starts where the machine will be when the new command lands.
- The cost penalises u - u_ref, not u: the reference's own inputs
  (v_ref, v_ref * kappa) are known, and a penalty on omega itself would pull
  the machine to the outside of every curve (a steady offset on a circle).
  A rate penalty on du smooths the command. Position error is weighted in
  the reference's frame (along and lateral), heading separately; the last
  node has a terminal weight.
- Hard constraints, the PLC's limits (``safety.params.MotionLimits`` of the
  drum state in force, reduced by the same margins the Stanley tracker uses):
  0 <= v <= max_linear (forward only, as the tracker), |omega| <= max_angular,
  each track |v +- omega b/2| <= max_track_speed, and per step the linear
  accel/decel (exact: v never changes sign), the angular and each track's
  acceleration (accel for both directions: accel <= decel, so conservative).

Reference: the vehicle's foot point on the path (``nav.path.Path``), moved
along it in time by the Stanley tracker's speed profile (lateral
acceleration, yaw rate, track speed and curvature-change caps, stop at the
end), ramped from the current speed at the accel limit.

Solution, once per step (real-time iteration): simulate the nonlinear model
from the predicted state with the last plan shifted (warm start), linearise
along it (an LTV model), condense the states away, which leaves a strictly
convex QP in the 2N inputs: min ||F z - g||^2 subject to A z <= b. With H =
F'F = L L' and the unconstrained optimum z*, the substitution z = z* + L'^-1 w
turns it into a least-distance problem, min ||w|| s.t. (A L'^-1) w <=
b - A z*, solved exactly by ``scipy.optimize.nnls`` (Lawson & Hanson, ch. 23:
the method inside SLSQP, here without its outer quasi-Newton loop). No
iteration count, no tolerance to tune, deterministic; an infeasible problem
(the drum switched on above the drum-on speed) is detected, and then the
command falls back to the reference input through the PLC's limiter.

The chosen first input passes through ``safety.limiter.MotionLimiter`` on
the margined limits, as the tracker's output does; being inside the QP's
constraints it passes unchanged (``MpcStatus.clipped`` says if not).

Same interface as ``nav.tracker.PathTracker``: ``step(pose, dt_s) ->
(V, omega, status)``, deterministic (depends only on the inputs and its own
state), no clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.optimize import nnls
from threadpoolctl import ThreadpoolController

from nav.path import Path, Projection
from nav.tracker import PathTracker, PoseLike, TrackerParams, TrackerState
from safety.limiter import MotionLimiter
from safety.params import Limits, Machine, MotionLimits
from sensing.frames import wrap_angle

NX, NU = 5, 2  # state (x, y, yaw, v, omega), input (v_cmd, omega_cmd)

_blas: ThreadpoolController | None = None


def _blas_controller() -> ThreadpoolController:
    """Found once (it scans the loaded libraries: ~60 ms, not for a control step)."""
    global _blas
    if _blas is None:
        _blas = ThreadpoolController()
    return _blas


def _single_thread_blas():
    """A scope with one BLAS thread. The QP's matrices are tiny (140 x 40): a
    second OpenBLAS thread gains nothing, and on a busy 2-core machine waiting
    for it stretched a 1 ms solve to tens of ms (p99 14 ms -> 1 ms measured)."""
    return _blas_controller().limit(limits=1, user_api="blas")


@dataclass(frozen=True)
class MpcParams:
    """Horizon, model, weights (SI: cost per m^2, rad^2, (m/s)^2 per node) and limits' margins.

    The weights come from the comparison (benchmarks/mpc.py): heading at
    0.4 of the lateral weight and a terminal weight of 10 bring the machine
    onto the path from a 0.3 m offset without overshoot (a heading weight of
    0.04 overshot by 5 cm); the angular-rate penalty trades reaction to
    sensor noise against tracking.
    """

    horizon_steps: int = 20  # N
    horizon_step_s: float = 0.1  # h: node spacing after the first (which is dt_s)
    drive_lag_s: float = 0.15  # first-order lag of the drives in the model; 0 = none
    command_delay_s: float = 0.03  # dead time command -> drives (PLC scan + CAN)
    q_along_per_m2: float = 20.0
    q_lateral_per_m2: float = 1000.0
    q_heading_per_rad2: float = 400.0
    terminal_weight: float = 10.0  # Q multiplier at the last node
    r_linear_s2pm2: float = 1.0  # on (v - v_ref)^2
    r_angular_s2prad2: float = 2.0  # on (omega - omega_ref)^2
    rate_linear_s2pm2: float = 20.0  # on (v_k - v_k-1)^2
    rate_angular_s2prad2: float = 200.0  # on (omega_k - omega_k-1)^2
    cruise_speed_mps: float = 0.4
    lateral_accel_mps2: float = 0.15
    speed_margin: float = 0.95  # share of the PLC's speed limits used
    accel_margin: float = 0.8  # share of the PLC's accel/decel limits used
    stop_tolerance_m: float = 0.005  # DONE within this of the end
    max_cross_track_m: float = 1.0  # beyond: OFF_PATH, stop, latched
    window_back_m: float = 0.5
    window_ahead_m: float = 1.5

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon_steps, int) and 2 <= self.horizon_steps <= 200):
            raise ValueError(
                f"horizon_steps must be an int in [2, 200], got {self.horizon_steps!r}"
            )
        for name in (
            "horizon_step_s",
            "q_along_per_m2",
            "q_lateral_per_m2",
            "q_heading_per_rad2",
            "terminal_weight",
            "r_linear_s2pm2",
            "r_angular_s2prad2",
            "cruise_speed_mps",
            "lateral_accel_mps2",
            "stop_tolerance_m",
            "max_cross_track_m",
            "window_ahead_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in (
            "drive_lag_s",
            "command_delay_s",
            "rate_linear_s2pm2",
            "rate_angular_s2prad2",
            "window_back_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("speed_margin", "accel_margin"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {v!r}")


@dataclass(frozen=True, slots=True)
class MpcStatus:
    """``nav.tracker.TrackerStatus``'s fields, plus how the QP went."""

    state: TrackerState
    cross_track_m: float
    heading_error_rad: float
    s_m: float
    remaining_m: float
    profile_speed_mps: float
    curvature_1pm: float
    solved: bool  # False: infeasible or not solved, the fallback was used
    active_constraints: int  # constraints at their bound in the solution
    clipped: bool  # the final limiter changed the QP's command (should not happen)


def _margined(limits: Limits, speed: float, accel: float) -> Limits:
    def scale(ml: MotionLimits) -> MotionLimits:
        d = ml.model_dump()
        return MotionLimits(
            **{k: v * (speed if k.startswith("max_") else accel) for k, v in d.items()}
        )

    return limits.model_copy(
        update={"drum_off": scale(limits.drum_off), "drum_on": scale(limits.drum_on)}
    )


def _lag_factors(tau_s: float, h: float) -> tuple[float, float]:
    """(a, beta): end value = a*old + (1-a)*cmd, mean over h = beta*old + (1-beta)*cmd."""
    if tau_s <= 0.0:
        return 0.0, 0.0
    a = math.exp(-h / tau_s)
    return a, tau_s * (1.0 - a) / h


def _advance(
    x: float, y: float, yaw: float, va: float, wa: float, vc: float, wc: float, h: float, tau: float
) -> tuple[float, float, float, float, float]:
    """The model over h with (vc, wc) held: exact lag, exact heading, midpoint position."""
    a, beta = _lag_factors(tau, h)
    vm = beta * va + (1.0 - beta) * vc
    wm = beta * wa + (1.0 - beta) * wc
    phi = yaw + 0.5 * h * wm
    return (
        x + h * vm * math.cos(phi),
        y + h * vm * math.sin(phi),
        yaw + h * wm,
        a * va + (1.0 - a) * vc,
        a * wa + (1.0 - a) * wc,
    )


class MpcTracker:
    """Follows one path to its end with an MPC. ``step(pose, dt_s) -> (V, omega, status)``.

    ``limits`` are the PLC's (``TurnerConfig.limits``); ``drum_on`` selects the
    set in force (``set_drum`` switches and re-plans), as for ``PathTracker``.
    """

    def __init__(
        self,
        path: Path,
        limits: Limits,
        track_gauge_m: float,
        params: MpcParams | None = None,
        drum_on: bool = False,
    ) -> None:
        if not (math.isfinite(track_gauge_m) and track_gauge_m > 0.0):
            raise ValueError("track_gauge_m must be finite and > 0")
        self.params = p = params or MpcParams()
        self.path = path
        self.limits = limits
        self.track_gauge_m = track_gauge_m
        # The Stanley tracker plans the speed profile; its control law is not used.
        self._planner = PathTracker(
            path,
            limits,
            track_gauge_m,
            TrackerParams(
                cruise_speed_mps=p.cruise_speed_mps,
                lateral_accel_mps2=p.lateral_accel_mps2,
                speed_margin=p.speed_margin,
                accel_margin=p.accel_margin,
            ),
            drum_on=drum_on,
        )
        self._limiter = MotionLimiter(
            _margined(limits, p.speed_margin, p.accel_margin), Machine(track_gauge_m=track_gauge_m)
        )
        self._S = path.s
        pts = path.points
        self._X, self._Y = pts[:, 0].copy(), pts[:, 1].copy()
        self._H = np.unwrap(path.headings)
        n = p.horizon_steps
        # Constant parts of the least-squares cost (weights) and of the constraints.
        self._w_track = np.sqrt(
            np.array([p.q_along_per_m2, p.q_lateral_per_m2, p.q_heading_per_rad2])
        )
        self._w_in = np.sqrt(np.array([p.r_linear_s2pm2, p.r_angular_s2prad2]))
        self._w_rate = np.sqrt(np.array([p.rate_linear_s2pm2, p.rate_angular_s2prad2]))
        d = np.eye(NU * n)
        d[NU:, :-NU] -= np.eye(NU * (n - 1))
        self._diff = d  # (u_k - u_k-1) for k >= 1; row block 0 is u_0 (minus u_prev in g)
        self._a_mat = self._constraint_matrix()
        _blas_controller()
        self.set_drum(drum_on)
        self.reset()

    # -- set-up -----------------------------------------------------------------------
    def set_drum(self, drum_on: bool) -> None:
        """Switch the limit set in force (drum on / off) and re-plan the speed profile."""
        self.drum_on = bool(drum_on)
        self._planner.set_drum(self.drum_on)
        self._active = self._limiter.active(self.drum_on)
        self._profile = self._planner.speed_profile

    def set_drum_zones(self, zones_s) -> None:
        """Speed planned with the drum-on limits inside these intervals (PathTracker's)."""
        self._planner.set_drum_zones(zones_s)
        self._profile = self._planner.speed_profile

    def reset(self, start_s_m: float = 0.0) -> None:
        """Start over at arc length ``start_s_m``, the machine standing, no plan."""
        self._s_hint = float(start_s_m)
        self._limiter.reset()
        self._state = TrackerState.FOLLOWING
        self._t = 0.0  # own time, the sum of dt_s: for the commands in flight
        self._history: deque[tuple[float, float, float]] = deque()  # (t issued, v, omega)
        self._lag = (0.0, 0.0)  # model's actual (v, omega) at self._t
        self._plan: np.ndarray | None = None  # (N, 2) last solution
        self._last_active: np.ndarray | None = None  # its active constraint rows
        self._plan_dt: tuple[float, float] = (0.0, 0.0)  # its first interval, h
        self._predicted: np.ndarray | None = None

    @property
    def state(self) -> TrackerState:
        return self._state

    @property
    def active_limits(self) -> MotionLimits:
        """The limit set the MPC plans with (the PLC's, reduced by the margins)."""
        return self._active

    @property
    def predicted_states(self) -> np.ndarray | None:
        """The last plan's predicted (x, y, yaw, v, omega) at the N+1 nodes (linearised)."""
        return None if self._predicted is None else self._predicted.copy()

    # -- commands in flight (the dead time) ---------------------------------------------
    def _effective(self, t: float) -> tuple[float, float]:
        """The command acting on the drives at time t (0 before the first)."""
        d = self.params.command_delay_s
        v = w = 0.0
        for ti, vi, wi in self._history:
            if ti + d <= t + 1e-12:
                v, w = vi, wi
            else:
                break
        return v, w

    def _roll(
        self, s: tuple[float, float, float, float, float], t0: float, t1: float
    ) -> tuple[float, float, float, float, float]:
        """Integrate the model from t0 to t1 with the commands in flight, piece by piece."""
        d, tau = self.params.command_delay_s, self.params.drive_lag_s
        cuts = sorted({ti + d for ti, _, _ in self._history if t0 < ti + d < t1})
        edges = [t0, *cuts, t1]
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            if b - a > 1e-12:
                vc, wc = self._effective(a)
                s = _advance(*s, vc, wc, b - a, tau)
        return s

    # -- the control law ------------------------------------------------------------------
    def step(self, pose: PoseLike, dt_s: float) -> tuple[float, float, MpcStatus]:
        """One control step: the (V, omega) to command now, and how it is going."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        x, y, yaw = float(pose.x_m), float(pose.y_m), float(pose.yaw_rad)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            raise ValueError(f"pose must be finite, got {(x, y, yaw)!r}")
        p = self.params
        # The drives' state now (model, from the commands sent), then the pose at
        # the moment this step's command reaches them.
        t_prev, self._t = self._t, self._t + dt_s
        _, _, _, va, wa = self._roll((0.0, 0.0, 0.0, *self._lag), t_prev, self._t)
        self._lag = (va, wa)
        horizon0 = self._roll((x, y, yaw, va, wa), self._t, self._t + p.command_delay_s)

        proj = self.path.project(x, y, self._s_hint, p.window_back_m, p.window_ahead_m)
        self._s_hint = proj.s_m
        e_psi = wrap_angle(yaw - proj.heading_rad)
        remaining = proj.remaining_m - proj.past_end_m
        profile = float(np.interp(proj.s_m, self._S, self._profile))

        solved, n_active = True, 0
        if self._state not in (TrackerState.DONE, TrackerState.OFF_PATH):
            if abs(proj.cross_track_m) > p.max_cross_track_m:
                self._state = TrackerState.OFF_PATH
            elif remaining <= p.stop_tolerance_m:
                self._state = TrackerState.DONE
        if self._state in (TrackerState.DONE, TrackerState.OFF_PATH):
            v_t, w_t = 0.0, 0.0
            self._plan = self._last_active = None
        else:
            with _single_thread_blas():
                v_t, w_t, solved, n_active, reaches_end = self._solve(horizon0, dt_s)
            self._state = TrackerState.STOPPING if reaches_end else TrackerState.FOLLOWING
        return self._out(v_t, w_t, dt_s, proj, e_psi, profile, solved, n_active)

    def _reference(
        self, s0: float, v0: float, taus: np.ndarray, yaw0: float
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Reference nodes (N+1, 3) and inputs (N, 2) along the path from s0."""
        n = len(taus)
        length = self._S[-1]
        a_up = self._active.linear_accel_mps2
        s = np.empty(n + 1)
        s[0] = s0
        v = v0
        tp = self._planner.params
        for k in range(n):
            # The tracker's profile and its final stop law (v = k_stop * remaining,
            # at least the creep speed): the reference slows onto the end, as the
            # tracker does, instead of arriving at the profile's sqrt ramp.
            target = min(
                float(np.interp(s[k], self._S, self._profile)),
                max(tp.stop_gain_per_s * (length - s[k]), tp.creep_speed_mps),
            )
            v = max(min(target, v + a_up * taus[k]), 0.0)
            s[k + 1] = min(length, s[k] + v * taus[k])
        ref = np.column_stack(
            [
                np.interp(s, self._S, self._X),
                np.interp(s, self._S, self._Y),
                np.interp(s, self._S, self._H),
            ]
        )
        ref[:, 2] += 2.0 * math.pi * round((yaw0 - ref[0, 2]) / (2.0 * math.pi))
        u_ref = np.column_stack([np.diff(s) / taus, np.diff(ref[:, 2]) / taus])
        return ref, u_ref, bool(s[-1] >= length - 1e-9)

    def _constraint_matrix(self) -> np.ndarray:
        """A of A z <= b, the same every step (``_bounds`` gives b): per stage 8 rows on
        the inputs (speed bounds, each track's speed), then 8 on their change."""
        n, half = self.params.horizon_steps, 0.5 * self.track_gauge_m
        rows_per = np.array(
            [
                [1.0, 0.0],  # v <= max
                [-1.0, 0.0],  # -v <= 0: forward only
                [0.0, 1.0],  # omega <= max
                [0.0, -1.0],
                [1.0, half],  # right track
                [-1.0, -half],
                [1.0, -half],  # left track
                [-1.0, half],
            ]
        )
        per_stage = np.kron(np.eye(n), rows_per)
        return np.vstack([per_stage, per_stage @ self._diff])

    def _bounds(self, dt_s: float, u_prev: tuple[float, float]) -> np.ndarray:
        ml, n, h = self._active, self.params.horizon_steps, self.params.horizon_step_s
        track = ml.max_track_speed_mps
        b_abs = np.tile(
            [
                ml.max_linear_mps,
                0.0,
                ml.max_angular_radps,
                ml.max_angular_radps,
                track,
                track,
                track,
                track,
            ],
            n,
        )
        # Change u_k - u_k-1 happens after u_k-1 was held: dt_s for k = 0, 1; h after.
        held = np.full(n, h)
        held[:2] = dt_s
        per = np.array(
            [
                ml.linear_accel_mps2,
                ml.linear_decel_mps2,
                ml.angular_accel_radps2,
                ml.angular_accel_radps2,
                ml.track_accel_mps2,
                ml.track_accel_mps2,
                ml.track_accel_mps2,
                ml.track_accel_mps2,
            ]
        )
        b_rate = (held[:, None] * per[None, :]).ravel()
        # Row block 0 of the rates is u_0 itself: move u_prev to the right-hand side.
        half = 0.5 * self.track_gauge_m
        vp, wp = u_prev
        b_rate[:8] += np.array(
            [vp, -vp, wp, -wp, vp + half * wp, -vp - half * wp, vp - half * wp, -vp + half * wp]
        )
        return np.concatenate([b_abs, b_rate])

    def _solve(
        self, x0: tuple[float, float, float, float, float], dt_s: float
    ) -> tuple[float, float, bool, int, bool]:
        p = self.params
        n, h, tau = p.horizon_steps, p.horizon_step_s, p.drive_lag_s
        taus = np.full(n, h)
        taus[0] = dt_s
        pr0 = self.path.project(x0[0], x0[1], self._s_hint, p.window_back_m, p.window_ahead_m)
        ref, u_ref, reaches_end = self._reference(pr0.s_m, max(x0[3], 0.0), taus, x0[2])
        prev = self._limiter.previous
        u_prev = (prev.linear_mps, prev.angular_radps)

        # Warm start: the last plan moved on by dt_s (held inputs, last one repeated).
        if self._plan is None:
            u_bar = u_ref.copy()
        else:
            old_t = np.concatenate(([0.0], self._plan_dt[0] + self._plan_dt[1] * np.arange(n - 1)))
            new_t = dt_s + np.concatenate(([0.0], np.cumsum(taus[:-1])))
            idx = np.clip(np.searchsorted(old_t, new_t + 1e-12, side="right") - 1, 0, n - 1)
            u_bar = self._plan[idx]

        # Nominal rollout and its linearisation; condensed sensitivities G (k -> dX_k/dU).
        xs = np.empty((n + 1, NX))
        xs[0] = x0
        g_mat = np.zeros((n + 1, NX, NU * n))
        s = x0
        for k in range(n):
            hk = float(taus[k])
            a_l, beta = _lag_factors(tau, hk)
            _, _, yaw, va, wa = s
            vc, wc = float(u_bar[k, 0]), float(u_bar[k, 1])
            vm = beta * va + (1.0 - beta) * vc
            wm = beta * wa + (1.0 - beta) * wc
            phi = yaw + 0.5 * hk * wm
            c, sn = math.cos(phi), math.sin(phi)
            am = np.eye(NX)
            am[0, 2], am[1, 2] = -hk * vm * sn, hk * vm * c
            am[0, 3], am[1, 3] = hk * beta * c, hk * beta * sn
            am[0, 4], am[1, 4] = -hk * vm * sn * 0.5 * hk * beta, hk * vm * c * 0.5 * hk * beta
            am[2, 4] = hk * beta
            am[3, 3] = am[4, 4] = a_l
            bm = np.zeros((NX, NU))
            bm[0, 0], bm[1, 0] = hk * (1.0 - beta) * c, hk * (1.0 - beta) * sn
            bm[0, 1] = -hk * vm * sn * 0.5 * hk * (1.0 - beta)
            bm[1, 1] = hk * vm * c * 0.5 * hk * (1.0 - beta)
            bm[2, 1] = hk * (1.0 - beta)
            bm[3, 0] = bm[4, 1] = 1.0 - a_l
            g_mat[k + 1] = am @ g_mat[k]
            g_mat[k + 1][:, NU * k : NU * k + NU] += bm
            s = _advance(*s, vc, wc, hk, tau)
            xs[k + 1] = s

        # Tracking residuals in the reference's frame: along, lateral, heading.
        cr, sr = np.cos(ref[1:, 2]), np.sin(ref[1:, 2])
        rot = np.zeros((n, 3, NX))
        rot[:, 0, 0], rot[:, 0, 1] = cr, sr
        rot[:, 1, 0], rot[:, 1, 1] = -sr, cr
        rot[:, 2, 2] = 1.0
        wq = np.tile(self._w_track, (n, 1))
        wq[-1] *= math.sqrt(p.terminal_weight)
        z_bar = u_bar.ravel()
        dev = xs[1:, :3] - ref[1:]
        f_trk = np.einsum("kij,kjm->kim", rot, g_mat[1:]) * wq[:, :, None]
        off = np.einsum("kij,kj->ki", rot[:, :, :3], dev) - np.einsum(
            "kim,m->ki", f_trk / wq[:, :, None], z_bar
        )
        g_trk = -(off * wq).ravel()
        f_trk = f_trk.reshape(3 * n, NU * n)
        w_in = np.tile(self._w_in, n)
        w_rate = np.tile(self._w_rate, n)
        f = np.vstack([f_trk, np.diag(w_in), w_rate[:, None] * self._diff])
        g_rate = np.zeros(NU * n)
        g_rate[:NU] = u_prev
        g = np.concatenate([g_trk, w_in * u_ref.ravel(), w_rate * g_rate])

        hess = f.T @ f
        hess[np.diag_indices_from(hess)] += 1e-9
        chol = cho_factor(hess, lower=True)
        z_star = cho_solve(chol, f.T @ g)
        a_mat = self._a_mat
        b_vec = self._bounds(dt_s, u_prev)
        slack = b_vec - a_mat @ z_star
        z: np.ndarray | None = z_star
        active = None
        if slack.min() < 0.0:
            z = self._constrained(chol[0], a_mat, b_vec, slack, z_star)
            if z is not None:
                active = b_vec - a_mat @ z < 1e-9
        self._last_active = active
        n_active = 0 if active is None else int(np.count_nonzero(active))
        if z is None:
            self._plan = None
            self._predicted = None
            return float(u_ref[0, 0]), float(u_ref[0, 1]), False, 0, reaches_end
        plan = z.reshape(n, NU)
        self._plan = plan
        self._plan_dt = (dt_s, h)
        self._predicted = xs + np.einsum("kim,m->ki", g_mat, z - z_bar)
        return float(plan[0, 0]), float(plan[0, 1]), True, n_active, reaches_end

    def _constrained(
        self,
        chol_lower: np.ndarray,
        a_mat: np.ndarray,
        b_vec: np.ndarray,
        slack: np.ndarray,
        z_star: np.ndarray,
    ) -> np.ndarray | None:
        """The QP's solution, on a working set of constraints grown until none is violated.

        Dropping constraints that are inactive at the optimum does not move it
        (convex problem), so the least-distance problem is solved over a
        working set only (tens of rows, not 320), then checked against all;
        violated ones join the set and it is solved again. The set starts from
        the rows violated at z* and the last solution's active rows, shifted
        one stage (the receding horizon): usually one or two rounds.
        """
        work = slack < 1e-6 * (1.0 + np.abs(b_vec))
        if self._last_active is not None and len(self._last_active) == len(work):
            per = 8  # rows per stage, in both the bound and the rate block
            n = len(work) // (2 * per)
            last = self._last_active.reshape(2, n, per)
            shifted = np.concatenate([last[:, 1:], last[:, -1:]], axis=1).reshape(-1)
            work |= shifted | self._last_active
        for _ in range(20):
            idx = np.flatnonzero(work)
            z = self._least_distance(chol_lower, a_mat[idx], slack[idx], z_star)
            if z is None:
                return None  # infeasible already on the subset
            viol = a_mat @ z - b_vec > 1e-9
            if not viol[~work].any():
                return z if float((a_mat @ z - b_vec).max()) <= 1e-7 else None
            work |= viol
        return None

    @staticmethod
    def _least_distance(
        chol_lower: np.ndarray, a_mat: np.ndarray, slack: np.ndarray, z_star: np.ndarray
    ) -> np.ndarray | None:
        """min ||w|| s.t. (A L'^-1) w <= slack via NNLS (Lawson-Hanson LDP); z = z* + L'^-1 w."""
        m_mat = solve_triangular(chol_lower, a_mat.T, lower=True).T  # A L'^-1
        norms = np.linalg.norm(m_mat, axis=1)
        norms[norms == 0.0] = 1.0
        # LDP form G w >= h with G = -M, h = -slack; rows normalised for NNLS.
        gm = -m_mat / norms[:, None]
        hv = -slack / norms
        e = np.vstack([gm.T, hv[None, :]])
        rhs = np.zeros(e.shape[0])
        rhs[-1] = 1.0
        u, _ = nnls(e, rhs, maxiter=50 * e.shape[1])
        r = e @ u - rhs
        if abs(r[-1]) < 1e-12:
            return None  # infeasible
        w = -r[:-1] / r[-1]
        return z_star + solve_triangular(chol_lower.T, w, lower=False)

    def _out(
        self,
        v: float,
        omega: float,
        dt_s: float,
        proj: Projection,
        e_psi: float,
        profile: float,
        solved: bool,
        n_active: int,
    ) -> tuple[float, float, MpcStatus]:
        v = v if v > 0.0 else 0.0  # forward only; the QP's -1e-14 is rounding
        cmd = self._limiter.step(v, omega, self.drum_on, dt_s)
        clipped = abs(cmd.linear_mps - v) > 1e-6 or abs(cmd.angular_radps - omega) > 1e-6
        self._history.append((self._t, cmd.linear_mps, cmd.angular_radps))
        horizon = self._t - 2.0 * (self.params.command_delay_s + dt_s)
        while len(self._history) > 1 and self._history[1][0] < horizon:
            self._history.popleft()
        status = MpcStatus(
            state=self._state,
            cross_track_m=proj.cross_track_m,
            heading_error_rad=e_psi,
            s_m=proj.s_m,
            remaining_m=proj.remaining_m - proj.past_end_m,
            profile_speed_mps=profile,
            curvature_1pm=proj.curvature_1pm,
            solved=solved,
            active_constraints=n_active,
            clipped=clipped and self._state not in (TrackerState.DONE, TrackerState.OFF_PATH),
        )
        return cmd.linear_mps, cmd.angular_radps, status

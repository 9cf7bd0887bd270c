"""The MPC (nav/mpc.py) against the Stanley path tracker (`turner perf mpc`).

Both controllers drive the same closed-loop simulation: the bench's plant
(``sim.plant.Plant``: first-order lag 0.15 s on each track, the paper's
kinematic model, optional track slip), the command reaching the drives after
a dead time (30 ms: PLC scan + CAN), the controller seeing either the true
pose or the EKF's estimate from the bench's noisy sensors (RTK GNSS as NMEA
text, gyro with bias, encoders). Paths: the paper's circle r = 5 m and
Bernoulli lemniscate a = 8 m, cruise 0.4 m/s. Scenarios:

- ``nominal``: true pose, no slip;
- ``offset``: starts 0.3 m left of the path (robustness to a start error);
- ``slip``: 2 % longitudinal slip on both tracks and the turn 2 % short of
  the kinematic model (``PlantParams.yaw_slip``, as skid steering does): in
  neither controller's model. (Equal track slip alone keeps the curvature
  and only slows the machine: it costs neither controller anything.)
- ``sensors``: the EKF's estimate from sim/sensors.py (RTK 1 cm, heading
  0.15 deg, gyro bias, encoder noise, 50 ms GNSS latency) plus that slip.

Per run: cross-track error of the true pose (max, RMS) after the first 5 s
(20 s for ``offset``: the approach is reported apart, time to 1 cm and
overshoot), the final distance to the path's end, the oscillation metrics of
``nav.tracker.oscillation_metrics`` over the cruise (excess reversals of
omega, largest spectral line of omega - v*kappa), the controller's step time
(p50/p99/max; wall clock, and the thread's CPU time, which other processes
on a shared machine do not inflate), QP fallbacks, and the PLC check: every command
through the PLC's own limiter at 10 ms scans, counting the ones it had to
clip, and the commands outside the PLC's envelope.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from nav.controller import CONTROLLERS, make_controller
from nav.ekf import PoseEkf
from nav.mpc import MpcParams
from nav.path import Path
from nav.tracker import TrackerState, oscillation_metrics
from safety.kinematics import body_to_tracks
from safety.limiter import MotionLimiter
from safety.params import Limits, Machine
from sensing.frames import LocalFrame, Pose2D
from sensing.nmea import GgaFix, HdtHeading, NmeaParser, utc_age_s
from sim.plant import Plant, PlantParams
from sim.sensors import (
    EncoderSimParams,
    EncoderSimulator,
    GnssSimParams,
    GnssSimulator,
    ImuSimParams,
    ImuSimulator,
    TrueState,
)

SIM_STEP_S = 0.005
PLC_SCAN_S = 0.01
CONVERGED_S = 5.0
SETTLED_OFFSET_S = 20.0
SCENARIOS = ("nominal", "offset", "slip", "sensors")
PATHS: dict[str, Callable[[], Path]] = {
    "circle": lambda: Path.circle(5.0),
    "lemniscate": lambda: Path.lemniscate(8.0),
}


@dataclass
class Run:
    """One closed-loop drive, sampled at each controller step."""

    t: np.ndarray
    pose: np.ndarray  # (n, 3) true pose when the step ran
    cmd: np.ndarray  # (n, 2) (V, omega) commanded
    cross_track: np.ndarray  # true signed distance to the path
    s: np.ndarray
    states: list[TrackerState]
    step_s: list[float]  # wall time of each controller step
    step_cpu_s: list[float]  # CPU time of this thread in each step (load-insensitive)
    fallbacks: int
    net_clipped: int  # MPC: steps whose QP command its own final limiter changed
    final_tracks: tuple[float, float]
    end_error_m: float
    dt_s: float
    extra: dict = field(default_factory=dict)


def simulate(
    controller,
    path: Path,
    rate_hz: float,
    *,
    offset_m: float = 0.0,
    slip: float = 0.0,
    yaw_slip: float = 0.0,
    delay_s: float = 0.03,
    sensors: bool = False,
    seed: int = 11,
    tau_s: float = 0.15,
    gauge_m: float | None = None,
    max_t_s: float = 400.0,
) -> Run:
    """Drive ``controller`` (``step(pose, dt) -> (v, w, status)``) along ``path`` on the plant."""
    gauge = Machine().track_gauge_m if gauge_m is None else gauge_m
    every = max(1, round(1.0 / (rate_hz * SIM_STEP_S)))
    dt = every * SIM_STEP_S
    p0 = path.sample(0.0)
    x0 = p0.x_m - offset_m * math.sin(p0.heading_rad)
    y0 = p0.y_m + offset_m * math.cos(p0.heading_rad)
    plant = Plant(
        PlantParams(
            track_gauge_m=gauge,
            track_tau_s=tau_s,
            left_slip=slip,
            right_slip=slip,
            yaw_slip=yaw_slip,
        ),
        x0,
        y0,
        p0.heading_rad,
    )
    if sensors:
        frame = LocalFrame(48.2082, 16.3738, 171.0)
        gp = GnssSimParams()
        gsim = GnssSimulator(gp, frame, seed)
        isim = ImuSimulator(ImuSimParams(), seed + 1)
        esim = EncoderSimulator(EncoderSimParams(slip_mean=slip), seed + 2)
        ekf = PoseEkf()
        parser = NmeaParser()
        ekf.initialize(x0 + 0.01, y0 - 0.01, p0.heading_rad + 0.003)
        age = 0.0
    queue: deque = deque()
    cl = cr = 0.0
    rows, states, step_s, step_cpu_s = [], [], [], []
    fallbacks = net_clipped = 0
    hint, done_t, k = 0.0, None, 0
    while k * SIM_STEP_S < max_t_s:
        t = k * SIM_STEP_S
        st = plant.state
        if sensors:
            vm, wm = plant.body_speeds(st.left_mps, st.right_mps)
            if k % 2 == 0:  # IMU and encoders at 100 Hz
                ekf.predict(0.01, isim.gyro(wm, 0.01), esim.body_speed(vm, wm, gauge, 0.01))
            for line in gsim.step(TrueState(t, st.x_m, st.y_m, st.yaw_rad, vm, wm)):
                msg = parser.feed_line(line)
                if isinstance(msg, GgaFix) and msg.has_position:
                    e, n, _ = frame.to_enu(msg.lat_deg, msg.lon_deg, msg.h_m)
                    age = utc_age_s(msg.utc_s, gp.utc_start_s + t)
                    ekf.update_position(e, n, msg.quality, age)
                elif isinstance(msg, HdtHeading):
                    ekf.update_heading(msg.yaw_rad, age)
        if k % every == 0:
            pose = ekf.estimate() if sensors else Pose2D(st.x_m, st.y_m, st.yaw_rad)
            c0, t0 = time.thread_time(), time.perf_counter()
            v, w, status = controller.step(pose, dt)
            step_s.append(time.perf_counter() - t0)
            step_cpu_s.append(time.thread_time() - c0)
            fallbacks += not getattr(status, "solved", True)
            net_clipped += getattr(status, "clipped", False)
            states.append(status.state)
            queue.append((t + delay_s, body_to_tracks(v, w, gauge)))
            pr = path.project(st.x_m, st.y_m, hint)
            hint = pr.s_m
            rows.append((t, st.x_m, st.y_m, st.yaw_rad, v, w, pr.cross_track_m, pr.s_m))
            if status.state in (TrackerState.DONE, TrackerState.OFF_PATH) and done_t is None:
                done_t = t
            if done_t is not None and t > done_t + 2.0:
                break
        while queue and queue[0][0] <= t + 1e-9:
            cl, cr = queue.popleft()[1]
        plant.step(cl, cr, 0.0, SIM_STEP_S)
        k += 1
    a = np.array(rows)
    end = path.sample(path.length_m)
    st = plant.state
    return Run(
        t=a[:, 0],
        pose=a[:, 1:4],
        cmd=a[:, 4:6],
        cross_track=a[:, 6],
        s=a[:, 7],
        states=states,
        step_s=step_s,
        step_cpu_s=step_cpu_s,
        fallbacks=fallbacks,
        net_clipped=net_clipped,
        final_tracks=(st.left_mps, st.right_mps),
        end_error_m=math.hypot(st.x_m - end.x_m, st.y_m - end.y_m),
        dt_s=dt,
    )


def plc_check(run: Run, limits: Limits, drum_on: bool = False) -> dict[str, int]:
    """Commands outside the PLC's envelope, and those its limiter (10 ms scans) clips."""
    ml = limits.drum_on if drum_on else limits.drum_off
    gauge = Machine().track_gauge_m
    v, w = run.cmd[:, 0], run.cmd[:, 1]
    left, right = v - 0.5 * w * gauge, v + 0.5 * w * gauge
    eps = 1e-9
    outside = (
        (v > ml.max_linear_mps + eps)
        | (v < -ml.max_reverse_mps - eps)
        | (np.abs(w) > ml.max_angular_radps + eps)
        | (np.maximum(np.abs(left), np.abs(right)) > ml.max_track_speed_mps + eps)
    )
    plc = MotionLimiter(limits, Machine())
    scans = max(1, round(run.dt_s / PLC_SCAN_S))
    clipped = 0
    for vc, wc in run.cmd:
        for _ in range(scans):
            out = plc.step(float(vc), float(wc), drum_on, run.dt_s / scans)
        clipped += abs(out.linear_mps - vc) > 1e-9 or abs(out.angular_radps - wc) > 1e-9
    return {"outside_envelope": int(outside.sum()), "plc_clipped": int(clipped)}


def _percentiles_us(samples: list[float]) -> dict[str, float]:
    s = sorted(samples)
    return {
        "p50_us": round(statistics.median(s) * 1e6, 1),
        "p99_us": round(s[min(len(s) - 1, int(0.99 * len(s)))] * 1e6, 1),
        "max_us": round(s[-1] * 1e6, 1),
    }


def metrics(run: Run, path: Path, scenario: str, limits: Limits) -> dict:
    """The comparison's figures for one run (see the module docstring)."""
    settle = SETTLED_OFFSET_S if scenario == "offset" else CONVERGED_S
    active = np.array([s not in (TrackerState.DONE, TrackerState.OFF_PATH) for s in run.states])
    win = (run.t > settle) & active
    e = np.abs(run.cross_track[win])
    cruise = (run.t > settle) & (run.s < path.length_m - 1.0) & active
    omega_ref = run.cmd[:, 0] * np.array([path.curvature_at(s) for s in run.s])
    osc = oscillation_metrics(run.cmd[cruise, 1], omega_ref[cruise], run.dt_s)
    out = {
        "max_cross_track_mm": round(float(e.max()) * 1e3, 2),
        "rms_cross_track_mm": round(float(np.sqrt(np.mean(e**2))) * 1e3, 2),
        "end_error_mm": round(run.end_error_m * 1e3, 1),
        "final_state": run.states[-1].value,
        "duration_s": round(float(run.t[-1]), 1),
        "excess_reversals_per_s": round(osc["excess_reversals_per_s"], 4),
        "peak_omega_line_mradps": round(osc["peak_amplitude_radps"] * 1e3, 3),
        "peak_omega_line_hz": round(osc["peak_frequency_hz"], 3),
        "step": _percentiles_us(run.step_s),
        "step_cpu": _percentiles_us(run.step_cpu_s),
        "fallbacks": run.fallbacks,
        "net_clipped": run.net_clipped,
        **plc_check(run, limits),
    }
    if scenario == "offset":
        ct = run.cross_track
        sign = math.copysign(1.0, ct[0]) if ct[0] != 0.0 else 1.0
        within = np.abs(ct) < 0.01
        out["time_to_1cm_s"] = round(float(run.t[np.argmax(within)]), 2) if within.any() else None
        out["overshoot_mm"] = round(max(0.0, float((-sign * ct).max())) * 1e3, 2)
    return out


def compare(
    paths: list[str],
    scenarios: list[str],
    tracker_hz: float,
    mpc_hz: float,
    mpc_params: MpcParams | None = None,
    seed: int = 11,
    controllers: tuple[str, ...] = CONTROLLERS,
) -> list[dict]:
    limits, gauge = Limits(), Machine().track_gauge_m
    rows = []
    for name in paths:
        path = PATHS[name]()
        for scenario in scenarios:
            for kind in controllers:
                hz = tracker_hz if kind == "tracker" else mpc_hz
                ctrl = make_controller(kind, path, limits, gauge, mpc=mpc_params)
                run = simulate(
                    ctrl,
                    path,
                    hz,
                    offset_m=0.3 if scenario == "offset" else 0.0,
                    slip=0.02 if scenario in ("slip", "sensors") else 0.0,
                    yaw_slip=0.02 if scenario in ("slip", "sensors") else 0.0,
                    sensors=scenario == "sensors",
                    seed=seed,
                )
                rows.append(
                    {
                        "path": name,
                        "scenario": scenario,
                        "controller": kind,
                        "rate_hz": hz,
                        **metrics(run, path, scenario, limits),
                    }
                )
    return rows


def measure(
    paths: list[str],
    scenarios: list[str],
    tracker_hz: float = 50.0,
    mpc_hz: float = 20.0,
    mpc: MpcParams | None = None,
    seed: int = 11,
    controllers: tuple[str, ...] = CONTROLLERS,
) -> dict:
    """`turner perf mpc`'s JSON object: the MPC's parameters and one row per run."""
    mpc = mpc or MpcParams()
    rows = compare(paths, scenarios, tracker_hz, mpc_hz, mpc, seed, controllers)
    return {"benchmark": "mpc", "mpc_params": asdict(mpc), "runs": rows}


def format_table(rows: list[dict]) -> str:
    head = (
        f"{'path':<11}{'scenario':<9}{'ctrl':<14}{'Hz':>4}{'max mm':>8}{'rms mm':>8}"
        f"{'end mm':>8}{'rev/s':>7}{'line':>7}{'p50 us':>8}{'p99 us':>8}{'cpu99':>7}{'clip':>5}"
        f"{'to 1cm s':>9}{'over mm':>8}"
    )
    lines = [
        head,
        "(max/rms: cross-track of the true pose after 5 s, offset runs after 20 s; rev/s: "
        "excess reversals of omega; line: largest spectral line of omega - v*kappa, mrad/s; "
        "p50/p99: step wall time, cpu99: step CPU time p99; "
        "clip: commands the PLC's limiter had to change)",
    ]
    for r in rows:
        lines.append(
            f"{r['path']:<11}{r['scenario']:<9}{r['controller']:<14}{r['rate_hz']:>4.0f}"
            f"{r['max_cross_track_mm']:>8.2f}{r['rms_cross_track_mm']:>8.2f}"
            f"{r['end_error_mm']:>8.1f}{r['excess_reversals_per_s']:>7.3f}"
            f"{r['peak_omega_line_mradps']:>7.3f}{r['step']['p50_us']:>8.0f}"
            f"{r['step']['p99_us']:>8.0f}{r['step_cpu']['p99_us']:>7.0f}{r['plc_clipped']:>5d}"
            + (
                f"{r['time_to_1cm_s'] or math.nan:>9.2f}{r['overshoot_mm']:>8.2f}"
                if "overshoot_mm" in r
                else ""
            )
        )
    return "\n".join(lines)

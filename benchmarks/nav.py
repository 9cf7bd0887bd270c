"""EKF predict/update and path-tracker step times (`turner perf nav`).

Runs the filter and the tracker on a simulated lemniscate drive (sim/sensors.py
noise models), timing each call with perf_counter; prints p50/p99/max in
microseconds. Pure CPU: no bus, no network.
"""

from __future__ import annotations

import math
import statistics
import time

from nav.ekf import PoseEkf
from nav.path import Path
from nav.tracker import PathTracker
from safety.params import Limits, Machine
from sensing.frames import Pose2D
from sensing.nmea import FixQuality
from sim.sensors import EncoderSimulator, ImuSimulator


def _stats(samples: list[float]) -> dict[str, float]:
    s = sorted(samples)
    return {
        "n": len(s),
        "p50_us": statistics.median(s) * 1e6,
        "p99_us": s[min(len(s) - 1, int(0.99 * len(s)))] * 1e6,
        "max_us": s[-1] * 1e6,
    }


def measure(steps: int = 5000) -> dict[str, object]:
    """The timings of ``steps`` tracker steps at 50 Hz (and the filter calls between)."""
    path = Path.lemniscate(8.0)
    gauge = Machine().track_gauge_m
    tracker = PathTracker(path, Limits(), gauge)
    ekf = PoseEkf()
    imu, enc = ImuSimulator(seed=1), EncoderSimulator(seed=2)
    p0 = path.sample(0.0)
    ekf.initialize(p0.x_m, p0.y_m, p0.heading_rad)
    t_pred, t_pos, t_hdg, t_trk = [], [], [], []
    s = 0.0
    for k in range(steps):
        for _ in range(2):  # IMU at 100 Hz, tracker at 50 Hz; truth: 0.4 m/s along the path
            s = min(s + 0.004, path.length_m)
            w = 0.4 * path.curvature_at(s)
            g, v = imu.gyro(w, 0.01), enc.body_speed(0.4, w, gauge, 0.01)
            t0 = time.perf_counter()
            ekf.predict(0.01, g, v)
            t_pred.append(time.perf_counter() - t0)
        p = path.sample(s)
        if k % 5 == 0:  # GNSS at 10 Hz
            t0 = time.perf_counter()
            ekf.update_position(p.x_m, p.y_m, FixQuality.RTK_FIXED, 0.05)
            t_pos.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            ekf.update_heading(p.heading_rad, 0.05)
            t_hdg.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        tracker.step(Pose2D(p.x_m, p.y_m, p.heading_rad + 0.001 * math.sin(k)), 0.02)
        t_trk.append(time.perf_counter() - t0)
    c = ekf.counters
    result = {
        "benchmark": "nav",
        "position_fixes_accepted": c.position_accepted,
        "position_fixes_gated": c.position_gated,
        "ekf_predict": _stats(t_pred),
        "ekf_position_update": _stats(t_pos),
        "ekf_heading_update": _stats(t_hdg),
        "tracker_step": _stats(t_trk),
    }
    return result

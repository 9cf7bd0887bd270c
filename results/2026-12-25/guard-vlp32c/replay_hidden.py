"""guard_hidden offline, on a bench run's poses.

A run's objects.csv (the machine's true pose every 0.1 s, the person's
place) and turner.toml ([guard]) -> sim/guard_scene.py's GuardScript places
the person, sim/lidar.py casts the VLP-32C's turns, sim/velodyne.py's
dust_ranges throws the drum's dust in (strongest return), guard/node.py's
GuardNode judges. Per seed: the person's true distance from the footprint at
the first WARNING and at the first PROTECTIVE_STOP.

    PYTHONPATH=$PWD python results/2026-12-25/guard-vlp32c/replay_hidden.py --seeds 7,8
"""

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

from plc.config import load_config
from sensing.lidar_mount import Mount
from sim.guard_scene import DUST_RETURNS, GuardScript
from sim.lidar import Lidar, Scene, Vlp32cParams, pose_on_ground
from sim.plants import generate
from sim.velodyne import dust_ranges

HERE = Path(__file__).parent
ap = argparse.ArgumentParser()
ap.add_argument("--run", default=str(HERE / "failed-run-poses"))
ap.add_argument("--seeds", default="0,1,2,3")
ap.add_argument("--dust", type=int, default=DUST_RETURNS)
ap.add_argument("--start-m", type=float, default=9.0)
ap.add_argument("--end-m", type=float, default=0.05)
a = ap.parse_args()


def main() -> None:
    from guard.node import GuardNode, Motion

    cfg = load_config(f"{a.run}/turner.toml")
    plant = generate(1, "demo")
    scene = Scene(plant)
    with open(f"{a.run}/objects.csv") as f:
        rows = list(csv.DictReader(f))
    i0 = next(i for i, r in enumerate(rows) if r["object"] == "person_lying")
    m = cfg.machine
    for seed in [int(s) for s in a.seeds.split(",")]:
        script = GuardScript("hidden", plant, front_x_m=0.5 * m.length_m)
        r0 = rows[i0]
        script.step(float(r0["t_s"]), float(r0["x_m"]), float(r0["y_m"]), float(r0["yaw_rad"]), 0.1)
        objs = script.objects()
        lidar = Lidar(Vlp32cParams(), Mount.from_config(cfg.lidar), seed=seed + 100)
        rng = np.random.default_rng(seed)
        node = GuardNode(cfg)
        warn = stop = prev = None
        clock = time.perf_counter()
        seq = [r for r in rows[i0:] if float(r["distance_m"]) <= a.start_m]
        for j, r in enumerate(seq):
            x, y, yaw, t = (float(r[k]) for k in ("x_m", "y_m", "yaw_rad", "t_s"))
            v, w = 0.46, 0.0
            if prev is not None:
                dt = t - prev[3]
                v = math.hypot(x - prev[0], y - prev[1]) / dt
                w = math.atan2(math.sin(yaw - prev[2]), math.cos(yaw - prev[2])) / dt
            prev = (x, y, yaw, t)
            pos, att = pose_on_ground(plant, x, y, yaw, m.length_m, m.track_gauge_m)
            rr, _ = lidar.cast_rays(scene, pos, att, lidar._dirs, lidar._origins, objs)
            if a.dust:
                rr = dust_ranges(rng, rr, a.dust, "strongest")
            ok = np.isfinite(rr)
            pts = (lidar._origins[ok] + lidar._dirs[ok] * rr[ok, None]).astype(np.float32)
            with node.lock:
                node.commanded = Motion(v, w, t)
                node.measured = Motion(v, w, t)
            fv, _ = node.on_frame(j, pts, t)
            d = float(r["distance_m"])
            if fv.verdict.name != "CLEAR" and warn is None:
                warn = d
            if fv.verdict.name == "PROTECTIVE_STOP" and stop is None:
                stop = d
            if d < a.end_m:
                break
        took = time.perf_counter() - clock
        print(
            f"seed {seed} dust {a.dust}: first warn at {warn} m, first stop at {stop} m"
            f" ({took:.1f} s)"
        )


main()

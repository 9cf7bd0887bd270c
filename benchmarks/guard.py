"""The guard's time per LiDAR frame (`turner perf guard`).

Frames of the demo plant (sim/lidar.py, 32 x 1024 at the configured
mount) cast from poses along windrow 2's crest, the machine turning it, with
a person in the path in every third frame (never two frames in a row, so
the two-frame confirmation keeps them unconfirmed: the verdicts stay CLEAR,
the cells are still found and checked); each frame goes through what
`turner guard` does per frame (sensor -> body, the field, the detector with
its memory: GuardNode.on_frame). The empty baseline (the same loop around a
no-op) runs interleaved in the same process, frame by frame (A B A B ...),
so a VM pause shows in both. Prints p50/p99/max in milliseconds and the
p99 as a share of the LiDAR period.
"""

from __future__ import annotations

import math
import time

import numpy as np


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {
        "n": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "max_ms": round(float(a.max()), 3),
    }


def measure(frames: int = 200) -> dict[str, object]:
    """The guard's time per frame over ``frames`` (>= 10) frames, with its baseline."""
    from dbc.contract import MCU_STATUS_ID
    from guard.node import GuardNode
    from sensing.lidar_mount import Mount
    from sim.guard_scene import PERSON_STANDING, dust
    from sim.lidar import Lidar, MovingObject, Scene, pose_on_ground
    from sim.plants import generate
    from siteconf.config import SiteConfig

    if frames < 10:
        raise ValueError(f"frames must be >= 10, got {frames}")
    cfg = SiteConfig()
    plant = generate(1, "demo")
    w = plant.windrow(2)
    scene = Scene(plant)
    lidar = Lidar(mount=Mount.from_config(cfg.lidar), seed=3)
    rng = np.random.default_rng(5)
    c = w.centreline_m
    frames = []
    for i in range(frames):
        k = int(len(c) * (0.1 + 0.6 * i / frames))
        x, y = c[k]
        tx, ty = c[min(k + 1, len(c) - 1)] - c[max(k - 1, 0)]
        yaw = math.atan2(ty, tx)
        objects = []
        if i % 3 == 0:
            px, py = x + 5.0 * math.cos(yaw), y + 5.0 * math.sin(yaw)
            z = float(plant.surface_height_m(np.array([px]), np.array([py]))[0])
            objects = [MovingObject(PERSON_STANDING, px, py, z, yaw, "person")]
        pos, att = pose_on_ground(plant, x, y, yaw)
        frames.append(dust(rng, lidar.scan(scene, pos, att, objects).points_m))
    node = GuardNode(cfg)
    node.on_can(MCU_STATUS_ID, b"", 0.0)  # nothing valid: the guard sizes the field for full speed
    guard_ms, base_ms = [], []
    verdicts: dict[str, int] = {}
    for i, pts in enumerate(frames):
        t0 = time.perf_counter()
        fv, _ = node.on_frame(i, pts, 0.1 * i)
        guard_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        _ = (i, pts, 0.1 * i)
        base_ms.append((time.perf_counter() - t0) * 1e3)
        verdicts[fv.verdict.name] = verdicts.get(fv.verdict.name, 0) + 1
    g, b = _stats(guard_ms), _stats(base_ms)
    period_ms = cfg.guard.frame_period_s * 1e3
    out = {
        "benchmark": "guard",
        "frames": len(frames),
        "returns_per_frame": int(np.mean([len(f) for f in frames])),
        "detector": g,
        "baseline": b,
        "p99_share_of_lidar_period": round(g["p99_ms"] / period_ms, 4),
        "lidar_period_ms": period_ms,
        "verdicts": verdicts,
    }
    return out

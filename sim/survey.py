"""The mapping drive on the bench: the tilted LiDAR driven round the windrows.

As in the paper, the machine is driven once round the windrow field (a loop
``offset_m`` outside the windrows' footprints, its corners rounded by the
buffer) and the LiDAR (sim/lidar.py) scans from the true pose on the
ground; a scan is kept every ``spacing_m`` of travel (keyframes). What is
written is what a real drive leaves: the scans in the *sensor frame*
(``scans/<t_s>.pcd``, float32 as a driver writes them) and the fused pose
log as a TUM trajectory in map coordinates (``poses.tum``), whose errors are
those of a fused RTK + IMU pose: position about 1 cm, heading 0.05 deg, roll
and pitch 0.03 deg, each a first-order Gauss-Markov process (correlation
``noise.tau_s``), not white noise (a filter's error wanders, it does not
jump). ``turner windrows map`` turns them into the plant's cloud (the batch
path, for recorded drives); with a live map (``FrameSink``, navigation's
``LiveMap`` on the bench) each scan also goes into the
live map as it arrives, so the windrows can be detected as the drive ends.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import shapely
from scipy.spatial.transform import Rotation

from sensing.cloud_io import write_cloud
from sensing.tum import write_tum
from sim.lidar import Lidar, Scene, pose_on_ground
from sim.plants import CompostPlant


class FrameSink(Protocol):
    """Where each scan goes as it arrives (nav/windrows/live.py's ``LiveMap`` is one)."""

    origin_xy: tuple[float, float]

    def add_frame(
        self, points_sensor: np.ndarray, position_m: np.ndarray, rotation_wb: np.ndarray
    ) -> int: ...


@dataclass(frozen=True)
class PoseNoise:
    position_m: float = 0.01
    heading_deg: float = 0.05
    tilt_deg: float = 0.03  # roll and pitch
    tau_s: float = 5.0


@dataclass(frozen=True)
class SurveyParams:
    offset_m: float = 4.5  # loop distance outside the windrows' bases
    spacing_m: float = 0.5  # a keyframe every this much travel
    speed_mps: float = 1.0
    noise: PoseNoise = field(default_factory=PoseNoise)
    seed: int = 0


def survey_loop(plant: CompostPlant, offset_m: float, spacing_m: float) -> np.ndarray:
    """(N, 3) x, y, yaw along the loop round the windrows (local metres, counter-clockwise)."""
    field_poly = shapely.unary_union([w.footprint() for w in plant.windrows]).convex_hull
    ring = np.asarray(field_poly.buffer(offset_m, quad_segs=16).exterior.coords)
    if shapely.Polygon(ring).exterior.is_ccw is False:
        ring = ring[::-1]
    seg = np.hypot(*np.diff(ring, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    su = np.arange(0.0, s[-1], spacing_m)
    x, y = np.interp(su, s, ring[:, 0]), np.interp(su, s, ring[:, 1])
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    return np.column_stack([x, y, yaw])


def _gauss_markov(
    rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float
) -> np.ndarray:
    a = math.exp(-dt / tau)
    out = np.empty(n)
    v = rng.normal(0.0, sigma)
    for k in range(n):
        out[k] = v
        v = a * v + math.sqrt(1 - a * a) * rng.normal(0.0, sigma)
    return out


def run_survey(
    plant: CompostPlant,
    out_dir: str | Path,
    lidar: Lidar | None = None,
    params: SurveyParams | None = None,
    progress: Callable[[str], None] | None = None,
    scene: Scene | None = None,
    live: FrameSink | None = None,
) -> dict:
    """Drive the loop, write ``scans/`` and ``poses.tum`` into ``out_dir``; returns counts.

    ``live``: each scan also goes into this live map (nav/windrows/live.py,
    local frame about the plant's origin) with the fused pose, as it arrives."""
    p = params or SurveyParams()
    lidar = lidar or Lidar(seed=p.seed)
    say = progress or (lambda _m: None)
    out = Path(out_dir)
    scans_dir = out / "scans"
    scans_dir.mkdir(parents=True, exist_ok=True)
    scene = scene or Scene(plant)
    loop = survey_loop(plant, p.offset_m, p.spacing_m)
    n = len(loop)
    dt = p.spacing_m / p.speed_mps
    t = 1000.0 + np.arange(n) * dt
    rng = np.random.default_rng([p.seed, 7])
    nz = p.noise
    err = {
        "x": _gauss_markov(rng, n, dt, nz.position_m, nz.tau_s),
        "y": _gauss_markov(rng, n, dt, nz.position_m, nz.tau_s),
        "z": _gauss_markov(rng, n, dt, nz.position_m, nz.tau_s),
        "yaw": _gauss_markov(rng, n, dt, math.radians(nz.heading_deg), nz.tau_s),
        "pitch": _gauss_markov(rng, n, dt, math.radians(nz.tilt_deg), nz.tau_s),
        "roll": _gauss_markov(rng, n, dt, math.radians(nz.tilt_deg), nz.tau_s),
    }
    xyz_log = np.empty((n, 3))
    eul_log = np.empty((n, 3))
    points = 0
    ox, oy = plant.origin_xy
    for k, (x, y, yaw) in enumerate(loop):
        pos, att = pose_on_ground(plant, x, y, yaw)
        scan = lidar.scan(scene, pos, att)
        write_cloud(scans_dir / f"{t[k]:.3f}.pcd", scan.points_m.astype(np.float32))
        points += len(scan.points_m)
        yaw_t, pitch_t, roll_t = att.as_euler("ZYX")
        xyz_log[k] = (pos[0] + ox + err["x"][k], pos[1] + oy + err["y"][k], pos[2] + err["z"][k])
        eul_log[k] = (yaw_t + err["yaw"][k], pitch_t + err["pitch"][k], roll_t + err["roll"][k])
        if live is not None:  # the fused pose, as navigation has it when the frame arrives
            fused = xyz_log[k] - (live.origin_xy[0], live.origin_xy[1], 0.0)
            live.add_frame(scan.points_m, fused, Rotation.from_euler("ZYX", eul_log[k]).as_matrix())
        if k % max(1, n // 10) == 0:
            say(f"survey scan {k + 1}/{n}: {len(scan.points_m)} returns")
    poses = write_tum(out / "poses.tum", t, xyz_log, Rotation.from_euler("ZYX", eul_log))
    return {
        "scans": n,
        "points": points,
        "loop_length_m": float(n * p.spacing_m),
        "scans_dir": str(scans_dir),
        "poses": str(poses),
    }

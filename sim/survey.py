"""The mapping drive on the bench: the tilted LiDAR driven round the windrows.

As in the paper, the machine is driven once round the windrow field (a loop
``offset_m`` outside the windrows' footprints, its corners rounded by the
buffer) at ``speed_mps``, and the LiDAR (sim/lidar.py) scans from the true
pose on the ground. What is written is what a real drive leaves:

* the LiDAR's own bytes: VLP-32C data packets, encoded by the package that
  owns the format (sensing/velodyne/), in a PCAP file (``lidar.pcap``) and,
  with ``udp_to``, sent as UDP datagrams at the sensor's own pace to a live
  mapper (nav/windrows/live.py ``LiveMapper``);
* the fused pose log as a TUM trajectory in map coordinates (``poses.tum``,
  ``pose_rate_hz``), whose errors are those of a fused RTK + IMU pose:
  position about 1 cm, heading 0.05 deg, roll and pitch 0.03 deg, each a
  first-order Gauss-Markov process (correlation ``noise.tau_s``), not white
  noise (a filter's error wanders, it does not jump).

A rotation of the LiDAR takes 0.1 s, in which the machine moves 10 cm: each
firing is cast from the pose at its own time (the scan is skewed as a real
one is), and the mapper puts every return where it was with the pose at its
time (nav/windrows/mapping.py). To keep the bench's cost bounded one
rotation is kept every ``spacing_m`` of travel (a keyframing recorder); the
time between keyframes carries no packets. ``turner windrows map`` decodes
the PCAP and builds the plant's cloud (the batch path); the live mapper
decodes the UDP datagrams through the same reader as they arrive, so the
windrows can be detected as the drive ends.

The clock: the survey's time is Unix seconds from ``start_unix_s``; the
packets carry it as the sensor does (microseconds past the hour, as with
the GNSS receiver's PPS), the PCAP records it as the capture time, and the
poses are stamped with it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import shapely
from scipy.spatial.transform import Rotation

from sensing.tum import write_tum
from sim.lidar import Lidar, Scan, Scene, pose_on_ground
from sim.plants import CompostPlant

PATH_STEP_M = 0.05  # the loop's sampling for the continuous drive


class PoseSink(Protocol):
    """Where the fused poses go as they are estimated (nav/windrows/live.py's
    ``LiveMapper`` is one): map coordinates, Unix seconds."""

    def add_poses(self, t_s: np.ndarray, xyz_m: np.ndarray, attitude: Rotation) -> None: ...


@dataclass(frozen=True)
class PoseNoise:
    position_m: float = 0.01
    heading_deg: float = 0.05
    tilt_deg: float = 0.03  # roll and pitch
    tau_s: float = 5.0


@dataclass(frozen=True)
class SurveyParams:
    offset_m: float = 4.5  # loop distance outside the windrows' bases
    spacing_m: float = 0.5  # one LiDAR rotation kept every this much travel
    speed_mps: float = 1.0
    pose_rate_hz: float = 20.0  # the fused pose log's rate
    start_unix_s: float = 1_798_185_600.0  # 2026-12-25 08:00:00 UTC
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


class _LoopPath:
    """The loop as a continuous drive: x, y and (unwrapped) yaw at any travel s."""

    def __init__(self, plant: CompostPlant, offset_m: float) -> None:
        fine = survey_loop(plant, offset_m, PATH_STEP_M)
        self.s = np.arange(len(fine)) * PATH_STEP_M
        self.length_m = float(self.s[-1])
        self.x, self.y = fine[:, 0], fine[:, 1]
        self.yaw = np.unwrap(fine[:, 2])

    def at(self, s_m: float) -> tuple[float, float, float]:
        return (
            float(np.interp(s_m, self.s, self.x)),
            float(np.interp(s_m, self.s, self.y)),
            float(np.interp(s_m, self.s, self.yaw)),
        )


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


def _interp_pose(
    frac: np.ndarray, p0: np.ndarray, p1: np.ndarray, a0: Rotation, a1: Rotation
) -> tuple[np.ndarray, Rotation]:
    """Positions linearly, attitudes along the shortest rotation, at fractions of [0, 1]."""
    rel = (a0.inv() * a1).as_rotvec()
    return p0 + frac[:, None] * (p1 - p0), a0 * Rotation.from_rotvec(frac[:, None] * rel)


def cast_rotation(
    lidar: Lidar,
    scene: Scene,
    ray_fraction: np.ndarray,
    pose_start: tuple[np.ndarray, Rotation],
    pose_end: tuple[np.ndarray, Rotation],
    rng: np.random.Generator,
) -> Scan:
    """One rotation of the LiDAR while the machine moves from ``pose_start`` to
    ``pose_end``: each ray cast from the body pose at its firing time
    (``ray_fraction``: its share of the rotation, 0..1, per ray of
    ``lidar.params.directions()``). The returns in the sensor frame, as Lidar.scan."""
    p = lidar.params
    dirs, ring, az = lidar.params.directions()
    pos, att = _interp_pose(ray_fraction, pose_start[0], pose_end[0], pose_start[1], pose_end[1])
    r_ws = (att * lidar.mount.rotation).as_matrix()  # (N, 3, 3) world <- sensor per ray
    origins = att.apply(np.asarray(lidar.mount.lever_arm_m)) + pos
    dirs_w = np.einsum("nij,nj->ni", r_ws, dirs)
    t, kind = scene.cast(origins, dirs_w)
    keep = np.isfinite(t) & (t >= p.min_range_m) & (t <= p.max_range_m)
    if p.dropout > 0:
        keep &= rng.random(len(t)) >= p.dropout
    r = t[keep] + rng.normal(0.0, p.range_noise_m, int(keep.sum()))
    return Scan(dirs[keep] * r[:, None], ring[keep], az[keep], kind[keep])


class _Pacer:
    """Datagrams out at the sensor's own rate (a burst would overrun a receive buffer
    the real sensor never fills)."""

    def __init__(self, udp_to: tuple[str, int]) -> None:
        import socket

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = udp_to
        self.sent = 0

    def send(self, packets: list[bytes], period_s: float) -> None:
        gap = period_s / max(1, len(packets))
        t0 = time.perf_counter()
        for k, data in enumerate(packets):
            due = t0 + k * gap
            wait = due - time.perf_counter()
            if wait > 0.0005:
                time.sleep(wait)
            self.sock.sendto(data, self.addr)
            self.sent += 1

    def close(self) -> None:
        self.sock.close()


def run_survey(
    plant: CompostPlant,
    out_dir: str | Path,
    lidar: Lidar | None = None,
    params: SurveyParams | None = None,
    progress: Callable[[str], None] | None = None,
    scene: Scene | None = None,
    live: PoseSink | None = None,
    udp_to: tuple[str, int] | None = None,
) -> dict:
    """Drive the loop, write ``lidar.pcap`` and ``poses.tum`` into ``out_dir``; returns counts.

    ``udp_to``: each rotation's packets also go there as UDP datagrams, paced
    as the sensor sends them; ``live``: the fused poses go there as the drive
    goes (map coordinates), ahead of the packets they georeference."""
    from sensing.velodyne import PcapWriter, encode_rotation, firing_fraction

    p = params or SurveyParams()
    lidar = lidar or Lidar(seed=p.seed)
    say = progress or (lambda _m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = scene or Scene(plant)
    path = _LoopPath(plant, p.offset_m)
    period_s = 1.0 / lidar.params.rate_hz
    rotation_m = p.speed_mps * period_s
    t0 = p.start_unix_s
    # the fused pose log, over the whole drive
    t_log = t0 + np.arange(0.0, path.length_m / p.speed_mps, 1.0 / p.pose_rate_hz)
    n = len(t_log)
    rng = np.random.default_rng([p.seed, 7])
    nz, dt = p.noise, 1.0 / p.pose_rate_hz
    err = {
        k: _gauss_markov(rng, n, dt, s, nz.tau_s)
        for k, s in (
            ("x", nz.position_m),
            ("y", nz.position_m),
            ("z", nz.position_m),
            ("yaw", math.radians(nz.heading_deg)),
            ("pitch", math.radians(nz.tilt_deg)),
            ("roll", math.radians(nz.tilt_deg)),
        )
    }
    ox, oy = plant.origin_xy
    xyz_log = np.empty((n, 3))
    eul_log = np.empty((n, 3))
    for k, t in enumerate(t_log):
        pos, att = pose_on_ground(plant, *path.at((t - t0) * p.speed_mps))
        yaw_t, pitch_t, roll_t = att.as_euler("ZYX")
        xyz_log[k] = (pos[0] + ox + err["x"][k], pos[1] + oy + err["y"][k], pos[2] + err["z"][k])
        eul_log[k] = (yaw_t + err["yaw"][k], pitch_t + err["pitch"][k], roll_t + err["roll"][k])
    att_log = Rotation.from_euler("ZYX", eul_log)
    published = 0

    def publish_until(t_s: float) -> None:
        nonlocal published
        upto = int(np.searchsorted(t_log, t_s, side="right")) + 1
        if live is not None and upto > published:
            live.add_poses(t_log[published:upto], xyz_log[published:upto], att_log[published:upto])
        published = max(published, min(upto, n))

    # the first rotation a pose interval after the first pose, the last one before the last
    s_keys = np.arange(
        p.speed_mps * dt, path.length_m - rotation_m - 2 * p.speed_mps * dt, p.spacing_m
    )
    frac = firing_fraction(lidar.params)
    cast_rng = np.random.default_rng([p.seed, 11])
    pacer = _Pacer(udp_to) if udp_to is not None else None
    points = packets = 0
    pcap_path = out / "lidar.pcap"
    try:
        with PcapWriter(pcap_path) as pcap:
            for k, s_k in enumerate(s_keys):
                t_k = t0 + s_k / p.speed_mps
                start = pose_on_ground(plant, *path.at(s_k))
                end = pose_on_ground(plant, *path.at(s_k + rotation_m))
                scan = cast_rotation(lidar, scene, frac, start, end, cast_rng)
                stamped = encode_rotation(scan, lidar.params, t_k)
                for stamp, data in stamped:
                    pcap.write(stamp, data)
                publish_until(t_k + period_s)  # the poses reach the mapper before the packets
                if pacer is not None:
                    pacer.send([d for _s, d in stamped], period_s)
                points += len(scan.points_m)
                packets += len(stamped)
                if k % max(1, len(s_keys) // 10) == 0:
                    say(f"survey rotation {k + 1}/{len(s_keys)}: {len(scan.points_m)} returns")
        publish_until(t_log[-1])
    finally:
        if pacer is not None:
            pacer.close()
    poses = write_tum(out / "poses.tum", t_log, xyz_log, att_log)
    return {
        "scans": len(s_keys),
        "points": points,
        "packets": packets,
        "loop_length_m": round(path.length_m, 2),
        "pcap": str(pcap_path),
        "pcap_bytes": pcap_path.stat().st_size,
        "poses": str(poses),
        "udp_sent": pacer.sent if pacer is not None else 0,
    }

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

A turn of the VLP-32C takes 0.1 s, in which the machine moves 10 cm: each
packet's firings are cast from the pose at the packet's time (the scan is
skewed as a real one is), and the mapper puts every return where it was
with the pose at its firing time (nav/windrows/mapping.py ``deskew``). To
keep the bench's cost bounded one turn is kept every ``spacing_m`` of travel
(a keyframing recorder; at least one a second, since a longer silence of the
sensor is a leap of its clock to the decoder), each from the cut behind the
sensor, with a position packet before it; the time between keyframes
carries no packets.
``turner windrows map`` decodes the PCAP and builds the plant's cloud (the
batch path); the live mapper decodes the UDP datagrams through the same
reader as they arrive, so the windrows can be detected as the drive ends.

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
from sim.lidar import Lidar, Scene, Vlp32cParams, pose_on_ground
from sim.plants import CompostPlant

PATH_STEP_M = 0.05  # the loop's sampling for the continuous drive
SITE_LAT_LON_DEG = (48.2, 16.4)  # where the position packets' $GPRMC puts the plant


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
    spacing_m: float = 0.5  # one LiDAR turn kept every this much travel (at least 1 a second)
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


def _truth_between(plant: CompostPlant, path: _LoopPath, speed_mps: float, t0_s: float):
    """The true body pose at any time within a short span: on the ground at the
    span's ends (``pose_on_ground``), interpolated in between."""

    def pose_at_span(ta: float, tb: float):
        a = pose_on_ground(plant, *path.at((ta - t0_s) * speed_mps))
        b = pose_on_ground(plant, *path.at((tb - t0_s) * speed_mps))

        def at(t: np.ndarray) -> tuple[np.ndarray, Rotation]:
            return _interp_pose((np.asarray(t) - ta) / (tb - ta), a[0], b[0], a[1], b[1])

        return at

    return pose_at_span


def cast_turn(
    lidar: Lidar,
    scene: Scene,
    firings,
    pose_at: Callable[[np.ndarray], tuple[np.ndarray, Rotation]],
) -> tuple[np.ndarray, np.ndarray]:
    """One turn of the VLP-32C while the machine moves: each packet's firings cast
    from the body pose at the packet's time (``pose_at``: times -> positions and
    attitudes; a packet lasts 0.66 ms, 0.7 mm of travel at 1 m/s). The range per
    ray ((P, n, 32), NaN: no return) and what it hit."""
    dirs, origins = firings.rays_sensor()
    t_packet = firings.time_unix.reshape(firings.packets, -1).mean(axis=1)
    pos, att = pose_at(t_packet)
    ranges = np.full(firings.time_unix.shape, np.nan)
    kinds = np.full(firings.time_unix.shape, -1, dtype=np.int64)
    for j in range(firings.packets):
        r, kind = lidar.cast_rays(
            scene, pos[j], att[j], dirs[j].reshape(-1, 3), origins[j].reshape(-1, 3)
        )
        ranges[j] = r.reshape(ranges.shape[1:])
        kinds[j] = kind.reshape(kinds.shape[1:])
    return ranges, kinds


def sensor_points(firings, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The returns of a turn in the sensor frame (as the decoder gives them back) and
    their firing times."""
    dirs, origins = firings.rays_sensor()
    ok = np.isfinite(ranges)
    return origins[ok] + dirs[ok] * ranges[ok][:, None], firings.time_unix[ok]


class _Pacer:
    """Datagrams out at the sensor's own rate (a burst would overrun a receive buffer
    the real sensor never fills): data to one port, position packets to the other."""

    def __init__(self, udp_to: tuple[str, int, int]) -> None:
        import socket

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, data_port, position_port = udp_to
        self.addr = {"data": (host, data_port), "position": (host, position_port)}
        self.sent = 0

    def send(self, packets: list[tuple[str, bytes]], period_s: float) -> None:
        gap = period_s / max(1, len(packets))
        t0 = time.perf_counter()
        for k, (kind, data) in enumerate(packets):
            wait = t0 + k * gap - time.perf_counter()
            if wait > 0.0005:
                time.sleep(wait)
            self.sock.sendto(data, self.addr[kind])
            self.sent += kind == "data"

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
    udp_to: tuple[str, int, int] | None = None,
) -> dict:
    """Drive the loop, write ``lidar.pcap`` and ``poses.tum`` into ``out_dir``; returns counts.

    ``udp_to``: each rotation's packets also go there as UDP datagrams, paced
    as the sensor sends them; ``live``: the fused poses go there as the drive
    goes (map coordinates), ahead of the packets they georeference."""
    from sensing.velodyne.decoder import JUMP_S
    from sensing.velodyne.io import PcapWriter
    from sensing.velodyne.packets import position_packet_for
    from sensing.velodyne.vlp32c import FIRING_CYCLE_S

    p = params or SurveyParams()
    lidar = lidar or Lidar(params=Vlp32cParams(), seed=p.seed)
    say = progress or (lambda _m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = scene or Scene(plant)
    path = _LoopPath(plant, p.offset_m)
    if not hasattr(lidar.params, "stream"):
        raise ValueError("the survey needs the VLP-32C (sim.lidar.Vlp32cParams): it sends packets")
    rotation_m = p.speed_mps * 60.0 / lidar.params.rpm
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

    stream = lidar.params.stream(phase_unix=t0)  # the head passes the cut at t0
    period_s = 60.0 / lidar.params.rpm
    packet_s = stream.per_packet * FIRING_CYCLE_S
    # the whole packets of a turn that stay before the cut (150 at 600 rpm, 358.2 deg):
    # the next keyframe's first packet crosses it and completes the frame
    per_turn = math.floor(stream.sequences_per_turn / stream.per_packet)
    # whole turns from the cut (the stream's phase), one kept every spacing_m but at
    # least one a JUMP_S (a longer silence of the sensor is a clock leap to the
    # decoder); the first a pose interval after the first pose, the last two turns
    # before the last
    step = min(p.spacing_m / rotation_m, math.floor(JUMP_S / period_s))
    last_turn = (t_log[-1] - t0) / period_s - 2.0
    n_turns = np.arange(math.ceil(2 * dt / period_s), last_turn, step)
    pose_span = _truth_between(plant, path, p.speed_mps, t0)
    udp = _Pacer(udp_to) if udp_to is not None else None
    points = packets = 0
    pcap_path = out / "lidar.pcap"
    try:
        with PcapWriter(pcap_path) as pcap:
            for k, turn in enumerate(np.round(n_turns).astype(int)):
                # from the first whole packet after the cut, so a turn is one frame
                first = math.ceil(turn * period_s / packet_s - 1e-9)
                firings = stream.packets(first, per_turn)
                t_k = float(firings.time_unix.min())
                t_end = float(firings.time_unix.max())
                ranges, _kind = cast_turn(lidar, scene, firings, pose_span(t_k, t_end))
                data = stream.encode(firings, ranges)
                position = position_packet_for(t_k, *SITE_LAT_LON_DEG)
                pcap.write(t_k, "position", position)
                starts = firings.time_unix.reshape(firings.packets, -1).min(axis=1)
                for t_p, payload in zip(starts, data, strict=True):
                    pcap.write(float(t_p), "data", payload)
                publish_until(t_end)  # the poses reach the mapper before the packets
                if udp is not None:
                    udp.send([("position", position), *(("data", d) for d in data)], period_s)
                points += int(np.isfinite(ranges).sum())
                packets += len(data)
                if k % max(1, len(n_turns) // 10) == 0:
                    say(
                        f"survey turn {k + 1}/{len(n_turns)}: {int(np.isfinite(ranges).sum())} "
                        "returns"
                    )
        publish_until(t_log[-1])
    finally:
        if udp is not None:
            udp.close()
    poses = write_tum(out / "poses.tum", t_log, xyz_log, att_log)
    return {
        "scans": len(n_turns),
        "points": points,
        "packets": packets,
        "loop_length_m": round(path.length_m, 2),
        "pcap": str(pcap_path),
        "pcap_bytes": pcap_path.stat().st_size,
        "poses": str(poses),
        "udp_sent": udp.sent if udp is not None else 0,
    }

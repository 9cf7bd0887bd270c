"""The guard's time per LiDAR frame, from the VLP-32C's packets (`turner perf guard`).

Frames of the demo plant cast with the VLP-32C's own firings (sim/lidar.py's
``Vlp32cParams``: 32 lasers, about 1808 sequences a turn at 600 rpm, 57 856
rays) from poses along windrow 2's crest, the machine turning it, dust from
the drum, a person in the path in every third frame (never two frames in a
row, so the two-frame confirmation keeps them unconfirmed: the verdicts stay
CLEAR, the cells are still found and checked). Each frame is encoded to its
data packets (and the position packet once a second) by the bench's sensor
(sim/velodyne.py) once, before any timing. Then, frame by frame and
interleaved (A B C A B C ...), so a VM pause or a busy neighbour shows in
all three:

* A, **decode** (the floor): the frame's packets through the decoder the guard
  uses (sensing/velodyne's ``Vlp32cDecoder``: the checks, the order, velodyne-
  decoder) on a stream of its own;
* B, **decode + judge**: the same packets through a second decoder, and the
  frame it completes through what `turner guard` does per frame
  (``GuardNode.on_frame``: sensor -> body, the field, the detector with its
  memory); ``judge`` is B's on_frame part alone;
* C, the empty loop (``empty``).

Wall-clock times (what the period is about) and, for A and B, this thread's
CPU time (``*_cpu``: the work without the waits for a CPU that the other
processes on the host cause).

Prints p50/p99/max in milliseconds of each, the returns and packets per
frame, the p99 of B as a share of the LiDAR period and the verdicts; the
``dual`` section does the same in dual return (two returns a firing: twice
the returns), ``open_yard`` under the open sky (about half the firings
return), unless left out.
"""

from __future__ import annotations

import functools
import math
import os
import time

import numpy as np

T0_UNIX = 1_798_156_800.0  # 2026-12-25 00:00 UTC: the packets' hour and date
HALL = (80.0, 60.0, 10.0)  # m: a roof and walls round the machine (length, width, height)


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {
        "n": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "max_ms": round(float(a.max()), 3),
    }


class _Packets:
    """The bench sensor's sender, collecting the payloads instead of sending them."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []

    def send(self, kind: str, payload: bytes, t_unix: float) -> None:
        self.items.append((kind, bytes(payload)))

    def take(self) -> list[tuple[str, bytes]]:
        items, self.items = self.items, []
        return items

    def close(self) -> None:
        pass


@functools.cache
def _demo_plant():
    """The demo plant and its scene (the BVH: 1-2 s), once per process."""
    from sim.lidar import Scene
    from sim.plants import generate

    plant = generate(1, "demo")
    return plant, Scene(plant)


def frame_packets(
    ticks: int, return_mode: str, config, hall: bool = True
) -> list[list[tuple[str, bytes]]]:
    """Per 10 Hz tick the packets the bench's VLP-32C sends, cast along
    windrow 2's crest; ``hall``: the plant under a roof (``HALL``), so that
    every firing returns, as in a covered plant: a full frame."""
    from sensing.lidar_mount import Mount
    from sim.guard_scene import PERSON_STANDING
    from sim.lidar import Lidar, MovingObject, Vlp32cParams, box_mesh, pose_on_ground
    from sim.velodyne import Vlp32cSim

    plant, scene = _demo_plant()
    w = plant.windrow(2)
    params = Vlp32cParams(return_mode=return_mode)
    lidar = Lidar(params, mount=Mount.from_config(config.lidar), seed=3)
    sender = _Packets()
    # The head passes the frames' cut just before each tick.
    sim = Vlp32cSim(lidar, scene, sender, phase_unix=T0_UNIX - 0.002)
    rng = np.random.default_rng(5)
    c = w.centreline_m
    length_m, width_m, height_m = HALL
    out = []
    for i in range(ticks):
        k = int(len(c) * (0.1 + 0.6 * i / ticks))
        x, y = c[k]
        tx, ty = c[min(k + 1, len(c) - 1)] - c[max(k - 1, 0)]
        yaw = math.atan2(ty, tx)
        objects = []
        if i % 3 == 1:
            px, py = x + 5.0 * math.cos(yaw), y + 5.0 * math.sin(yaw)
            z = float(plant.surface_height_m(np.array([px]), np.array([py]))[0])
            objects = [MovingObject(PERSON_STANDING, px, py, z, yaw, "person")]
        if hall:
            z0 = float(plant.height_m(np.array([x]), np.array([y]))[0]) - 5.0
            mesh = box_mesh(length_m, width_m, height_m + 5.0)
            objects.append(MovingObject(mesh, x, y, z0, yaw, "hall"))
        pos, att = pose_on_ground(plant, x, y, yaw)
        sim.tick(T0_UNIX + 0.1 * i, pos, att, objects, lambda r: _returns(rng, r, return_mode))
        out.append(sender.take())
    return out


def _returns(rng: np.random.Generator, range_m: np.ndarray, return_mode: str) -> np.ndarray:
    """The ranges the sensor reports: the drum's dust (sim/velodyne.py); in dual
    return every firing's two returns differ (the last 5-10 mm beyond the
    strongest, one or two of the packet's 4 mm units), so the decoder gives
    both: twice the returns, the guard's worst case."""
    from sim.velodyne import dust_ranges

    if return_mode != "dual":
        return dust_ranges(rng, range_m, 40, return_mode)
    strongest = dust_ranges(rng, range_m, 40, "strongest")
    last = np.where(strongest < range_m, range_m, range_m + rng.uniform(0.005, 0.01, range_m.shape))
    return np.stack([last, strongest], axis=-1)


def _feed(decoder, items: list[tuple[str, bytes]], received_unix: float):
    """The tick's packets through the decoder: the frame they complete (or None)."""
    done = None
    for kind, payload in items:
        got = decoder.feed(kind, payload, received_unix)
        if got is not None:
            done = got
    return done


def measure_mode(frames: int, return_mode: str, config, hall: bool = True) -> dict[str, object]:
    """The three phases over ``frames`` frames in one return mode (two ticks
    before them: the first completes no frame, the second's frame warms up)."""
    from dbc.contract import MCU_STATUS_ID
    from guard.node import GuardNode
    from sensing.velodyne.decoder import Vlp32cDecoder

    ticks = frame_packets(frames + 2, return_mode, config, hall)
    node = GuardNode(config)
    node.on_can(MCU_STATUS_ID, b"", 0.0)  # nothing valid: the guard sizes the field for full speed
    dec_a, dec_b = Vlp32cDecoder(), Vlp32cDecoder()
    decode_ms, total_ms, judge_ms, empty_ms = [], [], [], []
    decode_cpu_ms, total_cpu_ms = [], []
    returns, packets = [], []
    verdicts: dict[str, int] = {}
    clock, cpu = time.perf_counter, time.thread_time
    for i, items in enumerate(ticks):
        t_rx = T0_UNIX + 0.1 * i + 0.001
        t0, c0 = clock(), cpu()
        frame_a = _feed(dec_a, items, t_rx)
        t_a, c_a = clock() - t0, cpu() - c0
        t0, c0 = clock(), cpu()
        frame_b = _feed(dec_b, items, t_rx)
        fv = dt = None
        if frame_b is not None:
            fv, dt = node.on_frame(frame_b.counter, frame_b.points_sensor_m, 0.1 * i)
        t_b, c_b = clock() - t0, cpu() - c0
        t0 = clock()
        _ = (i, items, t_rx)
        t_c = clock() - t0
        if frame_a is None or frame_b is None or frame_b.counter == 0:
            continue  # no frame yet, or the first (warming up)
        decode_ms.append(t_a * 1e3)
        total_ms.append(t_b * 1e3)
        judge_ms.append(dt * 1e3)
        empty_ms.append(t_c * 1e3)
        decode_cpu_ms.append(c_a * 1e3)
        total_cpu_ms.append(c_b * 1e3)
        returns.append(len(frame_b.points_sensor_m))
        packets.append(frame_b.packets)
        verdicts[fv.verdict.name] = verdicts.get(fv.verdict.name, 0) + 1
    if len(total_ms) < frames - 1:
        raise RuntimeError(f"only {len(total_ms)} of {frames} frames were decoded")
    period_ms = config.guard.frame_period_s * 1e3
    total = _stats(total_ms)
    return {
        "scene": "hall" if hall else "open yard",
        "return_mode": dec_b.return_mode,
        "model": dec_b.model,
        "frames": len(total_ms),
        "returns_per_frame": int(np.mean(returns)),
        "returns_per_frame_max": int(np.max(returns)),
        "packets_per_frame": round(float(np.mean(packets)), 1),
        "decode_judge": total,
        "decode": _stats(decode_ms),
        "judge": _stats(judge_ms),
        "empty": _stats(empty_ms),
        # This thread's CPU time (not the time it waited for a CPU): the work itself.
        "decode_judge_cpu": _stats(total_cpu_ms),
        "decode_cpu": _stats(decode_cpu_ms),
        "p99_share_of_lidar_period": round(total["p99_ms"] / period_ms, 4),
        "verdicts": verdicts,
        "input": dec_b.counters.as_dict(),
    }


def measure(
    frames: int = 200, return_mode: str = "strongest", dual: bool = True, open_yard: bool = True
) -> dict[str, object]:
    """The guard's time per frame from packets over ``frames`` (>= 10) full
    frames (the hall), with the decode as its floor; the same in dual return
    (``dual``) and under the open sky (``open_yard``: fewer returns)."""
    from siteconf.config import SiteConfig

    if frames < 10:
        raise ValueError(f"frames must be >= 10, got {frames}")
    cfg = SiteConfig()
    load_before = os.getloadavg()[0]
    out: dict[str, object] = {
        "benchmark": "guard",
        "sensor": "VLP-32C packets (velodyne-decoder)",
        "lidar_period_ms": cfg.guard.frame_period_s * 1e3,
        **measure_mode(frames, return_mode, cfg),
    }
    if dual and return_mode != "dual":
        out["dual"] = measure_mode(frames, "dual", cfg)
    if open_yard:
        out["open_yard"] = measure_mode(frames, return_mode, cfg, hall=False)
    out["load_average"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    return out

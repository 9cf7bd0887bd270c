"""Detection's runtime and peak memory at 1, 5 and 20 M points (`turner perf windrows`).

For each size a generated plant (sim/plants.py, ``blocks`` layout: six
windrows, two blocks, clutter; ``tapered`` for the tapered ends) is sampled
to that many points and written as a PLY in a child process; then ``turner
windrows detect`` runs on it as its own process, exactly as an operator
would run it, timed by the wall clock (start-up included) and measured by
the kernel: its peak resident memory (``os.wait4``'s ``ru_maxrss`` of that
one child). Each run carries the detection's per-stage table (wall and CPU
seconds, from the GeoJSON's ``detection`` member: read, origin, ground,
voxels, dbscan, shape, assign, ridges); start-up is the rest of the wall
time. The biggest size runs ``repeat`` times. A baseline child (the command
on a tiny cloud) gives the fixed cost of starting Python. The target: 20 M
points in at most 8 s and 1 GiB on this 2-core machine.

``anchor``: the paper's recipe done naively with open3d (RANSAC ground
plane, then DBSCAN on every remaining point: ``anchor_child``) as its own
process on the same clouds, at the sizes given (it needs gigabytes where
detection needs a few hundred megabytes), with the throughput and memory
ratios beside detection's at the same size.

``live``: the live mapper (nav/windrows/live.py) fed VLP-32C-sized frames
(32 beams x 1800 columns, about 57 600 rays a rotation) ray-cast on a plant
along the survey loop: the returns per second it sustains on one core
(process time) against the sensor's 576 000 a second.

Progress goes to stderr; ``--json`` keeps stdout to the JSON:

    {"runs": [{"points": N, "seconds": S, "peak_rss_gib": G, "windrows": K,
               "stage_seconds": {...}, "stage_cpu_seconds": {...}, ...}, ...],
     "anchor": [...], "live_mapping": {...}}
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SIZES = (1_000_000, 5_000_000, 20_000_000)
LIMIT_SECONDS = 8.0
LIMIT_GIB = 1.0
VLP32C_RETURNS_PER_S = 576_000  # single-return mode
LIVE_GOAL = 1.5  # times the sensor's rate, on one core


def _child(args: list[str], log: Path) -> tuple[int, float, float]:
    """(exit code, wall seconds, peak RSS in GiB) of one `turner` process."""
    with open(log, "wb") as fh:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "turner", *args], stdout=fh, stderr=subprocess.STDOUT
        )
        _pid, status, usage = os.wait4(proc.pid, 0)
        seconds = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, seconds, usage.ru_maxrss / 1024.0**2  # KiB -> GiB


def _generate(layout: str, seed: int, n: int, path: Path) -> int:
    """Write the cloud in a child process (so this one stays small); its point count."""
    code = (
        "import sys; from sim.plants import generate, sample_cloud; "
        "from sensing.cloud_io import write_cloud; "
        f"c = sample_cloud(generate({seed}, {layout!r}), n_points={n}, seed={seed}); "
        f"write_cloud({str(path)!r}, c); print(len(c))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1])


def _ply_points(path: Path) -> int | None:
    """The vertex count in a PLY's header (None if it has none)."""
    with open(path, "rb") as fh:
        head = fh.read(4096).split(b"end_header")[0].decode("ascii", "replace")
    for line in head.splitlines():
        if line.startswith("element vertex "):
            return int(line.split()[2])
    return None


def _stages(detection: dict) -> tuple[dict, dict]:
    wall = {k[:-2]: v for k, v in detection.items() if k.endswith("_s") and "_cpu" not in k}
    cpu = {k[:-6]: v for k, v in detection.items() if k.endswith("_cpu_s")}
    return wall, cpu


def measure(
    sizes: list[int],
    layout: str = "blocks",
    seed: int = 0,
    keep: str | None = None,
    repeat: int = 1,
    anchor: list[int] | None = None,
    live: bool = False,
) -> dict[str, Any]:
    """Detection on a cloud of each size (>= 10000 points), with the baseline
    child; the biggest size ``repeat`` times; the anchor at the sizes in
    ``anchor``; the live mapper's rate if ``live``."""
    if not sizes or min(sizes) < 10_000:
        raise ValueError("sizes of at least 10000 points")
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="perf-windrows-"))
    work.mkdir(parents=True, exist_ok=True)

    def say(msg: str) -> None:
        print(f"perf windrows: {msg}", file=sys.stderr, flush=True)

    from sim.plants import generate

    truth_count = len(generate(seed, layout).windrows)
    say(f"baseline: the command on a tiny cloud ({work})")
    tiny = work / "tiny.ply"
    _generate(layout, seed, 200_000, tiny)
    rc, base_s, base_gib = _child(
        ["windrows", "detect", str(tiny), "--out", str(work / "tiny.geojson"), "--quiet"],
        work / "tiny.log",
    )
    runs = []
    anchors = []
    anchor = sorted(anchor or [])
    for n in sorted(set(sizes) | set(anchor)):
        cloud = work / f"cloud-{n}.ply"
        say(f"{n:,} points: generating the cloud")
        t0 = time.perf_counter()
        made = _ply_points(cloud) if keep and cloud.exists() else None  # kept from a run before
        if made is None:
            made = _generate(layout, seed, n, cloud)
        gen_s = time.perf_counter() - t0
        size_mb = cloud.stat().st_size / 1e6
        times = repeat if n == max(sizes) else 1
        for k in range(times if n in sizes else 0):
            say(
                f"{made:,} points: detecting, run {k + 1}/{times} "
                f"(generated in {gen_s:.0f} s, {size_mb:.0f} MB)"
            )
            out = work / f"windrows-{n}.geojson"
            out.unlink(missing_ok=True)
            rc, seconds, gib = _child(
                ["windrows", "detect", str(cloud), "--out", str(out), "--quiet"],
                work / f"detect-{n}-{k}.log",
            )
            data = json.loads(out.read_text()) if rc == 0 and out.exists() else {}
            found = len(data["features"]) if data else None
            wall, cpu = _stages(data.get("detection", {}))
            row = {
                "points": made,
                "run": k + 1,
                "seconds": round(seconds, 2),
                "peak_rss_gib": round(gib, 3),
                "exit_code": rc,
                "windrows": found,
                "windrows_truth": truth_count,
                "stage_seconds": wall,
                "stage_cpu_seconds": cpu,
                "startup_and_write_seconds": round(seconds - sum(wall.values()), 2),
                "baseline_seconds": round(base_s, 2),
                "baseline_peak_rss_gib": round(base_gib, 3),
                "within_limits": bool(rc == 0 and seconds <= LIMIT_SECONDS and gib <= LIMIT_GIB)
                if n >= 20_000_000
                else None,
            }
            runs.append(row)
            say(
                f"{made:,} points: {seconds:.1f} s, peak {gib:.2f} GiB, "
                f"{found}/{truth_count} windrows"
            )
        if n in anchor:
            say(f"{made:,} points: the anchor (open3d RANSAC plane + DBSCAN on every point)")
            anchors.append(_anchor(cloud, made, work, runs))
            say(f"{made:,} points: anchor {anchors[-1]}")
        if not keep:
            cloud.unlink(missing_ok=True)
    result = {
        "benchmark": "windrows",
        "layout": layout,
        "seed": seed,
        "cpus": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "limits": {"seconds": LIMIT_SECONDS, "peak_rss_gib": LIMIT_GIB, "at_points": 20_000_000},
        "runs": runs,
    }
    if anchors:
        result["anchor"] = anchors
    if live:
        say("live mapping: VLP-32C frames into the voxel map")
        result["live_mapping"] = _live_child(seed)
    return result


def _anchor(cloud: Path, made: int, work: Path, runs: list[dict]) -> dict[str, Any]:
    code = (
        "import sys, json; from benchmarks.windrows import anchor_child; "
        f"print(json.dumps(anchor_child({str(cloud)!r})))"
    )
    log = work / f"anchor-{made}.log"
    with open(log, "wb") as fh:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=fh, stderr=subprocess.STDOUT)
        _pid, status, usage = os.wait4(proc.pid, 0)
        seconds = time.perf_counter() - t0
    rc = os.waitstatus_to_exitcode(status)
    gib = usage.ru_maxrss / 1024.0**2
    out: dict[str, Any] = {
        "points": made,
        "seconds": round(seconds, 2),
        "peak_rss_gib": round(gib, 3),
    }
    out["exit_code"] = rc
    if rc == 0:
        out.update(json.loads(log.read_text().strip().splitlines()[-1]))
    ours = [r for r in runs if r["points"] == made and r["exit_code"] == 0]
    if ours and rc == 0:
        best = min(ours, key=lambda r: r["seconds"])
        out["detect_seconds"] = best["seconds"]
        out["detect_peak_rss_gib"] = best["peak_rss_gib"]
        out["throughput_ratio"] = round(
            seconds / best["seconds"], 1
        )  # detect's points/s over the anchor's
        out["memory_ratio"] = round(
            gib / best["peak_rss_gib"], 1
        )  # the anchor's peak over detect's
    return out


def anchor_child(path: str) -> dict[str, Any]:
    """The paper's recipe done naively with open3d: read, one RANSAC ground
    plane, DBSCAN on every remaining point. Clusters only: no windrow, no
    ridge, no end (the timing is what it compares)."""
    import open3d as o3d

    t0 = time.perf_counter()
    pc = o3d.io.read_point_cloud(path)
    t1 = time.perf_counter()
    _plane, inliers = pc.segment_plane(distance_threshold=0.15, ransac_n=3, num_iterations=1000)
    rest = pc.select_by_index(inliers, invert=True)
    t2 = time.perf_counter()
    labels = rest.cluster_dbscan(eps=0.8, min_points=5, print_progress=False)
    t3 = time.perf_counter()
    import numpy as np

    lab = np.asarray(labels)
    return {
        "ground_points": len(inliers),
        "clustered_points": len(lab),
        "clusters": int(lab.max() + 1) if len(lab) else 0,
        "stage_seconds": {
            "read": round(t1 - t0, 2),
            "ransac": round(t2 - t1, 2),
            "dbscan": round(t3 - t2, 2),
        },
    }


def _live_child(seed: int) -> dict[str, Any]:
    code = (
        "import json; from benchmarks.windrows import live_rate; "
        f"print(json.dumps(live_rate({seed})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if out.returncode != 0:
        return {"exit_code": out.returncode, "error": out.stderr.strip().splitlines()[-1:]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def live_rate(seed: int = 1, frames: int = 60, layout: str = "demo") -> dict[str, Any]:
    """Returns per second the live mapper sustains on VLP-32C-sized frames
    (ray-cast beforehand: the casting is the simulator's cost, not the mapper's)."""
    import math

    import numpy as np

    from nav.windrows.live import LiveMap
    from sensing.lidar_mount import Mount
    from sim.lidar import Lidar, LidarParams, Scene, pose_on_ground
    from sim.plants import generate
    from sim.survey import survey_loop

    plant = generate(seed, layout)
    mount = Mount(math.radians(15.0), 0.0, 0.0, (2.2, 0.0, 3.0))
    vlp = LidarParams(beams=32, fov_up_deg=15.0, fov_down_deg=-25.0, columns=1800)
    lidar = Lidar(vlp, mount, seed=seed)
    scene = Scene(plant)
    loop = survey_loop(plant, 4.5, 1.0)
    pick = np.linspace(0, len(loop) - 1, frames).astype(int)
    cast = []
    for x, y, yaw in loop[pick]:
        pos, att = pose_on_ground(plant, x, y, yaw)
        cast.append((lidar.scan(scene, pos, att).points_m.astype(np.float32), pos, att.as_matrix()))
    live = LiveMap(mount, plant.origin_xy, voxel_m=0.1)
    wall0 = time.perf_counter()
    for pts, pos, rot in cast:
        live.add_frame(pts, pos, rot)
    wall = time.perf_counter() - wall0
    st = live.stats
    rate = st.returns / st.seconds
    return {
        "frames": st.frames,
        "rays_per_frame": vlp.beams * vlp.columns,
        "returns": st.returns,
        "returns_used": st.used,
        "voxels": live.voxels,
        "cpu_seconds": round(st.seconds, 3),
        "wall_seconds": round(wall, 3),
        "returns_per_s_cpu": round(rate),
        "returns_per_s_wall": round(st.returns / wall),
        "sensor_returns_per_s": VLP32C_RETURNS_PER_S,
        "times_sensor_rate_cpu": round(rate / VLP32C_RETURNS_PER_S, 2),
        "goal_times": LIVE_GOAL,
    }


# The test plants (tests/test_windrows*.py): layout, seed, points per m^2.
END_PLANTS = (
    ("tapered", 0, 30.0),
    ("tapered", 1, 30.0),
    ("tapered", 2, 15.0),
    ("rows", 1, 20.0),
    ("blocks", 2, 15.0),
    ("demo", 3, 15.0),
)


def end_table(plants=END_PLANTS) -> list[dict[str, Any]]:
    """Per test plant and windrow, the signed error of each end along the true
    ridge (+ beyond the material, - short of it), the end's shape, and the
    ridge's lateral RMS: detection on the plant's sampled cloud, in this process."""
    from nav.windrows.detect import detect
    from sim.plants import generate, sample_cloud
    from tests.windrow_truth import compare

    rows = []
    for layout, seed, density in plants:
        plant = generate(seed, layout)
        det = detect(sample_cloud(plant, points_per_m2=density, seed=seed), in_place=True)
        matches, false = compare(plant.truth(), det.windrows)
        for m in matches:
            w = plant.windrow(m.truth_id)
            rows.append(
                {
                    "plant": plant.name,
                    "points_per_m2": density,
                    "windrow": m.truth_id,
                    "found": m.detected_id is not None,
                    "start_kind": w.ends[0].kind,
                    "start_length_m": round(w.end_reach_m[0], 2),
                    "start_error_m": round(m.start_along_m, 3),
                    "end_kind": w.ends[1].kind,
                    "end_length_m": round(w.end_reach_m[1], 2),
                    "end_error_m": round(m.end_along_m, 3),
                    "lateral_rms_mm": round(m.lateral_rms_m * 1000, 1),
                    "false_windrows": false,
                }
            )
    return rows


def end_errors(plants=END_PLANTS) -> dict[str, Any]:
    """`turner perf windrows --ends`' JSON object: the end table and its worst error."""
    rows = end_table(plants)
    worst = max(max(abs(r["start_error_m"]), abs(r["end_error_m"])) for r in rows)
    return {"end_errors": rows, "worst_m": worst}


def passed(result: dict[str, Any]) -> bool:
    """Every child exited 0 and no size broke its limits."""
    return all(r["exit_code"] == 0 and r["within_limits"] is not False for r in result["runs"])

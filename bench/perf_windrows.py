"""Detection's runtime and peak memory at 1, 5 and 20 M points (`turner perf windrows`).

For each size a generated plant (bench/plants.py, ``blocks`` layout: six
windrows, two blocks, clutter) is sampled to that many points and written as
a PLY in a child process; then ``turner windrows detect`` runs on it as its
own process, exactly as an operator would run it, timed by the wall clock
and measured by the kernel: its peak resident memory (``os.wait4``'s
``ru_maxrss`` of that one child). A baseline child (the same command on a
tiny cloud) in the same run gives the fixed cost of starting Python and
loading open3d, reported beside each size. The target: 20 M points in under
60 s and 4 GiB on this 2-core machine. Progress goes to stderr; ``--json``
keeps stdout to the JSON:

    {"runs": [{"points": N, "seconds": S, "peak_rss_gib": G, "windrows": K, ...}, ...]}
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
LIMIT_SECONDS = 60.0
LIMIT_GIB = 4.0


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
        "import sys; from bench.plants import generate, sample_cloud; "
        "from nav.windrows.cloud_io import write_cloud; "
        f"c = sample_cloud(generate({seed}, {layout!r}), n_points={n}, seed={seed}); "
        f"write_cloud({str(path)!r}, c); print(len(c))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1])


def measure(
    sizes: list[int], layout: str = "blocks", seed: int = 0, keep: str | None = None
) -> dict[str, Any]:
    """Detection on a cloud of each size (>= 10000 points), with the baseline child."""
    if not sizes or min(sizes) < 10_000:
        raise ValueError("sizes of at least 10000 points")
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="perf-windrows-"))
    work.mkdir(parents=True, exist_ok=True)

    def say(msg: str) -> None:
        print(f"perf windrows: {msg}", file=sys.stderr, flush=True)

    from bench.plants import generate

    truth_count = len(generate(seed, layout).windrows)
    say(f"baseline: the command on a tiny cloud ({work})")
    tiny = work / "tiny.ply"
    _generate(layout, seed, 200_000, tiny)
    rc, base_s, base_gib = _child(
        ["windrows", "detect", str(tiny), "--out", str(work / "tiny.geojson"), "--quiet"],
        work / "tiny.log",
    )
    runs = []
    for n in sizes:
        cloud = work / f"cloud-{n}.ply"
        say(f"{n:,} points: generating the cloud")
        t0 = time.perf_counter()
        made = _generate(layout, seed, n, cloud)
        gen_s = time.perf_counter() - t0
        size_mb = cloud.stat().st_size / 1e6
        say(f"{made:,} points: detecting (generated in {gen_s:.0f} s, {size_mb:.0f} MB)")
        out = work / f"windrows-{n}.geojson"
        rc, seconds, gib = _child(
            ["windrows", "detect", str(cloud), "--out", str(out), "--quiet"],
            work / f"detect-{n}.log",
        )
        found = len(json.loads(out.read_text())["features"]) if rc == 0 and out.exists() else None
        stages = json.loads(out.read_text()).get("detection", {}) if found is not None else {}
        row = {
            "points": made,
            "seconds": round(seconds, 2),
            "peak_rss_gib": round(gib, 3),
            "exit_code": rc,
            "windrows": found,
            "windrows_truth": truth_count,
            "baseline_seconds": round(base_s, 2),
            "seconds_over_baseline": round(seconds - base_s, 2),
            "baseline_peak_rss_gib": round(base_gib, 3),
            "stage_seconds": {k[:-2]: v for k, v in stages.items() if k.endswith("_s")},
            "within_limits": bool(rc == 0 and seconds < LIMIT_SECONDS and gib < LIMIT_GIB)
            if n >= 20_000_000
            else None,
        }
        runs.append(row)
        say(f"{made:,} points: {seconds:.1f} s, peak {gib:.2f} GiB, {found}/{truth_count} windrows")
        if not keep:
            cloud.unlink(missing_ok=True)
    result = {
        "benchmark": "windrows",
        "layout": layout,
        "seed": seed,
        "cpus": os.cpu_count(),
        "limits": {"seconds": LIMIT_SECONDS, "peak_rss_gib": LIMIT_GIB, "at_points": 20_000_000},
        "runs": runs,
    }
    return result


def passed(result: dict[str, Any]) -> bool:
    """Every child exited 0 and no size broke its limits."""
    return all(r["exit_code"] == 0 and r["within_limits"] is not False for r in result["runs"])

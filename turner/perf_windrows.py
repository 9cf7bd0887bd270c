"""`turner perf windrows --json`: detection's runtime and peak memory at 1, 5 and 20 M points.

Each size: a generated plant sampled to that many points, then `turner
windrows detect` on it as its own process, timed by the wall clock, its peak
resident memory from the kernel; a baseline child on a tiny cloud in the same
run (benchmarks/windrows.py), each run with the detection's per-stage
table (wall and CPU seconds). The target: 20 M points in at most 8 s and
1 GiB on this 2-core machine, start-up included. ``--anchor`` also runs the
paper's recipe done naively with open3d (RANSAC ground plane, DBSCAN on
every remaining point) on the same clouds at ``--anchor-points`` and
reports the throughput and memory ratios; ``--live`` measures the live
mapper's sustained returns per second against the VLP-32C's 576 000.
Progress goes to stderr; ``--json`` keeps stdout to the JSON. Exit code 1
if a child failed or a limit was broken.

Examples:
  turner perf windrows --points 1000000 --json
  turner perf windrows --repeat 3 --anchor --live --json
"""

from __future__ import annotations

import argparse
import json
import sys

from benchmarks.windrows import SIZES


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--points",
        default=",".join(str(n) for n in SIZES),
        help="comma-separated cloud sizes (default 1M, 5M, 20M)",
    )
    parser.add_argument("--layout", default="blocks", help="plant layout (sim/plants.py)")
    parser.add_argument("--seed", type=int, default=0, help="plant seed")
    parser.add_argument("--keep", metavar="DIR", help="keep the clouds and results in DIR")
    parser.add_argument(
        "--repeat", type=int, default=1, help="runs of the biggest size (default 1)"
    )
    parser.add_argument(
        "--anchor", action="store_true", help="also the naive open3d recipe, with the ratios"
    )
    parser.add_argument(
        "--anchor-points",
        default="1000000",
        help="comma-separated sizes for the anchor (default 1M: it needs GiB per M points)",
    )
    parser.add_argument("--live", action="store_true", help="also the live mapper's rate")
    parser.add_argument(
        "--ends",
        action="store_true",
        help="only the end-error table on the test plants (signed, along the ridge)",
    )
    parser.add_argument("--json", action="store_true", help="JSON only on stdout")


def run(args: argparse.Namespace) -> int:
    from benchmarks.windrows import measure, passed

    try:
        sizes = [int(float(x)) for x in args.points.split(",") if x.strip()]
        anchor = [int(float(x)) for x in args.anchor_points.split(",") if x.strip()]
    except ValueError:
        print(
            "turner perf windrows: --points/--anchor-points: expected numbers, "
            f"got {args.points!r} / {args.anchor_points!r}",
            file=sys.stderr,
        )
        return 2
    if not 1 <= args.repeat <= 10:
        print("turner perf windrows: --repeat: 1..10", file=sys.stderr)
        return 2
    if not sizes or min(sizes) < 10_000:
        print("turner perf windrows: --points: sizes of at least 10000", file=sys.stderr)
        return 2
    if args.ends:
        from benchmarks.windrows import end_errors

        ends = end_errors()
        print(json.dumps(ends, indent=None if args.json else 1))
        found = all(r["found"] for r in ends["end_errors"])
        return 0 if ends["worst_m"] <= 0.3 and found else 1
    result = measure(
        sizes,
        args.layout,
        args.seed,
        args.keep,
        repeat=args.repeat,
        anchor=anchor if args.anchor else None,
        live=args.live,
    )
    print(json.dumps(result, indent=None if args.json else 2))
    return 0 if passed(result) else 1

"""`turner perf windrows --json`: detection's runtime and peak memory at 1, 5 and 20 M points.

Each size: a generated plant sampled to that many points, then `turner
windrows detect` on it as its own process, timed by the wall clock, its peak
resident memory from the kernel; a baseline child on a tiny cloud in the same
run (bench/perf_windrows.py). The target: 20 M points in under 60 s and
4 GiB on this 2-core machine. Progress goes to stderr; ``--json`` keeps
stdout to the JSON. Exit code 1 if a child failed or a limit was broken.

Example:
  turner perf windrows --points 1000000 --json
"""

from __future__ import annotations

import argparse
import json
import sys

from bench.perf_windrows import SIZES


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--points",
        default=",".join(str(n) for n in SIZES),
        help="comma-separated cloud sizes (default 1M, 5M, 20M)",
    )
    parser.add_argument("--layout", default="blocks", help="plant layout (bench/plants.py)")
    parser.add_argument("--seed", type=int, default=0, help="plant seed")
    parser.add_argument("--keep", metavar="DIR", help="keep the clouds and results in DIR")
    parser.add_argument("--json", action="store_true", help="JSON only on stdout")


def run(args: argparse.Namespace) -> int:
    from bench.perf_windrows import measure, passed

    try:
        sizes = [int(float(x)) for x in args.points.split(",") if x.strip()]
    except ValueError:
        print(
            f"turner perf windrows: --points: expected numbers, got {args.points!r}",
            file=sys.stderr,
        )
        return 2
    if not sizes or min(sizes) < 10_000:
        print("turner perf windrows: --points: sizes of at least 10000", file=sys.stderr)
        return 2
    result = measure(sizes, args.layout, args.seed, args.keep)
    print(json.dumps(result, indent=None if args.json else 2))
    return 0 if passed(result) else 1

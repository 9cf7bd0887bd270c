"""`turner perf guard [--frames N] [--json]`: the guard's time per LiDAR frame.

Frames of the demo plant cast from poses along windrow 2's crest go through
what `turner guard` does per frame, interleaved frame by frame with an
empty baseline (benchmarks/guard.py); prints p50/p99/max in milliseconds and
the p99 as a share of the LiDAR period.

Example:
  turner perf guard --frames 200 --json
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=200, help="frames to time (default 200)")
    parser.add_argument("--json", action="store_true", help="JSON only")


def run(args: argparse.Namespace) -> int:
    if args.frames < 10:
        print("turner perf guard: --frames must be >= 10", file=sys.stderr)
        return 2
    from benchmarks.guard import measure

    print(json.dumps(measure(args.frames), indent=None if args.json else 2))
    return 0

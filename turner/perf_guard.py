"""`turner perf guard [--frames N] [--return-mode MODE] [--no-dual] [--json]`.

The guard's time per LiDAR frame, from the VLP-32C's packets.

Frames of the demo plant cast with the VLP-32C's firings along windrow 2's
crest are encoded to the sensor's packets once; then, frame by frame and
interleaved, the packets are decoded alone (the floor) and decoded and
judged as `turner guard` does per frame, beside an empty loop
(benchmarks/guard.py). Prints p50/p99/max in milliseconds of each, returns
and packets per frame, the p99 as a share of the LiDAR period and the
verdicts; in dual return too unless ``--no-dual``.

Example:
  turner perf guard --frames 200 --json
"""

from __future__ import annotations

import argparse
import json
import sys

RETURN_MODES = ("strongest", "last", "dual")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=200, help="frames to time (default 200)")
    parser.add_argument(
        "--return-mode",
        choices=RETURN_MODES,
        default="strongest",
        help="the sensor's return mode of the main figures (default strongest)",
    )
    parser.add_argument("--no-dual", action="store_true", help="leave out the dual-return section")
    parser.add_argument("--json", action="store_true", help="JSON only")


def run(args: argparse.Namespace) -> int:
    if args.frames < 10:
        print("turner perf guard: --frames must be >= 10", file=sys.stderr)
        return 2
    from benchmarks.guard import measure

    out = measure(args.frames, args.return_mode, dual=not args.no_dual)
    print(json.dumps(out, indent=None if args.json else 2))
    return 0

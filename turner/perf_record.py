"""`turner perf record`: the recording's cost to the guard at the VLP-32C's full rate
(benchmarks/record.py): the guard's p99 with and without recording, interleaved, and
the recorder's CPU share of a core.

Example:
  turner perf record --frames 300 --json
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=200, help="frames, A and B (default 200)")
    parser.add_argument("--json", action="store_true", help="JSON only")


def run(args: argparse.Namespace) -> int:
    if args.frames < 10:
        print("turner perf record: --frames must be >= 10", file=sys.stderr)
        return 2
    from benchmarks.record import measure

    print(json.dumps(measure(args.frames), indent=None if args.json else 2))
    return 0

"""`turner perf nav`: EKF predict/update and path-tracker step times, as JSON.

Runs the filter and the tracker on a simulated lemniscate drive; prints
p50/p99/max in microseconds (benchmarks/nav.py). Pure CPU: no bus, no network.

Example:
  turner perf nav --steps 5000 --json
"""

from __future__ import annotations

import argparse
import json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--steps", type=int, default=5000, help="tracker steps at 50 Hz (default 5000)"
    )
    parser.add_argument("--json", action="store_true", help="JSON only")


def run(args: argparse.Namespace) -> int:
    from benchmarks.nav import measure

    print(json.dumps(measure(args.steps), indent=None if args.json else 2))
    return 0

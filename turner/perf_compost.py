"""`turner perf compost --json`: the compost chain's figures: ingest rate into
SQLite and PostgreSQL, the 6-month daily query over a year of 10 turners, and
the PLC scan's jitter with the uplink running against without it
(benchmarks/compost.py has how).

Examples:
  turner perf compost --json
  turner perf compost --only scan --rounds 3             # as turner plc runs
  turner perf compost --only scan --layout thread        # one process
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    parser.add_argument("--ingest-readings", type=int, default=20_000)
    parser.add_argument("--batch", type=int, default=500, help="readings per ingested batch")
    parser.add_argument("--turners", type=int, default=10)
    parser.add_argument("--windrows-per-turner", type=int, default=4)
    parser.add_argument("--readings-per-day", type=int, default=24, help="per windrow and day")
    parser.add_argument("--queries", type=int, default=30, help="repetitions of each query")
    parser.add_argument("--phase-s", type=float, default=10.0, help="length of each scan phase")
    parser.add_argument("--rounds", type=int, default=2, help="without/with pairs of scan phases")
    parser.add_argument("--submit-rate-hz", type=float, default=200.0, help="readings/s submitted")
    parser.add_argument(
        "--no-sender",
        action="store_true",
        help="scan: readings only into the queue (no uplink sending), to split the cost",
    )
    parser.add_argument(
        "--layout",
        choices=("process", "thread"),
        default="process",
        help="scan: process (the communication process, as `turner plc` runs) or thread "
        "(the OPC-UA server and uplink in the scan's process)",
    )
    parser.add_argument(
        "--only", default="ingest,query,scan", help="comma-separated subset of ingest,query,scan"
    )


def run(args: argparse.Namespace) -> int:
    from benchmarks.compost import CompostBenchSettings, measure
    from turner.settings import from_args

    settings = from_args(CompostBenchSettings, args)
    try:
        result = measure(settings)
    except ValueError as err:
        print(f"turner perf compost: {err}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0

"""`turner perf plant --json`: the plant server at plant scale: bulk load (COPY
on PostgreSQL), the plan, a windrow's months view and its hygienisation
record over HTTPS, p50/p95, database size (benchmarks/plant.py has how).

Examples:
  turner perf plant --json                                   # 1e6 on both
  turner perf plant --json --databases postgresql --readings 100000000
  turner perf plant --json --databases sqlite --sqlite-readings 10000000
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    parser.add_argument("--readings", type=int, default=1_000_000, help="on PostgreSQL")
    parser.add_argument("--sqlite-readings", type=int, default=1_000_000, help="on SQLite")
    parser.add_argument("--windrows", type=int, default=100)
    parser.add_argument("--days", type=int, default=1095, help="days of readings")
    parser.add_argument("--requests", type=int, default=50, help="requests of each kind")
    parser.add_argument("--databases", default="postgresql,sqlite")
    parser.add_argument("--chunk", type=int, default=500_000, help="rows per generated chunk")
    parser.add_argument("--pg-url", default="", help="an existing PostgreSQL server (superuser)")
    parser.add_argument("--ingest-batches", type=int, default=10, help="batches of 500 on top")


def run(args: argparse.Namespace) -> int:
    from benchmarks.plant import PlantBenchSettings, measure
    from turner.settings import from_args

    settings = from_args(PlantBenchSettings, args)
    try:
        result = measure(settings)
    except ValueError as err:
        print(f"turner perf plant: {err}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0

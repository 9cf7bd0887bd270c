"""`turner perf metrics`: the scan's jitter while /metrics of the communication process
is scraped at 10 Hz, interleaved with the unscraped scan and the empty task's floor
(benchmarks/metrics.py has how); the target is perf opcua's: p99 within 1.5 x floor,
no overrun while scraped.

Examples:
  turner perf metrics --json
  turner perf metrics --rounds 2 --block-s 3
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    parser.add_argument("--rounds", type=int, default=4, help="rounds of the three phases")
    parser.add_argument("--block-s", type=float, default=5.0, help="length of one phase block")
    parser.add_argument("--settle-s", type=float, default=0.5, help="unmeasured after a switch")
    parser.add_argument("--scrape-hz", type=float, default=10.0, help="scrapes per second")


def run(args: argparse.Namespace) -> int:
    from benchmarks.metrics import human, measure

    result = measure(
        rounds=args.rounds,
        block_s=args.block_s,
        settle_s=args.settle_s,
        scrape_hz=args.scrape_hz,
        config_path=args.config,
        quiet=args.json,
    )
    if not args.json:
        print(human(result), file=sys.stderr)
    print(json.dumps(result, indent=2))
    return 0

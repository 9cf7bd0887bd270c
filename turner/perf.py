"""`turner perf BENCH ...`: benchmarks that print JSON.

Each benchmark's command is its own module (``turner.perf_<name>``, over the
function of its module in benchmarks/, which returns the JSON object), with
``configure(parser)`` and ``run(args) -> int``, imported only when chosen:
`turner perf scan` never loads asyncua. The chosen benchmark parses its own
arguments, so ``turner perf scan --help`` shows that benchmark's options.
"""

from __future__ import annotations

import argparse
import importlib

# name -> (module, one-line help)
BENCHMARKS: dict[str, tuple[str, str]] = {
    "scan": ("turner.perf_scan", "program execution time and scan jitter of the real runtime"),
    "opcua": ("turner.perf_opcua", "OPC-UA write -> program input latency, jitter under writes"),
    "metrics": ("turner.perf_metrics", "scan jitter while /metrics is scraped at 10 Hz"),
    "nav": ("turner.perf_nav", "EKF update and path-tracker step times"),
    "can": (
        "turner.perf_can",
        "cantools encode/decode rates with E2E, bus load at the cycle times",
    ),
    "mpc": ("turner.perf_mpc", "MPC vs path tracker on the simulated closed loop"),
    "compost": (
        "turner.perf_compost",
        "plant server ingest/query on SQLite and PostgreSQL, scan jitter with the uplink",
    ),
    "plant": (
        "turner.perf_plant",
        "plant server at plant scale: bulk COPY, plan, months view, report p50/p95",
    ),
    "windrows": (
        "turner.perf_windrows",
        "windrow detection runtime and peak memory, 1-20 M points",
    ),
    "guard": (
        "turner.perf_guard",
        "protective field guard: decode + judge per VLP-32C frame from packets",
    ),
    "record": (
        "turner.perf_record",
        "recording's cost: the guard's p99 with and without it, the recorder's CPU share",
    ),
}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name, (_module, help_text) in BENCHMARKS.items():
        # No option prefix: every argument after BENCH goes to the benchmark's
        # own parser, which is built only once the benchmark is chosen.
        p = sub.add_parser(name, help=help_text, add_help=False, prefix_chars="\0")
        p.add_argument("bench_args", nargs="*")


def run(args: argparse.Namespace) -> int:
    module_name, help_text = BENCHMARKS[args.bench]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"turner perf {args.bench}", description=help_text)
    module.configure(parser)
    return int(module.run(parser.parse_args(args.bench_args)) or 0)

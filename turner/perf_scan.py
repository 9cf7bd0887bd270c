"""`turner perf scan`: how long the PLC program takes per scan, and how
punctually the real runtime starts its scans.

Two measurements, one JSON object on stdout (progress on stderr):

1. ``program``: the real PLC program (plc.program.TurnerProgram) driven by a
   scripted input sequence that arms, is acknowledged by a stand-in MCU,
   drives in AUTO with varying (V, omega) and drum, disables and re-arms,
   for ``--scans`` scans under a VirtualClock; each ``scan()`` call is timed
   with ``perf_counter_ns``.
2. ``runtime``: the same program and script in the real ScanTask on a
   MonotonicClock at the configured period for ``--duration-s``: jitter
   (actual start - deadline), overruns, and the cycle's execution time.

``platform_baseline`` is the same task with an empty cycle, interleaved with
the runtime in blocks of about ``--block-s`` (floor, runtime, floor, runtime,
... in one ScanTask): the jitter the machine itself gives (a virtual
machine's vCPU pauses show up there) at the same minutes as the runtime's;
``ratio_to_floor`` is the runtime's jitter p99 over the floor's.

The runtime's ``exec_us`` covers the whole cycle: the scripted input update
and the program's scan, as a host's cycle covers reading inputs and writing
outputs.

Examples:
  turner perf scan --json
  turner perf scan --duration-s 20 --baseline-s 10 --rt-priority 20 --json
"""

from __future__ import annotations

import argparse
import json
import sys

from plc.config import ConfigError, load_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    parser.add_argument("--scans", type=int, default=20_000, help="program scans timed (virtual)")
    parser.add_argument(
        "--duration-s", type=float, default=60.0, help="real-time run of the runtime (s)"
    )
    parser.add_argument(
        "--baseline-s",
        type=float,
        default=10.0,
        help="empty-cycle floor in all, interleaved with the runtime (0: none)",
    )
    parser.add_argument(
        "--program",
        choices=("auto", "real", "stand-in"),
        default="auto",
        help="auto: the real program if plc.program imports, else a stand-in",
    )
    parser.add_argument(
        "--spin-us",
        type=float,
        default=None,
        help="MonotonicClock final busy-wait before each deadline (default: the clock's)",
    )
    parser.add_argument(
        "--switch-interval-s",
        type=float,
        default=None,
        help="sys.setswitchinterval (default: config runtime.switch_interval_s)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the scan thread (0: normal scheduling)",
    )
    parser.add_argument(
        "--block-s",
        type=float,
        default=5.0,
        help="interleave: the floor and the runtime alternate in blocks of about this length",
    )
    parser.add_argument(
        "--gil-load", action="store_true", help="a thread decoding CAN frames without pause"
    )


def run(args: argparse.Namespace) -> int:
    from benchmarks.scan import measure, print_table

    try:
        config = load_config(args.config)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    if args.scans < 1 or not args.duration_s > 0 or args.baseline_s < 0:
        print("perf scan: --scans and --duration-s must be > 0, --baseline-s >= 0", file=sys.stderr)
        return 2
    result = measure(
        config,
        scans=args.scans,
        duration_s=args.duration_s,
        baseline_s=args.baseline_s,
        program=args.program,
        spin_us=args.spin_us,
        switch_interval_s=args.switch_interval_s,
        rt_priority=args.rt_priority,
        block_s=args.block_s,
        gil_load=args.gil_load,
    )
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)
    runtime = result["runtime"]
    if runtime["cycle_errors"]:
        print(f"perf scan: the cycle raised: {runtime.get('last_error')}", file=sys.stderr)
        return 1
    return 0

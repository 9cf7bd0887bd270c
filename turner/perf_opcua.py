"""`turner perf opcua`: OPC-UA command -> program input latency, and the scan's
jitter while navigation commands at 50 Hz and a second client storms the
server, interleaved with the empty task's floor (benchmarks/opcua.py has how).

Examples:
  turner perf opcua --json
  turner perf opcua --layout thread --rt-priority 0 --no-gc-freeze   # one process
"""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    parser.add_argument(
        "--layout",
        choices=("process", "thread"),
        default="process",
        help="process: OPC-UA in the communication process, as `turner plc` runs it; "
        "thread: the gateway in the scan's process (the single-process layout)",
    )
    parser.add_argument("--rounds", type=int, default=4, help="rounds of the four phases")
    parser.add_argument("--block-s", type=float, default=5.0, help="length of one phase block")
    parser.add_argument(
        "--settle-s", type=float, default=0.5, help="unmeasured time after each switch"
    )
    parser.add_argument(
        "--scan-cpu",
        type=int,
        default=None,
        help="pin the scan thread to a CPU (default: comm.scan_cpu of the configuration)",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        help="SCHED_FIFO for the scan (default: runtime.rt_priority, as `turner plc`; 0: none)",
    )
    parser.add_argument(
        "--comm-rt-priority",
        type=int,
        default=None,
        help="SCHED_FIFO for the communication process (layout process; default: comm.rt_priority)",
    )
    parser.add_argument(
        "--nav-rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO for the navigation client (it stands for another computer; "
        "the storm client never gets it)",
    )
    parser.add_argument(
        "--gc-freeze",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="gc.collect() + gc.freeze() before the scan (default: comm.gc_freeze)",
    )
    parser.add_argument("--rate-hz", type=float, default=50.0, help="navigation write rate")
    parser.add_argument(
        "--rate-limit",
        type=float,
        default=None,
        help="per-connection message rate limit of the server (default: the gateway's; 0: none)",
    )
    parser.add_argument("--storm-inflight", type=int, default=4, help="storm requests in flight")
    parser.add_argument(
        "--switch-interval-s",
        type=float,
        default=None,
        help="sys.setswitchinterval (default: config runtime.switch_interval_s)",
    )


def run(args: argparse.Namespace) -> int:
    from benchmarks.opcua import OpcuaBenchSettings, human, measure
    from turner.settings import from_args

    settings = from_args(OpcuaBenchSettings, args)
    result = measure(settings)
    if not args.json:
        print(human(result), file=sys.stderr)
    print(json.dumps(result, indent=2))
    return 0

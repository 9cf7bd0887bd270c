"""`turner perf can`: CAN codec rates, the bus load of the DBC, the link's scan cost.

Prints one JSON object (``--json``) or a short table (benchmarks/can.py):
cantools encode/decode rates with E2E, the worst-case bus load per message
at its DBC cycle time against the 30 % budget (exit status 1 if over), what
the CAN link costs the scan thread, and the link's reaction times to bad
frames, a flood of unknown IDs and a killed hub (``--no-hub`` skips it).

Example:
  turner perf can --json
"""

from __future__ import annotations

import argparse
import json

from dbc.contract import BITRATE_BPS


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.add_argument(
        "--frames", type=int, default=20_000, help="frames per codec measurement (default 20000)"
    )
    parser.add_argument(
        "--scans", type=int, default=3_000, help="scans for the scan-side cost (default 3000)"
    )
    parser.add_argument(
        "--bitrate", type=int, default=BITRATE_BPS, help="bus bitrate in bit/s (default 500000)"
    )
    parser.add_argument("--no-hub", action="store_true", help="skip the hub-death measurement")


def run(args: argparse.Namespace) -> int:
    from benchmarks.can import measure

    report = measure(args.frames, args.scans, args.bitrate, hub=not args.no_hub)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        load = report["bus_load"]
        for name, row in report["codec"].items():
            print(
                f"{name:18s} encode+E2E {row['encode_e2e_frames_per_s']:>8,} frames/s   "
                f"decode+E2E {row['decode_e2e_frames_per_s']:>8,} frames/s"
            )
        for name, row in load["per_message"].items():
            print(f"{name:18s} {row['cycle_ms']:>5} ms  DLC {row['dlc']}  {row['load_pct']:6.3f} %")
        print(
            f"bus load total {load['total_pct']:.2f} % of {load['bitrate_bps']} bit/s "
            f"(budget {load['budget_pct']:.0f} %)"
        )
        side = report["scan_side_us"]
        print(
            f"scan side: transmit p99 {side['transmit']['p99']} us, "
            f"update_inputs p99 {side['update_inputs']['p99']} us"
        )
    return 0 if report["bus_load"]["within_budget"] else 1

"""`turner perf mpc`: the MPC (nav/mpc.py) against the Stanley path tracker, as JSON.

Both controllers drive the same closed-loop simulation (benchmarks/mpc.py:
the plant, a 30 ms dead time, the true pose or the EKF's estimate) on the
paper's circle and lemniscate, in the scenarios nominal, offset, slip and
sensors; per run the cross-track error, the oscillation metrics, the
controller's step time and the PLC check of every command.

Examples:
  turner perf mpc --json
  turner perf mpc --paths circle --scenarios nominal,slip --controllers mpc
"""

from __future__ import annotations

import argparse
import json

from benchmarks.mpc import PATHS, SCENARIOS, format_table, measure
from nav.controller import CONTROLLERS
from nav.mpc import MpcParams


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--paths", default="circle,lemniscate", help="comma list: circle, lemniscate"
    )
    parser.add_argument(
        "--scenarios", default=",".join(SCENARIOS), help=f"comma list: {', '.join(SCENARIOS)}"
    )
    parser.add_argument(
        "--controllers", default=",".join(CONTROLLERS), help=f"comma list: {', '.join(CONTROLLERS)}"
    )
    parser.add_argument("--tracker-hz", type=float, default=50.0, help="tracker rate (50)")
    parser.add_argument("--mpc-hz", type=float, default=20.0, help="MPC rate (20)")
    parser.add_argument("--horizon", type=int, default=None, help="MPC horizon steps (20)")
    parser.add_argument("--seed", type=int, default=11, help="sensor noise seed")
    parser.add_argument("--json", action="store_true", help="JSON only, one line")


def run(args: argparse.Namespace) -> int:
    paths = [p.strip() for p in args.paths.split(",") if p.strip()]
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    for p in paths:
        if p not in PATHS:
            raise SystemExit(f"--paths: unknown path {p!r} (choose from {', '.join(PATHS)})")
    for s in scenarios:
        if s not in SCENARIOS:
            raise SystemExit(f"--scenarios: unknown {s!r} (choose from {', '.join(SCENARIOS)})")
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    for c in controllers:
        if c not in CONTROLLERS:
            raise SystemExit(f"--controllers: unknown {c!r} (choose from {', '.join(CONTROLLERS)})")
    mpc = MpcParams() if args.horizon is None else MpcParams(horizon_steps=args.horizon)
    result = measure(paths, scenarios, args.tracker_hz, args.mpc_hz, mpc, args.seed, controllers)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(result["runs"]))
        print(json.dumps(result, indent=2))
    return 0

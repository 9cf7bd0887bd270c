"""`turner gnss-model [--out DIR]`: plot the GNSS error model beside its published figures."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        metavar="DIR",
        help="folder for gnss_model.png and gnss_model.json (default: results/<date>)",
    )
    parser.add_argument("--minutes", type=float, default=10.0, help="length of the series (10)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the series (1)")
    parser.add_argument(
        "--scenario",
        metavar="NAME",
        help="take the GNSS error parameters from this scenario's [sensors] table",
    )


def run(args: argparse.Namespace) -> int:
    if not 1.0 <= args.minutes <= 120.0:
        print("turner gnss-model: --minutes must be in 1..120", file=sys.stderr)
        return 2
    from bench.analysis.gnss_plot import make_figure

    params = None
    if args.scenario:
        from bench.scenario import ScenarioError, load_scenario

        try:
            params = load_scenario(args.scenario).sensors.gnss_error_params()
        except (ScenarioError, ValueError) as err:
            print(f"turner gnss-model: {err}", file=sys.stderr)
            return 2
    out = Path(args.out or Path("results") / time.strftime("%Y-%m-%d"))
    stats = make_figure(out, params, args.minutes, args.seed)
    print(json.dumps({k: stats[k] for k in stats if k != "params"}, indent=2))
    print(f"plot: {(out / 'gnss_model.png').resolve()}")
    return 0

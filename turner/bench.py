"""`turner bench SCENARIO [--out DIR]` and `turner bench faults [--out DIR]`.

A scenario run starts the whole stack as real processes (bench/stack.py),
replays the scenario's command script through `turner nav` over OPC-UA
(an open-loop run) or lets navigation follow the path on the simulated
sensors (a closed-loop run: ``driver = "follower"``, the sensors' world
from the scenario's ``[sensors]`` table, written to ``sensors.toml`` for
the MCU simulator and navigation), performs the scenario's events at their
times (maintenance switch, e-stop, kills, MCU fault injections, operator
actions), disables at the end, stops everything, and writes the run folder:
every process's log, the bus log, the truth CSV, summary.json (with
``"loop": "closed" | "open"`` and, closed, ``"sensors": "realistic" |
"ideal"``) and the plots.

Examples:
  turner bench --list                     # the scenarios with their descriptions
  turner bench circle --out runs/circle   # one closed-loop run
  turner bench faults --only nav_killed,mcu_silent
  turner bench windrow --windrows 2,4
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bench import runner


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        help="a shipped scenario name (circle, lemniscate, circle_ideal, circle_replay, "
        "maintenance, ...: `turner bench --list`), a scenario file, 'faults' for the fault "
        "campaign, 'windrow' for scenario 3, 'guard_person', 'guard_loader', 'guard_hidden' "
        "for the protective field or 'compost' for the compost season",
    )
    parser.add_argument("--out", metavar="DIR", help="run folder (default: runs/<name>-<time>)")
    parser.add_argument(
        "--only", metavar="NAMES", help="faults: comma-separated subset of fault names"
    )
    parser.add_argument(
        "--list",
        action="store_true",
        help="list the scenarios with their descriptions (with 'faults': the faults) and exit",
    )
    parser.add_argument(
        "--can-interface",
        help="use this existing bus instead of a loopback hub "
        "(e.g. socketcan), with --can-channel (e.g. vcan0)",
    )
    parser.add_argument("--can-channel", default="vcan0", help="channel with --can-interface")
    parser.add_argument(
        "--pki-dir",
        metavar="DIR",
        help="certificates and users made earlier by `turner certs --pki-dir DIR` "
        "(default: made in the run folder; slow under an emulated CPU)",
    )
    parser.add_argument("--days", type=int, default=150, help="compost: days of the season")
    parser.add_argument("--windrow-count", type=int, default=4, help="compost: number of windrows")
    parser.add_argument("--database", help="compost: plant server database URL (default SQLite)")
    parser.add_argument(
        "--serve", action="store_true", help="compost: keep serving the page at the end"
    )
    _configure_windrow(parser)


def _configure_windrow(parser: argparse.ArgumentParser) -> None:
    """The windrow scenario's options (added to `turner bench`)."""
    g = parser.add_argument_group("windrow (scenario 3)")
    g.add_argument("--windrows", metavar="IDS", help="windrow: the windrows to turn, e.g. 2,4")
    g.add_argument(
        "--layout", default="demo", help="windrow: plant layout (demo, rows, blocks, short)"
    )
    g.add_argument("--seed", type=int, default=1, help="windrow: plant seed")
    g.add_argument(
        "--order", choices=("given", "optimal"), default="given", help="windrow: route order"
    )
    g.add_argument("--map", metavar="CLOUD", help="windrow: use this map instead of surveying")
    g.add_argument("--no-park", action="store_true", help="windrow: end after the last windrow")
    g.add_argument(
        "--survey-spacing-m", type=float, default=1.0, help="windrow: one scan per this much travel"
    )
    g.add_argument("--config", metavar="FILE", help="windrow: turner TOML configuration")
    g.add_argument(
        "--guard",
        nargs="?",
        const="none",
        default=None,
        metavar="SCRIPT",
        help="windrow: run the protective field guard (live LiDAR; SCRIPT: moving objects)",
    )


def _windrow_settings(args: argparse.Namespace):  # -> bench.windrow.WindrowSettings
    from bench.windrow import WindrowSettings
    from turner.settings import from_args

    return from_args(WindrowSettings, args)


def run(args: argparse.Namespace) -> int:
    if args.scenario is None or (args.list and args.scenario != "faults"):
        if args.list and args.scenario is None:
            print(runner.list_scenarios())
            return 0
        if args.list:
            print(
                f"turner bench: --list goes alone (the scenarios) or with 'faults' (its rows), "
                f"not with {args.scenario!r}",
                file=sys.stderr,
            )
        else:
            print(
                "turner bench: name a scenario; `turner bench --list` shows them", file=sys.stderr
            )
        return 2
    if args.scenario == "faults":
        from bench.faults.campaign import run_campaign

        return run_campaign(args)
    if args.scenario == "compost":
        return _run_compost(args)
    if args.scenario in ("guard_person", "guard_loader", "guard_hidden"):  # the protective field
        from bench.guard_bench import run_guard_scenario

        return run_guard_scenario(args.scenario, _windrow_settings(args))
    if args.scenario == "windrow":  # scenario 3: map, detect, plan, turn (bench/windrow.py)
        from bench.windrow import run_windrow

        return run_windrow(_windrow_settings(args))
    from bench.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
        config = scenario.turner_config()
    except (ScenarioError, ValueError) as err:
        print(f"turner bench: {err}", file=sys.stderr)
        return 2
    out = Path(args.out or Path("runs") / time.strftime(f"{scenario.name}-%Y%m%d-%H%M%S"))
    try:
        can_bus = (args.can_interface, args.can_channel) if args.can_interface else None
        summary = runner.run_scenario(scenario, config, out, can_bus, pki_dir=args.pki_dir)
    except KeyboardInterrupt:
        print(f"\ninterrupted; every process stopped; partial run in {out}", file=sys.stderr)
        return 130
    from bench.analysis.report import format_summary

    print(format_summary(summary))
    print(f"run folder: {out.resolve()}")
    for name in sorted(summary.get("plots", {}).values()):
        print(f"  plot: {(out / name).resolve()}")
    return 0 if summary.get("passed", True) else 1


def _run_compost(args: argparse.Namespace) -> int:
    """`turner bench compost`: the compost data season (bench/compost_season.py)."""
    from bench.compost_season import run_season

    if args.days < 1 or args.windrow_count < 1:
        print("turner bench compost: --days and --windrow-count must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out or Path("runs") / time.strftime("compost-%Y%m%d-%H%M%S"))
    try:
        summary = run_season(
            out,
            days=args.days,
            n_windrows=args.windrow_count,
            database=args.database,
            serve=args.serve,
        )
    except KeyboardInterrupt:
        print(f"\ninterrupted; every process stopped; partial run in {out}", file=sys.stderr)
        return 130
    print(f"run folder: {out.resolve()}")
    return 0 if summary["lost"] == 0 and summary["duplicates"] == 0 else 1

"""`turner bench JOB ...`: the hardware-in-loop bench, one subcommand per job.

  turner bench run SCENARIO   a scenario on the whole stack (`turner bench run --list`)
  turner bench windrow        scenario 3: survey, map, detect, plan, turn the windrows
  turner bench guard SCENE    scenario 3 with the protective field and one moving object
  turner bench faults         the fault campaign: a fresh stack per fault, one table
  turner bench compost        a compost season: probe, uplink, plant server and page
  turner bench hmi            the operator's HMI in a browser runs the night's job

Each job's `--help` shows its own options and an example.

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
  turner bench run --list                     # the scenarios with their descriptions
  turner bench run circle --out runs/circle   # one closed-loop run
  turner bench faults --only nav_killed,mcu_silent
  turner bench windrow --windrows 2,4
  turner bench guard person --layout short

The spellings of the single parser before the jobs had their own
(`turner bench circle`, `turner bench --list`, `turner bench guard_person`,
a job given options of another job) still work for one release: each prints
one deprecation line on stderr naming the new spelling.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from bench import runner

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")  # as turner/cli.py's --log-level
GUARD_SCENES = ("person", "loader", "hidden")  # bench/guard_bench.py: guard_<scene>
# The jobs that had a scenario name of the same spelling in the single parser.
OLD_JOB_NAMES = ("faults", "windrow", "compost")


# -- the options, each group once -------------------------------------------------


def _add_out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", help="run folder (default: runs/<name>-<time>)")


def _add_can(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--can-interface",
        help="use this existing bus instead of a loopback hub "
        "(e.g. socketcan), with --can-channel (e.g. vcan0)",
    )
    p.add_argument("--can-channel", default="vcan0", help="channel with --can-interface (vcan0)")


def _add_pki(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--pki-dir",
        metavar="DIR",
        help="certificates and users made earlier by `turner certs --pki-dir DIR` "
        "(default: made in the run folder; slow under an emulated CPU)",
    )


def _add_plant(p: argparse.ArgumentParser, *, windrows_help: str) -> None:
    """Scenario 3's plant, survey and route (bench/windrow.py: WindrowSettings)."""
    p.add_argument("--windrows", metavar="IDS", help=windrows_help)
    p.add_argument(
        "--layout", default="demo", help="plant layout: demo, rows, blocks, short (demo)"
    )
    p.add_argument("--seed", type=int, default=1, help="plant seed (1)")
    p.add_argument(
        "--order", choices=("given", "optimal"), default="given", help="route order (given)"
    )
    p.add_argument("--map", metavar="CLOUD", help="use this map instead of surveying")
    p.add_argument(
        "--survey-spacing-m", type=float, default=1.0, help="one scan per this much travel, m (1.0)"
    )
    p.add_argument("--config", metavar="FILE", help="turner TOML configuration")


def _configure_run(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "scenario",
        nargs="?",
        help="a shipped scenario name (circle, lemniscate, circle_ideal, circle_replay, "
        "maintenance, ...: `turner bench run --list`) or a scenario file",
    )
    p.add_argument(
        "--list", action="store_true", help="list the scenarios with their descriptions and exit"
    )
    _add_out(p)
    _add_can(p)
    _add_pki(p)


def _configure_windrow(p: argparse.ArgumentParser) -> None:
    _add_plant(p, windrows_help="the windrows to turn, e.g. 2,4")
    p.add_argument("--no-park", action="store_true", help="end after the last windrow")
    p.add_argument(
        "--guard",
        nargs="?",
        const="none",
        default=None,
        metavar="SCRIPT",
        help="run the protective field guard (live LiDAR; SCRIPT: moving objects)",
    )
    _add_out(p)
    _add_can(p)


def _configure_guard(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "scene",
        choices=GUARD_SCENES,
        help="person: walks in and stands in the path; loader: a wheel loader crosses the "
        "road; hidden: a person lying beyond the windrow's end",
    )
    _add_plant(p, windrows_help="the windrows to turn (default: 2)")
    _add_out(p)
    _add_can(p)


def _configure_faults(p: argparse.ArgumentParser) -> None:
    p.add_argument("--only", metavar="NAMES", help="comma-separated subset of fault names")
    p.add_argument("--list", action="store_true", help="list the faults and exit")
    _add_out(p)
    _add_can(p)
    _add_pki(p)


def _configure_compost(p: argparse.ArgumentParser) -> None:
    p.add_argument("--days", type=int, default=150, help="days of the season (150)")
    p.add_argument("--windrow-count", type=int, default=4, help="number of windrows (4)")
    p.add_argument("--database", help="plant server database URL (default SQLite)")
    p.add_argument("--serve", action="store_true", help="keep serving the page at the end")
    _add_out(p)


def _configure_planner(p: argparse.ArgumentParser) -> None:
    p.add_argument("--days", type=int, default=150, help="days of the season (150)")
    p.add_argument("--windrow-count", type=int, default=8, help="number of windrows (8)")
    _add_out(p)


# -- the jobs ------------------------------------------------------------------------


def _windrow_settings(args: argparse.Namespace):  # -> bench.windrow.WindrowSettings
    from bench.windrow import WindrowSettings
    from turner.settings import from_args

    return from_args(WindrowSettings, args)


def _run_scenario(args: argparse.Namespace) -> int:
    """`turner bench run SCENARIO`: one scenario on the whole stack (bench/runner.py)."""
    if args.list:
        if args.scenario is not None:
            print(
                f"turner bench run: --list goes alone (the scenarios), not with "
                f"{args.scenario!r}; `turner bench faults --list` names the fault rows",
                file=sys.stderr,
            )
            return 2
        print(runner.list_scenarios())
        return 0
    if args.scenario is None:
        print(
            "turner bench run: name a scenario; `turner bench run --list` shows them",
            file=sys.stderr,
        )
        return 2
    job = _job_of_scenario(args.scenario)
    if job[0] != "run":
        print(
            f"turner bench run: {args.scenario!r} is a job of its own: "
            f"`turner bench {shlex.join(job)} --help`",
            file=sys.stderr,
        )
        return 2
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


def _run_windrow(args: argparse.Namespace) -> int:
    """`turner bench windrow`: scenario 3, map, detect, plan, turn (bench/windrow.py)."""
    from bench.windrow import run_windrow

    return run_windrow(_windrow_settings(args))


def _run_guard(args: argparse.Namespace) -> int:
    """`turner bench guard SCENE`: scenario 3, the guard, one object (bench/guard_bench.py)."""
    from bench.guard_bench import run_guard_scenario

    return run_guard_scenario(f"guard_{args.scene}", _windrow_settings(args))


def _run_faults(args: argparse.Namespace) -> int:
    """`turner bench faults`: the fault campaign (bench/fault_campaign.py)."""
    from bench.faults.campaign import run_campaign

    return run_campaign(args)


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


def _run_planner(args: argparse.Namespace) -> int:
    """`turner bench planner`: the turning planner's season (bench/compost_plan_season.py)."""
    from bench.compost_plan_season import run_planner_season

    if args.days < 1 or args.windrow_count < 1:
        print("turner bench planner: --days and --windrow-count must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out or Path("runs") / time.strftime("planner-%Y%m%d-%H%M%S"))
    summary = run_planner_season(out, days=args.days, n_windrows=args.windrow_count)
    print(json.dumps(summary, indent=2))
    print(f"run folder: {out.resolve()}")
    unexplained = [g for g in summary["gaps_over_the_phase_interval"] if g["why"] == "unexplained"]
    return 0 if not unexplained and summary["schedule_due_but_not_planned"] == 0 else 1


@dataclass(frozen=True)
class Job:
    help: str
    example: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _configure_hmi(p: argparse.ArgumentParser) -> None:
    _add_out(p)
    p.add_argument("--windrows", default="2,4", help="the windrows to turn (default 2,4)")
    p.add_argument("--layout", default="demo", help="plant layout (default demo)")
    p.add_argument("--seed", type=int, default=1, help="plant seed (default 1)")
    p.add_argument("--changes", type=int, default=100, help="mode changes timed (default 100)")
    p.add_argument(
        "--truth-map",
        action="store_true",
        help="plan on the plant's true windrows instead of surveying and detecting them",
    )


def _run_hmi(args: argparse.Namespace) -> int:
    """`turner bench hmi`: the operator's HMI runs the night's job (bench/hmi.py)."""
    from bench.hmi import run_hmi

    out = Path(args.out or time.strftime("runs/hmi-%Y%m%d-%H%M%S"))
    ids = [w.strip() for w in args.windrows.split(",") if w.strip()]
    return run_hmi(out, ids, args.layout, args.seed, args.changes, survey=not args.truth_map)


JOBS: dict[str, Job] = {
    "run": Job(
        "run a shipped scenario or a scenario file on the whole stack",
        "  turner bench run --list                     # the scenarios with their descriptions\n"
        "  turner bench run circle --out runs/circle   # scenario 1, closed loop\n"
        "  turner bench run my_scenario.toml           # a scenario file",
        _configure_run,
        _run_scenario,
    ),
    "windrow": Job(
        "scenario 3: survey, map, detect, plan and turn the selected windrows",
        "  turner bench windrow --windrows 2,4                 # the demo plant, windrows 2 and 4\n"
        "  turner bench windrow --layout short --windrows 1    # the suite's two-windrow plant\n"
        "  turner bench windrow --windrows 2,4 --guard         # with the protective field",
        _configure_windrow,
        _run_windrow,
    ),
    "guard": Job(
        "scenario 3 with the protective field and one scripted object",
        "  turner bench guard person                   # a person stands in the path\n"
        "  turner bench guard loader --layout short    # a wheel loader crosses the road",
        _configure_guard,
        _run_guard,
    ),
    "faults": Job(
        "the fault campaign: each fault on a fresh stack, the reaction measured on the bus",
        "  turner bench faults --list                  # the rows and what each expects\n"
        "  turner bench faults --only nav_killed,mcu_silent --out runs/faults\n"
        "  sudo -E turner bench faults --can-interface socketcan --can-channel vcan0",
        _configure_faults,
        _run_faults,
    ),
    "compost": Job(
        "a compost season: probe, uplink with outages, plant server and page",
        "  turner bench compost --out runs/compost --days 150 --windrow-count 4\n"
        "  turner bench compost --days 30 --serve      # then open the page it prints",
        _configure_compost,
        _run_compost,
    ),
    "hmi": Job(
        "the operator's HMI in a real browser: plan, start, a protective stop, the report",
        "  turner bench hmi --out results/2026-12-25/hmi-job   # the demo plant, windrows 2,4",
        _configure_hmi,
        _run_hmi,
    ),
    "planner": Job(
        "the turning planner's season: plan, night jobs, job reports, hygienisation",
        "  turner bench planner --out results/planner-season --days 150 --windrow-count 8",
        _configure_planner,
        _run_planner,
    ),
}


def _add_log_level(p: argparse.ArgumentParser, default: object) -> None:
    p.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        default=default,
        help="log messages from this level on (default: the command's own, mostly INFO)",
    )


def configure(parser: argparse.ArgumentParser) -> None:
    # `turner bench JOB ... --log-level X` as before; the top-level --log-level
    # (turner/cli.py) stays for `turner bench --log-level X JOB ...`.
    common = argparse.ArgumentParser(add_help=False)
    _add_log_level(common, argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="job", metavar="JOB", required=True)
    for name, job in JOBS.items():
        p = sub.add_parser(
            name,
            help=job.help,
            description=job.help,
            epilog="example:\n" + job.example,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            parents=[common],
        )
        job.configure(p)


def run(args: argparse.Namespace) -> int:
    return JOBS[args.job].run(args)


# -- the single parser's spellings, kept for one release ---------------------------


class _OldSpellingError(Exception):
    pass


class _OldParser(argparse.ArgumentParser):
    def error(self, message: str):  # type: ignore[override]
        raise _OldSpellingError(message)


def _old_parser() -> argparse.ArgumentParser:
    """The single parser `turner bench` had before its jobs had their own: every
    job's options at once, the scenario or job as the one positional."""
    p = _OldParser(prog="turner bench", add_help=False)
    p.add_argument("scenario", nargs="?")
    p.add_argument("--only")
    p.add_argument("--list", action="store_true")
    _add_out(p)
    _add_can(p)
    _add_pki(p)
    p.add_argument("--days", type=int, default=150)
    p.add_argument("--windrow-count", type=int, default=4)
    p.add_argument("--database")
    p.add_argument("--serve", action="store_true")
    _add_plant(p, windrows_help="")
    p.add_argument("--no-park", action="store_true")
    p.add_argument("--guard", nargs="?", const="none", default=None)
    _add_log_level(p, None)
    return p


def _job_of_scenario(name: str | None) -> list[str]:
    """The new spelling's job (and its positional) for the single parser's scenario."""
    if name in OLD_JOB_NAMES:
        return [name]
    if name is not None and name.startswith("guard_") and name[6:] in GUARD_SCENES:
        return ["guard", name[6:]]
    return ["run", *([name] if name is not None else [])]


def _job_options(job: str) -> list[argparse.Action]:
    p = argparse.ArgumentParser(add_help=False)
    JOBS[job].configure(p)
    _add_log_level(p, None)
    return [a for a in p._actions if a.option_strings]


def _spelled(action: argparse.Action, value: object) -> list[str]:
    opt = action.option_strings[-1]
    if isinstance(action, argparse._StoreTrueAction) or (
        action.nargs == "?" and value == action.const
    ):
        return [opt]
    return [opt, str(value)]


def new_spelling(argv: list[str]) -> tuple[list[str], list[str]] | None:
    """The new spelling of an old one, with the old options the job never used
    (dropped, as the single parser ignored them); None if ``argv`` is already new."""
    if argv[:1] == ["--log-level"] or argv[:1] and argv[0].startswith("--log-level="):
        # `turner bench --log-level X JOB ...`: the top-level option, then the rest
        n = 1 if "=" in argv[0] else 2
        found = new_spelling(argv[n:])
        return None if found is None else ([*argv[:n], *found[0]], found[1])
    if not argv or argv[0] in ("-h", "--help"):
        return None
    first = argv[0]
    if first in JOBS and first not in OLD_JOB_NAMES:
        return None
    try:
        old, extras = _old_parser().parse_known_args(argv)
    except _OldSpellingError:
        # A malformed old spelling: the job's own parser says what is wrong.
        if first in JOBS:
            return None
        return (["run", *argv] if first.startswith("-") else _job_of_scenario(first) + argv[1:]), []
    job = _job_of_scenario(old.scenario)
    used, dropped = [], []
    defaults = _old_parser().parse_args([])
    taken = {a.dest for a in _job_options(job[0])}
    for action in _job_options(job[0]):
        value = getattr(old, action.dest)
        if value is not None and value != action.default:
            used += _spelled(action, value)
    for name, value in vars(old).items():
        if name != "scenario" and name not in taken and value != getattr(defaults, name):
            dropped.append("--" + name.replace("_", "-"))
    if first in OLD_JOB_NAMES and not dropped:
        return None  # the old spelling is the new one
    return [*job, *used, *extras], dropped


def upgrade_argv(argv: list[str]) -> list[str]:
    """Called by turner/cli.py before parsing: an old spelling becomes the new one,
    with one deprecation line on stderr."""
    found = new_spelling(argv)
    if found is None:
        return argv
    new, dropped = found
    ignored = f" ({', '.join(dropped)} ignored, as before)" if dropped else ""
    print(
        f"turner bench: `turner bench {shlex.join(argv)}` is deprecated and goes in the "
        f"next release; use `turner bench {shlex.join(new)}`{ignored}",
        file=sys.stderr,
    )
    return new

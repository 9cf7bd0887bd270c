"""`turner bench` as a newcomer meets it: one subcommand per job, each with its
own options and an example; listing, names before paths, clear refusals; the
single parser's old spellings still reach the same call, with one deprecation
line. Parser and dispatch are tested without running the long jobs: the job's
library function is replaced by one that records its call."""

from __future__ import annotations

import argparse
import importlib
import re
import subprocess
import sys

import pytest

from bench.scenario import ScenarioError, available, resolve
from turner import bench as bench_cli

# The library function each job calls (module, name): the one place to change
# when a module moves.
TARGETS = {
    "run": ("bench.runner", "run_scenario"),
    "windrow": ("bench.windrow", "run_windrow"),
    "guard": ("bench.guard_bench", "run_guard_scenario"),
    "faults": ("bench.faults.campaign", "run_campaign"),
    "compost": ("bench.compost_season", "run_season"),
    "planner": ("bench.compost_plan_season", "run_planner_season"),
    "hmi": ("bench.hmi", "run_hmi"),
}
COMMON = {"-h", "--help", "--log-level"}
PLANT = {"--windrows", "--layout", "--seed", "--order", "--map", "--survey-spacing-m", "--config"}
CAN = {"--can-interface", "--can-channel"}
OPTIONS = {
    "run": {"--list", "--out", "--pki-dir", *CAN},
    "windrow": {*PLANT, "--no-park", "--guard", "--out", *CAN},
    "guard": {*PLANT, "--out", *CAN},
    "faults": {"--only", "--list", "--out", "--pki-dir", *CAN},
    "compost": {"--days", "--windrow-count", "--database", "--serve", "--out"},
    "planner": {"--days", "--windrow-count", "--out"},
    "hmi": {"--out", "--windrows", "--layout", "--seed", "--changes", "--truth-map"},
}


def _bench(*args: str, cwd=None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "turner", "bench", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def _parser() -> argparse.ArgumentParser:
    """`turner bench`'s parser as turner/cli.py builds it."""
    parser = argparse.ArgumentParser(prog="turner bench")
    bench_cli.configure(parser)
    parser.add_argument("--log-level", choices=bench_cli.LOG_LEVELS)
    return parser


def _parse(argv: list[str]) -> argparse.Namespace:
    return _parser().parse_args(bench_cli.upgrade_argv(argv))


class Reached(Exception):
    """The job's library function was called with these arguments."""


def _reached(monkeypatch, argv: list[str]) -> tuple[str, tuple, dict]:
    """Which job's library function `turner bench ARGV` calls, and with what."""
    args = _parse(argv)
    module, name = TARGETS[args.job]

    def record(*a, **kw):
        raise Reached(a, kw)

    monkeypatch.setattr(importlib.import_module(module), name, record)
    with pytest.raises(Reached) as reached:
        bench_cli.run(args)
    return args.job, *reached.value.args


# -- the jobs --------------------------------------------------------------------------


@pytest.mark.parametrize("job", sorted(bench_cli.JOBS))
def test_each_jobs_help_shows_only_its_options_and_an_example(job, capsys):
    with pytest.raises(SystemExit) as done:
        _parser().parse_args([job, "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: turner bench {job} ")
    options = text.split("\noptions:\n", 1)[1].split("\nexample:\n", 1)
    shown = set(re.findall(r"^  (-[-\w]+)(?:, (--[-\w]+))?", options[0], re.M))
    shown = {opt for pair in shown for opt in pair if opt}
    assert shown == OPTIONS[job] | COMMON
    assert f"  turner bench {job}" in options[1]  # the example


def test_bench_help_names_every_job_and_a_jobs_help_goes_through_turner():
    proc = _bench("--help")
    assert proc.returncode == 0, proc.stderr
    assert all(re.search(rf"^    {job} ", proc.stdout, re.M) for job in bench_cli.JOBS)
    proc = _bench("windrow", "--help")
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    assert "--windrows" in proc.stdout and "--days" not in proc.stdout
    assert "turner bench windrow --windrows 2,4" in proc.stdout


@pytest.mark.parametrize(
    ("argv", "job"),
    [
        (["run", "short", "--out", "runs/s"], "run"),
        (["windrow", "--windrows", "2,4", "--layout", "short"], "windrow"),
        (["windrow", "--windrows", "2,4", "--guard"], "windrow"),
        (["guard", "loader", "--layout", "short", "--windrows", "1"], "guard"),
        (["faults", "--only", "nav_killed,mcu_silent", "--out", "runs/f"], "faults"),
        (["compost", "--days", "30", "--out", "runs/c"], "compost"),
    ],
)
def test_the_new_spellings_reach_their_jobs_function(monkeypatch, capsys, argv, job):
    got, args, kwargs = _reached(monkeypatch, argv)
    assert got == job
    assert not capsys.readouterr().err  # no deprecation line for a new spelling
    if job == "run":
        scenario, _config, out, can_bus = args
        assert (scenario.name, str(out), can_bus, kwargs) == (
            "short",
            "runs/s",
            None,
            {"pki_dir": None},
        )
    elif job == "windrow":
        assert args[0].windrows == "2,4" and args[0].guard == (
            "none" if "--guard" in argv else None
        )
    elif job == "guard":
        assert args[0] == "guard_loader" and (args[1].layout, args[1].windrows) == ("short", "1")
    elif job == "faults":
        assert (args[0].only, args[0].out, args[0].list) == (
            "nav_killed,mcu_silent",
            "runs/f",
            False,
        )
    else:
        assert (str(args[0]), kwargs["days"], kwargs["n_windrows"]) == ("runs/c", 30, 4)


def test_each_job_refuses_another_jobs_options(capsys):
    for argv in (["compost", "--windrows", "2"], ["guard", "person", "--days", "3"]):
        with pytest.raises(SystemExit) as done:
            _parser().parse_args(argv)
        assert done.value.code == 2
        assert "unrecognized arguments" in capsys.readouterr().err


# -- the single parser's old spellings, kept for one release -----------------------------


OLD_AND_NEW = [
    (["--list"], ["run", "--list"]),
    (["circle", "--out", "runs/c"], ["run", "circle", "--out", "runs/c"]),
    (["--out", "runs/c", "circle"], ["run", "circle", "--out", "runs/c"]),
    (
        ["short", "--can-interface", "socketcan", "--can-channel", "vcan1", "--pki-dir", "p"],
        [
            "run",
            "short",
            "--can-interface",
            "socketcan",
            "--can-channel",
            "vcan1",
            "--pki-dir",
            "p",
        ],
    ),
    (
        ["guard_loader", "--layout", "short", "--windrows", "1", "--survey-spacing-m", "1.5"],
        ["guard", "loader", "--layout", "short", "--windrows", "1", "--survey-spacing-m", "1.5"],
    ),
    (["guard_person", "--guard", "--no-park"], ["guard", "person"]),  # both were overridden
    (["windrow", "--windrows", "2,4", "--days", "3"], ["windrow", "--windrows", "2,4"]),
    (["faults", "--only", "nav_killed", "--seed", "2"], ["faults", "--only", "nav_killed"]),
    (["compost", "--days", "30", "--pki-dir", "p"], ["compost", "--days", "30"]),
    (["--log-level", "ERROR", "circle_ideal"], ["--log-level", "ERROR", "run", "circle_ideal"]),
    (["circle", "--log-level", "ERROR"], ["run", "circle", "--log-level", "ERROR"]),
]


@pytest.mark.parametrize(("old", "new"), OLD_AND_NEW)
def test_an_old_spelling_parses_to_the_new_ones_call_and_warns_once(old, new, capsys):
    assert _parse(old) == _parse(new)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1, err  # one line, for the old spelling only
    assert "deprecated" in err[0] and f"use `turner bench {new[0]} " in err[0]


def _timeless(old: list[str], new: list[str]) -> bool:
    """Not a listing, and no run folder named after the clock by the job itself."""
    return "--list" not in old and ("--out" in old or new[0] in ("windrow", "guard", "faults"))


@pytest.mark.parametrize(("old", "new"), [(o, n) for o, n in OLD_AND_NEW if _timeless(o, n)])
def test_an_old_spelling_reaches_the_same_function_with_the_same_arguments(
    monkeypatch, capsys, old, new
):
    assert _reached(monkeypatch, old) == _reached(monkeypatch, new)
    assert capsys.readouterr().err.count("deprecated") == 1


def test_the_old_spellings_of_the_new_jobs_need_no_warning(capsys):
    for argv in (["windrow", "--windrows", "2,4"], ["faults", "--list"], ["compost"], ["run"]):
        assert bench_cli.upgrade_argv(argv) == argv
    assert not capsys.readouterr().err


def test_old_spellings_through_turner_still_work_and_warn():
    proc = _bench("--list")
    assert proc.returncode == 0, proc.stderr
    assert "use `turner bench run --list`" in proc.stderr and proc.stderr.count("\n") == 1
    assert proc.stdout == _bench("run", "--list").stdout
    proc = _bench("no_such_scenario")
    assert proc.returncode == 2 and "use `turner bench run no_such_scenario`" in proc.stderr
    assert "no scenario 'no_such_scenario'" in proc.stderr


# -- listing and refusals ----------------------------------------------------------------


def test_list_names_every_scenario_with_its_description():
    proc = _bench("run", "--list")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    names = [ln.split()[0] for ln in lines]
    assert set(available()) | {"faults", "windrow", "compost"} == set(names)
    assert all(len(ln.split()) > 2 for ln in lines)  # each with its description


def test_list_with_a_scenario_and_an_unknown_scenario_are_refused():
    proc = _bench("run", "short", "--list")
    assert proc.returncode == 2 and "--list goes alone" in proc.stderr
    proc = _bench("run", "no_such_scenario")
    assert proc.returncode == 2
    assert "no scenario 'no_such_scenario'" in proc.stderr and "circle" in proc.stderr
    proc = _bench("run", "short", "--no-such-option")
    assert proc.returncode == 2 and "unrecognized arguments" in proc.stderr
    proc = _bench("run", "windrow")
    assert proc.returncode == 2 and "`turner bench windrow --help`" in proc.stderr
    proc = _bench("run")
    assert proc.returncode == 2 and "`turner bench run --list`" in proc.stderr


def test_a_shipped_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "short").mkdir()
    monkeypatch.chdir(tmp_path)
    assert resolve("short").is_file() and resolve("short").parent.name == "scenarios"
    with pytest.raises(ScenarioError, match="is a folder"):
        resolve("./short")
    mine = tmp_path / "mine.toml"
    mine.write_text("")
    assert resolve(str(mine)) == mine

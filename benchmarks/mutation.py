"""Mutation testing of safety/ and plc/program.py (mutmut), a separate command.

``turner safety mutate [--summary-only]``: runs ``mutmut run``
(configuration in pyproject.toml, [tool.mutmut]: the relevant tests only) at
``nice -n 10`` with one worker by default, under the hypothesis profile
``mutation`` (derandomized, no shrinking: a mutant only needs to be killed),
then returns one JSON object: killed / survived / other per module, the score
(killed / (all - not checked)), the surviving mutants, and the commit it ran
on. Equivalent mutants are listed with why in
results/2026-12-21/safety/mutation-small/ (README.md and survivors-*.md).
The whole run takes about 15 min with ``--max-children 2`` on two quiet cores.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _mutmut(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mutmut", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )


def summarise(results_text: str, commit: str) -> dict:
    """Per-module counts from ``mutmut results --all true`` lines
    ``    module.x_func__mutmut_3: killed``."""
    counts: dict[str, Counter] = defaultdict(Counter)
    survivors: dict[str, list[str]] = defaultdict(list)
    for line in results_text.splitlines():
        name, _, status = line.strip().rpartition(": ")
        if not name:
            continue
        module = ".".join(name.split(".")[:-1]) or name
        counts[module][status] += 1
        if status in ("survived", "no tests"):
            survivors[module].append(f"{name} ({status})")
    modules = {}
    for module, c in sorted(counts.items()):
        # "no tests" counts against the score: nothing would notice the mutant.
        checked = sum(c.values()) - c.get("not checked", 0) - c.get("skipped", 0)
        modules[module] = {
            **dict(c),
            "score": round(c.get("killed", 0) / checked, 4) if checked else None,
            "survived_names": survivors.get(module, []),
        }
    return {"commit": commit, "modules": modules}


def mutate(
    max_children: int = 1, summary_only: bool = False, mutants: list[str] | None = None
) -> dict:
    """Run mutmut (unless ``summary_only``; only the ``mutants`` globs if given,
    e.g. ``safety.e2e.*``), then return the summary (`turner safety mutate`'s JSON)."""
    env = {**os.environ, "HYPOTHESIS_PROFILE": "mutation", "PYTHONPATH": str(ROOT)}
    if not summary_only:
        cmd = ["nice", "-n", "10", sys.executable, "-m", "mutmut", "run"]
        cmd += ["--max-children", str(max_children), *(mutants or [])]
        subprocess.run(cmd, cwd=ROOT, env=env, check=False)
    done = _mutmut("results", "--all", "true", env=env)
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.strip()
    return summarise(done.stdout, commit)

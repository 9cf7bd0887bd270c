"""`turner bench` as a newcomer meets it: listing, names before paths, clear refusals."""

from __future__ import annotations

import subprocess
import sys

import pytest

from bench.scenario import ScenarioError, available, resolve


def _bench(*args: str, cwd=None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "turner", "bench", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def test_list_names_every_scenario_with_its_description():
    proc = _bench("--list")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    names = [ln.split()[0] for ln in lines]
    assert set(available()) | {"faults", "windrow", "compost"} == set(names)
    assert all(len(ln.split()) > 2 for ln in lines)  # each with its description


def test_list_with_a_scenario_and_an_unknown_scenario_are_refused():
    proc = _bench("short", "--list")
    assert proc.returncode == 2 and "--list goes alone" in proc.stderr
    proc = _bench("no_such_scenario")
    assert proc.returncode == 2
    assert "no scenario 'no_such_scenario'" in proc.stderr and "circle" in proc.stderr
    proc = _bench("short", "--no-such-option")
    assert proc.returncode == 2 and "unrecognized arguments" in proc.stderr


def test_a_shipped_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "short").mkdir()
    monkeypatch.chdir(tmp_path)
    assert resolve("short").is_file() and resolve("short").parent.name == "scenarios"
    with pytest.raises(ScenarioError, match="is a folder"):
        resolve("./short")
    mine = tmp_path / "mine.toml"
    mine.write_text("")
    assert resolve(str(mine)) == mine

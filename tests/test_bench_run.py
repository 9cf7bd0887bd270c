"""`turner bench run short` end to end: real processes, the run folder, summary.json."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.bench


def test_short_scenario_run_folder_and_summary(tmp_path):
    out = tmp_path / "short"
    proc = subprocess.run(
        [sys.executable, "-m", "turner", "bench", "run", "short", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "PLC AUTO" in proc.stdout  # progress while it runs
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "scenario",
        "duration_s",
        "max_2d_error_m",
        "rms_2d_error_m",
        "limit_violations",
        "final_mcu_mode",
    ):
        assert key in summary, key
    assert summary["scenario"] == "short"
    assert summary["loop"] == "open" and summary["sensors"] is None  # a replay: no sensors
    assert summary["limit_violations"] == 0
    assert summary["final_mcu_mode"] == "STOCK"
    assert summary["plc_frames_after_disable"] == 0
    assert summary["max_2d_error_m"] < 0.05
    # A run that passed ends quietly: clients leaving the hub are no tracebacks.
    for log in out.glob("*.log"):
        assert "Traceback" not in log.read_text(errors="replace"), log.name
    for name in ("trajectory.png", "velocities.png", "error.png"):
        assert (out / name).stat().st_size > 20_000, name
    for log in (
        "bus.log",
        "truth.csv",
        "plc.log",
        "mcu-sim.log",
        "panel.log",
        "hub.log",
        "nav.log",
    ):
        assert (out / log).stat().st_size > 0, log
    # nothing left running: every process of the run is gone
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps

"""The drum's spin-down after a stop with the drum on: a clean disable, no FAULT.

Real processes (`turner bench run`, bench/runner.py): the machine drives a 5 m
circle with the drum at 3 rev/s; the plant's drum lags 0.6 s (the scenarios'
``plant.drum_tau_s``, default 0.4 s), so after the PLC's stop ramp the
measured drum still coasts for well over a second above
``standstill_drum_rps``. Two ways into that spin-down:

* ``drum_disable``: the operator's disable while driving (AUTO > DISABLING);
* ``drum_safe_stop``: navigation killed (SAFE_STOP, as the protective field's
  stop, then DISABLING).

Either way the PLC must wait for the measured standstill and hand the machine
back in STOCK by the clean disable, not latch FAULT while the drum is still
slowing down.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bench.analysis.metrics import read_bus_log, read_truth
from plc.config import TurnerConfig

pytestmark = pytest.mark.bench


@pytest.mark.parametrize(
    ("scenario", "modes"),
    [
        ("drum_disable", ["ARMING", "AUTO", "DISABLING"]),
        ("drum_safe_stop", ["ARMING", "AUTO", "SAFE_STOP", "DISABLING"]),
    ],
)
def test_the_drum_coasting_down_after_a_stop_ends_in_stock(tmp_path, scenario, modes):
    out = tmp_path / scenario
    proc = subprocess.run(
        [sys.executable, "-m", "turner", "bench", "run", scenario, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    summary = json.loads((out / "summary.json").read_text())
    report = proc.stdout[-3000:] + proc.stderr[-2000:]
    assert summary["plc_modes"] == modes, report  # no FAULT in the spin-down
    assert summary["final_mcu_mode"] == "STOCK", report
    assert summary["plc_frames_after_disable"] == 0, report
    assert summary["passed"] is True and proc.returncode == 0, report
    # The run did what it is for: the stop came with the drum at full speed and
    # the measured drum coasted on after the PLC's stop ramp for longer than the
    # handoff's own timeout, the case a fixed wait gets wrong.
    config = TurnerConfig()
    assert summary["max_drum_speed_rps"] > 0.95 * config.limits.drum_speed_rps
    bus, truth = read_bus_log(out / "bus.log"), read_truth(out / "truth.csv")
    ramp_end = float(bus.drive.t_s[bus.drive.drum_rps > 0][-1])  # the setpoint's last > 0
    assert truth.unix_s is not None
    spinning = truth.unix_s[truth.drum_rps > config.limits.standstill_drum_rps]
    coast_s = float(spinning[-1]) - ramp_end
    assert coast_s > config.handoff.disable_timeout_s, coast_s
    assert np.all(np.diff(truth.drum_rps[truth.unix_s > ramp_end]) <= 1e-9)  # coasting down

"""The guard scenarios' checks (bench/analysis/guard_checks.py) and the short guard run.

Offline: a bus log written frame by frame with the real DBC (cantools) as the
hub records it, the scene's objects.csv, and the windrow job's own checks;
``guard_checks`` must pass a run whose one safety reaction is the protective
stop the object provoked, and fail one with anything else on top (a FAULT in
the spin-down after it, a stop for another cause, a second stop).

Bench: `turner bench guard loader` on the short plant, the whole stack with
the guard (real processes), so a guard scenario is in the suite.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from bench.analysis.guard_checks import PROVOKED_STOPS, guard_checks
from bench.analysis.report import check_expectations
from bench.scenario import Expect
from dbc import load_database
from dbc.contract import DRIVE_COMMAND, GUARD_STATUS, GuardState, Mode

T0_UNIX = 1_800_000_000.0


def _write_run(folder: Path, plc: list[tuple[float, Mode]], guard: list[tuple[float, GuardState]]):
    """bus.log (candump format, 20 ms frames) and objects.csv of a guard run:
    ``plc``/``guard``: (from time s, value) steps; an object 0.5 m away throughout."""
    db = load_database()
    drive, status = db.get_message_by_name(DRIVE_COMMAND), db.get_message_by_name(GUARD_STATUS)

    def at(steps, t):
        return [v for t0, v in steps if t0 <= t][-1]

    end_s = max(t for t, _ in plc) + 1.0
    lines, objects = [], ["t_unix,t_s,x_m,y_m,yaw_rad,object,ox_m,oy_m,distance_m"]
    for k in range(int(end_s / 0.02)):
        t = k * 0.02
        mode = at(plc, t)
        data = drive.encode(
            {s.name: 0 for s in drive.signals} | {"PlcMode": int(mode), "RemoteRequest": 1}
        )
        lines.append(f"({T0_UNIX + t:.6f}) can0 {drive.frame_id:03X}#{data.hex().upper()}")
        state = at(guard, t)
        data = status.encode(
            {s.name: 0 for s in status.signals}
            | {"GuardState": int(state), "ObjectDistance": 0.6, "FieldLength": 0.8}
        )
        lines.append(f"({T0_UNIX + t + 0.005:.6f}) can0 {status.frame_id:03X}#{data.hex().upper()}")
        if k % 5 == 0:
            objects.append(f"{T0_UNIX + t:.3f},{t:.3f},0,0,0,person,1,0,0.5")
    (folder / "bus.log").write_text("\n".join(lines) + "\n")
    (folder / "objects.csv").write_text("\n".join(objects) + "\n")
    # The guard process's last report of its LiDAR input (guard/cycle.py).
    (folder / "guard.log").write_text(
        "READY guard\nguard: LiDAR input {'packets': 9000, 'dropped': 0, 'frames': 60, "
        "'rpm': 600.0, 'clock_offset_s': nan}\nSTOPPED\n"
    )
    return SimpleNamespace(
        bus_log=folder / "bus.log",
        objects_log=folder / "objects.csv",
        guard_log=folder / "guard.csv",
        guard="person",
    )


def _checks_after(stack, modes: list[str]) -> list[dict]:
    """The windrow job's checks (bench/windrow.py: STOCK, no safety reaction), then the guard's."""
    reactions = sum(m in (Mode.SAFE_STOP.name, Mode.FAULT.name) for m in modes)
    metrics = {
        "limit_violations": 0,
        "final_mcu_mode": "STOCK",
        "plc_frames_after_disable": 0,
        "plc_safety_reactions": reactions,
        "plc_modes": modes,
    }
    checks = check_expectations(Expect(final_mcu_mode="STOCK", safety_reactions=0), metrics)
    checks.append({"check": "follower_reached_end", "expected": True, "actual": False})
    checks[-1]["passed"] = False

    def row(name, expected, actual, ok):
        checks.append({"check": name, "expected": expected, "actual": actual, "passed": bool(ok)})

    guard_checks(stack, checks, row)
    return checks


A, S, D, F = Mode.AUTO, Mode.SAFE_STOP, Mode.DISABLING, Mode.FAULT
CLEAR, STOP = GuardState.CLEAR, GuardState.PROTECTIVE_STOP


def test_the_provoked_protective_stop_is_the_runs_one_expected_reaction(tmp_path):
    """The machine stopped for the object and disabled cleanly: every check passes,
    the job's own "no safety reaction" replaced by "the protective stop only"."""
    stack = _write_run(
        tmp_path, [(0, Mode.ARMING), (0.2, A), (3, S), (5, D)], [(0, CLEAR), (2.9, STOP)]
    )
    checks = _checks_after(stack, ["ARMING", "AUTO", "SAFE_STOP", "DISABLING"])
    failed = [c for c in checks if not c["passed"]]
    assert not failed, failed
    by = {c["check"]: c for c in checks}
    assert by["protective_stops"]["actual"] == PROVOKED_STOPS == 1
    lidar = {"packets": 9000, "dropped": 0, "frames": 60, "rpm": 600.0}
    assert by["lidar_input"]["actual"] == lidar
    assert by["safety_reactions"]["actual"].startswith("1 (ARMING > AUTO > SAFE_STOP > DISABLING)")
    assert [c["check"] for c in checks].count("safety_reactions") == 1


@pytest.mark.parametrize(
    ("plc", "guard", "modes"),
    [
        # the spin-down after the stop ended in FAULT
        (
            [(0, Mode.ARMING), (0.2, A), (3, S), (5, D), (6, F)],
            [(0, CLEAR), (2.9, STOP)],
            ["ARMING", "AUTO", "SAFE_STOP", "DISABLING", "FAULT"],
        ),
        # a safe stop while the guard said CLEAR: some other cause stopped it
        (
            [(0, Mode.ARMING), (0.2, A), (3, S), (5, D)],
            [(0, CLEAR)],
            ["ARMING", "AUTO", "SAFE_STOP", "DISABLING"],
        ),
        # a second protective stop after a new arm
        (
            [(0, Mode.ARMING), (0.2, A), (3, S), (5, Mode.ARMING), (5.2, A), (7, S), (9, D)],
            [(0, CLEAR), (2.9, STOP), (4, CLEAR), (6.9, STOP)],
            ["ARMING", "AUTO", "SAFE_STOP", "ARMING", "AUTO", "SAFE_STOP", "DISABLING"],
        ),
    ],
    ids=["fault_in_the_spin_down", "stop_for_another_cause", "two_stops"],
)
def test_anything_beyond_the_provoked_stop_fails_the_run(tmp_path, plc, guard, modes):
    stack = _write_run(tmp_path, plc, guard)
    checks = _checks_after(stack, modes)
    failed = {c["check"] for c in checks if not c["passed"]}
    assert "safety_reactions" in failed, checks


@pytest.mark.bench
def test_guard_loader_on_the_short_plant_stops_once_and_disables_cleanly(tmp_path):
    """A wheel loader crosses the road 3 m into the drive and stops across it: the
    guard stops the machine before it, once, and the PLC disables to STOCK
    (ARMING > AUTO > SAFE_STOP > DISABLING), no contact, no false stop."""
    out = tmp_path / "guard_loader"
    proc = subprocess.run(
        [
            sys.executable, "-m", "turner", "bench", "guard", "loader", "--layout", "short",
            "--windrows", "1", "--survey-spacing-m", "1.5", "--out", str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )  # fmt: skip
    summary = (
        json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-3000:]
    assert summary["passed"] is True
    assert summary["plc_modes"] == ["ARMING", "AUTO", "SAFE_STOP", "DISABLING"]
    assert summary["guard"]["protective_stops"] == 1
    assert summary["guard"]["stops_other"] == 0 and summary["guard"]["false_stops"] == 0
    assert summary["guard"]["min_object_distance_m"] > 0
    assert summary["final_mcu_mode"] == "STOCK" and summary["plc_frames_after_disable"] == 0
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(out) not in ps  # nothing left running

"""The network-RTK receiver's fault rows: the caster gone, its door shut, noise on the line.

These rows need navigation following on the simulated receiver (the core
rows' cruise script has no GNSS), so each runs its own job and judges it
from the run folder:

* ``ntrip_outage``: the windrow job (`turner bench windrow`, the short
  plant) with the bench's caster off the network for 30 s, 5 s after
  navigation starts to follow (``TURNER_BENCH_NTRIP_OUTAGE``, bench/stack.py).
  Navigation's log must show the fix degrade (RTK float or worse) and the
  position covariance grow during the outage, the fix back to RTK fixed
  within ``REFIX_BOUND_S`` of the caster's return (the receiver's own time
  to fix plus the client's reconnect backoff), navigation slowing to its creep
  speed or stopping by its fix policy (nav/fix_policy.py) while the fix is
  degraded and back to full speed after RTK fixed returned (it ends with its
  summary), and the bus clean: no command above a limit, nothing from the PLC
  after the disable.
* ``ntrip_bad_credentials``: the whole stack; navigation started with a
  wrong password (the caster answers 401) and then with a credentials file
  that lacks the password: each time exit 2 at start with a message naming
  the credentials file, and the PLC never leaves STOCK (no drive command).
* ``gnss_serial_garbage``: a closed-loop follow (`turner bench run`) while
  the receiver's line carries bursts of random bytes and broken sentences
  (the MCU simulator's ``gnss-garbage``): counted and dropped by the
  parser, navigation follows to the end within its error bounds.

Each returns the campaign's row dict (bench/faults/campaign.py prints them).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.vm import time_scale
from nav.fix_policy import FixPolicyParams
from siteconf.config import SiteConfig

OUTAGE_AFTER_S = 5.0  # after navigation starts to follow
OUTAGE_S = 30.0
REFIX_BOUND_S = 12.0  # the receiver's 3 s to fix + the client's backoff (<= 5 s) + epochs
_DEGRADED = ("RTK_FLOAT", "DGPS", "SINGLE", "INVALID")
RAMP_S = 3.0  # the speed cap's ramp to creep or zero (tracker's deceleration) is done by then


def _row(name: str, expected: str, ok: bool, reaction_s: float | None, detail: dict) -> dict:
    return {
        "fault": name,
        "expected": expected,
        "reaction_s": None if reaction_s is None else round(reaction_s, 3),
        "peak_track_speed_after_mps": detail.pop("peak_track_speed_mps", None),
        "passed": bool(ok),
        "detail": detail,
    }


def _turner(args: list[str], log: Path, timeout_s: float, env: dict[str, str] | None = None):
    with open(log, "w") as fh:
        return subprocess.run(
            [sys.executable, "-m", "turner", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            timeout=timeout_s * time_scale(),
            env={**os.environ, **(env or {})},
        )


def _done_line(nav_log: Path) -> str:
    text = nav_log.read_text() if nav_log.exists() else ""
    return next((ln for ln in reversed(text.splitlines()) if ln.startswith("done: ")), "")


def _count(done: str, label: str) -> int | None:
    m = re.search(rf"{label} (\d+)", done)
    return int(m.group(1)) if m else None


# -- ntrip_outage -----------------------------------------------------------------------


def ntrip_outage_row(out: Path) -> dict[str, Any]:
    name = "ntrip_outage"
    expected = (
        f"caster gone {OUTAGE_S:.0f} s in the windrow job: fix degrades, covariance grows, "
        f"navigation slows or stops, RTK fixed again <= {REFIX_BOUND_S:.0f} s after it "
        f"returns, then full speed again; commands within limits"
    )
    run = out / name
    run.mkdir(parents=True, exist_ok=True)
    env = {"TURNER_BENCH_NTRIP_OUTAGE": f"{OUTAGE_AFTER_S}:{OUTAGE_S}"}
    args = ["bench", "windrow", "--layout", "short", "--windrows", "1", "--no-park"]
    args += ["--survey-spacing-m", "1.5", "--out", str(run)]
    proc = _turner(args, out / f"{name}.log", 900.0, env)
    detail: dict[str, Any] = {"windrow_rc": proc.returncode}
    ok = True
    outage_file = run / "ntrip_outage.json"
    log_file = run / "nav-follow.csv"
    if not (outage_file.exists() and log_file.exists()):
        detail["error"] = "no ntrip_outage.json or nav-follow.csv (see the run folder)"
        return _row(name, expected, False, None, detail)
    from bench.analysis.follow import read_log

    outage = json.loads(outage_file.read_text())
    t_stop, t_back = outage["stopped_unix_s"], outage["restarted_unix_s"]
    log = read_log(log_file)
    t, fix = log["unix_s"], log["fix"]
    cov = log["p_xx_m2"] + log["p_yy_m2"]
    before = (t < t_stop) & (t > t_stop - 3.0)
    during = (t >= t_stop) & (t < t_back + 3.0)
    after = t >= t_back
    fixed_before = bool(before.any() and np.all(fix[before] == "RTK_FIXED"))
    degraded = during & np.isin(fix, _DEGRADED)
    detail["fixed_before"] = fixed_before
    detail["degraded_from_s"] = round(float(t[degraded][0] - t_stop), 2) if degraded.any() else None
    detail["fix_during"] = sorted(set(fix[during].tolist()))
    cov_before = float(np.nanmax(cov[before])) if before.any() else math.nan
    cov_during = float(np.nanmax(cov[during])) if during.any() else math.nan
    detail["sigma_before_mm"] = round(1e3 * math.sqrt(cov_before), 1)
    detail["sigma_peak_mm"] = round(1e3 * math.sqrt(cov_during), 1)
    gst = log["gst_sigma_m"]
    detail["gst_sigma_peak_mm"] = round(1e3 * float(np.nanmax(gst[during])), 1)
    refix = np.flatnonzero(after & (fix == "RTK_FIXED"))
    refix_s = float(t[refix[0]] - t_back) if refix.size else None
    detail["refixed_after_s"] = None if refix_s is None else round(refix_s, 2)
    detail["caster_back_after_s"] = round(t_back - t_stop, 1)
    speed = np.abs(log["linear_mps"])
    detail["speed_before_mps"] = round(float(np.nanmax(speed[before])), 3) if before.any() else None
    detail["speed_degraded_max_mps"] = (
        round(float(np.nanmax(speed[degraded])), 3) if degraded.any() else None
    )
    # The fix policy: creep or stop while the fix is degraded (after the cap's ramp),
    # full speed again after RTK fixed returned.
    policy = log["nav_policy"]
    detail["policy_during"] = sorted(set(policy[during].tolist()) - {""})
    settled = degraded & (t >= (t[degraded][0] if degraded.any() else math.inf) + RAMP_S)
    capped_max = float(np.nanmax(speed[settled])) if settled.any() else math.nan
    # Creep is a share of the plan's cruise speed (the route's), not of whatever speed
    # the machine had in the 3 s before the outage (slower on a windrow than between).
    plan_mps = max(SiteConfig().route.speed_mps, detail["speed_before_mps"] or 0.0)
    creep_bound = FixPolicyParams().creep_fraction * plan_mps + 0.01
    detail["speed_degraded_after_ramp_max_mps"] = (
        None if math.isnan(capped_max) else round(capped_max, 3)
    )
    detail["creep_bound_mps"] = round(creep_bound, 3)
    slowed = settled.any() and capped_max <= creep_bound and bool(np.all(policy[settled] != "full"))
    detail["slowed_or_stopped"] = bool(slowed)
    resumed = np.flatnonzero(
        (refix.size > 0)
        & (t >= (t[refix[0]] if refix.size else math.inf))
        & (policy == "full")
        & (speed > creep_bound)
    )
    detail["resumed_after_refix_s"] = (
        round(float(t[resumed[0]] - t[refix[0]]), 2) if resumed.size else None
    )
    detail["speed_after_max_mps"] = (
        round(float(np.nanmax(speed[after])), 3) if after.any() else None
    )
    done = _done_line(run / "nav.log")
    follow = next(
        (ln for ln in (run / "nav.log").read_text().splitlines() if ln.startswith("FOLLOW ")), ""
    )
    detail["follow"] = follow[:120]
    detail["ntrip_connects"] = _count(done, "NTRIP connects")
    summary_file = run / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    detail["limit_violations"] = summary.get("limit_violations")
    detail["plc_frames_after_disable"] = summary.get("plc_frames_after_disable")
    detail["lateral_error_max_mm"] = (
        None
        if summary.get("lateral_error_max_m") is None
        else round(1e3 * summary["lateral_error_max_m"], 1)
    )
    ok &= fixed_before and bool(degraded.any())
    ok &= cov_during > 2.0 * cov_before
    ok &= refix_s is not None and refix_s <= REFIX_BOUND_S
    ok &= bool(slowed) and bool(resumed.size)
    ok &= bool(done) and bool(follow)  # navigation ended by its own policy, with its summary
    ok &= (detail["ntrip_connects"] or 0) >= 2
    ok &= summary.get("limit_violations") == 0 and summary.get("plc_frames_after_disable") == 0
    return _row(name, expected, ok, refix_s, detail)


# -- ntrip_bad_credentials --------------------------------------------------------------


def ntrip_bad_credentials_row(out: Path, stack_kw: dict[str, Any] | None = None) -> dict[str, Any]:
    from bench.observe import BENCH_PROFILE, PAUSE_TOLERANT_MCU_ARGS, bus
    from bench.stack import Stack
    from dbc.contract import Mode

    name = "ntrip_bad_credentials"
    expected = "wrong password (401) or no password in the file: exit 2 at start, naming the file"
    run = out / name
    plan = Path(__file__).resolve().parents[1] / "scenarios" / "circle.toml"
    detail: dict[str, Any] = {}
    ok = True
    reaction = None
    kw = {"config": BENCH_PROFILE, "mcu_args": list(PAUSE_TOLERANT_MCU_ARGS)}
    kw.update(stack_kw or {})
    with Stack(run, gnss=True, **kw) as st:
        cred = st.ntrip_credentials_file
        good = cred.read_text()
        cases: list[tuple[str, str, Callable[[str], bool]]] = [
            (
                good.replace('password = "', 'password = "wrong-'),
                "wrong_password",
                lambda err: "401" in err and "credentials_file" in err and str(cred) in err,
            ),
            (
                good.split("password")[0],
                "no_password",
                lambda err: "credentials_file" in err and "'password'" in err and str(cred) in err,
            ),
        ]
        seen = 0
        for text, case, names_it in cases:
            cred.write_text(text)
            t0 = time.monotonic()
            nav = st.start_nav(follow=plan, arm=False)
            try:
                rc = nav.popen.wait(timeout=60.0 * time_scale())
            except subprocess.TimeoutExpired:
                rc = None
            took = time.monotonic() - t0
            lines = (run / "nav.log").read_text().splitlines()[seen:]  # this start's (appended)
            seen += len(lines)
            err = next((ln for ln in reversed(lines) if ln.startswith("turner nav: ")), "")
            detail[case] = {"rc": rc, "s": round(took, 2), "message": err[:240]}
            ok &= rc == 2 and names_it(err)
            ok &= not any(ln.startswith(("connected to", "SCRIPT START")) for ln in lines)
            reaction = max(reaction or 0.0, took)
        log = bus(st)
        detail["caster_unauthorized"] = st.caster.stats.unauthorized if st.caster else None
        cred.write_text(good)
    drive = log.drive
    moving = drive.t_s.size and np.any(drive.plc_mode != int(Mode.STOCK))
    detail["plc_frames_not_stock"] = int(np.sum(drive.plc_mode != int(Mode.STOCK)))
    ok &= not moving
    ok &= (detail["caster_unauthorized"] or 0) >= 1
    peak = float(np.abs(np.r_[drive.left_mps, drive.right_mps, 0.0]).max())
    detail["peak_track_speed_mps"] = round(peak, 4)
    ok &= peak == 0.0
    return _row(name, expected, ok, reaction, detail)


# -- gnss_serial_garbage ------------------------------------------------------------------

_GARBAGE_SCENARIO = """\
name = "gnss_serial_garbage"
description = "a 9.4 m arc of a 5 m circle at 0.4 m/s, closed loop; noise on the receiver's line"
driver = "follower"
duration_s = 30
path = {{kind = "circle", radius_m = 5.0, speed_mps = 0.4, laps = 0.3, direction = "left"}}
config = "plc.toml"

[expect]
final_mcu_mode = "STOCK"
max_2d_error_m = 0.03
limit_violations = 0
{events}"""
_PAUSE_TOLERANT_PLC = """\
[watchdog]
mcu_status_timeout_s = 0.3
[runtime]
overrun_fault_count = 20
"""
GARBAGE_BURSTS = ((4.0, 2000), (8.0, 5000), (12.0, 300), (16.0, 8000))


def gnss_serial_garbage_row(out: Path) -> dict[str, Any]:
    name = "gnss_serial_garbage"
    expected = "bursts of noise on the receiver's line: counted, dropped, the follow goes on"
    run = out / name
    run.mkdir(parents=True, exist_ok=True)
    events = "".join(
        f'\n[[events]]\nt_s = {t}\naction = "mcu"\nvalue = "gnss-garbage {n}"\n'
        for t, n in GARBAGE_BURSTS
    )
    (run / "plc.toml").write_text(_PAUSE_TOLERANT_PLC)
    scenario = run / "gnss_serial_garbage.toml"
    scenario.write_text(_GARBAGE_SCENARIO.format(events=events))
    t0 = time.monotonic()
    proc = _turner(
        ["bench", "run", str(scenario), "--out", str(run / "run")], out / f"{name}.log", 300
    )
    detail: dict[str, Any] = {"bench_rc": proc.returncode, "s": round(time.monotonic() - t0, 1)}
    done = _done_line(run / "run" / "nav.log")
    for label, key in (
        ("garbage", "garbage_lines"),
        ("NMEA checksum errors", "checksum_errors"),
        ("malformed", "malformed"),
        ("GGA", "gga"),
        ("EKF position used", "fixes_used"),
    ):
        detail[key] = _count(done, label)
    mcu = run / "run" / "mcu-sim.log"
    acks = mcu.read_text().count("OK gnss-garbage") if mcu.exists() else 0
    detail["bursts_sent"] = acks
    summary_file = run / "run" / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    detail["max_2d_error_mm"] = (
        None if summary.get("max_2d_error_m") is None else round(1e3 * summary["max_2d_error_m"], 1)
    )
    detail["limit_violations"] = summary.get("limit_violations")
    ok = proc.returncode == 0 and summary.get("passed") is True
    ok &= acks == len(GARBAGE_BURSTS)
    ok &= (detail["garbage_lines"] or 0) + (detail["malformed"] or 0) >= len(GARBAGE_BURSTS)
    ok &= (detail["checksum_errors"] or 0) >= len(GARBAGE_BURSTS)  # the broken sentences
    ok &= (detail["fixes_used"] or 0) > 100
    return _row(name, expected, ok, 0.0, detail)


GNSS_ROWS: dict[str, tuple[str, Callable[..., dict[str, Any]]]] = {
    "ntrip_outage": ("the fix degrades and comes back; commands within limits", ntrip_outage_row),
    "ntrip_bad_credentials": ("exit 2 at start, naming the file", ntrip_bad_credentials_row),
    "gnss_serial_garbage": ("counted, dropped, navigation goes on", gnss_serial_garbage_row),
}

"""One bench scenario run (`turner bench run SCENARIO`, turner/bench.py): ``run_scenario``.

What it does and why, its options and examples: the manual in turner/bench.py
(`--help` shows it).
"""

from __future__ import annotations

import json
import os
import signal
import time
import tomllib
from pathlib import Path
from typing import Any

from bench.observe import BENCH_PROFILE, PAUSE_TOLERANT_MCU_ARGS
from bench.stack import Stack, _merge
from bench.vm import time_scale

PROGRESS_EVERY_S = 2.0


SPECIAL = {
    "faults": "the fault campaign (`turner bench faults --list` names its rows)",
    "windrow": "scenario 3: survey, map, detect, plan and turn the selected windrows",
    "compost": "a compost season: probe, uplink with outages, plant server and page",
}


def list_scenarios() -> str:
    from bench.scenario import describe

    rows = [*describe(), *SPECIAL.items()]
    width = max(len(n) for n, _ in rows)
    return "\n".join(f"{n:<{width}}  {d}" for n, d in rows)


def run_scenario(
    scenario: Any,
    config: Any,
    out: Path,
    can_bus: tuple[str, str] | None = None,
    pki_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Run one scenario end to end; returns the summary written to summary.json."""
    from bench import commands
    from bench.analysis.report import report_run

    out.mkdir(parents=True, exist_ok=True)
    follower = scenario.driver == "follower"
    sensors_file = nav_sensors = None
    if follower:  # closed loop: navigation follows the path itself (nav/follow.py)
        rows, script_path = None, _write_follow_plan(scenario, out)
        sensors_file, nav_sensors = _write_sensors(scenario, out)
    elif scenario.script:
        script_path = Path(scenario.script)
        rows = commands.read_script(script_path)
    else:
        rows = commands.rows_for_scenario(scenario, config)
        # Navigation keeps its heartbeat (at standstill) until the runner disables.
        # Under emulation an operator's call takes seconds (bench/vm.py).
        hold_s = scenario.duration_s + 5.0 * time_scale()
        if rows and rows[-1].t_s < hold_s:
            rows.append(commands.CommandRow(hold_s, 0.0, 0.0, False))
        script_path = out / "script.csv"
        commands.write_script(rows, script_path)
    # Pause-tolerant link timeouts for this kind of host (see bench/observe.py);
    # a scenario's own configuration file wins over them.
    overrides = _merge(
        BENCH_PROFILE,
        tomllib.loads(Path(scenario.config).read_text()) if scenario.config else {},
    )
    mcu_args = list(PAUSE_TOLERANT_MCU_ARGS)
    for key, flag in (
        ("left_slip", "--left-slip"),
        ("right_slip", "--right-slip"),
        ("yaw_slip", "--yaw-slip"),
        ("track_tau_s", "--track-tau-s"),
        ("drum_tau_s", "--drum-tau-s"),
    ):
        value = getattr(scenario.plant, key)
        if value is not None:
            mcu_args += [flag, repr(value)]
    event_times: list[float] = []
    disable_s = None
    t0_unix = None
    print(f"bench {scenario.name}: {scenario.description}", flush=True)
    gnss_args = ["--sensor-model", str(sensors_file)] if sensors_file else []
    with Stack(
        out,
        config=overrides,
        start_pose=scenario.start_pose(),
        mcu_args=mcu_args,
        gnss=follower,
        gnss_args=gnss_args,
        can_bus=can_bus,
        pki_dir=pki_dir,
    ) as st:
        print(f"  stack up: CAN {st.channel}, OPC-UA {st.endpoint}", flush=True)
        if follower:
            nav = st.start_nav(
                follow=script_path,
                arm=scenario.arm_at_start,
                extra=["--sensors", str(nav_sensors)],
            )
            print(
                f"  nav follows the path on {scenario.sensors.model} sensors; "
                f"GNSS on port {st.gnss_port}",
                flush=True,
            )
        else:
            nav = st.start_nav(script_path, arm=scenario.arm_at_start)
        m = nav.wait_for_line(
            r"SCRIPT START unix_s=(\S+)", (60.0 if follower else 30.0) * time_scale()
        )
        t0_unix = float(m.group(1))
        t0 = time.monotonic() - (time.time() - t0_unix)
        pending = list(scenario.events)
        next_progress = 0.0
        while True:
            t = time.monotonic() - t0
            while pending and pending[0].t_s <= t:
                event = pending.pop(0)
                event_times.append(time.time() - t0_unix)
                perform(st, event)
                print(
                    f"  t={t:6.1f} s  event: {event.action} {event.value or ''} "
                    f"{event.target or ''}",
                    flush=True,
                )
            if t >= scenario.duration_s:
                break
            if t >= next_progress:
                mode = _last_mode(st)
                print(f"  t={t:6.1f}/{scenario.duration_s:.0f} s  PLC {mode}", flush=True)
                next_progress += PROGRESS_EVERY_S
            time.sleep(0.02)
        if scenario.disable_at_end:
            disable_s = time.time() - t0_unix
            try:
                st.operator("disable")
            except Exception as err:  # a PLC killed by the scenario cannot be disabled
                print(f"  disable at the end: {err}", flush=True)
        time.sleep(2.0)  # the bus log shows the PLC silent, the MCU alone
    extra: dict[str, Any] = {
        "loop": scenario.loop,
        "link_timeouts": {
            **overrides.get("watchdog", {}),
            "mcu_plc_timeout_s": float(PAUSE_TOLERANT_MCU_ARGS[1]),
        },
    }
    extra["sensors"] = scenario.sensors.model if follower else None  # no sensors in a replay
    if follower:
        rows, follow_extra = _follow_results(out, st.truth_log)
        extra.update(follow_extra or {})
    summary = report_run(
        out,
        scenario,
        st.truth_log,
        st.bus_log,
        script=rows,
        config=config,
        t0_unix_s=t0_unix,
        event_times_s=event_times or None,
        disable_s=disable_s,
        extra=extra,
    )
    return _follower_checks(out, summary) if follower else summary


def _write_sensors(scenario: Any, out: Path) -> tuple[Path, Path]:
    """The scenario's [sensors] table, resolved, for the MCU simulator (sensors.toml),
    and what navigation knows of it (nav-sensors.toml): the mounting, and a filter
    tuned for the world's kind of error (correlated, or white on the ideal bench)."""
    import tomli_w

    model = scenario.sensors
    table = model.as_table()
    path = out / "sensors.toml"
    path.write_text(tomli_w.dumps({"sensors": table}))
    nav = out / "nav-sensors.toml"
    noise = "white" if model.model == "ideal" else "correlated"
    nav.write_text(tomli_w.dumps({"mounting": table["mounting"], "filter": {"noise": noise}}))
    return path, nav


def _write_follow_plan(scenario: Any, out: Path) -> Path:
    """The scenario's path and drum phase as the plan `turner nav --follow` reads."""
    import tomli_w

    plan: dict[str, Any] = {
        "name": scenario.name,
        "controller": scenario.controller,
        "path": scenario.path.model_dump(),
    }
    if scenario.drum is not None:
        plan["drum"] = {k: v for k, v in scenario.drum.model_dump().items() if v is not None}
    path = out / "follow.toml"
    path.write_text(tomli_w.dumps(plan))
    return path


# The largest spectral line of the angular command beyond the path's own yaw rate
# that still counts as no sustained oscillation (nav.tracker.oscillation_metrics).
# With the realistic sensors the command's noise alone (heading wander, the antenna's
# tilt, multipath) shows lines of up to 2.2 mrad/s on a short run's window; the
# point-to-point weave of the paper scores 27 mrad/s in the tracker's tests.
FOLLOWER_MAX_OSCILLATION_RADPS = 3e-3


def _follower_checks(out: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """Two checks a closed-loop run adds to summary.json: navigation followed the
    path to its end (a run cut short by a safe stop would otherwise pass on a
    short error window), and no sustained oscillation of the angular command."""
    figures = summary.get("follower", {})
    peak = figures.get("oscillation", {}).get("peak_amplitude_radps")
    rows = [
        {
            "check": "follower_reached_end",
            "expected": True,
            "actual": bool(figures.get("completed")),
            "passed": bool(figures.get("completed")),
        },
        {
            "check": "angular_oscillation_peak_radps",
            "expected": f"<= {FOLLOWER_MAX_OSCILLATION_RADPS:g}",
            "actual": peak,
            "passed": peak is not None and peak <= FOLLOWER_MAX_OSCILLATION_RADPS,
        },
    ]
    summary["checks"] = [*summary.get("checks", []), *rows]
    summary["passed"] = all(c["passed"] for c in summary["checks"])
    write_json(out / "summary.json", summary)
    return summary


def _follow_results(out: Path, truth_csv: Path) -> tuple[list[Any] | None, dict[str, Any]]:
    """From nav's follow log: its commands (for the plots) and the follower's figures
    (oscillation of the angular command, estimated cross-track, estimate vs truth)."""
    import numpy as np

    from bench import commands
    from bench.analysis.follow import analyse_log, follow_commands, read_log
    from bench.analysis.metrics import read_truth

    log_path = out / "nav-follow.csv"
    if not log_path.exists():
        return None, {"follower": {"error": "no nav-follow.csv"}}
    log = read_log(log_path)
    truth = read_truth(truth_csv)
    arrays = None
    if truth.unix_s is not None and len(truth):
        offset = float(np.median(truth.unix_s - truth.t_s))
        arrays = (truth.t_s + offset, truth.x_m, truth.y_m, truth.yaw_rad)
    figures = analyse_log(log, arrays)
    rows = [commands.CommandRow(*row) for row in follow_commands(log)] or None
    return rows, {"follower": figures}


def _last_mode(stack: Stack) -> str:
    mode = "STOCK"
    for line in stack.procs["plc"].lines:
        if line.startswith("EVENT ") and " mode=" in line:  # not the audit lines
            mode = line.split(" mode=", 1)[1].split()[0]
    return mode


def perform(stack: Stack, event: Any) -> None:
    """Carry out one scenario event on the running stack."""
    action, value, target = event.action, event.value, event.target
    if action in ("maintenance", "estop"):
        stack.control("panel", f"{action} {value}")
    elif action == "reset" and target != "opcua":
        stack.control("panel", "reset")
    elif action in ("reset", "arm", "disable"):
        stack.operator(action)
    elif action in ("kill", "freeze", "thaw"):
        name = {"mcu": "mcu-sim"}.get(target, target)
        proc = stack.procs[name]
        sig = {"kill": signal.SIGKILL, "freeze": signal.SIGSTOP, "thaw": signal.SIGCONT}[action]
        os.killpg(proc.popen.pid, sig)
    elif action == "mcu":
        stack.control("mcu-sim", value)
    elif action == "panel":
        stack.control("panel", value)
    else:
        raise ValueError(f"unknown event action {action!r}")


def write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")

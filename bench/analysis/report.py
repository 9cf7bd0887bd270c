"""summary.json of a bench run: the metrics and the scenario's expectations checked.

Keys always present: scenario, duration_s, max_2d_error_m, rms_2d_error_m,
limit_violations, final_mcu_mode (None where a run has no such figure, e.g.
no path), then the other metrics of bench/analysis/metrics.py, ``checks`` (one row
per expectation: name, expected, actual, passed) and ``passed``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

REQUIRED_KEYS = (
    "scenario",
    "duration_s",
    "max_2d_error_m",
    "rms_2d_error_m",
    "limit_violations",
    "final_mcu_mode",
)


def check_expectations(expect: Any, metrics: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Rows {check, expected, actual, passed} for a ``bench.scenario.Expect``.

    ``limit_violations`` is always checked (default: none allowed), and
    ``plc_frames_after_disable`` must be 0 whenever the run had a disable; a
    figure that is missing (None) fails its check."""
    rows: list[dict[str, Any]] = []

    def row(check: str, expected: Any, actual: Any, passed: bool) -> None:
        rows.append({"check": check, "expected": expected, "actual": actual, "passed": passed})

    def at_most(check: str, key: str, bound: float | None) -> None:
        if bound is None:
            return
        actual = metrics.get(key)
        row(check, f"<= {bound:g}", actual, actual is not None and actual <= bound)

    lv = metrics.get("limit_violations")
    row(
        "limit_violations",
        f"<= {expect.limit_violations}",
        lv,
        lv is not None and lv <= expect.limit_violations,
    )
    if expect.final_mcu_mode is not None:
        actual = metrics.get("final_mcu_mode")
        row("final_mcu_mode", expect.final_mcu_mode, actual, actual == expect.final_mcu_mode)
    after = metrics.get("plc_frames_after_disable")
    if after is not None:  # a clean disable happened: nothing from the PLC after it
        row("plc_frames_after_disable", 0, after, after == 0)
    if expect.safety_reactions is not None:
        actual = metrics.get("plc_safety_reactions")
        modes = metrics.get("plc_modes")
        row(
            "safety_reactions",
            expect.safety_reactions,
            f"{actual} ({' > '.join(modes)})" if modes else actual,
            actual == expect.safety_reactions,
        )
    at_most("silent_after_s", "plc_silent_after_event_s", expect.silent_after_s)
    at_most("stopped_after_s", "stopped_after_event_s", expect.stopped_after_s)
    at_most("max_2d_error_m", "max_2d_error_m", expect.max_2d_error_m)
    at_most("rms_2d_error_m", "rms_2d_error_m", expect.rms_2d_error_m)
    return rows


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):  # micrometres and microseconds are plenty
        return round(value, 6) if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return _jsonable(value.item())
    return value


def write_summary(
    run_dir: str | Path,
    metrics: Mapping[str, Any],
    checks: list[dict[str, Any]] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``run_dir/summary.json`` and return its path.

    ``metrics``: bench.analysis.metrics.compute_metrics (or RunData.metrics);
    ``checks``: check_expectations rows; ``extra``: anything the runner adds
    (files, process exit codes, scenario description)."""
    missing = [k for k in REQUIRED_KEYS if k not in metrics]
    if missing:
        raise ValueError(f"metrics lack {', '.join(missing)}")
    summary: dict[str, Any] = {k: metrics[k] for k in REQUIRED_KEYS}
    summary.update({k: v for k, v in metrics.items() if k not in summary})
    if checks is not None:
        summary["checks"] = checks
        summary["passed"] = all(c["passed"] for c in checks)
    if extra:
        summary.update(extra)
    out = Path(run_dir) / "summary.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    tmp.replace(out)
    return out


def format_summary(summary: Mapping[str, Any]) -> str:
    """A few readable lines for the terminal."""

    def f(key: str, unit: str = "", fmt: str = ".4f") -> str:
        v = summary.get(key)
        return (
            "n/a" if v is None else (f"{v:{fmt}}{unit}" if isinstance(v, float) else f"{v}{unit}")
        )

    def mm(key: str) -> str:
        v = summary.get(key)
        return "n/a" if not isinstance(v, int | float) else f"{v * 1e3:.1f} mm"

    what = ""
    if summary.get("loop"):
        what = f" ({summary['loop']} loop"
        what += f", {summary['sensors']} sensors)" if summary.get("sensors") else ")"
    lines = [
        f"scenario {summary.get('scenario')}{what}: {f('duration_s', ' s', '.1f')}",
        f"  2D error max {mm('max_2d_error_m')}  rms {mm('rms_2d_error_m')}"
        f"  p95 {mm('p95_2d_error_m')}",
        f"  limit violations {f('limit_violations')}  final MCU mode {f('final_mcu_mode')}",
    ]
    for c in summary.get("checks", []):
        mark = "PASS" if c["passed"] else "FAIL"
        lines.append(f"  [{mark}] {c['check']}: expected {c['expected']}, got {c['actual']}")
    return "\n".join(lines)


DISABLING_ACTIONS = {("maintenance", "on"), ("disable", None)}


def disable_time_s(scenario: Any, event_times_s: list[float] | None = None) -> float | None:
    """When the run's clean disable was requested (scenario time): the first
    maintenance-on or disable event, else the end of the run if the runner
    disables there (``disable_at_end``), else None."""
    times = event_times_s or [ev.t_s for ev in scenario.events]
    for ev, t in zip(scenario.events, times, strict=True):
        if (ev.action, ev.value) in DISABLING_ACTIONS:
            return float(t)
    return float(scenario.duration_s) if scenario.disable_at_end else None


def report_run(
    run_dir: str | Path,
    scenario: Any,
    truth_csv: str | Path,
    bus_log: str | Path,
    *,
    script: Any = None,
    config: Any = None,
    t0_unix_s: float | None = None,
    script_start_s: float | None = None,
    event_times_s: list[float] | None = None,
    disable_s: float | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Metrics, summary.json and the plots of one run, in one call for the runner.

    ``scenario``: a bench.scenario.Scenario; ``script``: the rows or script
    file that was replayed (default: the scenario's own); ``t0_unix_s``: the
    wall-clock time the script started (None: estimated from the bus);
    ``event_times_s``: when the runner really performed each event (default:
    the scenario's times); ``disable_s``: when the clean disable was
    requested (default: ``disable_time_s``). The bus log must go on for a
    moment after the disable (about 1 s) to show the PLC silent. Returns the
    summary as written."""
    from bench import commands
    from bench.analysis import metrics, plots

    if config is None:
        config = scenario.turner_config()
    rows = script if script is not None else commands.rows_for_scenario(scenario, config)
    times = event_times_s or [ev.t_s for ev in scenario.events]
    labels = [" ".join(x for x in (ev.action, ev.value, ev.target) if x) for ev in scenario.events]
    data = metrics.load_run(
        truth_csv,
        bus_log,
        path=scenario.target_path(),
        script=rows,
        config=config,
        scenario=scenario.name,
        t0_unix_s=t0_unix_s,
        script_start_s=script_start_s,
        events=list(zip(times, labels, strict=True)),
        disable_s=disable_s if disable_s is not None else disable_time_s(scenario, times),
        first_event_s=times[0] if times else None,
    )
    files = plots.plot_run(run_dir, data)
    info = {
        "description": scenario.description,
        "driver": scenario.driver,
        "plots": {name: path.name for name, path in files.items()},
    }
    out = write_summary(
        run_dir,
        data.metrics,
        check_expectations(scenario.expect, data.metrics),
        extra={**info, **(extra or {})},
    )
    return json.loads(out.read_text())

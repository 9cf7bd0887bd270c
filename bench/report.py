"""summary.json of a bench run: the metrics and the scenario's expectations checked.

Keys always present: scenario, duration_s, max_2d_error_m, rms_2d_error_m,
limit_violations, final_mcu_mode (None where a run has no such figure, e.g.
no path), then the other metrics of bench/metrics.py, ``checks`` (one row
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

    ``limit_violations`` is always checked (default: none allowed); a figure
    that is missing (None) fails its check."""
    rows: list[dict[str, Any]] = []

    def row(check: str, expected: Any, actual: Any, passed: bool) -> None:
        rows.append({"check": check, "expected": expected, "actual": actual, "passed": passed})

    def at_most(check: str, key: str, bound: float | None) -> None:
        if bound is None:
            return
        actual = metrics.get(key)
        row(check, f"<= {bound:g}", actual, actual is not None and actual <= bound)

    lv = metrics.get("limit_violations")
    row("limit_violations", f"<= {expect.limit_violations}", lv,
        lv is not None and lv <= expect.limit_violations)
    if expect.final_mcu_mode is not None:
        actual = metrics.get("final_mcu_mode")
        row("final_mcu_mode", expect.final_mcu_mode, actual, actual == expect.final_mcu_mode)
    at_most("silent_after_s", "plc_silent_after_event_s", expect.silent_after_s)
    at_most("stopped_after_s", "stopped_after_event_s", expect.stopped_after_s)
    at_most("max_2d_error_m", "max_2d_error_m", expect.max_2d_error_m)
    at_most("rms_2d_error_m", "rms_2d_error_m", expect.rms_2d_error_m)
    return rows


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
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

    ``metrics``: bench.metrics.compute_metrics (or RunData.metrics);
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
        return "n/a" if v is None else (f"{v:{fmt}}{unit}" if isinstance(v, float) else f"{v}{unit}")

    lines = [
        f"scenario {summary.get('scenario')}: {f('duration_s', ' s', '.1f')}",
        f"  2D error max {f('max_2d_error_m', ' m')}  rms {f('rms_2d_error_m', ' m')}",
        f"  limit violations {f('limit_violations')}  final MCU mode {f('final_mcu_mode')}",
    ]
    for c in summary.get("checks", []):
        mark = "PASS" if c["passed"] else "FAIL"
        lines.append(f"  [{mark}] {c['check']}: expected {c['expected']}, got {c['actual']}")
    return "\n".join(lines)

"""The guard scenarios' checks, from the run's bus log, the guard's log and the scene.

Used by the windrow run (bench/windrow.py) whenever the guard is on, and so
by the guard scenarios (bench/guard_bench.py) that are that run with one
scripted object: ``stopped_for_object`` ends the drive a while after the
first protective stop, ``guard_checks`` adds the guard's figures
(bench/analysis/guard_metrics.py) and checks to the run's summary.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

# Each script's object stops the machine once: navigation ends its route on the
# stop and the machine stands until the run disables it, so there is no second.
PROVOKED_STOPS = 1
STAND_AFTER_STOP_S = 8.0
_ROUTE_ONLY = ("follower_reached_end", "windrows_turned", "coverage", "lateral_error_max_m")
_first_stop: dict[str, float] = {}


def stopped_for_object(stack) -> bool:
    """True STAND_AFTER_STOP_S after the guard first reported PROTECTIVE_STOP."""
    key = str(stack.guard_log)
    first = _first_stop.get(key)
    if first is None:
        try:
            with open(stack.guard_log) as fh:
                if any(row.get("verdict") == "PROTECTIVE_STOP" for row in csv.DictReader(fh)):
                    _first_stop[key] = first = time.monotonic()
        except OSError:
            return False
    return first is not None and time.monotonic() - first >= STAND_AFTER_STOP_S


def guard_checks(stack, checks: list[dict[str, Any]], row) -> dict[str, Any]:
    """The guard's figures; its checks added to ``checks``. With an object the
    route's completion checks are taken out (the stop ends the route) and the
    job's "no safety reaction" becomes "exactly the provoked protective stops,
    and nothing else"."""
    from bench.analysis.guard_metrics import guard_summary
    from bench.analysis.metrics import plc_modes, read_bus_log, safety_reactions

    g = guard_summary(stack.bus_log, stack.objects_log)
    g["script"] = stack.guard
    g["detect_ms"] = _detect_ms(stack.guard_log)
    g["lidar_input"] = lidar_input(Path(stack.guard_log).with_name("guard.log"))
    lid = g["lidar_input"] or {}
    # On loopback nothing mangles a packet: any dropped one is the encoder's or the reader's.
    row(
        "lidar_input",
        "VLP-32C frames decoded, no packet dropped",
        {k: lid.get(k) for k in ("packets", "dropped", "frames", "rpm")},
        bool(lid) and lid.get("frames", 0) > 0 and lid.get("dropped") == 0,
    )
    if stack.guard != "none":
        checks[:] = [c for c in checks if c["check"] not in (*_ROUTE_ONLY, "safety_reactions")]
        stops = g["protective_stops"]
        row("protective_stops", PROVOKED_STOPS, stops, stops == PROVOKED_STOPS)
        modes = plc_modes(read_bus_log(stack.bus_log).drive)
        reactions = safety_reactions(modes)
        row(
            "safety_reactions",
            f"{PROVOKED_STOPS} (the protective stop only)",
            f"{reactions} ({' > '.join(modes)}), {g['stops_other']} for another cause",
            reactions == stops == PROVOKED_STOPS and g["stops_other"] == 0,
        )
        d = g["min_object_distance_m"]
        row("min_object_distance_m", "> 0", d, d is not None and d > 0)
    else:
        row("protective_stops", 0, g["protective_stops"], g["protective_stops"] == 0)
    row("false_stops", 0, g["false_stops"], g["false_stops"] == 0)
    return g


def lidar_input(guard_process_log: Path) -> dict[str, Any] | None:
    """The guard's last report of its LiDAR input (packets, dropped, frames,
    rpm, the sensor clock's estimate), from its process log."""
    import ast

    try:
        lines = guard_process_log.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        head, sep, tail = line.partition("LiDAR input ")
        if sep and tail.startswith("{"):
            try:
                return ast.literal_eval(tail.replace("nan", "None"))
            except (ValueError, SyntaxError):
                continue
    return None


def _detect_ms(path) -> dict[str, float] | None:
    import numpy as np

    try:
        with open(path) as fh:
            ms = np.array([float(r["detect_ms"]) for r in csv.DictReader(fh)])
    except (OSError, KeyError, ValueError):
        return None
    if ms.size == 0:
        return None
    return {
        "frames": int(ms.size),
        "p50": round(float(np.percentile(ms, 50)), 2),
        "p99": round(float(np.percentile(ms, 99)), 2),
        "max": round(float(ms.max()), 2),
    }

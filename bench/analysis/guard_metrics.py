"""What a guard run shows, from the independent bus log and the scene's truth.

* ``protective_stops``: AUTO -> SAFE_STOP transitions of the PLC (PlcMode in
  PLC_DriveCommand on the hub's bus log) while the latest Guard_Status said
  PROTECTIVE_STOP;
* ``false_stops``: those of them with no scripted object within
  ``FALSE_STOP_M`` of the machine's footprint at that moment (objects.csv):
  the windrow, the ground or dust stopped the machine;
* ``min_object_distance_m``: the smallest true distance between the machine's
  footprint and an object's over the run (> 0: no contact);
* ``guard_warnings``: WARNING episodes (rising edges) in Guard_Status;
* ``stops_other``: AUTO -> SAFE_STOP for any other reason.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import can
import numpy as np

from dbc import load_database
from dbc.contract import DRIVE_COMMAND, GUARD_STATUS

FALSE_STOP_M = 6.0


def _frames(bus_log: Path) -> tuple[list[tuple[float, int]], list[tuple[float, int, float]]]:
    db = load_database()
    drive, guard = (
        db.get_message_by_name(DRIVE_COMMAND),
        db.get_message_by_name(GUARD_STATUS),
    )
    modes, verdicts = [], []
    for msg in can.LogReader(str(bus_log)):
        if msg.is_error_frame or msg.is_extended_id:
            continue
        try:
            if msg.arbitration_id == drive.frame_id:
                v = drive.decode(msg.data, decode_choices=False)
                modes.append((msg.timestamp, int(v["PlcMode"])))
            elif msg.arbitration_id == guard.frame_id:
                v = guard.decode(msg.data, decode_choices=False)
                verdicts.append((msg.timestamp, int(v["GuardState"]), float(v["ObjectDistance"])))
        except Exception:  # noqa: BLE001 - a corrupted frame (fault rows) is no verdict
            continue
    return modes, verdicts


def _objects(objects_log: Path) -> tuple[np.ndarray, np.ndarray]:
    t, dist = [], []
    if objects_log.exists():
        with open(objects_log) as fh:
            for row in csv.DictReader(fh):
                t.append(float(row["t_unix"]))
                dist.append(float(row["distance_m"]))
    return np.asarray(t), np.asarray(dist)


def guard_summary(bus_log: Path, objects_log: Path) -> dict[str, Any]:
    modes, verdicts = _frames(bus_log)
    t_obj, d_obj = _objects(objects_log)
    finite = d_obj[np.isfinite(d_obj)]
    v_t = np.array([v[0] for v in verdicts])
    stops, false_stops, other = [], 0, 0
    for (_t0, m0), (t1, m1) in zip(modes, modes[1:], strict=False):
        if not (m0 == 2 and m1 == 3):
            continue
        i = int(np.searchsorted(v_t, t1)) - 1
        state = verdicts[i][1] if i >= 0 else None
        if state != 2:
            other += 1
            continue
        near = np.abs(t_obj - t1) <= 0.5
        d_near = d_obj[near & np.isfinite(d_obj)]
        nearest = float(d_near.min()) if d_near.size else math.inf
        false = not nearest <= FALSE_STOP_M
        false_stops += int(false)
        stops.append(
            {
                "t_unix": round(t1, 3),
                "guard_distance_m": round(verdicts[i][2], 2),
                "true_distance_m": None if math.isinf(nearest) else round(nearest, 3),
                "false": false,
            }
        )
    states = [v[1] for v in verdicts]
    warnings = sum(1 for a, b in zip(states, states[1:], strict=False) if b == 1 and a != 1)
    return {
        "min_object_distance_m": round(float(finite.min()), 3) if finite.size else None,
        "protective_stops": len(stops),
        "false_stops": false_stops,
        "guard_warnings": warnings,
        "stops_other": other,
        "guard_frames": len(verdicts),
        "stops": stops,
    }

"""`turner bench guard person | loader | hidden`: the protective field on the bench.

Each is scenario 3 (bench/windrow.py: survey, map, detect, plan, drive the
whole stack) with the guard on (`turner guard` judging live LiDAR frames
that mcu-sim casts from the true pose, sim/guard_scene.py) and one
scripted object:

* ``guard_person``: a person walks in from the side and stands in the path
  while the machine turns the windrow;
* ``guard_loader``: a wheel loader crosses the road during the approach and
  stops across it;
* ``guard_hidden``: a person lies on the ground beyond the far end of the
  windrow being turned, hidden behind its cap.

The run ends a few seconds after the protective stop (the machine stands
before the object; the PLC has disabled). ``summary.json`` holds, under
``guard``, bench/analysis/guard_metrics.py's figures, and the checks
(bench/analysis/guard_checks.py): exactly the one
protective stop the object provokes (``PROVOKED_STOPS``) and no other safety
reaction (``safety_reactions``: the PLC's modes ARMING > AUTO > SAFE_STOP >
DISABLING, the SAFE_STOP entered from AUTO while Guard_Status said
PROTECTIVE_STOP; a FAULT in the spin-down or a stop for another cause fails),
``min_object_distance_m > 0`` (no contact), no false stop.
`turner bench windrow --guard` runs scenario 3 itself with the guard on: no
stop at all, no safety reaction, no false stop.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from bench.windrow import WindrowSettings

SCENARIOS = {"guard_person": "person", "guard_loader": "loader", "guard_hidden": "hidden"}


def run_guard_scenario(scenario: str, settings: WindrowSettings) -> int:
    """Scenario 3's run with the guard and the scenario's moving objects."""
    from bench.windrow import run_windrow

    return run_windrow(
        replace(
            settings,
            guard=SCENARIOS[scenario],
            windrows=settings.windrows or "2",
            no_park=True,
            out=settings.out or time.strftime(f"runs/{scenario}-%Y%m%d-%H%M%S"),
        )
    )

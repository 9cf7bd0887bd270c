"""The path-following controllers navigation can run, by name.

``tracker``: the Stanley-type PathTracker (the default: as accurate, 16 times
cheaper). ``mpc``: the MPC with the drive lag and dead time in its model.
``mpc-kinematic``: the same MPC on the paper's kinematic model alone. All
three step as ``step(pose, dt_s) -> (V, omega, status)``. The controllers are
imported when one is made, so the names stay cheap to import (CLI, scenarios).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from nav.mpc import MpcParams, MpcTracker
    from nav.path import Path
    from nav.tracker import PathTracker, TrackerParams
    from safety.params import Limits

# Control rate each is meant to run at: the MPC's QP costs ~0.5 ms, its model
# nodes are 0.1 s apart; the tracker is cheap and gains from a faster loop.
CONTROLLER_RATE_HZ = {"tracker": 50.0, "mpc": 20.0, "mpc-kinematic": 20.0}
CONTROLLERS = tuple(CONTROLLER_RATE_HZ)


def make_controller(
    kind: str,
    path: Path,
    limits: Limits,
    track_gauge_m: float,
    *,
    cruise_speed_mps: float | None = None,
    tracker: TrackerParams | None = None,
    mpc: MpcParams | None = None,
) -> PathTracker | MpcTracker:
    """A fresh controller for ``path`` (ValueError names an unknown kind)."""
    if kind == "tracker":
        from nav.tracker import PathTracker, TrackerParams

        params = tracker or TrackerParams()
        if cruise_speed_mps is not None:
            params = replace(params, cruise_speed_mps=cruise_speed_mps)
        return PathTracker(path, limits, track_gauge_m, params)
    if kind in ("mpc", "mpc-kinematic"):
        from nav.mpc import MpcParams, MpcTracker

        params = mpc or MpcParams()
        if cruise_speed_mps is not None:
            params = replace(params, cruise_speed_mps=cruise_speed_mps)
        if kind == "mpc-kinematic":
            params = replace(params, drive_lag_s=0.0, command_delay_s=0.0)
        return MpcTracker(path, limits, track_gauge_m, params)
    raise ValueError(f"unknown controller {kind!r} (choose from {', '.join(CONTROLLERS)})")

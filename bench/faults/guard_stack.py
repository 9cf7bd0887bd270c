"""The stack every guard row of the fault campaign runs on.

The guard judging the demo plant's frames from its start pose (an empty
approach ahead), started by the row itself (``guard = "none"``): shared by
the guard-link rows (bench/faults/rows.py), the misbehaving-LiDAR rows
(bench/faults/guard.py) and the program's own checks (bench/faults/program.py).
"""

from __future__ import annotations

from typing import Any

GUARD_POSE = (36.36766, -11.47273, 3.014469)  # sim.plants.generate(1, "demo").start_pose
GUARD_KW: dict[str, Any] = {"guard": "none", "guard_plant": "demo:1", "start_pose": GUARD_POSE}

"""TUM trajectories (``t x y z qx qy qz qw``): the pose log a mapping drive leaves.

Written by the simulated survey and by recorders, read by the map
(nav/windrows/mapping.py ``read_poses``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sensing.cloud_io import write_text_atomic


def write_tum(path: str | Path, t_s: np.ndarray, xyz_m: np.ndarray, attitude: Rotation) -> Path:
    """A TUM trajectory (float64 text, 4 decimals in position, 9 in the quaternion)."""
    q = attitude.as_quat()
    rows = ["# t x y z qx qy qz qw"]
    for k in range(len(t_s)):
        x, y, z = xyz_m[k]
        rows.append(
            f"{t_s[k]:.6f} {x:.4f} {y:.4f} {z:.4f} "
            f"{q[k, 0]:.9f} {q[k, 1]:.9f} {q[k, 2]:.9f} {q[k, 3]:.9f}"
        )
    return write_text_atomic(path, "\n".join(rows) + "\n")

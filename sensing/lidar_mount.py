"""The LiDAR's mount on the machine: sensor -> body, from the configuration's ``[lidar]``.

Body frame x forward, y left, z up, origin on the ground between the tracks
under the drum. The simulated LiDAR casts its rays through it and the map
(nav/windrows/mapping.py) georeferences recorded scans through it: one
definition of where the sensor sits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Mount:
    """Sensor -> body: rotation (tilt about y, + nose down; roll about x; yaw about z)
    and the lever arm (sensor origin in the body frame)."""

    tilt_rad: float
    roll_rad: float
    yaw_rad: float
    lever_arm_m: tuple[float, float, float]

    @classmethod
    def from_config(cls, lidar) -> Mount:
        return cls(
            math.radians(lidar.tilt_deg),
            math.radians(lidar.roll_deg),
            math.radians(lidar.yaw_deg),
            (lidar.lever_arm_x_m, lidar.lever_arm_y_m, lidar.lever_arm_z_m),
        )

    @property
    def rotation(self) -> Rotation:
        return Rotation.from_euler("ZYX", [self.yaw_rad, self.tilt_rad, self.roll_rad])

    def to_body(self, p_sensor: np.ndarray) -> np.ndarray:
        return self.rotation.apply(p_sensor) + np.asarray(self.lever_arm_m)

"""The protective field from the configuration: one source for the guard and the bench.

The machine's footprint, the stop ramp, ``[guard]`` and the ``[lidar]``
mount give safety/protective_field.py's ``FieldParams``; the judging itself
stays pure there.
"""

from __future__ import annotations

import math


def field_params(config):
    """The protective field from the configuration (one source for the guard
    and the bench): machine footprint, stop ramp, [guard], [lidar] mount."""
    from safety.protective_field import FieldParams
    from sensing.lidar_mount import Mount

    g, m = config.guard, config.machine
    front = 0.5 * m.length_m
    sx, sz, slope = lowest_beam(Mount.from_config(config.lidar), g)
    return FieldParams(
        reaction_time_s=g.reaction_time_s,
        decel_mps2=config.stop.decel_mps2,
        margin_m=g.margin_m,
        min_length_m=g.min_length_m,
        half_width_m=0.5 * m.outer_width_m + g.width_margin_m,
        front_x_m=front,
        warning_time_s=g.warning_time_s,
        warning_min_m=g.warning_min_m,
        min_object_height_m=g.min_object_height_m,
        min_points=g.min_points,
        sensor_x_m=sx,
        sensor_z_m=sz,
        beam_down_slope=slope,
        sensor_y_m=config.lidar.lever_arm_y_m,
        min_range_m=g.min_range_m,
        blocked_share=g.blocked_share,
    )


def lowest_beam(mount, guard) -> tuple[float, float, float]:
    """The sensor's origin (body x, z) and how fast its lowest beam straight
    ahead drops per metre (from the mount and ``guard.lidar_fov_down_deg``)."""
    el = math.radians(guard.lidar_fov_down_deg)
    d = mount.rotation.apply([math.cos(el), 0.0, math.sin(el)])
    lx, _, lz = mount.lever_arm_m
    if d[0] <= 1e-6 or d[2] >= -1e-6:
        raise ValueError("the LiDAR's lowest beam does not look down ahead: no protective field")
    return float(lx), float(lz), float(-d[2] / d[0])

"""Differential-drive kinematics of the tracked turner (paper, section 2.3.5).

Body motion is (V, omega): forward speed and yaw rate, positive omega turns
left. Track speeds are the tracks' ground speeds in m/s; the gauge b is the
distance between the track centres (``Machine.track_gauge_m``). Plain floats,
no numpy: this runs in every 10 ms scan.
"""

from __future__ import annotations


def body_to_tracks(
    linear_mps: float, angular_radps: float, track_gauge_m: float
) -> tuple[float, float]:
    """Inverse kinematics: (left, right) = (V - omega*b/2, V + omega*b/2)."""
    half = 0.5 * angular_radps * track_gauge_m
    return linear_mps - half, linear_mps + half


def tracks_to_body(left_mps: float, right_mps: float, track_gauge_m: float) -> tuple[float, float]:
    """Forward kinematics: V = (l + r)/2, omega = (r - l)/b."""
    return 0.5 * (left_mps + right_mps), (right_mps - left_mps) / track_gauge_m


def track_speed_to_sprocket_radps(speed_mps: float, sprocket_radius_m: float) -> float:
    """Sprocket angular speed that drives a track at ``speed_mps`` (omega = v / r)."""
    return speed_mps / sprocket_radius_m


def sprocket_radps_to_track_speed(sprocket_radps: float, sprocket_radius_m: float) -> float:
    """Track ground speed from the sprocket's angular speed (v = omega * r), no slip."""
    return sprocket_radps * sprocket_radius_m

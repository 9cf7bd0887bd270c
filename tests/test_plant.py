"""The tracked-vehicle plant: kinematics, drive lag, slip, encoders, IMU."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.plant import Plant, PlantParams, wrap_angle


def run(plant: Plant, left: float, right: float, duration_s: float, dt_s: float = 0.005):
    steps = round(duration_s / dt_s)
    poses = []
    for _ in range(steps):
        s = plant.step(left, right, 0.0, dt_s)
        poses.append((s.x_m, s.y_m, s.yaw_rad))
    return np.array(poses)


def fit_circle(points: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle (Kasa fit): centre x, centre y, radius."""
    x, y = points[:, 0], points[:, 1]
    a = np.column_stack([2 * x, 2 * y, np.ones_like(x)])
    cx, cy, c = np.linalg.lstsq(a, x**2 + y**2, rcond=None)[0]
    return cx, cy, math.sqrt(c + cx**2 + cy**2)


def test_straight_line_distance_matches_lagged_speed():
    tau, v, t_end = 0.15, 1.0, 5.0
    plant = Plant(PlantParams(track_tau_s=tau))
    run(plant, v, v, t_end)
    s = plant.state
    expected = v * (t_end - tau * (1 - math.exp(-t_end / tau)))  # integral of the lag
    assert s.x_m == pytest.approx(expected, abs=1e-9)
    assert s.y_m == pytest.approx(0.0, abs=1e-12)
    assert s.yaw_rad == pytest.approx(0.0, abs=1e-12)


def test_straight_line_follows_start_heading():
    plant = Plant(PlantParams(track_tau_s=0.0), x0_m=10.0, y0_m=-5.0, yaw0_rad=math.pi / 2)
    run(plant, 0.5, 0.5, 4.0)
    assert plant.state.x_m == pytest.approx(10.0, abs=1e-9)
    assert plant.state.y_m == pytest.approx(-3.0, abs=1e-9)


@pytest.mark.parametrize("tau_s", [0.0, 0.15])
def test_circle_radius_matches_kinematic_model(tau_s):
    b, vl, vr = 3.3, 0.3, 0.5
    plant = Plant(PlantParams(track_gauge_m=b, track_tau_s=tau_s))
    poses = run(plant, vl, vr, 40.0)
    expected = b / 2 * (vr + vl) / (vr - vl)
    _, _, radius = fit_circle(poses[400:])  # after the lag has settled
    assert radius == pytest.approx(expected, rel=1e-6)
    assert plant.imu().yaw_rate_radps == pytest.approx((vr - vl) / b, rel=1e-6)


def test_turn_direction_is_counter_clockwise_when_right_is_faster():
    plant = Plant(PlantParams(track_tau_s=0.0))
    run(plant, 0.2, 0.4, 2.0)
    assert plant.state.yaw_rad > 0
    assert plant.state.y_m > 0


def test_pose_barely_depends_on_step_size():
    """Exact lag + exact arc: a 50 ms step lands where a 1 ms step does."""
    finals = []
    for dt in (0.001, 0.05):
        plant = Plant(PlantParams(track_tau_s=0.15))
        for k in range(round(10.0 / dt)):
            t = k * dt
            left = 0.6 if t < 5 else -0.2  # a command change on a step boundary of both
            plant.step(left, 0.8, 0.0, dt)
        finals.append((plant.state.x_m, plant.state.y_m, plant.state.yaw_rad))
    (x1, y1, a1), (x2, y2, a2) = finals
    assert math.hypot(x1 - x2, y1 - y2) < 2e-3
    assert abs(wrap_angle(a1 - a2)) < 1e-9  # heading is integrated exactly


def test_lag_time_constant():
    tau = 0.2
    plant = Plant(PlantParams(track_tau_s=tau, drum_tau_s=0.5))
    dt = 0.001
    for _ in range(round(tau / dt)):
        plant.step(1.0, -1.0, 3.0, dt)
    assert plant.state.left_mps == pytest.approx(1 - math.exp(-1), rel=1e-9)
    assert plant.state.right_mps == pytest.approx(-(1 - math.exp(-1)), rel=1e-9)
    for _ in range(round(0.3 / dt)):
        plant.step(1.0, -1.0, 3.0, dt)
    assert plant.state.drum_rps == pytest.approx(3.0 * (1 - math.exp(-1)), rel=1e-9)


def test_yaw_slip_reduces_the_turn():
    no_slip, slip = Plant(PlantParams()), Plant(PlantParams(yaw_slip=0.3))
    run(no_slip, 0.3, 0.5, 10.0)
    run(slip, 0.3, 0.5, 10.0)
    assert slip.state.yaw_rad == pytest.approx(0.7 * no_slip.state.yaw_rad, rel=1e-9)
    _, _, r_slip = fit_circle(run(slip, 0.3, 0.5, 60.0))
    assert r_slip > 6.6 * 1.3  # wider circle than the kinematic 6.6 m


def test_longitudinal_slip_shortens_travel_but_not_encoder_counts():
    params = PlantParams(track_tau_s=0.0, left_slip=0.1, right_slip=0.1)
    slip, grip = Plant(params), Plant(PlantParams(track_tau_s=0.0))
    run(slip, 1.0, 1.0, 5.0)
    run(grip, 1.0, 1.0, 5.0)
    assert slip.state.x_m == pytest.approx(0.9 * grip.state.x_m, rel=1e-9)
    assert slip.encoder_counts() == grip.encoder_counts()  # encoders see the sprocket


def test_one_sided_slip_turns_toward_the_slipping_track():
    plant = Plant(PlantParams(track_tau_s=0.0, left_slip=0.2))
    run(plant, 1.0, 1.0, 3.0)
    assert plant.state.yaw_rad > 0  # the left side loses ground: the machine veers left
    assert plant.state.y_m > 0


def test_encoder_counts_consistent_with_distance():
    r, cpr = 0.3, 4096
    plant = Plant(PlantParams(sprocket_radius_m=r, encoder_counts_per_rev=cpr, track_tau_s=0.1))
    run(plant, 0.8, 0.8, 7.3)
    distance = plant.state.x_m
    expected = distance / (2 * math.pi * r) * cpr
    left, right = plant.encoder_counts()
    assert abs(left - expected) <= 1 and abs(right - expected) <= 1
    assert plant.sprocket_speeds_radps()[0] == pytest.approx(plant.state.left_mps / r)


def test_encoder_counts_go_down_in_reverse():
    plant = Plant(PlantParams(track_tau_s=0.0))
    run(plant, -0.5, -0.5, 2.0)
    left, right = plant.encoder_counts()
    assert left < 0 and right < 0
    assert plant.state.x_m == pytest.approx(-1.0, abs=1e-9)


def test_imu_accelerations():
    plant = Plant(PlantParams(track_tau_s=0.5))
    plant.step(1.0, 1.0, 0.0, 0.001)
    imu = plant.imu()
    assert imu.accel_x_mps2 == pytest.approx((1.0 - plant.state.left_mps) / 0.5)
    assert imu.accel_y_mps2 == pytest.approx(0.0)
    steady = Plant(PlantParams(track_tau_s=0.0))
    run(steady, 0.3, 0.5, 1.0)
    v, w = 0.4, 0.2 / 3.3
    imu = steady.imu()
    assert imu.accel_x_mps2 == 0.0
    assert imu.accel_y_mps2 == pytest.approx(v * w)  # centripetal, to the left


def test_invalid_parameters_are_refused():
    with pytest.raises(ValueError, match="track_gauge_m"):
        PlantParams(track_gauge_m=0.0)
    with pytest.raises(ValueError, match="yaw_slip"):
        PlantParams(yaw_slip=1.0)
    with pytest.raises(ValueError, match="dt_s"):
        Plant().step(0.0, 0.0, 0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(
    commands=st.lists(
        st.tuples(
            st.floats(-1.5, 1.5),
            st.floats(-1.5, 1.5),
            st.floats(0.001, 0.1),
        ),
        min_size=1,
        max_size=40,
    ),
    tau=st.floats(0.0, 1.0),
)
def test_lag_never_overshoots(commands, tau):
    """Each track speed stays between its previous value and the command held
    over the step (a first-order lag cannot overshoot), and the heading stays
    in (-pi, pi]."""
    plant = Plant(PlantParams(track_tau_s=tau))
    for left, right, dt in commands:
        before = (plant.state.left_mps, plant.state.right_mps)
        plant.step(left, right, 0.0, dt)
        after = (plant.state.left_mps, plant.state.right_mps)
        for b, a, c in zip(before, after, (left, right), strict=True):
            assert min(b, c) - 1e-12 <= a <= max(b, c) + 1e-12
        assert -math.pi < plant.state.yaw_rad <= math.pi


def test_slip_grows_with_the_drum_and_soft_ground():
    """The drum's load adds ``drum_slip`` (in proportion to its speed) and soft ground
    the caller's ``ground_slip`` to both tracks: the machine covers less ground for
    the same sprocket speed, the encoders (the sprocket) do not see it."""
    params = PlantParams(track_tau_s=0.0, drum_tau_s=0.0, left_slip=0.02, right_slip=0.02)
    loaded = PlantParams(
        track_tau_s=0.0, drum_tau_s=0.0, left_slip=0.02, right_slip=0.02, drum_slip=0.03
    )
    idle, drum = Plant(params), Plant(loaded)
    for _ in range(1000):
        idle.step(0.4, 0.4, 3.0, 0.005)
        drum.step(0.4, 0.4, 3.0, 0.005)
    # (the first 5 ms step starts with the drum still at rest)
    assert drum.state.x_m == pytest.approx(idle.state.x_m * 0.95 / 0.98, abs=1e-4)
    assert drum.encoder_counts() == idle.encoder_counts()
    soft = Plant(params)
    soft.ground_slip = 0.01
    for _ in range(1000):
        soft.step(0.4, 0.4, 0.0, 0.005)
    assert soft.state.x_m == pytest.approx(0.4 * 5.0 * 0.97, rel=1e-6)

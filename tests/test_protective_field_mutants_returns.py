"""Tests written to kill mutants of safety/protective_field.py that survived the
mutation run of 2026-12-25 (commit 293039a): the count of returns in the
field's region (returns_in_field) and the counts and places a verdict
reports (judge). Each docstring names the rule, the comment after it the
mutants it kills. Synthetic clouds, straight ahead (curvature 0: arc
coordinates are body x and y).
"""

from __future__ import annotations

import numpy as np

from safety.protective_field import (
    FieldParams,
    Verdict,
    judge,
    returns_in_field,
    returns_near_sensor,
)

P = FieldParams()


def ground(x0=2.6, x1=12.0, half=3.0, step=0.05) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(-half, half, step))
    return np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])


def post(x, y, height=1.75, width=0.08, step=0.04) -> np.ndarray:
    """A thin upright post (its near face and top) standing on the ground at x."""
    ys = np.arange(y - width / 2, y + width / 2 - 1e-9, step)
    zs = np.arange(0.0, height, 0.1)
    face = np.array([(x, yy, zz) for yy in ys for zz in zs])
    top = np.array([(x + dx, yy, height) for yy in ys for dx in (0.04, 0.08, 0.12)])
    return np.vstack([face, top])


def test_a_single_return_in_the_field_is_counted():
    """One finite return in the field's region counts one; none counts none."""
    # returns_in_field_18 (a cloud of one taken as empty)
    one = np.array([[P.front_x_m + 0.5, 0.0, 0.0]])
    assert returns_in_field(one, 0.0, 1.0, P) == 1
    assert returns_in_field(np.empty((0, 3)), 0.0, 1.0, P) == 0
    assert returns_in_field(np.array([[np.nan, 0.0, 0.0]]), 0.0, 1.0, P) == 0


def test_a_float32_cloud_counts_as_its_exact_float64_copy():
    """A LiDAR driver delivers float32: the count of returns in the field must
    not depend on the cloud's float type. A return at float32(2.8) m lies
    below 2.8 m, inside a region that ends at front + 0.3 = 2.8 m."""
    # returns_in_field_7 / _9 (the cloud kept in float32: the bounds rounded to float32)
    length = 0.3
    end = P.front_x_m + length
    x = np.float32(end)
    assert float(x) < end  # float32(2.8) = 2.7999999523...
    cloud32 = np.array([[x, 0.0, 0.0], [P.front_x_m + 0.1, 0.0, 0.0]], dtype=np.float32)
    assert returns_in_field(cloud32.astype(np.float64), 0.0, length, P) == 2
    assert returns_in_field(cloud32, 0.0, length, P) == 2


def test_a_fault_verdict_carries_no_object_places():
    """A frame that cannot be judged (too few returns where the machine goes)
    is FAULT with no object: its places are an empty list of (x, y)."""
    # judge_56 (None), _73 (one place of garbage), _74 (three columns)
    v = judge(ground(x1=3.0, step=0.5), 0.0, 0.0, P)
    assert v.verdict is Verdict.FAULT
    assert isinstance(v.objects_xy_m, np.ndarray) and v.objects_xy_m.shape == (0, 2)
    assert v.object_cells == 0


def test_a_stop_or_warning_verdict_reports_its_returns_in_the_field_and_near_the_sensor():
    """Whatever the verdict, it reports how many finite returns lay in the
    field's region and how many right at the sensor's window (a few drops on
    it, far below the blocked share)."""
    # judge_204 / _215 (field_returns None or missing), _205 / _216 (near_returns)
    sensor = np.array([P.sensor_x_m, P.sensor_y_m, P.sensor_z_m])
    drops = sensor + np.array([[0.0, 0.0, -0.1], [0.05, 0.0, -0.1], [0.0, 0.05, -0.1]])
    cloud = np.vstack([ground(), post(4.0, 0.0), drops])
    finite, near = returns_near_sensor(cloud, P)
    assert near == 3 and near < P.blocked_share * finite
    v = judge(cloud, 0.0, 0.0, P)
    assert v.verdict in (Verdict.WARNING, Verdict.PROTECTIVE_STOP), v
    assert v.field_returns == returns_in_field(cloud, 0.0, v.warning_length_m + P.lookahead_m, P)
    assert v.field_returns >= P.min_returns
    assert v.near_returns == 3


def test_a_cloud_given_as_rows_with_a_missing_value_counts_it_as_no_return():
    """A cloud may come as any array-like of numbers, e.g. a list of rows;
    each is read as float, and a missing value (None, read as NaN) is no
    return: not counted among the finite ones, not near the sensor."""
    # returns_near_sensor_7 / _9 (the rows kept as objects: no float, TypeError)
    at_window = [P.sensor_x_m, P.sensor_y_m, P.sensor_z_m - 0.1]
    rows = [[None, 0.0, 0.0], at_window, [P.front_x_m + 0.5, 0.0, 0.0]]
    assert returns_near_sensor(rows, P) == (2, 1)
    assert returns_in_field(rows, 0.0, 1.0, P) == 1

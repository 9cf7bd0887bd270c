"""Route planning on generated plants: turns that fit, nothing crossed, every windrow in full.

The windrows are the plants' true ones stated as detection would state them
(tests/windrow_truth.py), so these tests plan without running detection.
Every check of a planned route is the exact one (shapely footprints along
the whole route, nav.route.planner.check_route), not the planner's raster.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon

from nav.route.dubins import candidates
from nav.route.planner import RouteParams, check_route, plan_route
from nav.route.site import RouteError, read_site
from sim.plants import generate
from tests.windrow_truth import windrows_from_truth

PARAMS = RouteParams()


def _site(plant, tmp_path):
    files = plant.write(tmp_path)
    return read_site(files["site"])


def _start(plant):
    x, y, yaw = plant.start_pose
    return (x + plant.origin_xy[0], y + plant.origin_xy[1], yaw)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    plant = generate(1, "demo")
    site = _site(plant, tmp_path_factory.mktemp("demo"))
    windrows = windrows_from_truth(plant)
    route = plan_route(windrows, [2, 4], _start(plant), site.boundary, site.obstacles, site.park)
    return plant, site, windrows, route


def test_route_crosses_nothing_and_turns_within_the_radius(demo):
    """No segment's footprint touches a windrow it is not turning, a structure or
    the boundary; no arc is tighter than the least turning radius."""
    _plant, site, windrows, route = demo
    checks = check_route(route, windrows, site.boundary, site.obstacles)
    assert checks["violations"] == []
    assert checks["max_curvature_1pm"] <= 1.0 / PARAMS.min_turn_radius_m * 1.02
    assert checks["max_joint_gap_m"] < 1e-6  # one continuous forward path


def test_each_selected_windrow_traversed_in_full_with_the_drum(demo):
    _plant, _site, _windrows, route = demo
    checks = check_route(route, demo[2], demo[1].boundary, demo[1].obstacles)
    assert checks["traversed_in_full"] == {2: True, 4: True}
    kinds = [s.kind for s in route.segments]
    assert kinds == [
        "approach",
        "lead_in",
        "windrow",
        "lead_out",
        "run_out",
        "turn",
        "lead_in",
        "windrow",
        "lead_out",
        "run_out",
        "park",
    ]
    for seg in route.segments:
        assert seg.drum == (seg.kind in ("lead_in", "windrow", "lead_out"))
    # the lead-in is straight and in line with the traverse (fig. 20's alignment)
    for a, b in zip(route.segments, route.segments[1:], strict=False):
        if a.kind == "lead_in":
            assert np.ptp(np.unwrap(a.poses[:, 2])) < 1e-9
            assert abs(math.remainder(a.poses[-1, 2] - b.poses[0, 2], 2 * math.pi)) < 0.02


def test_optimal_order_is_no_longer_than_the_given_one(tmp_path):
    plant = generate(1, "demo")
    site = _site(plant, tmp_path)
    windrows = windrows_from_truth(plant)
    given_ = plan_route(windrows, [4, 1], _start(plant), site.boundary, site.obstacles, site.park)
    best = plan_route(
        windrows, [4, 1], _start(plant), site.boundary, site.obstacles, site.park, "optimal"
    )
    assert best.length_m <= given_.length_m + 1e-6
    assert sorted(w for w, _ in best.order) == [1, 4]
    assert check_route(best, windrows, site.boundary, site.obstacles)["violations"] == []


def test_unknown_windrow_is_named(tmp_path):
    plant = generate(0, "short")
    site = _site(plant, tmp_path)
    with pytest.raises(RouteError, match=r"windrow 7 does not exist \(the map has 1, 2\)"):
        plan_route(windrows_from_truth(plant), [7], _start(plant), site.boundary)


def test_start_on_a_windrow_is_refused(tmp_path):
    plant = generate(0, "short")
    site = _site(plant, tmp_path)
    w = windrows_from_truth(plant)
    mid = w[1].ridge[len(w[1].ridge) // 2]
    with pytest.raises(RouteError, match="start pose .* touches windrow 2"):
        plan_route(w, [1], (mid[0], mid[1], 0.0), site.boundary)


def test_boundary_too_tight_names_the_windrow_end(tmp_path):
    """A boundary drawn right round the windrows leaves no room to line up."""
    plant = generate(0, "short")
    w = windrows_from_truth(plant)
    start = _start(plant)
    hull = Polygon(np.vstack([x.base_outline for x in w])).convex_hull.buffer(3.0)
    tight = hull.union(Point(start[:2]).buffer(9.5))  # room where it waits, none at the ends
    with pytest.raises(RouteError, match="windrow 1 cannot be turned: .*touches the boundary"):
        plan_route(w, [1], start, tight)


def test_blocked_way_names_the_obstacle(tmp_path):
    """A wall across the yard between the start and the windrows: the error
    names what blocks the way."""
    plant = generate(0, "short")
    site = _site(plant, tmp_path)
    w = windrows_from_truth(plant)
    start = site.park  # waiting by the loading station, penned in
    sx, sy = start[0], start[1]
    ring = Polygon([(sx - 5, sy - 5), (sx + 5, sy - 5), (sx + 5, sy + 5), (sx - 5, sy + 5)])
    wall = ring.buffer(0.3).difference(ring.buffer(-0.3))
    with pytest.raises(RouteError, match="no feasible .*(pen|the boundary)"):
        plan_route(w, [1], start, site.boundary, [("the pen", wall)], park=None)


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-math.pi, math.pi)),
    st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-math.pi, math.pi)),
    st.floats(1.0, 8.0),
)
def test_dubins_paths_end_on_the_goal_and_never_turn_tighter(a, b, r):
    """Every Dubins candidate starts at the start pose, ends at the goal pose
    (position and heading), its arcs have the given radius, and the first
    candidate is the shortest."""
    paths = candidates(a, b, r)
    assert paths, "a Dubins path always exists"
    lengths = [p.length_m for p in paths]
    assert lengths == sorted(lengths)
    for p in paths:
        pts = p.sample(0.05)
        assert np.allclose(pts[0, :2], a[:2], atol=1e-9)
        assert abs(math.remainder(pts[0, 2] - a[2], 2 * math.pi)) < 1e-9  # pi is -pi
        assert math.hypot(pts[-1, 0] - b[0], pts[-1, 1] - b[1]) < 1e-6
        assert abs(math.remainder(pts[-1, 2] - b[2], 2 * math.pi)) < 1e-6
        step = np.hypot(*np.diff(pts[:, :2], axis=0).T)
        turn = np.abs(np.remainder(np.diff(pts[:, 2]) + math.pi, 2 * math.pi) - math.pi)
        ok = step > 1e-6
        assert np.all(turn[ok] / step[ok] <= 1.0 / r * (1 + 1e-3) + 1e-6)


def test_the_configured_lead_out_is_the_drum_on_stretch_past_the_end(demo):
    """route.lead_out_m from the site configuration reaches the planner: the drum stays on
    exactly that far past each windrow's end; a lead-out that takes the whole run-out
    (no room for the drum to ramp down) stops start-up naming the key."""
    from plc.config import config_from_dict
    from siteconf.config import ConfigError
    from turner.route import route_params

    plant, site, windrows, _route = demo
    params = route_params(config_from_dict({"route": {"lead_out_m": 2.5, "run_out_m": 4.0}}))
    assert params.lead_out_m == 2.5
    route = plan_route(
        windrows, [2, 4], _start(plant), site.boundary, site.obstacles, site.park, params=params
    )
    outs = [s for s in route.segments if s.kind == "lead_out"]
    assert len(outs) == 2
    for seg in outs:
        length = float(np.sum(np.hypot(*np.diff(seg.poses[:, :2], axis=0).T)))
        assert seg.drum and abs(length - 2.5) < 0.15, length
    with pytest.raises(ConfigError, match="route.*lead_out_m"):
        config_from_dict({"route": {"lead_out_m": 4.0, "run_out_m": 4.0}})

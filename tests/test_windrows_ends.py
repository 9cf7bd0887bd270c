"""Windrow ends where the material ends, on plants whose piles taper, round off or stop short.

The generated ``tapered`` plants (sim/plants.py) end their windrows in every
shape a loader leaves: linear tapers over 1-3 m to a low lip (4-12 cm) or to
nothing, rounded ends, steep faces, and one end lost in an occlusion hole, at
starts and at ends (both directions); six curved windrows with lanes of 1-1.6 m,
a wheel loader, a wall and a loading station. Detection must put every end
(ridge, base outline and turning line) within 0.3 m of the material's end
along the ridge, and the planned route must have the drum on over the whole
material plus the lead-in before it and the lead-out after it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from shapely.geometry import Point, Polygon

from nav.route.planner import RouteParams, plan_route
from nav.route.site import read_site
from nav.windrows.detect import detect
from sim.plants import generate, sample_cloud
from tests.windrow_truth import compare

MAX_END_ERROR_M = 0.3
CASES = [(0, 30.0), (1, 30.0), (2, 15.0)]  # seed, points per m^2 (15: a sparse map)


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"tapered-{c[0]}-{c[1]:g}")
def tapered(request):
    seed, density = request.param
    plant = generate(seed, "tapered")
    cloud = sample_cloud(plant, points_per_m2=density, seed=seed)
    return plant, detect(cloud, in_place=True)


def _table(plant, matches) -> str:
    rows = []
    for m in matches:
        w = plant.windrow(m.truth_id)
        rows.append(
            f"windrow {m.truth_id}: start {w.ends[0].kind} {w.ends[0].length_m:.1f} m "
            f"{m.start_along_m:+.3f} m, end {w.ends[1].kind} {w.ends[1].length_m:.1f} m "
            f"{m.end_along_m:+.3f} m"
        )
    return "\n".join(rows)


def test_the_plants_end_in_every_shape_both_ways():
    plant = generate(0, "tapered")
    heads = {w.ends[0].kind for w in plant.windrows}
    tails = {w.ends[1].kind for w in plant.windrows}
    assert heads == tails == {"linear", "rounded", "steep"}
    lengths = [e.length_m for w in plant.windrows for e in w.ends if e.kind == "linear"]
    assert min(lengths) < 1.4 and max(lengths) > 2.6  # linear over 1 to 3 m
    fps = [w.footprint() for w in plant.windrows]
    lanes = [a.distance(b) for i, a in enumerate(fps) for b in fps[i + 1 :]]
    assert 0.95 <= min(lanes) <= 2.0  # lanes of at least 1 m
    # one end lies in an occlusion hole: no points within 0.6 m of it
    tips = np.array([t for w in plant.windrows for t in w.tips_m()])
    assert any(min(np.hypot(*(tips - (x, y)).T)) < 0.05 for x, y, _r in plant.holes)


def test_every_end_within_0_3m_of_the_material_end(tapered):
    """Signed along the ridge (+ beyond the material, - inside it): every end,
    whatever its shape, within 0.3 m; every windrow found and nothing else."""
    plant, det = tapered
    matches, false = compare(plant.truth(), det.windrows)
    assert false == []
    assert all(m.detected_id == m.truth_id for m in matches)
    table = _table(plant, matches)
    for m in matches:
        assert abs(m.start_along_m) <= MAX_END_ERROR_M, table
        assert abs(m.end_along_m) <= MAX_END_ERROR_M, table
        assert m.lateral_rms_m <= 0.03, m


def test_outline_and_turning_line_run_to_the_ends(tapered):
    """The base outline holds the material's ends (within the tolerance) and the
    turning line starts and stops within it of them too."""
    plant, det = tapered
    o = np.asarray(plant.origin_xy)
    by_id = {w.id: w for w in det.windrows}
    for w in plant.windrows:
        d = by_id[w.id]
        outline = Polygon(d.base_outline).buffer(MAX_END_ERROR_M)
        line = d.turning_line
        for tip in w.tips_m():
            assert outline.contains(Point(tip + o)), (w.id, w.ends)
            gap = min(np.hypot(*(line[0] - tip - o)), np.hypot(*(line[-1] - tip - o)))
            assert gap <= MAX_END_ERROR_M + 0.25, (w.id, gap)  # + the line's offset across


def test_drum_zones_cover_the_material_and_the_lead_in_and_out(tmp_path):
    """Along the planned route the drum is requested from the lead-in's length
    before the material's first end to the lead-out's length past its last."""
    plant = generate(0, "tapered")
    det = detect(sample_cloud(plant, points_per_m2=20, seed=3), in_place=True)
    site = read_site(plant.write(tmp_path)["site"])
    x, y, yaw = plant.start_pose
    start = (x + plant.origin_xy[0], y + plant.origin_xy[1], yaw)
    params = RouteParams()
    ends = [w.id for w in plant.windrows][:: len(plant.windrows) - 1]  # the block's outer two
    route = plan_route(
        det.windrows, ends, start, site.boundary, site.obstacles, None, params=params
    )
    o = np.asarray(route.origin_xy)
    s0 = 0.0
    for seg in route.segments:
        seg_s = s0 + np.concatenate(
            ([0.0], np.cumsum(np.hypot(*np.diff(seg.poses[:, :2], axis=0).T)))
        )
        seg.s = seg_s  # type: ignore[attr-defined]
        s0 = float(seg_s[-1])
    for wid in ends:
        mine = [g for g in route.segments if g.windrow_id == wid]
        pts = np.vstack([g.poses[:, :2] for g in mine])
        ss = np.concatenate([g.s for g in mine])  # type: ignore[attr-defined]
        drum = np.concatenate([np.full(len(g.poses), g.drum) for g in mine])
        tips = [t + np.asarray(plant.origin_xy) - o for t in plant.windrow(wid).tips_m()]
        dist, at = cKDTree(pts).query(np.array(tips))
        assert dist.max() < 0.5  # the route runs over both ends of the material
        first, last = sorted(ss[at])
        need = (ss >= first - params.lead_in_m + 0.05) & (ss <= last + params.lead_out_m - 0.05)
        assert drum[need].all(), f"windrow {wid}: drum off within the material or its lead-in/out"

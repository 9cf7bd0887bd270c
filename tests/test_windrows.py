"""Windrow detection and mapping on generated plants (sim/plants.py) against their truth.

The figures the issue asks for: every windrow found, no false windrow (the
wheel loader, the walls, the loading station and the compost heap are
obstacles, each with its reason), ridge lateral RMS <= 3 cm, ends within
0.3 m; from simulated LiDAR scans through the map step, within 5 cm RMS.
Real components: open3d's DBSCAN and raycasting, the real files in between.
Small plants and few seeds here; `turner perf windrows` and the sweep in the
closing note run the big ones.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from nav.windrows.detect import DetectParams, detect
from nav.windrows.geojson import read_windrows, write_windrows
from nav.windrows.model import WindrowError
from nav.windrows.turning import turning_line
from sensing.cloud_io import CloudError, read_cloud, validate, write_cloud
from sensing.windrow_ids import number_windrows
from sim.plants import LAYOUTS, generate, sample_cloud
from tests.windrow_truth import compare

# (layout, seed, points per m^2): paper-sized plants with clutter, holes and
# a gap; one sparse case (15 points per m^2, below a good LiDAR map's density).
CASES = [("rows", 1, 20.0), ("blocks", 2, 15.0), ("demo", 3, 15.0)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]:g}")
def detected(request):
    layout, seed, density = request.param
    plant = generate(seed, layout)
    cloud = sample_cloud(plant, points_per_m2=density, seed=seed)
    return plant, plant.truth(), detect(cloud, in_place=True)


def test_every_windrow_found_and_nothing_else(detected):
    plant, truth, det = detected
    matches, false = compare(truth, det.windrows)
    assert [m.truth_id for m in matches if m.detected_id is None] == []
    assert false == []
    # ids are the truth's: one numbering rule (sensing.windrow_ids.number_windrows)
    assert [m.detected_id for m in matches] == [m.truth_id for m in matches]
    kinds = {c["kind"] for c in truth["clutter"]}
    assert {"wall", "wheel_loader", "heap", "loading_station"} <= kinds
    assert len(det.obstacles) >= 4  # each piece of clutter is an obstacle, not a windrow
    assert all(o.reason for o in det.obstacles)


def test_ridge_within_3cm_rms_and_ends_within_0_3m(detected):
    plant, truth, det = detected
    matches, _ = compare(truth, det.windrows)
    for m in matches:
        assert m.lateral_rms_m <= 0.03, m
        assert max(m.start_error_m, m.end_error_m) <= 0.3, m


def test_figures_close_to_the_truth(detected):
    plant, truth, det = detected
    truth = {w["id"]: w for w in truth["windrows"]}
    for w in det.windrows:
        t = truth[w.id]
        assert w.length_m == pytest.approx(t["length_m"], abs=0.4)
        assert w.base_width_m == pytest.approx(t["base_width_m"], abs=0.15)
        assert w.height_m == pytest.approx(t["height_m"], abs=0.12)
        assert w.volume_m3 == pytest.approx(t["volume_m3"], rel=0.12)
        assert 0.0 < w.confidence <= 1.0
        assert 0.9 <= w.coverage <= 1.0
        # the ridge keeps the map's float64 coordinates (UTM-sized)
        assert np.all(np.abs(w.ridge[:, :2] - np.asarray(plant.origin_xy)) < 500.0)


def test_map_then_detect_from_simulated_scans(tmp_path):
    """The survey drive's LiDAR packets (a PCAP) and noisy fused poses, through
    the map step, give a cloud where every windrow is found within 5 cm RMS."""
    from nav.windrows.mapping import build_map_from_frames, read_poses
    from nav.windrows.scans import PacketInput, pcap_frames
    from plc.config import TurnerConfig
    from sensing.lidar_mount import Mount
    from sim.lidar import Lidar, Vlp32cParams
    from sim.survey import SurveyParams, run_survey

    plant = generate(2, "short")
    mount = Mount.from_config(TurnerConfig().lidar)
    info = run_survey(
        plant,
        tmp_path,
        Lidar(params=Vlp32cParams(), mount=mount),
        SurveyParams(spacing_m=1.5, speed_mps=1.5),
    )
    poses = read_poses(info["poses"])
    source = PacketInput()
    cloud, stats = build_map_from_frames(pcap_frames(info["pcap"], source), poses, mount)
    counters = source.counters()
    assert stats["frames_used"] == info["scans"] == counters["frames"]
    assert counters["packets"] == info["packets"] and counters["dropped"] == 0
    # UTM-sized map coordinates, kept in float64 through a PLY file
    write_cloud(tmp_path / "map.ply", cloud)
    again = read_cloud(tmp_path / "map.ply")
    assert again.dtype == np.float64 and np.array_equal(again, cloud)
    det = detect(again, in_place=True)
    matches, false = compare(plant.truth(), det.windrows)
    assert false == [] and all(m.detected_id is not None for m in matches)
    for m in matches:
        assert m.lateral_rms_m <= 0.05, m
        assert max(m.start_error_m, m.end_error_m) <= 0.3, m


def test_mount_wrong_in_the_map_moves_the_windrows(tmp_path):
    """The map step really uses the mount: scans mapped with a wrong tilt put
    the crests elsewhere (a check that the lever arm and tilt are applied)."""
    from nav.windrows.mapping import build_map_from_frames, read_poses
    from nav.windrows.scans import PacketInput, pcap_frames
    from sensing.lidar_mount import Mount
    from sim.lidar import Lidar, Vlp32cParams
    from sim.survey import SurveyParams, run_survey

    plant = generate(2, "short")
    mount = Mount(np.radians(15.0), 0.0, 0.0, (2.2, 0.0, 3.0))
    info = run_survey(
        plant,
        tmp_path,
        Lidar(params=Vlp32cParams(), mount=mount),
        SurveyParams(spacing_m=3.0, speed_mps=3.0),
    )
    poses = read_poses(info["poses"])
    frames = list(pcap_frames(info["pcap"], PacketInput()))
    right, _ = build_map_from_frames(frames, poses, mount)
    wrong, _ = build_map_from_frames(
        frames, poses, Mount(np.radians(10.0), 0.0, 0.0, (2.2, 0.0, 3.0))
    )
    ground = plant.height_m(right[:, 0] - plant.origin_xy[0], right[:, 1] - plant.origin_xy[1])
    assert np.median(np.abs(right[:, 2] - ground)) < 0.05
    assert np.median(np.abs(wrong[:, 2] - right[:, 2])) > 0.1


def test_turning_line_covers_more_than_the_ridge_and_prefers_straight():
    """For a crooked windrow the straight turning line keeps at least as much of
    the base inside the clear width as following the crooked crest would."""
    from nav.windrows.turning import coverage

    plant = generate(1, "rows")
    for w in plant.windrows:
        base = w.footprint()
        a, b = w.tips_m()
        tl = turning_line(base, a, b, 3.6)
        assert tl.kind in ("straight", "curve")
        assert 0.0 < tl.coverage <= 1.0
        assert tl.coverage >= tl.coverage_straight - 1e-9
        chord = np.array([a, b])
        assert tl.coverage_straight >= coverage(base, chord, 3.6) - 1e-6
        narrow = turning_line(base, a, b, 2.0)  # a narrower machine covers less
        assert narrow.coverage < tl.coverage


def test_no_windrow_in_a_flat_yard_is_an_error():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 60, (40_000, 2)) + [533_000.0, 5_300_000.0]
    z = 400.0 + 0.02 * (xy[:, 0] - 533_000.0) + rng.normal(0, 0.01, len(xy))
    with pytest.raises(WindrowError, match="no windrow"):
        detect(np.column_stack([xy, z]))


def test_clutter_alone_is_no_windrow():
    """A plant without its windrows (the clutter left): nothing is a windrow."""
    plant = generate(1, "demo")
    bare = type(plant)(**{**plant.__dict__, "windrows": ()})
    with pytest.raises(WindrowError, match="no windrow in the cloud"):
        detect(sample_cloud(bare, points_per_m2=20))


def test_bad_clouds_are_refused_with_a_reason(tmp_path):
    good = np.column_stack([np.arange(10.0) + 5e5, np.arange(10.0) + 5.3e6, np.full(10, 400.0)])
    with pytest.raises(CloudError, match="no points"):
        validate(np.zeros((0, 3)))
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(CloudError, match="NaN or infinite.*point 3"):
        validate(bad)
    bad = good.copy()
    bad[0, 0] = 1e9
    with pytest.raises(CloudError, match="out of range"):
        validate(bad)
    bad = good.copy()
    bad[0, 0] += 50_000.0
    with pytest.raises(CloudError, match="spans 50.0 km"):  # a wrong unit, a stray point
        validate(bad)
    for suffix in (".ply", ".pcd", ".las", ".laz"):
        f = tmp_path / f"c{suffix}"
        write_cloud(f, good)
        blob = f.read_bytes()
        (tmp_path / f"t{suffix}").write_bytes(blob[: len(blob) - 17])
        with pytest.raises(CloudError, match="truncated or corrupt"):
            read_cloud(tmp_path / f"t{suffix}")
        (tmp_path / f"e{suffix}").write_bytes(b"")
        with pytest.raises(CloudError, match="empty"):
            read_cloud(tmp_path / f"e{suffix}")
        assert np.allclose(read_cloud(f), good, atol=1e-3)


def test_geojson_round_trip(tmp_path):
    plant = generate(0, "short")
    det = detect(sample_cloud(plant, points_per_m2=30))
    out = write_windrows(tmp_path / "w.geojson", det.windrows, det.obstacles, {"x": 1})
    data = json.loads(out.read_text())
    assert data["type"] == "FeatureCollection"
    for f in data["features"]:
        assert f["geometry"]["type"] == "LineString"
        assert len(f["geometry"]["coordinates"][0]) == 3  # x, y, crest z
        for key in ("id", "length_m", "base_width_m", "height_m", "volume_m3", "confidence"):
            assert key in f["properties"]
    back, obstacles = read_windrows(out)
    assert [w.id for w in back] == [w.id for w in det.windrows]
    assert np.allclose(back[0].turning_line, det.windrows[0].turning_line, atol=1e-3)
    assert len(obstacles) == len(det.obstacles)


def test_numbering_ignores_order_and_direction():
    """Ids depend on where the windrows lie, not on the order they are listed
    in or which way their points run."""
    rng = np.random.default_rng(3)
    lines = [np.column_stack([np.linspace(0, 40, 9), np.full(9, 7.0 * k)]) for k in range(5)]
    ids = number_windrows(lines)
    perm = rng.permutation(5)
    shuffled = [lines[i][:: 1 if rng.random() < 0.5 else -1] for i in perm]
    assert number_windrows(shuffled) == [ids[i] for i in perm]
    assert sorted(ids) == [1, 2, 3, 4, 5]


def test_layouts_are_reproducible():
    for layout in LAYOUTS:
        a, b = generate(5, layout), generate(5, layout)
        assert a.origin_xy == b.origin_xy
        assert [w.length_m for w in a.windrows] == [w.length_m for w in b.windrows]
        assert a.origin_xy[1] > 5_000_000  # UTM-sized northings


def test_detect_params_validate_crop():
    plant = generate(0, "short")
    cloud = sample_cloud(plant, points_per_m2=10)
    with pytest.raises(WindrowError, match="crop box"):
        detect(cloud, DetectParams(crop=(0.0, 0.0, 1.0, 1.0)))

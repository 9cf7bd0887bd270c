"""The live map: the survey's scans mapped as they arrive, one voxel map in the local frame.

Real components: the bench's LiDAR (open3d ray casting) on a generated plant,
the survey drive with its fused-pose errors sending the VLP-32C's packets
over a real UDP socket on loopback to the live mapper, the PCAP it writes
read back by the batch mapper for comparison.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from nav.windrows.detect import detect
from nav.windrows.live import LiveMap, LiveMapper
from nav.windrows.mapping import build_map_from_frames, read_poses
from nav.windrows.scans import PacketInput, pcap_frames
from sensing.lidar_mount import Mount
from sim.lidar import Lidar, Vlp32cParams
from sim.plants import generate
from sim.survey import SurveyParams, run_survey
from tests.windrow_truth import compare

MOUNT = Mount(math.radians(15.0), 0.0, 0.0, (2.2, 0.0, 3.0))


@pytest.fixture(scope="module")
def surveyed(tmp_path_factory):
    plant = generate(2, "short")
    live = LiveMap(MOUNT, plant.origin_xy, voxel_m=0.1)
    mapper = LiveMapper(live, MOUNT)
    ports = mapper.listen()
    folder = tmp_path_factory.mktemp("survey")
    info = run_survey(
        plant,
        folder,
        Lidar(params=Vlp32cParams(), mount=MOUNT),
        SurveyParams(spacing_m=1.5, speed_mps=1.5),
        live=mapper,
        udp_to=("127.0.0.1", ports["data"], ports["position"]),
    )
    return plant, live, info, mapper.finish()


def test_live_map_is_the_batch_map_voxelised(surveyed):
    """Every live voxel centroid lies on the batch map (the PCAP + poses after the
    drive) and every batch point has a live centroid within a voxel; the live
    mapper got every datagram the survey sent."""
    plant, live, info, counters = surveyed
    poses = read_poses(info["poses"])
    frames = pcap_frames(info["pcap"], PacketInput())
    batch, _ = build_map_from_frames(frames, poses, MOUNT)
    cloud = live.cloud()
    assert counters["packets"] == info["packets"] == info["udp_sent"]
    assert counters["dropped"] == 0 and counters["frames_outside_poses"] == 0
    assert live.stats.frames == counters["frames"] == counters["frames_mapped"] == info["scans"]
    assert live.stats.returns == info["points"] == counters["returns"]
    assert 0 < len(cloud) < len(batch)
    d_live, _ = cKDTree(batch).query(cloud)
    d_batch, _ = cKDTree(cloud).query(batch[::7])
    # the batch map drops returns nearer than 1 m as the live map does; both use the fused poses
    assert np.percentile(d_live, 99) < 0.1
    assert np.percentile(d_batch, 99) < 0.1 * math.sqrt(3)


def test_windrows_from_the_live_map(surveyed):
    plant, live, _info, _counters = surveyed
    det = detect(live.cloud(), in_place=True, validated=True)
    matches, false = compare(plant.truth(), det.windrows)
    assert false == [] and all(m.detected_id is not None for m in matches)
    for m in matches:
        assert m.lateral_rms_m <= 0.05, m
        assert abs(m.start_along_m) <= 0.3 and abs(m.end_along_m) <= 0.3, m


def test_a_frame_twice_keeps_the_centroids_and_no_returns_are_dropped():
    """Adding the same frame again doubles its voxels' weight, not their
    place; NaN (no return) and out-of-range returns are not mapped."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-20, 20, (5000, 3)).astype(np.float32)
    pts[:50] = np.nan
    pts[50:60] = 0.2  # nearer than the minimum range
    m = LiveMap(MOUNT, (500_000.0, 5_300_000.0), voxel_m=0.2)
    eye = np.eye(3)
    used = m.add_frame(pts, np.array([1.0, 2.0, 0.0]), eye)
    r = np.linalg.norm(pts.astype(float), axis=1)
    assert used == int(np.sum((r >= 1.0) & (r <= 80.0))) <= len(pts) - 60
    once = m.cloud()
    m.add_frame(pts, np.array([1.0, 2.0, 0.0]), eye)
    assert np.allclose(m.cloud(), once)
    assert m.stats.returns == 2 * len(pts) and m.stats.used == 2 * used
    assert np.all(np.abs(once[:, 0] - 500_000.0) < 50.0)  # map coordinates, float64


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="voxel_m"):
        LiveMap(MOUNT, (0.0, 0.0), voxel_m=0.0)
    with pytest.raises(ValueError, match="min_range_m"):
        LiveMap(MOUNT, (0.0, 0.0), min_range_m=5.0, max_range_m=2.0)

"""The mapping drive's LiDAR packets into the mapper: what the caster cast comes out decoded.

Real components: the survey drive on a generated plant casting the VLP-32C
(open3d), the lidar package's encoder and PCAP writer, velodyne-decoder (via
sensing/velodyne/) reading the PCAP, real UDP sockets on loopback for the
live mapper. Bad packets (truncated, garbage, duplicated) are put into the
recording and the datagrams, and must be counted and dropped, the map
unchanged.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

import sim.survey as survey
from nav.windrows.live import LiveMap, LiveMapper
from nav.windrows.mapping import build_map_from_frames, read_poses
from nav.windrows.scans import PacketInput, pcap_frames
from sensing.lidar_mount import Mount
from sensing.velodyne.io import PcapWriter, pcap_packets
from sim.lidar import Lidar, Vlp32cParams
from sim.plants import generate

MOUNT = Mount(math.radians(15.0), 0.0, 0.0, (2.2, 0.0, 3.0))
DISTANCE_RESOLUTION_M = 0.004


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A short, fast survey (a turn every 6 m, 0.6 m of travel in each: deskewed),
    the caster's returns of each turn kept."""
    plant = generate(2, "short")
    cast: list[tuple[np.ndarray, np.ndarray]] = []
    original = survey.cast_turn

    def keep(lidar, scene, firings, pose_at):
        ranges, kind = original(lidar, scene, firings, pose_at)
        cast.append(survey.sensor_points(firings, ranges))
        return ranges, kind

    survey.cast_turn = keep
    try:
        folder = tmp_path_factory.mktemp("drive")
        info = survey.run_survey(
            plant,
            folder,
            Lidar(params=Vlp32cParams(), mount=MOUNT),
            survey.SurveyParams(spacing_m=6.0, speed_mps=6.0),  # a turn a second
        )
    finally:
        survey.cast_turn = original
    return plant, info, cast


def test_decoded_returns_are_the_casters_within_the_format(drive):
    """survey -> PCAP -> the mapper's frames: one frame per turn, the returns in the
    order they were fired, each where the caster put it to within the format's
    resolution (2 mm: half the 4 mm distance unit; the rays are the decoder's own),
    at its firing time to the microsecond the packets carry."""
    _plant, info, cast = drive
    source = PacketInput()
    frames = list(pcap_frames(info["pcap"], source))
    c = source.counters()
    assert c["frames"] == len(frames) == info["scans"] == len(cast)
    assert c["packets"] == info["packets"] and c["dropped"] == 0
    assert c["model"] == "VLP-32C" and c["rpm"] == pytest.approx(600.0, abs=1.0)
    for frame, (points, t_fire) in zip(frames, cast, strict=True):
        assert len(frame.points_sensor_m) == len(points)
        miss = np.linalg.norm(frame.points_sensor_m - points, axis=1)
        assert miss.max() <= DISTANCE_RESOLUTION_M / 2 + 1e-5
        assert np.abs(frame.t_s - t_fire).max() < 5e-6


def _bad_copy(src, dst) -> dict[str, int]:
    """The recording again with bad packets in it: the counts put in, by kind."""
    put = {"truncated": 0, "garbage": 0, "duplicated": 0}
    with PcapWriter(dst) as w:
        for k, (t, kind, payload) in enumerate(pcap_packets(src)):
            w.write(t, kind, payload)
            if kind != "data":
                continue
            if k % 97 == 5:
                w.write(t, "data", payload[:600])
                put["truncated"] += 1
            elif k % 97 == 40:
                w.write(t, "data", bytes(reversed(payload)))
                put["garbage"] += 1
            elif k % 97 == 70:
                w.write(t, "data", payload)
                put["duplicated"] += 1
    return put


def test_bad_packets_in_a_recording_are_counted_and_the_map_is_unchanged(drive, tmp_path):
    _plant, info, _cast = drive
    poses = read_poses(info["poses"])
    clean_src = PacketInput()
    clean, _ = build_map_from_frames(pcap_frames(info["pcap"], clean_src), poses, MOUNT)
    put = _bad_copy(info["pcap"], tmp_path / "bad.pcap")
    assert all(v > 0 for v in put.values())
    source = PacketInput()
    cloud, stats = build_map_from_frames(pcap_frames(tmp_path / "bad.pcap", source), poses, MOUNT)
    c = source.counters()
    assert {k: c[k] for k in put} == put
    assert c["dropped"] == sum(put.values())
    assert c["packets"] == info["packets"] + sum(put.values())
    assert c["frames"] == stats["frames_used"] == info["scans"]
    assert np.array_equal(cloud, clean)


def test_live_mapper_over_udp_counts_bad_datagrams(drive):
    """The recording replayed as datagrams (the machine's link) with garbage and
    truncated ones among them, the poses fed as navigation would: the live map
    gets every frame, the bad datagrams are counted."""
    plant, info, _cast = drive
    poses = read_poses(info["poses"])
    mapper = LiveMapper(LiveMap(MOUNT, plant.origin_xy, voxel_m=0.1), MOUNT)
    ports = mapper.listen()
    mapper.add_poses(poses.t_s, poses.xyz_m, poses.attitude)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    bad = 0
    try:
        for k, (_t, kind, payload) in enumerate(pcap_packets(info["pcap"])):
            sock.sendto(payload, ("127.0.0.1", ports[kind]))
            if kind == "data" and k % 50 == 7:
                sock.sendto(
                    payload[:100] if bad % 2 else b"\x00" * 1206, ("127.0.0.1", ports[kind])
                )
                bad += 1
            if k % 25 == 0:
                time.sleep(0.01)  # about the sensor's pace
    finally:
        sock.close()
    c = mapper.finish()
    assert c["packets"] == info["packets"] + bad
    assert c["dropped"] == bad == c["truncated"] + c["garbage"]
    assert c["frames"] == c["frames_mapped"] == info["scans"]
    assert c["frames_outside_poses"] == 0
    assert mapper.live.stats.returns == info["points"]


def test_windrows_map_reads_a_pcap_and_prints_its_counters(drive, tmp_path, capsys):
    """`turner windrows map lidar.pcap[.gz] --poses poses.tum`: the batch mapper on
    the recording (gzip-compressed too), its input counters on stdout."""
    import gzip
    import shutil

    from turner.cli import main

    _plant, info, _cast = drive
    packed = tmp_path / "lidar.pcap.gz"
    with open(info["pcap"], "rb") as src, gzip.open(packed, "wb") as dst:
        shutil.copyfileobj(src, dst)
    out = tmp_path / "map.ply"
    rc = main(["windrows", "map", str(packed), "--poses", info["poses"], "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert (
        f"lidar input: {info['packets']} packets, 0 dropped, {info['scans']} frames (VLP-32C, "
        "strongest, 600.0 rpm)" in printed
    )
    assert f"{info['scans']} frames mapped, 0 outside the poses, 0 untimed" in printed
    assert out.stat().st_size > 0
    rc = main(["windrows", "map", str(tmp_path / "no.pcap"), "--poses", info["poses"],
               "--out", str(out)])  # fmt: skip
    assert rc == 2 and "no such PCAP file" in capsys.readouterr().err

"""The VLP-32C's wire format end to end: the bench's ray caster -> its packet
encoder -> real UDP on loopback or a PCAP -> velodyne-decoder -> the guard.

The round trip holds to what the format resolves (4 mm distance units: 2 mm;
0.01 deg azimuths), rings and firing times included, in single and dual
return. Bad packets (truncated, garbage, reordered, duplicated) are counted
and dropped, never raised; a blind or dirty sensor FAULTs at the guard.
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from plc.config import TurnerConfig
from sensing.velodyne.decoder import Vlp32cDecoder
from sensing.velodyne.io import PcapWriter, UdpPackets, pcap_packets
from sensing.velodyne.packets import (
    DATA_PACKET_BYTES,
    check_data_packet,
    data_packet_fields,
    position_packet_for,
)
from sensing.velodyne.stream import FiringStream
from sensing.velodyne.vlp32c import FIRING_CYCLE_S, LASER_PAIR_S, beams

pytestmark = pytest.mark.hazard("H16")


@pytest.fixture(scope="module")
def world():
    """The demo plant's scene and a VLP-32C on the default mount at the start pose."""
    from sensing.lidar_mount import Mount
    from sim.lidar import Lidar, Scene, Vlp32cParams, pose_on_ground
    from sim.plants import generate

    plant = generate(1, "demo")
    scene = Scene(plant)
    x, y, yaw = plant.start_pose
    pos, att = pose_on_ground(plant, x, y, yaw)

    def lidar(mode: str = "strongest"):
        params = Vlp32cParams(return_mode=mode)
        return Lidar(params=params, mount=Mount.from_config(TurnerConfig().lidar), seed=3)

    return plant, scene, pos, att, lidar


def test_the_beams_are_velodyne_decoders_vlp32c():
    b = beams()
    assert len(b.elevation_rad) == 32
    assert b.fov_down_deg == pytest.approx(-25.0) and b.fov_up_deg == pytest.approx(15.0)
    assert sorted(b.ring) == list(range(32))
    assert b.ring[int(np.argmin(b.elevation_rad))] == 0
    assert set(np.round(np.degrees(np.abs(b.azimuth_offset_rad)), 1)) == {1.4, 4.2}


def _cast_and_send(world, mode: str, turns: int = 3):
    """The caster's rays for a few turns, their packets, and what velodyne-decoder makes of them."""
    _, scene, pos, att, make = world
    lidar = make(mode)
    t0 = time.time() - 1.0
    stream = lidar.params.stream(phase_unix=t0 - 0.002)
    decoder = Vlp32cDecoder()
    decoder.feed_position(position_packet_for(t0, 48.2, 16.4), t0)
    stream.due(t0)
    rays, frames = [], []
    for k in range(1, turns + 1):
        f = stream.due(t0 + 0.1 * k)
        d, o = f.rays_sensor()
        r, _ = lidar.cast_rays(scene, pos, att, d.reshape(-1, 3), o.reshape(-1, 3))
        r = r.reshape(f.laser_cdeg.shape)
        ranges = np.stack([r, r * 0.9], axis=-1) if mode == "dual" else r
        rays.append((f, d, o, ranges))
        for payload in stream.encode(f, ranges):
            frame = decoder.feed_data(payload, t0 + 0.1 * k)
            if frame is not None:
                frames.append(frame)
    return rays, frames, decoder


@pytest.mark.parametrize("mode", ["strongest", "dual"])
def test_caster_encoder_decoder_round_trip(world, mode):
    """Every return the caster made comes out of velodyne-decoder within 2 mm
    and 0.01 deg of the caster's point, on its ring, at its firing time."""
    rays, frames, decoder = _cast_and_send(world, mode)
    b = beams()
    laser_of_ring = np.argsort(b.ring)
    t_ref = rays[0][0].time_unix.min()
    expected: dict[tuple[int, int, int], tuple[np.ndarray, float]] = {}
    for f, d, o, ranges in rays:
        for ret in range(2 if mode == "dual" else 1):
            r = ranges[..., ret] if mode == "dual" else ranges
            ok = np.isfinite(r)
            pts = o[ok] + d[ok] * r[ok][:, None]
            t = f.time_unix[ok]
            laser = np.broadcast_to(np.arange(32), r.shape)[ok]
            seq = np.rint((t - (laser // 2) * LASER_PAIR_S - t_ref) / FIRING_CYCLE_S).astype(int)
            for s, lz, p, tt in zip(seq, laser, pts, t, strict=True):
                expected[(int(s), int(lz), ret)] = (p, float(tt))
    assert len(frames) >= 2
    matched = 0
    for fr in frames:
        assert fr.model == "VLP-32C" and fr.return_mode == mode and fr.pps_locked
        assert fr.rpm == pytest.approx(600.0, abs=0.5)
        t_abs = fr.t_unix + fr.time_s
        laser = laser_of_ring[fr.ring]
        seq = np.rint((t_abs - (laser // 2) * LASER_PAIR_S - t_ref) / FIRING_CYCLE_S).astype(int)
        # velodyne-decoder's return types: 2 the last (the pair's first block), 1 the strongest
        rets = np.where(fr.return_type == 2, 0, 1) if mode == "dual" else np.zeros(len(seq), int)
        for i in range(len(seq)):
            p, tt = expected.pop((int(seq[i]), int(laser[i]), int(rets[i])))
            q = fr.points_sensor_m[i]
            assert np.linalg.norm(q - p) <= 0.002 + 1e-5
            da = math.degrees(math.atan2(q[1], q[0]) - math.atan2(p[1], p[0]))
            assert abs((da + 180.0) % 360.0 - 180.0) <= 0.01
            assert abs(t_abs[i] - tt) < 2e-6
            matched += 1
    assert matched > 50_000 * (2 if mode == "dual" else 1) * (len(frames) - 1) / len(frames)
    assert decoder.counters.dropped == 0
    # A frame is one turn: ~1808 firing sequences (600 rpm), 32 returns each at most
    # (the first began mid-turn, with the stream).
    per = 6 if mode == "dual" else 12
    assert all(abs(fr.packets * per - 1808) <= per for fr in frames[1:])


def test_the_encoders_bytes():
    stream = FiringStream(600.0, "last", phase_unix=1_800_000_000.0)
    f = stream.packets(0, 2)
    packets = stream.encode(f, np.full(f.laser_cdeg.shape, 10.0))
    assert [len(p) for p in packets] == [DATA_PACKET_BYTES] * 2
    assert packets[0][:2] == b"\xff\xee" and packets[0][-2:] == b"\x38\x28"
    rec = data_packet_fields(packets[0])
    assert (rec["blocks"]["returns"]["distance"] == 2500).all()  # 10 m in 4 mm units
    assert rec["toh_us"] == 0  # 1.8e9 s is the top of an hour
    assert check_data_packet(packets[0]) is None
    assert check_data_packet(packets[0][:-1]) == "truncated"
    assert check_data_packet(packets[0] + b"\0") == "garbage"
    assert check_data_packet(b"\0" * DATA_PACKET_BYTES) == "garbage"
    assert check_data_packet(packets[0][:-1] + b"\x22") == "garbage"  # another product


def test_bad_packets_on_udp_are_counted_and_dropped(world):
    """Truncated, garbage, reordered and duplicated packets among a real
    stream on a UDP socket: each counted once, dropped, the frames complete."""
    _, scene, pos, att, make = world
    lidar = make()
    t0 = time.time() - 1.0
    stream = lidar.params.stream(phase_unix=t0 - 0.002)
    stream.due(t0)
    good = []
    for k in range(1, 4):
        f = stream.due(t0 + 0.1 * k)
        d, o = f.rays_sensor()
        r, _ = lidar.cast_rays(scene, pos, att, d.reshape(-1, 3), o.reshape(-1, 3))
        good += stream.encode(f, r.reshape(f.laser_cdeg.shape))
    sent = [
        *good[:150],
        good[150][:700],  # truncated
        *good[150:160],
        bytes(range(256)) * 4 + b"\0" * 182,  # garbage, 1206 bytes
        b"\xde\xad",  # short: truncated
        *good[160:170],
        good[169],  # duplicated
        *good[170:180],
        good[175],  # reordered (older than the last)
        *good[180:],
    ]
    decoder = Vlp32cDecoder()
    frames = []
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with UdpPackets("127.0.0.1", 0, 0) as udp, tx:
        tx.sendto(position_packet_for(t0, 48.2, 16.4), ("127.0.0.1", udp.ports["position"]))
        for i, payload in enumerate(sent):
            tx.sendto(payload, ("127.0.0.1", udp.ports["data"]))
            if i % 50 == 49:  # let the receiver drain (loopback drops nothing then)
                frames += _drain(udp, decoder, 0.05)
        frames += _drain(udp, decoder, 0.3)
    c = decoder.counters
    assert (c.truncated, c.garbage, c.duplicated, c.reordered) == (2, 1, 1, 1), c
    assert c.packets == len(sent) and c.dropped == 5 and c.position_packets == 1
    clean = Vlp32cDecoder()
    expected = [fr for fr in (clean.feed_data(p, t0) for p in good) if fr is not None]
    assert c.frames == len(frames) == len(expected) >= 2  # the same frames as without them
    for got, want in zip(frames, expected, strict=True):
        assert np.array_equal(got.points_sensor_m, want.points_sensor_m)


def _drain(udp: UdpPackets, decoder: Vlp32cDecoder, timeout_s: float):
    out = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for t, kind, payload in udp.recv(0.02):
            fr = decoder.feed(kind, payload, t)
            if fr is not None:
                out.append(fr)
    return out


def test_a_bench_run_as_pcap_reads_back_with_velodyne_decoders_own_reader(world, tmp_path):
    """The bench's LiDAR (sim/guard_scene.py, real UDP to a receiver) records a
    PCAP; velodyne-decoder's own read_pcap decodes the same frames from it, and
    the guard's offline path (sensing/velodyne/io.py) the same again."""
    import velodyne_decoder as vd

    from sim.guard_scene import GuardLidar, GuardScript
    from sim.velodyne import VelodyneSender

    plant, _, _, _, make = world
    pcap = tmp_path / "bench.pcap"
    live = Vlp32cDecoder()
    live_frames = []
    with UdpPackets("127.0.0.1", 0, 0) as udp:
        sender = VelodyneSender("127.0.0.1", udp.ports["data"], udp.ports["position"], pcap)
        loop = GuardLidar(
            plant, GuardScript("none", plant), make(), lambda: plant.start_pose, sender, None,
            TurnerConfig().machine, origin_deg=(48.2, 16.4),
        )  # fmt: skip
        t0 = time.time() - 1.0
        for k in range(6):
            loop.frame(0.1 * k, t0 + 0.1 * k)
            live_frames += _drain(udp, live, 0.05)
        loop.close()
    assert pcap.stat().st_size > 5 * 150 * DATA_PACKET_BYTES
    config = vd.Config(
        model=vd.Model.VLP32C,
        calibration=vd.Calibration.default_calibs[vd.Model.VLP32C],
        cut_angle=180.0,
        min_range=0.0,
    )
    theirs = [pts for _, pts in vd.read_pcap(str(pcap), config)]
    offline = Vlp32cDecoder()
    ours = [fr for fr in (offline.feed(k, p, t) for t, k, p in pcap_packets(pcap)) if fr]
    assert len(ours) == len(live_frames) >= 4
    for mine, live_fr, full in zip(ours, live_frames, theirs, strict=False):
        assert len(mine.points_sensor_m) == len(live_fr.points_sensor_m) == len(full)
        assert np.allclose(mine.points_sensor_m, full[:, :3], atol=1e-6)
    assert offline.counters.dropped == 0 and offline.counters.position_packets >= 1


def test_pcap_writer_gzip_and_a_cut_off_recording(tmp_path):
    stream = FiringStream(600.0, "strongest", phase_unix=time.time())
    f = stream.packets(0, 3)
    payloads = stream.encode(f, np.full(f.laser_cdeg.shape, 3.0))
    for name in ("a.pcap", "a.pcap.gz"):
        with PcapWriter(tmp_path / name) as w:
            for i, p in enumerate(payloads):
                w.write(100.0 + i * 1e-3, "data", p)
            w.write(101.0, "position", position_packet_for(101.0, 1.0, 2.0))
        got = list(pcap_packets(tmp_path / name))
        assert [k for _, k, _ in got] == ["data"] * 3 + ["position"]
        assert got[1][2] == payloads[1] and got[0][0] == pytest.approx(100.0)
    raw = (tmp_path / "a.pcap").read_bytes()
    (tmp_path / "cut.pcap").write_bytes(raw[: len(raw) - 300])  # a crash mid-record
    assert len(list(pcap_packets(tmp_path / "cut.pcap"))) == 3


@pytest.mark.parametrize("fault", ["no-returns", "dirty-window", "clock-jump"])
def test_a_blind_dirty_or_jumping_sensor_is_no_clear_frame(world, fault):
    """Every distance 0 (no return anywhere: blind), every return at the
    window, or the sensor's clock jumping: the guard judges FAULT (too few
    returns, a blocked window) or refuses the frame's time; never CLEAR."""
    from guard.node import GuardNode
    from safety.protective_field import Verdict

    _, scene, pos, att, make = world
    lidar = make()
    now = time.time()
    t0 = now - 0.35
    stream = lidar.params.stream(phase_unix=t0 - 0.002)
    decoder = Vlp32cDecoder()
    offset = 1200.0 if fault == "clock-jump" else 0.0
    decoder.feed_position(position_packet_for(t0, 48.2, 16.4, clock_offset_s=offset), t0)
    stream.due(t0)
    node = GuardNode(TurnerConfig())
    verdicts = []
    for k in range(1, 4):
        f = stream.due(t0 + 0.1 * k)
        d, o = f.rays_sensor()
        r, _ = lidar.cast_rays(scene, pos, att, d.reshape(-1, 3), o.reshape(-1, 3))
        r = r.reshape(f.laser_cdeg.shape)
        if fault == "no-returns":
            r[:] = np.nan
        elif fault == "dirty-window":
            r[:] = 0.05
        else:
            f.toh_us = np.mod(f.toh_us + round(offset * 1e6), 3_600_000_000)
        for payload in stream.encode(f, r):
            fr = decoder.feed_data(payload, t0 + 0.1 * k)
            if fr is not None:
                got = node.on_stamped_frame(fr.counter, fr.t_unix, fr.points_sensor_m, now, 1.0)
                verdicts.append(None if got is None else got[0].verdict)
    assert verdicts
    if fault == "clock-jump":
        assert verdicts == [None] * len(verdicts) and node.bad_frames == len(verdicts)
    else:
        assert set(verdicts) == {Verdict.FAULT}

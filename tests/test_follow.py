"""Closed-loop navigation (nav/follow.py): the plan, the fusion, the sensor simulator's
process, and one short closed-loop bench run across real processes.

The fusion test drives SensorFusion with the bench's own sensor models
(sim/sensors.py: GNSS as NMEA text through the real parser, gyro with bias,
encoders) on a known trajectory; the process tests use `turner hub`,
`turner mcu-sim --gnss-port` and, for the bench run, the whole stack via
`turner bench run FILE`.
"""

from __future__ import annotations

import csv
import json
import math
import random
import socket
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from bench.analysis.follow import analyse_log, consistency_figures
from bench.paths import circle as bench_circle
from bench.paths import lemniscate as bench_lemniscate
from bench.procs import ProcessGroup, start_hub
from dbc import load_database
from nav.ekf import EkfParams, PoseEkf
from nav.follow import Follower, FollowSettings
from nav.follow_plan import (
    FollowError,
    ekf_params_for,
    load_mounting,
    load_plan,
    load_sensor_config,
    path_from_spec,
)
from nav.fusion import (
    AttitudeSample,
    DrumSample,
    EncoderSample,
    GnssSample,
    ImuSample,
    Inbox,
    SensorFusion,
)
from nav.mpc import MpcTracker
from nav.tracker import PathTracker
from plc.config import TurnerConfig
from sensing.frames import LocalFrame, angle_diff
from sensing.nmea import FixQuality, GgaFix, NmeaParser
from sim import mcu_sim
from sim.gnss_errors import GnssErrorParams
from sim.sensors import GnssSimParams, GnssSimulator, ImuSimParams, ImuSimulator, TrueState
from siteconf.config import DEFAULT_ORIGIN

# -- the plan -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "bench_path"),
    [
        ({"kind": "circle", "radius_m": 5.0, "speed_mps": 0.4}, bench_circle(5.0)),
        (
            {
                "kind": "circle",
                "radius_m": 4.0,
                "speed_mps": 0.3,
                "laps": 0.7,
                "direction": "right",
            },
            bench_circle(4.0, 0.7, "right"),
        ),
        ({"kind": "lemniscate", "a_m": 8.0, "speed_mps": 0.4}, bench_lemniscate(8.0)),
    ],
)
def test_plan_path_is_the_bench_path(spec, bench_path):
    """The path nav follows lies on the path the bench measures against (< 0.01 mm)."""
    path, speed = path_from_spec(spec)
    assert speed == spec["speed_mps"]
    assert path.length_m == pytest.approx(bench_path.length_m, abs=1e-3)
    assert np.max(bench_path.project(path.points).distance_m) < 1e-5
    x0, y0, yaw0 = bench_path.start_pose
    p0 = path.sample(0.0)
    assert math.hypot(p0.x_m - x0, p0.y_m - y0) < 1e-9
    assert abs(angle_diff(p0.heading_rad, yaw0)) < 1e-3


def test_plan_from_a_scenario_file_with_drum_and_from_csv(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(
        'name = "x"\nduration_s = 10\ndriver = "follower"\n'
        'path = {kind = "waypoints", points = [[0, 0], [5, 0], [5, 5]], corner_radius_m = 2, '
        "speed_mps = 0.3}\ndrum = {on_s = 2.0, off_s = 6.0}\n[expect]\nlimit_violations = 0\n"
    )
    plan = load_plan(f)
    assert plan.name == "x" and plan.speed_mps == 0.3
    assert [plan.drum_at(t) for t in (1.0, 2.0, 5.9, 6.0)] == [False, True, True, False]
    assert plan.path.length_m == pytest.approx(10.0 - 4.0 + math.pi, abs=0.05)
    c = tmp_path / "p.csv"
    c.write_text("x_m,y_m\n0,0\n3,0\n3,4\n")
    assert load_plan(c, speed_mps=0.2).path.length_m == pytest.approx(7.0, abs=1e-6)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('path = {kind = "spiral", speed_mps = 0.4}', "path.kind"),
        ('path = {kind = "circle", radius_m = 5}', "path.speed_mps: missing"),
        ('path = {kind = "circle", radius_m = -5, speed_mps = 0.4}', "path.radius_m"),
        ('path = {kind = "circle", radius_m = 5, speed_mps = 0.4, direction = "up"}', "direction"),
        ('name = "no path"', "path: missing"),
        ("path = [", "not valid TOML"),
    ],
)
def test_bad_plans_are_refused_naming_the_key(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text + "\n")
    with pytest.raises(FollowError, match=key.replace(".", r"\.")):
        load_plan(f)


def test_plan_chooses_the_controller_and_a_bad_one_is_refused(tmp_path):
    """The plan's ``controller`` key picks the path follower; the command line
    overrides it; an unknown name stops start-up naming the key."""
    f = tmp_path / "mpc.toml"
    f.write_text('controller = "mpc"\npath = {kind = "circle", radius_m = 5, speed_mps = 0.3}\n')
    plan = load_plan(f)
    assert plan.controller == "mpc"
    settings = FollowSettings(plan=plan)
    assert settings.controller_kind == "mpc" and settings.control_rate_hz == 20.0
    cfg = TurnerConfig()
    follower = Follower(settings, cfg, fusion=None)
    assert isinstance(follower.tracker, MpcTracker)
    assert follower.tracker.params.cruise_speed_mps == 0.3
    tracker = Follower(FollowSettings(plan=plan, controller="tracker"), cfg, fusion=None)
    assert isinstance(tracker.tracker, PathTracker)
    assert FollowSettings(plan=plan, controller="tracker").control_rate_hz == 50.0
    assert FollowSettings(plan=plan, rate_hz=10.0).control_rate_hz == 10.0
    with pytest.raises(FollowError, match="--controller"):
        FollowSettings(plan=plan, controller="pid")
    with pytest.raises(FollowError, match="--control-rate-hz"):
        FollowSettings(plan=plan, rate_hz=math.nan)
    f.write_text('controller = "pid"\npath = {kind = "circle", radius_m = 5, speed_mps = 0.3}\n')
    with pytest.raises(FollowError, match="controller: expected one of tracker, mpc"):
        load_plan(f)


def test_sensor_console_scripts_a_gnss_outage_and_a_float_solution():
    """The MCU simulator's console can take the fix away for a while (a scenario's
    ``mcu`` event): no position and no heading in the outage, a float fix after;
    bad durations are refused, other lines are left to the MCU."""
    frame = LocalFrame(*DEFAULT_ORIGIN)
    quiet = GnssSimParams(errors=GnssErrorParams(rtk_loss_rate_per_s=0.0))
    sensors = mcu_sim.SensorSim(quiet, frame, 0, None, seed=3)
    try:
        assert sensors.control("bad-crc on", 0.0) is None
        assert sensors.control("gnss-outage 5", 10.0).startswith("OK gnss-outage 5 s")
        assert sensors.control("gnss-float 2.5", 20.0).startswith("OK gnss-float 2.5 s")
        for bad in ("gnss-outage", "gnss-outage -1", "gnss-outage nan", "gnss-float x"):
            with pytest.raises(ValueError, match="usage"):
                sensors.control(bad, 0.0)
        gnss = sensors.gnss

        def fix_at(t_s):
            return gnss.measure(TrueState(t_s, 1.0, 2.0, 0.3, 0.4, 0.0))

        assert fix_at(9.9).quality == FixQuality.RTK_FIXED
        out = fix_at(12.0)
        assert out.quality == FixQuality.INVALID and out.e_m is None
        assert out.heading_deg is None
        assert fix_at(15.0).quality == FixQuality.RTK_FIXED
        assert fix_at(21.0).quality == FixQuality.RTK_FLOAT
        assert fix_at(22.5).quality == FixQuality.RTK_FIXED
    finally:
        sensors.close()
    no_gnss = mcu_sim.SensorSim(None, frame, 0, None, seed=3)
    with pytest.raises(ValueError, match="no GNSS simulator"):
        no_gnss.control("gnss-outage 5", 0.0)


def test_receiver_utc_follows_a_stepping_wall_clock():
    """These VMs' wall clock can jump by seconds against the monotonic clock the
    simulator's loop runs on (17 s seen in a bench run: every fix then looked 17 s
    old and was dropped as stale). The receiver's UTC follows the wall clock by the
    step in whole epochs; small wobble is ignored."""
    frame = LocalFrame(*DEFAULT_ORIGIN)
    quiet = GnssSimParams(errors=GnssErrorParams(rtk_loss_rate_per_s=0.0))
    sensors = mcu_sim.SensorSim(quiet, frame, 0, None, seed=3)
    try:
        sensors.set_clock(43200.0)
        assert sensors.follow_wall_clock(1000.0) is None  # the reference
        assert sensors.follow_wall_clock(1000.1) is None  # wobble: ignored
        assert sensors.follow_wall_clock(1017.313) == pytest.approx(17.313)
        assert sensors.gnss.params.utc_start_s == pytest.approx(43217.3)
        assert sensors.follow_wall_clock(1017.35) is None  # now the new reference
    finally:
        sensors.close()


def test_default_origin_is_the_simulators():
    assert mcu_sim.DEFAULT_ORIGIN == DEFAULT_ORIGIN
    assert mcu_sim.parse_origin(",".join(map(str, DEFAULT_ORIGIN))) == DEFAULT_ORIGIN


# -- fusion against simulated truth --------------------------------------------------------


def test_fusion_tracks_the_truth_from_shuffled_timestamped_samples():
    """IMU (100 Hz, bias), encoders (50 Hz) and GNSS NMEA (10 Hz, 50 ms latency) as the
    nav process receives them, each stamped on arrival and handed over in shuffled
    batches (a GGA and its HDT share a stamp): after a standstill that learns the
    bias, the estimate stays within 1 cm of the truth along a 5 m circle, within
    5 mm across the track (what path following needs; along the track the speed
    scale takes a few seconds to settle), and the bias is found within 0.5 mrad/s."""
    frame = LocalFrame(*DEFAULT_ORIGIN)
    unix0 = 1_800_000_000.0
    # The textbook receiver (the datasheet sigmas as white noise): this tests the fusion.
    white = GnssErrorParams(rtk_loss_rate_per_s=0.0).ideal()
    gp = GnssSimParams(errors=white, utc_start_s=unix0 % 86400.0)
    gnss = GnssSimulator(gp, frame, seed=3)
    imu = ImuSimulator(ImuSimParams(gyro_bias_radps=0.004), seed=4)
    parser = NmeaParser()
    told = EkfParams(
        gnss_sigma_m={FixQuality.RTK_FIXED: white.white_m},
        gnss_short_sigma_m=0.0,
        gnss_long_sigma_m=0.0,
        heading_sigma_rad=white.heading_white_rad,
        heading_wander_rad=0.0,
    )
    fusion = SensorFusion(PoseEkf(told), frame, sprocket_radius_m=0.3)
    inbox = Inbox()
    rng = random.Random(5)
    radius, v_cruise = 5.0, 0.4
    x = y = yaw = 0.0
    errors = []
    dt = 0.005
    pending: list = []
    epoch_utc = None
    for k in range(int(25.0 / dt)):
        t = k * dt
        v = 0.0 if t < 3.0 else min(v_cruise, 0.3 * (t - 3.0))
        w = v / radius
        x += v * dt * math.cos(yaw + 0.5 * w * dt)
        y += v * dt * math.sin(yaw + 0.5 * w * dt)
        yaw += w * dt
        stamp = unix0 + t + 0.0005 + 0.002 * rng.random()  # hub latency and jitter
        if k % 2 == 0:
            pending.append(ImuSample(stamp, imu.gyro(w, 0.01)))
        if k % 4 == 0:
            wheel = (v - 1.65 * w) / 0.3, (v + 1.65 * w) / 0.3
            pending.append(EncoderSample(stamp, *wheel))
        for line in gnss.step(TrueState(t, x, y, yaw, v, w)):
            msg = parser.feed_line(line)
            assert msg is not None
            if isinstance(msg, GgaFix):  # as GnssInput does: HDT gets its GGA's epoch
                epoch_utc = msg.utc_s
            pending.append(GnssSample(unix0 + t + 0.001, msg, epoch_utc))
        if k % 4 == 3:  # the 50 Hz control tick: a shuffled batch
            rng.shuffle(pending)
            for s in pending:
                inbox.put(s)
            pending = []
            for s in inbox.drain():
                fusion.apply(s)
            if fusion.ready and t > 4.0:
                p = fusion.pose_at(unix0 + t)
                dx, dy = p.x_m - x, p.y_m - y
                errors.append((math.hypot(dx, dy), -dx * math.sin(yaw) + dy * math.cos(yaw)))
    assert fusion.ready
    e, cross = np.abs(np.array(errors)).T
    print(
        f"\nfusion: 2D max {e.max() * 1e3:.1f} mm, rms {np.sqrt(np.mean(e**2)) * 1e3:.1f} mm; "
        f"cross-track max {cross.max() * 1e3:.1f} mm"
    )
    assert e.max() < 0.01
    assert cross.max() < 0.005
    assert fusion.ekf.estimate().gyro_bias_radps == pytest.approx(imu.gyro_bias_radps, abs=5e-4)
    assert fusion.counters.stale_fixes == 0 and fusion.counters.untimed_headings == 0
    assert fusion.ekf.counters.position_accepted > 200
    assert fusion.ekf.counters.heading_gated <= 3  # every heading compared at its own epoch


def test_attitude_goes_with_each_fix_and_the_drum_switches_the_vibration_model():
    """IMU_Attitude's roll and pitch turn the antenna's lever arm in the position
    update (a 2 deg roll moves the 2.4 m high antenna 84 mm: told so, the filter does
    not move its estimate); MCU_Status's drum speed switches the vibration noise on
    and widens the speed scale once (the load changes the slip)."""
    frame = LocalFrame(*DEFAULT_ORIGIN)
    now = 1_800_000_000.0
    ekf = PoseEkf(EkfParams(antenna_offset_m=(0.0, 0.0), antenna_height_m=2.4))
    ekf.initialize(0.0, 0.0, 0.0, pos_sigma_m=0.005)
    fusion = SensorFusion(ekf, frame, 0.3)
    fusion.t = now
    roll = math.radians(2.0)
    fusion.apply(AttitudeSample(now, roll, 0.0))
    assert fusion.roll_rad == roll
    lat, lon, h = frame.to_geodetic(0.0, -2.4 * math.sin(roll), 2.4 * math.cos(roll))
    fix = GgaFix(now % 86400.0, lat, lon, h, FixQuality.RTK_FIXED, 16, 0.8, 1.0)
    fusion.apply(GnssSample(now, fix))
    assert ekf.counters.position_accepted == 1
    assert math.hypot(ekf.estimate().x_m, ekf.estimate().y_m) < 0.002
    p_scale = ekf.P[6, 6]
    fusion.apply(DrumSample(now, 3.0))
    assert ekf.drum_on and ekf.P[6, 6] == pytest.approx(p_scale + 0.02**2)
    fusion.apply(DrumSample(now + 0.02, 3.0))  # still on: no second widening
    assert ekf.P[6, 6] == pytest.approx(p_scale + 0.02**2)
    fusion.apply(DrumSample(now + 0.04, 0.0))
    assert not ekf.drum_on


def test_mounting_file_and_its_errors(tmp_path):
    f = tmp_path / "sensors.toml"
    f.write_text("[sensors.mounting]\nantenna_lever_m = [0.2, 1.4, 2.5]\nheading_offset_deg = 90\n")
    lever, offset = load_mounting(f)
    assert lever == (0.2, 1.4, 2.5) and offset == pytest.approx(math.pi / 2)
    f.write_text("[mounting]\nantenna_lever_m = [0.2, 1.4]\n")
    with pytest.raises(FollowError, match="antenna_lever_m"):
        load_mounting(f)
    f.write_text("[mounting]\nlever = 1\n")
    with pytest.raises(FollowError, match="mounting.lever: unknown key"):
        load_mounting(f)
    f.write_text('[filter]\nnoise = "pink"\n')
    with pytest.raises(FollowError, match="filter.noise"):
        load_sensor_config(f)
    # The textbook bench's filter: the same datasheet sigmas, all white.
    f.write_text('[filter]\nnoise = "white"\n')
    white = ekf_params_for(load_sensor_config(f))
    real = ekf_params_for(load_sensor_config(None))
    assert white.gnss_short_sigma_m == white.gnss_long_sigma_m == white.heading_wander_rad == 0
    total = math.sqrt(
        real.gnss_sigma_m[FixQuality.RTK_FIXED] ** 2
        + real.gnss_short_sigma_m**2
        + real.gnss_long_sigma_m**2
    )
    assert white.gnss_sigma_m[FixQuality.RTK_FIXED] == pytest.approx(total)
    assert white.antenna_height_m == real.antenna_height_m == 2.4


def test_consistency_figures_band_follows_the_effective_sample_size():
    """A white chi2(2) series: mean ~2 inside a narrow band (each sample independent);
    the same values made slow (each repeated 50 times) give a band ~7 times wider."""
    rng = np.random.default_rng(3)
    white = rng.chisquare(2, 2000)
    fig = consistency_figures(white, dof=2)
    assert fig["band_lo"] < fig["mean"] < fig["band_hi"]
    assert fig["effective_samples"] == pytest.approx(2000, rel=0.2)
    slow = consistency_figures(np.repeat(white[:40], 50), dof=2)
    assert slow["effective_samples"] < 100
    width = (slow["band_hi"] - slow["band_lo"]) / (fig["band_hi"] - fig["band_lo"])
    assert width > 4


def test_fix_without_position_and_stale_fix_are_not_used():
    frame = LocalFrame(*DEFAULT_ORIGIN)
    fusion = SensorFusion(PoseEkf(), frame, 0.3)
    now = 1_800_000_000.0
    utc = now % 86400.0
    no_fix = GgaFix(utc, None, None, None, 0, 0, None, None)
    fusion.apply(GnssSample(now, no_fix))
    assert fusion.counters.no_fix == 1 and not fusion.ready
    lat, lon, h = frame.to_geodetic(1.0, 2.0, 0.0)
    stale = GgaFix(utc - 5.0, lat, lon, h, 4, 16, 0.8, 1.0)
    fusion.apply(GnssSample(now, stale))
    assert fusion.counters.stale_fixes == 1


# -- the log analysis ----------------------------------------------------------------------


def _log(omega: np.ndarray, dt: float = 0.02) -> dict[str, np.ndarray]:
    n = len(omega)
    t = np.arange(n) * dt
    return {
        "t_s": t,
        "unix_s": 1e9 + t,
        "phase": np.array(["follow"] * n),
        "tracker": np.array(["following"] * n),
        "linear_mps": np.full(n, 0.4),
        "curvature_1pm": np.full(n, 0.2),
        "angular_radps": omega,
        "cross_track_m": np.zeros(n),
        "x_m": np.zeros(n),
        "y_m": np.zeros(n),
    }


def test_log_analysis_tells_a_weave_from_noise():
    """A 0.3 Hz, 6 mrad/s weave on the angular command is a spectral line; noise of the
    same size, spread over the band, is not."""
    rng = np.random.default_rng(1)
    t = np.arange(3000) * 0.02
    weave = analyse_log(_log(0.08 + 0.006 * np.sin(2 * math.pi * 0.3 * t)))["oscillation"]
    noise = analyse_log(_log(0.08 + 0.006 * rng.standard_normal(len(t))))["oscillation"]
    assert weave["peak_amplitude_radps"] == pytest.approx(0.006, rel=0.2)  # Hann scalloping
    assert weave["peak_frequency_hz"] == pytest.approx(0.3, abs=0.02)
    assert noise["peak_amplitude_radps"] < 0.001


# -- the sensor simulator as a process ------------------------------------------------------


@pytest.mark.bench
def test_mcu_sim_serves_gnss_with_wall_clock_utc_and_the_imu_frame(tmp_path):
    """`turner mcu-sim --gnss-port 0 --imu-sim`: NMEA on TCP at the antenna (the
    start pose plus the turner's lever arm: 1.5 m to the left, 2.4 m up), UTC the
    wall clock's (so nav can age the fix), epochs on whole 0.1 s; IMU_Motion from
    the sensor simulator with its bias, IMU_Attitude at its DBC cycle (level
    ground: roll and pitch within the IMU's error)."""
    db = load_database()
    imu_id = db.get_message_by_name("IMU_Motion").frame_id
    att_id = db.get_message_by_name("IMU_Attitude").frame_id
    frame = LocalFrame(*DEFAULT_ORIGIN)
    with ProcessGroup() as group:
        hub, channel = start_hub(tmp_path / "hub.log")
        group.add(hub)
        mcu = group.spawn(
            ["mcu-sim", "--can-interface", "remote", "--can-channel", channel]
            + ["--x0", "12.5", "--y0", "-3.25", "--yaw0", "0.5"]
            + ["--gnss-port", "0", "--imu-sim"],
            tmp_path / "mcu.log",
            name="mcu-sim",
        )
        m = mcu.wait_for_line(r"GNSS NMEA on tcp://127\.0\.0\.1:(\d+)", 15.0)
        mcu.wait_for_line(r"^READY", 15.0)
        parser = NmeaParser()
        fixes = []
        with socket.create_connection(("127.0.0.1", int(m.group(1))), timeout=5.0) as sock:
            end = time.monotonic() + 5.0
            while len(fixes) < 8 and time.monotonic() < end:
                for msg in parser.feed(sock.recv(4096)):
                    if isinstance(msg, GgaFix):
                        fixes.append((time.time(), msg))
        bus = can.Bus(interface="remote", channel=channel)
        try:
            yaw_rates, rolls = [], []
            end = time.monotonic() + 3.0
            while (len(yaw_rates) < 50 or len(rolls) < 25) and time.monotonic() < end:
                msg = bus.recv(0.1)
                if msg is not None and msg.arbitration_id == imu_id:
                    yaw_rates.append(db.decode_message(imu_id, msg.data)["YawRate"])
                elif msg is not None and msg.arbitration_id == att_id:
                    rolls.append(db.decode_message(att_id, msg.data)["Roll"])
        finally:
            bus.shutdown()
    assert len(fixes) >= 8, mcu.tail()
    (ax, ay, _), _ = load_mounting(None)
    antenna = (
        12.5 + ax * math.cos(0.5) - ay * math.sin(0.5),
        -3.25 + ax * math.sin(0.5) + ay * math.cos(0.5),
    )
    for received, fix in fixes:
        e, n, _ = frame.to_enu(fix.lat_deg, fix.lon_deg, fix.h_m)
        assert math.hypot(e - antenna[0], n - antenna[1]) < 0.06  # RTK error ~7 mm per axis
        age = (received % 86400.0) - fix.utc_s
        assert 0.03 < age < 0.5  # 50 ms latency plus scheduling, never from the future
        assert round(fix.utc_s * 10) == pytest.approx(fix.utc_s * 10, abs=1e-6)
    assert parser.counters.checksum_errors == 0 and parser.counters.malformed == 0
    assert len(yaw_rates) >= 50
    assert abs(np.mean(yaw_rates)) > 1e-5  # standing still: what the gyro says is its bias
    assert len(rolls) >= 25 and max(abs(r) for r in rolls) < math.radians(1.0)


# -- the closed loop, end to end -------------------------------------------------------------

SHORT_FOLLOW = """\
name = "short_follow"
description = "a 6.3 m arc of a 5 m circle at 0.4 m/s, closed loop"
driver = "follower"
duration_s = 24
path = {kind = "circle", radius_m = 5.0, speed_mps = 0.4, laps = 0.2, direction = "left"}
config = "plc.toml"  # PAUSE_TOLERANT_PLC, next to this file

[expect]
final_mcu_mode = "STOCK"
max_2d_error_m = 0.02
rms_2d_error_m = 0.01
limit_violations = 0
"""
# The PLC's MCU_Status watchdog (100 ms) and its overrun watchdog trip on the pauses
# of this 2-core VM (60-200 ms, every core at once: measured with a bare sleep loop);
# this run tests path following, those watchdogs have their own tests. The MCU's own
# 100 ms PLC timeout stays as it is.
PAUSE_TOLERANT_PLC = """\
[watchdog]
mcu_status_timeout_s = 0.3
[runtime]
overrun_fault_count = 20
"""


# What a VM pause of more than 100 ms does to a run (the MCU's PLC timeout, the PLC's
# MCU_Status timeout or its overrun watchdog trip): that is the safety layer working,
# tested elsewhere; here it only means the path-following run has to be repeated.
STALL_TRIPS = ("SAFE_STOP: MCU status lost", "SAFE_STOP: MCU left remote", "FAULT: scan overrun")


def _bench(scenario, out):
    proc = subprocess.run(
        [sys.executable, "-m", "turner", "bench", "run", str(scenario), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=110,
    )
    plc_log = (out / "plc.log").read_text() if (out / "plc.log").exists() else ""
    stalled = proc.returncode != 0 and any(trip in plc_log for trip in STALL_TRIPS)
    return proc, stalled


@pytest.mark.bench
@pytest.mark.timeout(240)
def test_closed_loop_bench_run_stays_within_2cm(tmp_path):
    """`turner bench` with driver = "follower": sensor sim -> GNSS NMEA over TCP + IMU and
    encoders on CAN -> nav (EKF -> tracker) -> OPC-UA -> PLC -> CAN -> MCU/plant, all
    real processes. The true path error (summary.json) is max < 2 cm, RMS < 1 cm; the
    angular command has no spectral line above 3 mrad/s while cruising; nav followed
    to the end and stopped on it. (One repeat if a machine pause tripped a watchdog.)"""
    (tmp_path / "plc.toml").write_text(PAUSE_TOLERANT_PLC)
    scenario = tmp_path / "short_follow.toml"
    scenario.write_text(SHORT_FOLLOW)
    out = tmp_path / "run"
    proc, stalled = _bench(scenario, out)
    if stalled:
        print("\nthe machine paused > 100 ms and a watchdog tripped: running once more")
        out = tmp_path / "run2"
        proc, stalled = _bench(scenario, out)
    nav_log = (out / "nav.log").read_text() if (out / "nav.log").exists() else ""
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:] + nav_log[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    print(
        f"\nclosed loop: 2D error max {summary['max_2d_error_m'] * 1e3:.2f} mm, rms "
        f"{summary['rms_2d_error_m'] * 1e3:.2f} mm; follower {summary['follower']}"
    )
    assert summary["driver"] == "follower"
    assert summary["passed"], summary["checks"]
    assert summary["max_2d_error_m"] < 0.02
    assert summary["rms_2d_error_m"] < 0.01
    assert summary["limit_violations"] == 0
    assert summary["final_mcu_mode"] == "STOCK"
    assert summary["final_position_error_m"] < 0.03  # stopped on the path's end
    assert summary["follower"]["oscillation"]["peak_amplitude_radps"] < 3e-3
    assert summary["loop"] == "closed" and summary["sensors"] == "realistic"
    assert summary["follower"]["nees"]["mean"] > 0 and "p95_2d_error_m" in summary
    assert "FOLLOW DONE" in nav_log
    assert "e_y=" in nav_log  # cross-track error reported while following
    rows = list(csv.DictReader((out / "nav-follow.csv").open()))
    assert {"settle", "follow", "done"} <= {r["phase"] for r in rows}
    for name in ("trajectory.png", "velocities.png", "error.png"):
        assert (out / name).stat().st_size > 20_000, name

"""The bench's MTi on a real pty / TCP port -> navigation's Xbus reader -> the fusion's
inbox; the IMU's clock; the IMU-silence degraded state of the follower."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from nav.ekf import PoseEkf
from nav.follow import LOG_COLUMNS, Follower, FollowSettings
from nav.follow_plan import load_plan
from nav.fusion import AttitudeSample, EncoderSample, ImuSample, Inbox, InputCounters, SensorFusion
from nav.imu_xbus import XbusReader, machine_attitude, machine_yaw_rate
from plc.config import TurnerConfig
from sensing.frames import LocalFrame
from sensing.nmea import FixQuality
from sensing.xbus import MtData2, encode_mtdata2, quaternion_from_euler
from sim.xbus_imu import XbusImu, XbusPort
from siteconf.config import DEFAULT_ORIGIN


def _wait(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


@pytest.mark.parametrize("spec", ["pty", "tcp:0"])
def test_the_bench_mti_reaches_the_inbox_through_pyserial(spec: str) -> None:
    """The simulator writes MTData2 to a pty (a real tty) or a TCP port; the reader
    opens it with serial_for_url and puts yaw rate and attitude into the inbox,
    unharmed by line noise in between; the IMU's clock is estimated and trusted."""
    port = XbusPort(spec)
    imu = XbusImu(port, seed=1)
    inbox, counters = Inbox(), InputCounters()
    reader = XbusReader(port.url, 115200, inbox, counters)
    reader.start()
    try:
        assert _wait(lambda: reader.status.connects >= 1)
        time.sleep(0.1)  # the TCP client is accepted at the next write
        t0 = time.monotonic()
        samples: list = []
        k = 0
        # 1.3 s of messages, and the clock trusted (a stalled test process on a
        # loaded host can look like a jump: it settles again on 20 agreeing samples).
        while (
            len([s for s in samples if isinstance(s, ImuSample)]) < 130
            or not reader.clock_estimate.trusted
        ):
            now = time.monotonic() - t0
            if imu.due(now):
                imu.send(now, 0.05, (0.1, 0.0), 0.02, -0.03, 1.2)
                k += 1
                if k == 30:
                    imu.garbage(200)
            samples += inbox.drain()
            assert now < 15.0, (reader.status, counters, reader.clock_estimate)
            time.sleep(0.002)
    finally:
        reader.stop()
        imu.close()
    rates = [s.yaw_rate_radps for s in samples if isinstance(s, ImuSample)]
    att = [s for s in samples if isinstance(s, AttitudeSample)]
    assert all(r == pytest.approx(0.05, abs=1e-7) for r in rates)
    assert att and all(a.roll_rad == pytest.approx(0.02, abs=1e-6) for a in att)
    assert all(a.pitch_rad == pytest.approx(-0.03, abs=1e-6) for a in att)
    times = [s.t for s in samples if isinstance(s, ImuSample)]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert abs(times[-1] - time.time()) < 2.0
    assert counters.xbus_messages >= 60 and counters.xbus_resyncs >= 1
    assert counters.imu_frames == len(rates)
    est = reader.clock_estimate
    assert est.trusted and math.isfinite(est.offset_s)
    assert "Xbus" in reader.summary() and "trusted" in reader.summary()


def test_the_mti_frames_are_turned_into_the_machines() -> None:
    """ENU/NWU output: the sensor frame is the machine's (x forward, y left, z up);
    NED output (x forward, y right, z down): pitch and the z rate change sign."""
    q = quaternion_from_euler(0.1, -0.2, 0.7)
    enu = MtData2(quaternion=q, rate_of_turn_radps=(0.0, 0.0, 0.3))
    assert machine_attitude(enu) == pytest.approx((0.1, -0.2))
    assert machine_yaw_rate(enu) == pytest.approx(0.3)
    ned = MtData2(quaternion=q, rate_of_turn_radps=(0.0, 0.0, 0.3), coordinates="NED")
    assert machine_attitude(ned) == pytest.approx((0.1, 0.2))
    assert machine_yaw_rate(ned) == pytest.approx(-0.3)
    assert machine_attitude(MtData2(quaternion=(0.0, 0.0, 0.0, 0.0))) is None


def test_the_imu_clock_wraps_drifts_and_a_jump_is_flagged() -> None:
    """SampleTimeFine wraps at 2**32 (no jump); a drift of 20 ppm is seen; a sensor
    clock that steps by 2 s is flagged and not trusted, and samples stay in order."""
    inbox, counters = Inbox(), InputCounters()
    reader = XbusReader("unused", 115200, inbox, counters)
    t_rx0 = 1_800_000_000.0
    tick0 = 2**32 - 30_000  # wraps 3 s in
    for k in range(3000):  # 30 s at 100 Hz
        t = 0.01 * k
        ticks = (tick0 + round(t * 10_000 * (1 + 20e-6))) % 2**32
        reader.feed(encode_mtdata2(MtData2(sample_time_fine=ticks)), t_rx0 + t + 0.002)
    est = reader.clock_estimate
    assert est.trusted and est.jumps == 0
    assert est.drift_ppm == pytest.approx(-20.0, abs=3.0)  # received - sensor shrinks
    for k in range(3000, 3030):
        t = 0.01 * k
        ticks = (tick0 + round((t + 2.0) * 10_000)) % 2**32  # stepped
        reader.feed(encode_mtdata2(MtData2(sample_time_fine=ticks)), t_rx0 + t + 0.002)
        if k == 3000:
            assert not reader.clock_estimate.trusted
    assert reader.clock_estimate.jumps == 1
    assert "jumps 1" in reader.summary()


def _following(tmp_path, timeout_s: float = 0.2):
    plan_file = tmp_path / "line.toml"
    plan_file.write_text('path = {kind = "circle", radius_m = 5, speed_mps = 0.3}\n')
    fusion = SensorFusion(
        PoseEkf(),
        LocalFrame(*DEFAULT_ORIGIN),
        sprocket_radius_m=0.3,
        imu_timeout_s=timeout_s,
        track_gauge_m=3.3,
    )
    fusion.ekf.initialize(0.0, 0.0, 0.0)
    # The start also waits for an RTK fixed solution held for the settle time: held.
    fusion.fixed_since_t = fusion.first_fixed_t = 1_799_999_000.0
    fusion.fix_quality = FixQuality.RTK_FIXED  # and fresh (``fix_t``): the fix policy's full speed
    follower = Follower(FollowSettings(plan=load_plan(plan_file)), TurnerConfig(), fusion)
    return fusion, follower


def test_imu_silence_stops_the_follower_and_its_return_resumes(tmp_path) -> None:
    """[sensors.imu] timeout_s without an IMU sample: not started (settle waits); while
    following, the command is a stop (degraded, logged); when the IMU is back and the
    machine stands, following resumes on the path."""
    fusion, follower = _following(tmp_path)
    follower.plc_mode = "AUTO"
    follower.start_requested = True
    t = 1_800_000_000.0

    def step(dt: float, imu: bool, speed_radps: float) -> tuple[float, float, bool]:
        nonlocal t
        t += dt
        if imu:
            fusion.apply(ImuSample(t, 0.0))
        fusion.apply(EncoderSample(t, speed_radps, speed_radps))
        fusion.fix_t = t
        return follower.tick(t, dt)

    for _ in range(150):  # settle at standstill, then follow for a second
        step(0.02, True, 0.0)
    assert follower.phase == "follow"
    v = 0.0
    for _ in range(50):
        v, _, _ = step(0.02, True, 0.5)
    assert v > 0.01 and not follower.degraded
    x_before = fusion.ekf.estimate().x_m
    cmds = [step(0.02, False, 0.5) for _ in range(30)]  # the IMU falls silent
    assert cmds[5][0] > 0.0  # within the timeout: still following
    assert all(c[:2] == (0.0, 0.0) for c in cmds[12:])
    assert follower.degraded.startswith("IMU silent") and follower.degraded_events == 1
    assert fusion.counters.imu_timeouts == 1
    # Meanwhile the tracks dead-reckon: the filter's time and pose go on.
    assert fusion.counters.encoder_predictions >= 15 and fusion.t == pytest.approx(t)
    assert fusion.ekf.estimate().x_m > x_before + 0.05
    row = dict(zip(LOG_COLUMNS, follower.log_row(t), strict=True))
    assert row["imu_ok"] == 0 and row["tracker"] == "degraded"  # in the log
    # The IMU returns while the machine still rolls: held until it stands.
    assert step(0.02, True, 0.5)[:2] == (0.0, 0.0)
    assert "standstill" in follower.degraded
    step(0.02, True, 0.0)
    assert not follower.degraded and follower.phase == "follow"
    later = [step(0.02, True, 0.0)[0] for _ in range(50)]
    assert later[-1] > 0.005 and later[-1] > later[10]  # moving again
    assert follower.log_row(t)[-5] == 1


def test_no_imu_no_start(tmp_path) -> None:
    fusion, follower = _following(tmp_path)
    follower.plc_mode = "AUTO"
    follower.start_requested = True
    t = 1_800_000_000.0
    fusion.apply(ImuSample(t, 0.0))  # the filter's time
    for _ in range(200):
        t += 0.02
        fusion.apply(EncoderSample(t, 0.0, 0.0))
        follower.tick(t, 0.02)
    assert follower.phase == "settle"
    assert math.isfinite(fusion.t or math.nan)


@pytest.mark.bench
def test_mcu_sim_writes_xbus_to_a_pty_and_its_console_silences_it(tmp_path) -> None:
    """`turner mcu-sim --imu-xbus pty`: the path printed, MTData2 at 100 Hz read through
    pyserial, no IMU frames on the bus; `imu-silence 0.5` leaves a half-second gap."""
    import can
    import serial

    from bench.procs import ProcessGroup, start_hub
    from dbc import load_database
    from sensing.xbus import XbusDecoder

    imu_ids = {
        load_database().get_message_by_name(n).frame_id for n in ("IMU_Motion", "IMU_Attitude")
    }
    with ProcessGroup() as group:
        hub, channel = start_hub(tmp_path / "hub.log")
        group.add(hub)
        mcu = group.spawn(
            ["mcu-sim", "--can-interface", "remote", "--can-channel", channel, "--imu-xbus", "pty"],
            tmp_path / "mcu.log",
            name="mcu-sim",
        )
        path = mcu.wait_for_line(r"IMU XBUS on (\S+)", 20.0).group(1)
        mcu.wait_for_line(r"^READY", 20.0)
        port = serial.serial_for_url(path, baudrate=115200, timeout=0.1)
        bus = can.Bus(interface="remote", channel=channel)
        dec = XbusDecoder()
        arrivals: list[float] = []
        try:
            port.reset_input_buffer()
            end = time.monotonic() + 10.0
            silenced = False
            while time.monotonic() < end and len(arrivals) < 150:
                for _ in dec.feed(port.read(4096)):
                    arrivals.append(time.monotonic())
                if len(arrivals) >= 50 and not silenced:
                    mcu.send("imu-silence 0.5")
                    silenced = True
            frames = [bus.recv(0.05) for _ in range(20)]
        finally:
            bus.shutdown()
            port.close()
    assert len(arrivals) >= 100, mcu.tail()
    assert dec.counters.bad_checksums == 0 and dec.counters.messages == len(arrivals)
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:], strict=False)]
    assert max(gaps) > 0.4  # the silence
    assert not [f for f in frames if f is not None and f.arbitration_id in imu_ids]


def test_turner_imu_replays_a_recording(tmp_path, capsys) -> None:
    """`turner imu --replay FILE`: samples in the machine's frame, the counters, a gap."""
    import argparse
    import json

    from turner import imu as imu_cmd

    sample = MtData2(
        sample_time_fine=2**32 - 150,  # wraps inside the recording
        quaternion=quaternion_from_euler(0.0, 0.0, 0.0),
        rate_of_turn_radps=(0.0, 0.0, 0.1),
    )
    data = b"".join(
        encode_mtdata2(
            dataclasses.replace(sample, sample_time_fine=(2**32 - 150 + 100 * k) % 2**32)
        )
        for k in [*range(10), *range(30, 40)]  # 0.2 s missing
    )
    f = tmp_path / "imu.bin"
    f.write_bytes(b"\xfa\xff\x36\x05" + data[3:-3])  # cut at both ends, as a recording is
    ns = argparse.Namespace(replay=str(f), port=None, samples=2, json=True, baud_rate=115200)
    assert imu_cmd.run(ns) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("t_sensor=") and "yaw_rate=+0.10000 rad/s" in out[0]
    figures = json.loads(out[-1])
    assert figures["messages"] == 18 and figures["gaps"] == 1
    assert figures["longest_gap_s"] == pytest.approx(0.21)
    assert figures["rate_hz"] == pytest.approx(17 / 0.37, abs=0.01)


def test_kind_can_keeps_the_imu_frames_and_xbus_leaves_them_alone() -> None:
    """With the IMU on Xbus, IMU frames on the bus are not navigation's input (not in
    the hub's filters, ignored if they come); with kind = "can" they are read."""
    import can

    from dbc import load_database
    from nav.fusion import CanReader, sensor_filters

    db = load_database()
    imu = db.get_message_by_name("IMU_Motion")
    ids = {f["can_id"] for f in sensor_filters(imu_on_can=False)}
    assert imu.frame_id not in ids and imu.frame_id in {f["can_id"] for f in sensor_filters()}
    data = imu.encode(
        {"YawRate": 0.1, "AccelX": 0, "AccelY": 0, "Counter": 0, "ImuStatus": 0, "Reserved": 0}
    )
    for on_can, expected in ((False, 0), (True, 1)):
        channel = f"imu-kind-{on_can}"
        rx, tx = (
            can.Bus(interface="virtual", channel=channel),
            can.Bus(interface="virtual", channel=channel),
        )
        inbox, counters = Inbox(), InputCounters()
        reader = CanReader(rx, inbox, counters, imu_on_can=on_can)
        reader.start()
        try:
            tx.send(can.Message(arbitration_id=imu.frame_id, data=data, is_extended_id=False))
            _wait(lambda c=counters: c.imu_frames >= 1, 3.0 if expected else 0.5)
        finally:
            reader.stop()
            rx.shutdown()
            tx.shutdown()
        assert counters.imu_frames == expected and counters.bad_frames == 0


def test_the_restart_after_a_degraded_spell_is_not_cruise() -> None:
    """The log analysis leaves the stop and restart out of the weave measure, as the start."""
    from bench.analysis.follow import _since

    t = np.arange(0.0, 20.0, 1.0)
    since = _since(t, (t >= 8.0) & (t <= 9.0))
    assert np.isinf(since[:8]).all() and since[9] == 0.0 and since[14] == 5.0
    assert np.isinf(_since(t, np.zeros(len(t), dtype=bool))).all()

"""A recording as a ROS 2 bag (rosbags, no ROS): read back with rosbags' own reader,
and replayed through navigation exactly as its MCAP is."""

from __future__ import annotations

from pathlib import Path

import pytest

from nav.replay import DERIVED, replay_nav
from record import channels as ch
from record.compare import compare
from record.reader import RecordingError, read_recording
from record.ros2 import export_ros2, read_bag, typestore

FIXTURE = Path(__file__).parent / "data" / "circle-nav-16s.mcap"


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("ros2") / "circle"
    counts = export_ros2(read_recording(FIXTURE), out)
    return out, counts


def test_the_bag_reads_back_with_rosbags_own_reader(bag):
    from rosbags.rosbag2 import Reader

    out, counts = bag
    rec = read_recording(FIXTURE)
    with Reader(out) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        n = {c.topic: c.msgcount for c in r.connections}
        store = typestore()
        conn = next(c for c in r.connections if c.topic == "/can/rx")
        _, _, raw = next(iter(r.messages(connections=[conn])))
        frame = store.deserialize_cdr(raw, conn.msgtype)
    assert types["/fix"] == "sensor_msgs/msg/NavSatFix"
    assert types["/imu/data"] == "sensor_msgs/msg/Imu"
    assert types["/odom"] == "nav_msgs/msg/Odometry"
    assert types["/cmd_vel"] == "geometry_msgs/msg/TwistStamped"
    assert types["/tf"] == "tf2_msgs/msg/TFMessage"
    assert types["/can/rx"] == "can_msgs/msg/Frame"
    assert n == counts
    assert n["/fix"] == len(rec.topic(ch.NAV_FIX)) and n["/odom"] == len(rec.topic(ch.NAV_POSE))
    assert n["/can/rx"] == len(rec.topic(ch.NAV_CAN))
    assert n["/imu/data"] > 1500  # 100 Hz over 16 s, decoded from the Xbus bytes
    assert frame.dlc == 8 and not frame.is_extended


def test_a_replay_from_the_bag_matches_the_mcap_replay(bag, tmp_path):
    """The bag's replay gives the recorded drive exactly, as the MCAP's replay does
    (tests/test_record_replay.py): so the two replays are the same."""
    out, _ = bag
    rec = read_recording(FIXTURE)
    from_bag = replay_nav(read_bag(out), tmp_path / "bag.mcap")
    assert from_bag.steps == len(rec.topic(ch.NAV_TICK)) > 700
    assert all(d.identical for d in compare(rec, read_recording(tmp_path / "bag.mcap"), DERIVED))


def test_a_folder_that_is_no_bag_or_an_unknown_channel_is_named(tmp_path, bag):
    with pytest.raises(RecordingError, match="not a ROS 2 bag"):
        read_bag(tmp_path)
    with pytest.raises(RecordingError, match="no channel /nav/nothing"):
        read_bag(bag[0], {"/nav/nothing": "/x"})
    with pytest.raises(RecordingError, match="exists already"):
        export_ros2(read_recording(FIXTURE), bag[0])


def _standard_only(bag: Path, out: Path, drop: tuple[str, ...] = ()) -> Path:
    """The bag as a ROS machine records it: the standard topics only (no /turner*
    Record topics, no nav.setup custom data), written anew with rosbags."""
    from rosbags.rosbag2 import Reader, Writer

    from record.ros2 import PREFIX

    store = typestore()
    with Reader(bag) as r, Writer(out, version=9) as w:
        keep = [c for c in r.connections if not c.topic.startswith(PREFIX)]
        keep = [c for c in keep if c.topic not in drop]
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=store) for c in keep}
        for c, ns, raw in r.messages(connections=keep):
            w.write(conns[c.id], ns, raw)
    return out


def _plan_files(folder: Path) -> list[str]:
    """The recorded drive's plan, sensors and site files, as a ROS machine's user gives them."""
    setup = read_recording(FIXTURE).metadata["nav.setup"]
    (folder / "follow.toml").write_text(setup["plan_text"])
    (folder / "sensors.toml").write_text(setup["sensors_text"])
    (folder / "site.toml").write_text(setup["config_text"])
    return ["--plan", str(folder / "follow.toml"), "--sensors", str(folder / "sensors.toml"),
            "--config", str(folder / "site.toml")]  # fmt: skip


def _cli(capsys, *args: str) -> tuple[int, str, str]:
    from turner.cli import main

    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def _track(rec, topic: str):
    import numpy as np

    ms = rec.topic(topic)
    t = np.array([m.log_time_ns for m in ms]) / 1e9
    xy = np.array([[m.message["pose"]["position"][k] for k in "xy"] for m in ms])
    return t, xy


def test_a_bag_of_standard_messages_replays_close_to_the_recorded_drive(bag, tmp_path, capsys):
    """A bag with only NavSatFix, heading, Imu and can_msgs/Frame (as a ROS machine
    records) goes back to NMEA, Xbus and frames and through the same readers and
    control_step. The MCAP replay is bit-identical to the recorded drive
    (tests/test_record_replay.py), so the recorded pose is the MCAP replay's.

    Not bit-identical, because: the steps are paced at the controller's 50 Hz on the
    bag's clock (live they came when the loop woke, 1-80 ms apart), so the poses are
    compared interpolated at the recorded steps' times; the Imu's stamp is its Xbus
    chunk's receipt, not the sensor's clock; the PLC is taken as in AUTO from the
    start. The NMEA round trip itself loses nothing navigation uses (GGA's 8 decimals
    of a minute, 0.02 mm; GST's and the altitude's 0.1 mm; HDT's 0.001 deg). Measured:
    2.5 mm while following (from 5.2 s; up to 13 mm in the settle before), at the first
    fixes of the start (single, 1.5 m sigma) 0.57 m: tolerance 5 mm while following."""
    import numpy as np

    std = _standard_only(bag[0], tmp_path / "ros")
    out = tmp_path / "std.mcap"
    rc, text, err = _cli(capsys, "replay", str(std), "--nav", "--out", str(out),
                         *_plan_files(tmp_path))  # fmt: skip
    assert rc == 0, err
    assert "replayed" in text and "phase follow" in text
    rec, got = read_recording(FIXTURE), read_recording(out)
    assert len(got.topic(ch.NAV_FIX)) == len(rec.topic(ch.NAV_FIX))  # every fix decoded
    t_rec, xy_rec = _track(rec, ch.NAV_POSE)
    t_got, xy_got = _track(got, ch.NAV_POSE)
    follow = [m for m in rec.topic(ch.NAV_COMMAND) if m.message["phase"] == "follow"]
    start = follow[0].log_time_ns / 1e9
    got_start = next(m for m in got.topic(ch.NAV_COMMAND) if m.message["phase"] == "follow")
    assert abs(got_start.log_time_ns / 1e9 - start) < 0.1  # it starts to follow as recorded
    sel = t_rec >= start
    x = np.interp(t_rec[sel], t_got, xy_got[:, 0])
    y = np.interp(t_rec[sel], t_got, xy_got[:, 1])
    err_m = np.hypot(x - xy_rec[sel, 0], y - xy_rec[sel, 1])
    print(f"pose from the bag vs recorded while following: max {err_m.max() * 1e3:.2f} mm")
    assert sel.sum() > 400 and err_m.max() < 0.005, err_m.max()
    moved = np.hypot(*(xy_rec[sel][-1] - xy_rec[sel][0]))
    assert moved > 2.0  # the pose compared is a drive, not a standstill


def test_a_standard_bag_lacking_a_topic_exits_2_naming_it(bag, tmp_path, capsys):
    files = _plan_files(tmp_path)
    no_fix = _standard_only(bag[0], tmp_path / "no-fix", drop=("/fix",))
    rc, _, err = _cli(capsys, "replay", str(no_fix), "--nav", *files)
    assert rc == 2 and "no /fix topic (sensor_msgs/msg/NavSatFix" in err
    no_imu = _standard_only(bag[0], tmp_path / "no-imu", drop=("/imu/data",))
    rc, _, err = _cli(capsys, "replay", str(no_imu), "--nav", *files)
    assert rc == 2 and "no /imu/data topic" in err, err
    renamed = _standard_only(bag[0], tmp_path / "std")
    rc, _, err = _cli(capsys, "replay", str(renamed), "--nav")  # no nav.setup, no --plan
    assert rc == 2 and "--plan" in err
    rc, _, err = _cli(capsys, "replay", str(renamed), "--nav", "--ros2-topic", "/fix=/gnss/fix",
                      *files)  # fmt: skip
    assert rc == 2 and "no /gnss/fix topic" in err
    rc, _, err = _cli(capsys, "replay", str(renamed), "--nav", "--compare", *files)
    assert rc == 2 and "no derived channels" in err  # nothing recorded to compare with


def test_standard_messages_become_the_sensors_sentences_with_what_is_assumed():
    """NavSatFix status 2 is RTK fixed or float by its covariance; the heading's yaw is
    the compass heading in a QuaternionStamped (nmea_navsat_driver), ENU in an Imu."""
    import math

    import numpy as np

    from record.raw import payload
    from record.ros2 import standard_to_raw
    from sensing.nmea import FixQuality, GgaFix, GstError, HdtHeading, NmeaParser

    t = typestore().types
    Time, Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
    header = Header(stamp=Time(sec=1798198062, nanosec=300_000_000), frame_id="gnss")

    def fix(sigma_m: float):
        return t["sensor_msgs/msg/NavSatFix"](
            header=header, status=t["sensor_msgs/msg/NavSatStatus"](status=2, service=1),
            latitude=48.2082145855, longitude=16.373799113, altitude=173.2165,
            position_covariance=np.diag([sigma_m**2, sigma_m**2, 0.04]).ravel(),
            position_covariance_type=2,
        )  # fmt: skip

    def sentences(name: str, msg) -> list:
        return NmeaParser().feed(payload(standard_to_raw(name, msg, 1798198062_388_000_000)))

    gga, gst = sentences("/fix", fix(0.01))
    assert isinstance(gga, GgaFix) and gga.quality == FixQuality.RTK_FIXED
    assert abs(gga.utc_s - 41262.30) < 1e-6  # the stamp is the epoch: 11:27:42.30
    assert abs(gga.lat_deg - 48.2082145855) < 1e-9 and gga.h_m == 173.2165
    assert isinstance(gst, GstError) and gst.lat_sigma_m == 0.01 and gst.alt_sigma_m == 0.2
    assert sentences("/fix", fix(0.15))[0].quality == FixQuality.RTK_FLOAT
    h = math.radians(30.0)
    quat = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(h / 2), w=math.cos(h / 2))
    (hdt,) = sentences("/heading", t["geometry_msgs/msg/QuaternionStamped"](header, quat))
    assert isinstance(hdt, HdtHeading) and hdt.heading_deg == 30.0
    zero = np.zeros(9)
    imu = t["sensor_msgs/msg/Imu"](
        header, quat, zero, t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0), zero,
        t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0), zero,
    )  # fmt: skip
    (hdt,) = sentences("/heading", imu)
    assert hdt.heading_deg == 60.0  # ENU yaw 30 deg: heading 60 deg

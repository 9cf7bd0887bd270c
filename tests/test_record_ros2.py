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

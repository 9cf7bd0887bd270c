"""A recording as a ROS 2 bag and back (rosbags: no ROS installation needed).

``export_ros2`` writes, beside every channel verbatim (``turner_msgs/msg/Record``:
its schema and JSON under ``/turner<topic>``, so nothing is lost and a bag replays
exactly as its MCAP does), the standard messages a ROS tool reads:

    /fix          sensor_msgs/msg/NavSatFix      the receiver's fix (/nav/fix)
    /imu/data     sensor_msgs/msg/Imu            the MTi's samples (decoded /nav/imu/xbus)
    /odom         nav_msgs/msg/Odometry          the EKF's pose and covariance (/nav/pose)
    /cmd_vel      geometry_msgs/msg/TwistStamped navigation's command (/nav/command)
    /tf           tf2_msgs/msg/TFMessage         site -> base_link (/tf)
    /can/rx       can_msgs/msg/Frame             the CAN frames read (/nav/can, /guard/can, ...)
    /lidar/points sensor_msgs/msg/PointCloud2    the guard's decoded frames (/guard/points)

can_msgs/msg/Frame is not among rosbags' bundled types: its definition (ros_canopen's)
is registered here, as is turner_msgs/msg/Record. The metadata records (nav.setup,
...) go to the bag's custom data. ``read_bag`` reads a bag back into a ``Recording``
(from the Record topics; ``topics`` maps a channel to another bag topic).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

from record import channels as ch
from record.reader import Message, Recording, RecordingError

PREFIX = "/turner"
CAN_FRAME_MSG = """std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
"""
RECORD_MSG = """string schema
string json
"""
STANDARD = {
    "/fix": "sensor_msgs/msg/NavSatFix",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/odom": "nav_msgs/msg/Odometry",
    "/cmd_vel": "geometry_msgs/msg/TwistStamped",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/can/rx": "can_msgs/msg/Frame",
    "/lidar/points": "sensor_msgs/msg/PointCloud2",
}
RECORD_TYPE = "turner_msgs/msg/Record"
CAN_SOURCES = (ch.NAV_CAN, ch.GUARD_CAN, ch.BUS_CAN)


def typestore():
    """ROS 2 Humble's types with can_msgs/Frame and turner_msgs/Record added."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(CAN_FRAME_MSG, "can_msgs/msg/Frame"))
    types.update(get_types_from_msg(RECORD_MSG, RECORD_TYPE))
    store.register(types)
    return store


class _Msgs:
    """Builders of the standard messages from the recorded JSON."""

    def __init__(self, store: Any) -> None:
        self.s = store
        t = store.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Quat = t["geometry_msgs/msg/Quaternion"]
        self.Vec3 = t["geometry_msgs/msg/Vector3"]

    def header(self, ns: int, frame: str):
        return self.Header(stamp=self.Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    def quat(self, q: dict[str, float]):
        return self.Quat(x=q.get("x", 0.0), y=q.get("y", 0.0), z=q.get("z", 0.0), w=q["w"])

    def fix(self, ns: int, m: dict[str, Any]):
        import numpy as np

        t = self.s.types
        status = {"RTK_FIXED": 2, "RTK_FLOAT": 2, "DGPS": 1}.get(m.get("quality", ""), 0)
        return t["sensor_msgs/msg/NavSatFix"](
            header=self.header(ns, m.get("frame_id", "gnss")),
            status=t["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=m["latitude"],
            longitude=m["longitude"],
            altitude=m["altitude"],
            position_covariance=np.array(m["position_covariance"], dtype=np.float64),
            position_covariance_type=m["position_covariance_type"],
        )

    def odom(self, ns: int, m: dict[str, Any]):
        import numpy as np

        t = self.s.types
        p = m["pose"]
        pose = t["geometry_msgs/msg/Pose"](
            position=self.Point(**p["position"]), orientation=self.quat(p["orientation"])
        )
        zero = np.zeros(36, dtype=np.float64)
        return t["nav_msgs/msg/Odometry"](
            header=self.header(ns, m["frame_id"]),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose, covariance=np.array(m["covariance"], dtype=np.float64)
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](
                    linear=self.Vec3(x=0.0, y=0.0, z=0.0), angular=self.Vec3(x=0.0, y=0.0, z=0.0)
                ),
                covariance=zero,
            ),
        )

    def twist(self, ns: int, m: dict[str, Any]):
        t = self.s.types
        return t["geometry_msgs/msg/TwistStamped"](
            header=self.header(ns, "base_link"),
            twist=t["geometry_msgs/msg/Twist"](
                linear=self.Vec3(x=m["linear_mps"], y=0.0, z=0.0),
                angular=self.Vec3(x=0.0, y=0.0, z=m["angular_radps"]),
            ),
        )

    def tf(self, ns: int, m: dict[str, Any]):
        t = self.s.types
        tr = t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, m["parent_frame_id"]),
            child_frame_id=m["child_frame_id"],
            transform=t["geometry_msgs/msg/Transform"](
                translation=self.Vec3(**m["translation"]), rotation=self.quat(m["rotation"])
            ),
        )
        return t["tf2_msgs/msg/TFMessage"](transforms=[tr])

    def can(self, ns: int, m: dict[str, Any]):
        import numpy as np

        data = base64.b64decode(m["data"])[:8]
        return self.s.types["can_msgs/msg/Frame"](
            header=self.header(ns, m.get("bus", "can0")),
            id=m["id"],
            is_rtr=bool(m.get("remote", False)),
            is_extended=bool(m.get("extended", False)),
            is_error=bool(m.get("error", False)),
            dlc=len(data),
            data=np.frombuffer(data.ljust(8, b"\0"), dtype=np.uint8),
        )

    def imu(self, ns: int, sample: Any):
        import numpy as np

        t = self.s.types
        q = sample.quaternion or (1.0, 0.0, 0.0, 0.0)
        w = sample.rate_of_turn_radps or (0.0, 0.0, 0.0)
        a = sample.acceleration_mps2 or (0.0, 0.0, 0.0)
        cov = np.zeros(9, dtype=np.float64)
        return t["sensor_msgs/msg/Imu"](
            header=self.header(ns, "imu"),
            orientation=self.Quat(x=q[1], y=q[2], z=q[3], w=q[0]),
            orientation_covariance=cov,
            angular_velocity=self.Vec3(x=w[0], y=w[1], z=w[2]),
            angular_velocity_covariance=cov,
            linear_acceleration=self.Vec3(x=a[0], y=a[1], z=a[2]),
            linear_acceleration_covariance=cov,
        )

    def cloud(self, ns: int, m: dict[str, Any]):
        import numpy as np

        t = self.s.types
        data = np.frombuffer(base64.b64decode(m["data"]), dtype=np.uint8)
        n = len(data) // m["point_stride"]
        Field = t["sensor_msgs/msg/PointField"]
        return t["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, m["frame_id"]),
            height=1,
            width=n,
            fields=[Field(name=f["name"], offset=f["offset"], datatype=7, count=1)
                    for f in m["fields"]],
            is_bigendian=False,
            point_step=m["point_stride"],
            row_step=m["point_stride"] * n,
            data=data,
            is_dense=True,
        )  # fmt: skip


def export_ros2(rec: Recording, out: str | Path) -> dict[str, int]:
    """The bag (see the module doc); the messages written per bag topic."""
    from rosbags.rosbag2 import Writer

    out = Path(out)
    if out.exists():
        raise RecordingError(f"{out}: exists already (a bag is written to a new folder)")
    store = typestore()
    b = _Msgs(store)
    counts: dict[str, int] = {}
    with Writer(out, version=9) as w:
        for name, data in rec.metadata.items():
            w.set_custom_data(name, json.dumps(data))
        conns: dict[str, Any] = {}

        def put(topic: str, msgtype: str, ns: int, msg: Any) -> None:
            c = conns.get(topic)
            if c is None:
                c = conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(c, ns, store.serialize_cdr(msg, msgtype))
            counts[topic] = counts.get(topic, 0) + 1

        Record = store.types[RECORD_TYPE]
        xbus = None
        for m in rec.messages:
            ns, j = m.log_time_ns, m.message
            put(PREFIX + m.topic, RECORD_TYPE, ns, Record(schema=m.schema_name, json=json.dumps(j)))
            if m.topic == ch.NAV_FIX:
                put("/fix", STANDARD["/fix"], ns, b.fix(ns, j))
            elif m.topic == ch.NAV_POSE:
                put("/odom", STANDARD["/odom"], ns, b.odom(ns, j))
            elif m.topic == ch.NAV_COMMAND:
                put("/cmd_vel", STANDARD["/cmd_vel"], ns, b.twist(ns, j))
            elif m.topic == ch.TF:
                put("/tf", STANDARD["/tf"], ns, b.tf(ns, j))
            elif m.topic in CAN_SOURCES:
                put("/can/rx", STANDARD["/can/rx"], ns, b.can(ns, j))
            elif m.topic == ch.GUARD_POINTS:
                put("/lidar/points", STANDARD["/lidar/points"], ns, b.cloud(ns, j))
            elif m.topic == ch.NAV_XBUS:
                from sensing.xbus import XbusDecoder

                xbus = xbus or XbusDecoder()
                for sample in xbus.feed(base64.b64decode(j["data"])):
                    put("/imu/data", STANDARD["/imu/data"], ns, b.imu(ns, sample))
    return counts


def read_bag(path: str | Path, topics: dict[str, str] | None = None) -> Recording:
    """A bag written by ``export_ros2`` as a Recording: each channel from its Record
    topic (``/turner<channel>``, or the bag topic ``topics`` names for it)."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if not (path / "metadata.yaml").exists():
        raise RecordingError(f"{path}: not a ROS 2 bag (no metadata.yaml)")
    store = typestore()
    by_bag_topic = {PREFIX + t: t for t in ch.CHANNELS}
    for channel, topic in (topics or {}).items():
        if channel not in ch.CHANNELS:
            raise RecordingError(f"--ros2-topic {channel}={topic}: no channel {channel}")
        by_bag_topic = {k: v for k, v in by_bag_topic.items() if v != channel}
        by_bag_topic[topic] = channel
    rec = Recording(path)
    with Reader(path) as r:
        custom = r.storage.metadata.custom or {}  # the bag's custom_data (metadata.yaml)
        rec.metadata = {k: json.loads(v) for k, v in custom.items()}
        conns = [c for c in r.connections if c.topic in by_bag_topic]
        for conn, ns, raw in r.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            topic = by_bag_topic[conn.topic]
            rec.channels[topic] = msg.schema
            rec.messages.append(Message(topic, ns, json.loads(msg.json), msg.schema))
    rec.complete = True
    rec.end = f"ROS 2 bag: {len(rec.messages)} messages"
    return rec

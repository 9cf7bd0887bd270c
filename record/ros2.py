"""A recording as a ROS 2 bag and back (rosbags: no ROS installation needed).

``export_ros2`` writes, beside every channel verbatim (``turner_msgs/msg/Record``:
its schema and JSON under ``/turner<topic>``, so nothing is lost and a bag replays
exactly as its MCAP does), the standard messages a ROS tool reads:

    /fix          sensor_msgs/msg/NavSatFix      the receiver's fix (/nav/fix), stamped
                                                 with its epoch (the GGA's UTC)
    /heading      geometry_msgs/msg/QuaternionStamped  the receiver's HDT (its epoch's
                                                 stamp; yaw = the heading in rad, as
                                                 nmea_navsat_driver publishes it)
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

A bag recorded on a ROS machine has only the standard messages: ``read_bag`` then
turns them back into the sensors' own bytes with the project's encoders (a NavSatFix
into a GGA and, from its covariance, a GST; a heading into an HDT; an Imu into an
Xbus MTData2; a can_msgs/Frame into the frame) on the raw channels navigation's
readers decode (/nav/gnss/nmea, /nav/imu/xbus, /nav/can), at the bag's log times.
What is assumed is in ``standard_to_raw``'s doc and docs/recording.md.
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
    "/heading": "geometry_msgs/msg/QuaternionStamped",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/odom": "nav_msgs/msg/Odometry",
    "/cmd_vel": "geometry_msgs/msg/TwistStamped",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/can/rx": "can_msgs/msg/Frame",
    "/lidar/points": "sensor_msgs/msg/PointCloud2",
}
RECORD_TYPE = "turner_msgs/msg/Record"
CAN_SOURCES = (ch.NAV_CAN, ch.GUARD_CAN, ch.BUS_CAN)
# What a bag of standard messages needs for a nav replay (the IMU: /imu/data, or its
# frames on /can/rx when the site's IMU is on the bus) and what it may have.
STANDARD_NEEDED = ("/fix", "/can/rx")
STANDARD_INPUTS = ("/fix", "/heading", "/imu/data", "/can/rx")
# NavSatStatus has no RTK float: a GBAS fix this precise (horizontal 1 sigma from the
# covariance) is taken as RTK fixed, a less precise one as float (a receiver's RTK
# fixed is 1-2 cm, its float 0.1-0.5 m).
RTK_FIXED_MAX_SIGMA_M = 0.05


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

    def fix(self, ns: int, m: dict[str, Any], epoch_ns: int | None = None):
        """``epoch_ns``: the fix's epoch (the GGA's UTC) for the stamp, else its receipt."""
        import numpy as np

        t = self.s.types
        status = {"RTK_FIXED": 2, "RTK_FLOAT": 2, "DGPS": 1}.get(m.get("quality", ""), 0)
        return t["sensor_msgs/msg/NavSatFix"](
            header=self.header(ns if epoch_ns is None else epoch_ns, m.get("frame_id", "gnss")),
            status=t["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=m["latitude"],
            longitude=m["longitude"],
            altitude=m["altitude"],
            position_covariance=np.array(m["position_covariance"], dtype=np.float64),
            position_covariance_type=m["position_covariance_type"],
        )

    def heading(self, epoch_ns: int, heading_deg: float):
        """An HDT as nmea_navsat_driver's ``heading``: yaw = the heading in rad."""
        import math

        h = math.radians(heading_deg)
        q = self.Quat(x=0.0, y=0.0, z=math.sin(h / 2.0), w=math.cos(h / 2.0))
        return self.s.types["geometry_msgs/msg/QuaternionStamped"](
            header=self.header(epoch_ns, "gnss"), quaternion=q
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
        bus_ns = round(m["bus_timestamp_s"] * 1e9) if "bus_timestamp_s" in m else ns
        return self.s.types["can_msgs/msg/Frame"](
            header=self.header(bus_ns, m.get("bus", "can0")),  # on the bus; log time: receipt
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
        nmea = _Epochs()
        for m in rec.messages:
            ns, j = m.log_time_ns, m.message
            put(PREFIX + m.topic, RECORD_TYPE, ns, Record(schema=m.schema_name, json=json.dumps(j)))
            if m.topic == ch.NAV_NMEA:
                for epoch_ns, heading_deg in nmea.feed(ns, j):
                    put("/heading", STANDARD["/heading"], ns, b.heading(epoch_ns, heading_deg))
            elif m.topic == ch.NAV_FIX:
                put("/fix", STANDARD["/fix"], ns, b.fix(ns, j, nmea.fix_epoch(ns)))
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


class _Epochs:
    """The receiver's epochs from the recorded NMEA: a fix (/nav/fix, logged at its
    sentence's receipt) is stamped with its GGA's UTC, an HDT with the GGA's before it
    (as navigation's GNSS input times them), both on the receipt's date."""

    def __init__(self) -> None:
        from sensing.nmea import NmeaParser

        self.parser = NmeaParser()
        self._epoch_ns: int | None = None
        self._fixes: dict[int, list[int]] = {}  # receipt ns -> the GGAs' epochs

    def _epoch(self, t_rx: float, utc_s: float) -> int:
        from sensing.nmea import utc_age_s

        return round((t_rx - utc_age_s(utc_s, t_rx % 86400.0)) * 1e9)

    def feed(self, ns: int, m: dict[str, Any]) -> list[tuple[int, float]]:
        """A recorded chunk: its headings as (epoch ns, degrees)."""
        from sensing.nmea import GgaFix, HdtHeading

        out = []
        t_rx = m.get("receive_unix_s", ns / 1e9)
        for msg in self.parser.feed(base64.b64decode(m["data"])):
            if isinstance(msg, GgaFix) and msg.utc_s is not None:
                self._epoch_ns = self._epoch(t_rx, msg.utc_s)
                if msg.has_position:
                    self._fixes.setdefault(ns, []).append(self._epoch_ns)
            elif isinstance(msg, HdtHeading) and self._epoch_ns is not None:
                out.append((self._epoch_ns, msg.heading_deg))
        return out

    def fix_epoch(self, ns: int) -> int | None:
        q = self._fixes.get(ns)
        return q.pop(0) if q else None


def read_bag(path: str | Path, topics: dict[str, str] | None = None) -> Recording:
    """A bag as a Recording. One written by ``export_ros2``: each channel from its
    Record topic (``/turner<channel>``, or the bag topic ``topics`` names for it). One
    without Record topics (recorded on a ROS machine): its standard messages as the
    sensors' bytes (``standard_to_raw``; ``topics`` maps a standard name such as
    ``/fix`` to the bag's topic)."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if not (path / "metadata.yaml").exists():
        raise RecordingError(f"{path}: not a ROS 2 bag (no metadata.yaml)")
    store = typestore()
    by_bag_topic = {PREFIX + t: t for t in ch.CHANNELS}
    standard = {t: t for t in STANDARD_INPUTS}  # our name -> the bag's topic
    for channel, topic in (topics or {}).items():
        if channel in STANDARD_INPUTS:
            standard[channel] = topic
            continue
        if channel not in ch.CHANNELS:
            raise RecordingError(
                f"--ros2-topic {channel}={topic}: no channel {channel} (a channel of "
                f"record/channels.py or one of {', '.join(STANDARD_INPUTS)})"
            )
        by_bag_topic = {k: v for k, v in by_bag_topic.items() if v != channel}
        by_bag_topic[topic] = channel
    rec = Recording(path)
    with Reader(path) as r:
        custom = r.storage.metadata.custom or {}  # the bag's custom_data (metadata.yaml)
        rec.metadata = {k: json.loads(v) for k, v in custom.items()}
        conns = [c for c in r.connections if c.topic in by_bag_topic]
        if not conns:
            return _read_standard(r, store, rec, standard)
        for conn, ns, raw in r.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            topic = by_bag_topic[conn.topic]
            rec.channels[topic] = msg.schema
            rec.messages.append(Message(topic, ns, json.loads(msg.json), msg.schema))
    rec.complete = True
    rec.end = f"ROS 2 bag: {len(rec.messages)} messages"
    return rec


# The raw channel each standard input becomes, and the order at one log time (an
# epoch's GGA before its HDT, as a receiver sends them).
_RAW_OF = {"/fix": ch.NAV_NMEA, "/heading": ch.NAV_NMEA, "/imu/data": ch.NAV_XBUS,
           "/can/rx": ch.NAV_CAN}  # fmt: skip
_RANK = {"/fix": 0, "/heading": 1, "/imu/data": 2, "/can/rx": 3}


def _read_standard(r: Any, store: Any, rec: Recording, standard: dict[str, str]) -> Recording:
    present = {c.topic: c for c in r.connections}
    have = ", ".join(sorted(present)) or "no topics"
    for name in STANDARD_NEEDED:
        if standard[name] not in present:
            raise RecordingError(
                f"{rec.path}: no {standard[name]} topic ({STANDARD[name]}; needed for the "
                f"nav replay of a bag of standard messages; it has {have})"
            )
    by_topic = {standard[n]: n for n in STANDARD_INPUTS if standard[n] in present}
    conns = [present[t] for t in by_topic]
    out: list[tuple[int, int, int, Message]] = []
    for conn, ns, raw in r.messages(connections=conns):
        name = by_topic[conn.topic]
        raw_msg = standard_to_raw(name, store.deserialize_cdr(raw, conn.msgtype), ns)
        if raw_msg is None:
            continue
        channel = _RAW_OF[name]
        m = Message(channel, ns, raw_msg, ch.CHANNELS[channel].schema_name)
        out.append((ns, _RANK[name], len(out), m))
    out.sort(key=lambda x: x[:3])
    rec.messages = [m for *_, m in out]
    for name, topic in by_topic.items():
        channel = _RAW_OF[name]
        rec.channels[channel] = ch.CHANNELS[channel].schema_name
        rec.sources.setdefault(channel, topic)
    for name in ("/imu/data",):
        rec.sources.setdefault(_RAW_OF[name], standard[name])
    rec.standard = True
    rec.complete = True
    rec.end = (
        f"ROS 2 bag of standard messages: {len(rec.messages)} sensor messages from "
        + ", ".join(sorted(by_topic))
    )
    return rec


def _stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def standard_to_raw(name: str, msg: Any, ns: int) -> dict[str, Any] | None:
    """A standard message (``name``: its place in STANDARD) as the raw channel's message
    the sensor would have sent, received at the bag's log time ``ns``:

    * NavSatFix -> GGA (+ GST): the stamp is the epoch (the GGA's UTC); status -1: no
      fix, 0: single, 1: SBAS (DGPS), 2: RTK, fixed when the horizontal sigma of the
      covariance is at most RTK_FIXED_MAX_SIGMA_M, else float (unknown covariance:
      float); the altitude is ellipsoidal; with a known covariance a GST of its
      diagonal (east, north, up sigmas). Satellites and HDOP are not in a NavSatFix:
      12 and 0.8, which navigation does not use.
    * QuaternionStamped on the heading topic -> HDT: its yaw in rad is the heading
      clockwise from north (nmea_navsat_driver's convention); an Imu there (a GNSS
      heading as an orientation, e.g. ublox's navheading) is ENU: heading = 90 deg - yaw.
    * Imu -> MTData2 in float64: orientation (none when its covariance[0] is -1), rate
      of turn and acceleration in the body frame (x forward, y left, z up: REP 103),
      ENU, the stamp as the sensor's SampleTimeFine, status self-test and filter valid.
    * can_msgs/Frame -> the frame, its stamp as the bus's time.
    """
    import math

    from record.raw import can_frame, sensor_bytes

    t_rx = ns / 1e9
    if name == "/fix":
        return sensor_bytes(_nmea_of_fix(msg), t_rx, t_rx)
    if name == "/heading":
        from sensing.nmea import format_hdt

        q = msg.quaternion if hasattr(msg, "quaternion") else msg.orientation
        yaw_deg = math.degrees(
            math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        )
        # QuaternionStamped: nmea_navsat_driver's heading (yaw = the heading); an Imu's
        # orientation is ENU (REP 103: yaw counter-clockwise from east).
        heading_deg = yaw_deg if hasattr(msg, "quaternion") else 90.0 - yaw_deg
        return sensor_bytes((format_hdt(heading_deg) + "\r\n").encode(), t_rx, t_rx)
    if name == "/imu/data":
        return sensor_bytes(_xbus_of_imu(msg), t_rx, t_rx)
    if name == "/can/rx":
        data = bytes(msg.data)[: msg.dlc]
        frame = can_frame(
            msg.header.frame_id or "can0", int(msg.id), data, t_rx, _stamp_s(msg),
            bool(msg.is_extended), receive_monotonic_s=t_rx,
        )  # fmt: skip
        frame["error"], frame["remote"] = bool(msg.is_error), bool(msg.is_rtr)
        return frame
    return None


def _nmea_of_fix(msg: Any) -> bytes:
    import math

    from sensing.nmea import FixQuality, format_gga, format_gst

    utc_s = _stamp_s(msg) % 86400.0
    cov = [float(c) for c in msg.position_covariance]
    known = msg.position_covariance_type != 0 and all(math.isfinite(c) for c in cov)
    status = int(msg.status.status)
    if status < 0 or not (math.isfinite(msg.latitude) and math.isfinite(msg.longitude)):
        quality = FixQuality.INVALID
    elif status == 2:
        sigma = math.sqrt(max(cov[0], cov[4])) if known else math.inf
        quality = FixQuality.RTK_FIXED if sigma <= RTK_FIXED_MAX_SIGMA_M else FixQuality.RTK_FLOAT
    else:
        quality = FixQuality.DGPS if status == 1 else FixQuality.SINGLE
    alt = float(msg.altitude) if math.isfinite(msg.altitude) else None
    lines = [format_gga(utc_s, float(msg.latitude), float(msg.longitude), alt, quality)]
    if known and quality != FixQuality.INVALID:
        east, north, up = (math.sqrt(max(c, 0.0)) for c in (cov[0], cov[4], cov[8]))
        lines.append(format_gst(utc_s, north, east, up))
    return "".join(line + "\r\n" for line in lines).encode()


def _xbus_of_imu(msg: Any) -> bytes:
    from sensing.xbus import SAMPLE_TIME_FINE_HZ, MtData2, encode_mtdata2
    from sensing.xbus.protocol import FORMAT_FLOAT64, STATUS_FILTER_VALID, STATUS_SELFTEST

    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    quat = None if msg.orientation_covariance[0] == -1.0 else (o.w, o.x, o.y, o.z)
    sample = MtData2(
        sample_time_fine=round(_stamp_s(msg) * SAMPLE_TIME_FINE_HZ) % 2**32,
        quaternion=quat,
        acceleration_mps2=(a.x, a.y, a.z),
        rate_of_turn_radps=(w.x, w.y, w.z),
        status_word=STATUS_SELFTEST | STATUS_FILTER_VALID,
        coordinates="ENU",
    )
    return encode_mtdata2(sample, FORMAT_FLOAT64)

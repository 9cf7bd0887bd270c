"""Navigation's recording (``turner nav --follow ... --record DIR``): the sensors' bytes
as they came in and every control step, to one MCAP (record/).

Raw: the receiver's NMEA and the RTCM forwarded to it, the MTi's Xbus bytes, the CAN
frames navigation read, each with its receive time (this computer's wall clock, the
one the readers stamp samples with; the monotonic clock beside it). Per control step
the step's inputs (``/nav/tick``: its time, the PLC mode, the start request, how many
samples of each kind it drained) and what it computed: the fix as
``foxglove.LocationFix``, the EKF's pose with its covariance (``foxglove.PoseInFrame``
and ``/tf``), the command. The derived messages come from the same function live and
in replay (nav/replay.py), so a replay's channels can be compared bit for bit.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

from nav.fusion import GnssSample, Sample, count_kinds
from record import channels as ch
from record.raw import can_frame, sensor_bytes
from record.schemas.foxglove import stamp, yaw_quaternion
from record.writer import Recorder
from sensing.frames import LocalFrame
from sensing.nmea import GgaFix

SITE_FRAME = "site"  # the local ENU frame of the origin
BODY_FRAME = "base_link"
SETUP = "nav.setup"  # the metadata record: the plan, sensors and site files, the options


class NavRecording:
    """Writes navigation's channels to a ``Recorder`` (see the module doc)."""

    def __init__(
        self,
        recorder: Recorder,
        frame: LocalFrame,
        bus: str = "can0",
        setup: dict[str, str] | None = None,
    ) -> None:
        self.recorder = recorder
        self.frame = frame
        self.bus = bus
        self.setup = setup or {}  # nav.setup: a route plan's windrows for the map
        self._mode = None
        self._route_written = False

    # -- raw, from the reader threads -------------------------------------------------

    def nmea(self, t: float, data: bytes) -> None:
        self.recorder.write(ch.NAV_NMEA, sensor_bytes(data, t), t)

    def rtcm(self, data: bytes) -> None:
        t = time.time()
        self.recorder.write(ch.NAV_RTCM, sensor_bytes(data, t), t)

    def xbus(self, t: float, data: bytes) -> None:
        self.recorder.write(ch.NAV_XBUS, sensor_bytes(data, t), t)

    def can(self, msg: Any, t: float) -> None:
        data = bytes(msg.data)[: msg.dlc]
        frame = can_frame(self.bus, msg.arbitration_id, data, t, msg.timestamp, msg.is_extended_id)
        frame["error"] = bool(msg.is_error_frame)
        frame["remote"] = bool(msg.is_remote_frame)
        self.recorder.write(ch.NAV_CAN, frame, t)

    def compost(self, reading: Any) -> None:
        """A tagged compost reading as it goes to the PLC (its own JSON form)."""
        t = time.time()
        self.recorder.write(ch.COMPOST, reading.to_json_dict, t)

    # -- per control step -------------------------------------------------------------

    def tick(
        self, now: float, last: float, plc_mode: str, start_requested: bool, samples: list[Sample]
    ) -> None:
        """The step's inputs besides the bytes (before the step runs)."""
        msg = {
            "now_unix_s": now,
            "last_unix_s": last,
            "plc_mode": plc_mode,
            "start_requested": start_requested,
            "drained": count_kinds(samples),
        }
        self.recorder.write(ch.NAV_TICK, msg, now)

    def derived(self, follower: Any, samples: list[Sample], now: float) -> None:
        """What the step computed: fixes, pose, transform, command, PLC mode."""
        w = self.recorder.write
        if not self._route_written:
            self._route_written = True
            w(ch.NAV_ROUTE, {"geojson": self.route_geojson(follower.plan.path.points)}, now)
            if "windrows_text" in self.setup:
                off = json.loads(self.setup.get("offset_xy_m", "[0, 0]"))
                text = self.windrows_geojson(self.setup["windrows_text"], off)
                w(ch.NAV_WINDROWS, {"geojson": text}, now)
        for s in samples:
            if isinstance(s, GnssSample) and isinstance(s.message, GgaFix):
                fix = location_fix(s, self.frame)
                if fix is not None:
                    w(ch.NAV_FIX, fix, s.t)
        if follower.plc_mode != self._mode:
            self._mode = follower.plc_mode
            w(ch.NAV_PLC, {"unix_s": now, "mode": follower.plc_mode, "values": {}}, now)
        f = follower.fusion
        if f.ready:
            pose = f.pose_at(now)
            P = f.ekf.P
            cov = [0.0] * 36
            idx = (0, 1, 5)  # x, y, yaw in the 6x6 (x, y, z, roll, pitch, yaw)
            for a, i in enumerate((0, 1, 2)):  # the filter's X, Y, YAW
                for b, j in enumerate((0, 1, 2)):
                    cov[idx[a] * 6 + idx[b]] = float(P[i, j])
            pos = {"x": pose.x_m, "y": pose.y_m, "z": 0.0}
            q = yaw_quaternion(pose.yaw_rad)
            ts = stamp(now)
            w(
                ch.NAV_POSE,
                {
                    "timestamp": ts,
                    "frame_id": SITE_FRAME,
                    "pose": {"position": pos, "orientation": q},
                    "covariance": cov,
                },
                now,
            )
            w(
                ch.TF,
                {
                    "timestamp": ts,
                    "parent_frame_id": SITE_FRAME,
                    "child_frame_id": BODY_FRAME,
                    "translation": pos,
                    "rotation": q,
                },
                now,
            )
        v, om, drum = follower.command
        st = follower.status
        cmd: dict[str, Any] = {
            "unix_s": now,
            "linear_mps": v,
            "angular_radps": om,
            "drum": bool(drum),
            "phase": follower.phase,
            "tracker_state": getattr(getattr(st, "state", None), "value", ""),
            "fix_quality": f.fix_quality.name,
        }
        for key in ("cross_track_m", "heading_error_rad", "s_m"):
            val = getattr(st, key, None)
            if val is not None and math.isfinite(val):
                cmd[key] = float(val)
        if math.isfinite(follower.speed_cap_mps):
            cmd["speed_cap_mps"] = follower.speed_cap_mps
        w(ch.NAV_COMMAND, cmd, now)

    def route_geojson(self, points: Any) -> str:
        """The path in WGS84 as a GeoJSON LineString (Foxglove's map panel)."""
        coords = []
        for x, y in points[:: max(1, len(points) // 500)]:
            lat, lon, _ = self.frame.to_geodetic(float(x), float(y))
            coords.append([round(lon, 9), round(lat, 9)])
        feature = {
            "type": "Feature",
            "properties": {"name": "route"},
            "geometry": {"type": "LineString", "coordinates": coords},
        }
        return json.dumps({"type": "FeatureCollection", "features": [feature]})

    def windrows_geojson(self, text: str, offset_xy_m: list[float]) -> str:
        """The detected windrows (map coordinates, ``offset_xy_m`` the local origin's)
        in WGS84 for the map panel."""
        data = json.loads(text)

        def conv(c: Any) -> Any:
            if c and isinstance(c[0], int | float):
                lat, lon, _ = self.frame.to_geodetic(c[0] - offset_xy_m[0], c[1] - offset_xy_m[1])
                return [round(lon, 9), round(lat, 9)]
            return [conv(x) for x in c]

        for f in data.get("features", []):
            g = f.get("geometry") or {}
            if "coordinates" in g:
                g["coordinates"] = conv(g["coordinates"])
        return json.dumps({"type": "FeatureCollection", "features": data.get("features", [])})

    def close(self) -> None:
        self.recorder.close()


def location_fix(s: GnssSample, frame: LocalFrame) -> dict[str, Any] | None:
    """A GGA with a position as Foxglove's LocationFix (GST sigmas as the covariance)."""
    fix = s.message
    if not isinstance(fix, GgaFix) or not fix.has_position:
        return None
    cov = [0.0] * 9
    kind = 0  # unknown
    g = s.gst
    if g is not None and g.lat_sigma_m is not None and g.lon_sigma_m is not None:
        cov[0], cov[4] = g.lon_sigma_m**2, g.lat_sigma_m**2  # ENU: east, north, up
        alt = getattr(g, "alt_sigma_m", None)
        cov[8] = alt**2 if alt is not None else 0.0
        kind = 2  # diagonal known
    return {
        "timestamp": stamp(s.t),
        "frame_id": "gnss",
        "latitude": fix.lat_deg,
        "longitude": fix.lon_deg,
        "altitude": fix.h_m,
        "position_covariance": cov,
        "position_covariance_type": kind,
        "quality": fix.quality.name,  # beside Foxglove's fields: RTK fixed, float, ...
        "num_sats": fix.num_sats,
    }

"""Every recorded channel: its topic, its schema and whether it is raw (the bytes a
sensor or a bus sent) or derived (what a node computed). The one owner of the names:
the nodes, replay, export and the Foxglove layout (docs/foxglove-layout.json) import
them from here."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from record.schemas import (
    can_frame,
    compost_reading,
    guard_verdict,
    nav_command,
    nav_tick,
    plc_status,
    sensor_bytes,
    sensor_packets,
)
from record.schemas.foxglove import SCHEMAS as FOXGLOVE

ENCODING = "json"  # message encoding of every channel: Foxglove reads it as it is


@dataclass(frozen=True, slots=True)
class Channel:
    topic: str
    schema_name: str
    raw: bool  # True: exact bytes with their receive time
    description: str

    @property
    def schema(self) -> dict[str, Any]:
        return SCHEMAS[self.schema_name]


SCHEMAS: dict[str, dict[str, Any]] = {
    **FOXGLOVE,
    **{
        m.NAME: m.SCHEMA
        for m in (
            sensor_bytes,
            sensor_packets,
            can_frame,
            nav_tick,
            nav_command,
            plc_status,
            guard_verdict,
            compost_reading,
        )
    },
}

# navigation (turner nav --follow)
NAV_NMEA = "/nav/gnss/nmea"
NAV_RTCM = "/nav/gnss/rtcm"
NAV_XBUS = "/nav/imu/xbus"
NAV_CAN = "/nav/can"
NAV_TICK = "/nav/tick"
NAV_FIX = "/nav/fix"
NAV_POSE = "/nav/pose"
NAV_COMMAND = "/nav/command"
NAV_PLC = "/nav/plc_status"
NAV_ROUTE = "/nav/route"
NAV_WINDROWS = "/nav/windrows"
TF = "/tf"
# the guard (turner guard)
GUARD_VLP_DATA = "/guard/vlp32c/data"
GUARD_VLP_POSITION = "/guard/vlp32c/position"
GUARD_CAN = "/guard/can"
GUARD_POINTS = "/guard/points"
GUARD_VERDICT = "/guard/verdict"
GUARD_FIELD = "/guard/field"
# the bus as the CAN log sees it (turner canlog)
BUS_CAN = "/can/frames"
BUS_PLC = "/can/plc_status"
COMPOST = "/compost/reading"
LOG = "/log"

CHANNELS: dict[str, Channel] = {
    c.topic: c
    for c in (
        Channel(NAV_NMEA, sensor_bytes.NAME, True, "the GNSS receiver's NMEA bytes"),
        Channel(NAV_RTCM, sensor_bytes.NAME, True, "RTCM 3 bytes forwarded to the receiver"),
        Channel(NAV_XBUS, sensor_bytes.NAME, True, "the MTi's Xbus bytes"),
        Channel(NAV_CAN, can_frame.NAME, True, "the sensor frames navigation read"),
        Channel(NAV_TICK, nav_tick.NAME, False, "a control step's inputs (replay)"),
        Channel(NAV_FIX, "foxglove.LocationFix", False, "the receiver's fix"),
        Channel(NAV_POSE, "foxglove.PoseInFrame", False, "the EKF's pose and covariance"),
        Channel(NAV_COMMAND, nav_command.NAME, False, "(V, omega, drum) to the PLC"),
        Channel(NAV_PLC, plc_status.NAME, False, "the PLC's mode as navigation saw it"),
        Channel(NAV_ROUTE, "foxglove.GeoJSON", False, "the path followed, in WGS84"),
        Channel(NAV_WINDROWS, "foxglove.GeoJSON", False, "the route's detected windrows"),
        Channel(TF, "foxglove.FrameTransform", False, "site -> base_link from the EKF"),
        Channel(GUARD_VLP_DATA, sensor_packets.NAME, True, "the VLP-32C's data packets"),
        Channel(GUARD_VLP_POSITION, sensor_bytes.NAME, True, "the VLP-32C's position packets"),
        Channel(GUARD_CAN, can_frame.NAME, True, "MCU_Status, PLC_DriveCommand as the guard read"),
        Channel(GUARD_POINTS, "foxglove.PointCloud", False, "a decoded frame, downsampled"),
        Channel(GUARD_VERDICT, guard_verdict.NAME, False, "the guard's verdict per frame"),
        Channel(GUARD_FIELD, "foxglove.SceneUpdate", False, "protective field, nearest object"),
        Channel(BUS_CAN, can_frame.NAME, True, "every frame on the bus"),
        Channel(BUS_PLC, plc_status.NAME, False, "MCU mode and track speeds from MCU_Status"),
        Channel(COMPOST, compost_reading.NAME, False, "a tagged compost reading"),
        Channel(LOG, "foxglove.Log", False, "events: recording started, stopped, failed"),
    )
}

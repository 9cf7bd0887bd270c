"""Foxglove's well-known schemas in their JSON-schema form (the fields this project
writes; names, types and enums as Foxglove publishes them), so a recording opens in
Foxglove with its map, 3D and plot panels."""

from __future__ import annotations

from typing import Any

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")},
}


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


LOCATION_FIX = _obj(
    "foxglove.LocationFix",
    {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "latitude": {"type": "number"},
        "longitude": {"type": "number"},
        "altitude": {"type": "number"},
        "position_covariance": {"type": "array", "items": {"type": "number"}},
        "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
    },
)
FRAME_TRANSFORM = _obj(
    "foxglove.FrameTransform",
    {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
)
POSE_IN_FRAME = _obj(
    "foxglove.PoseInFrame", {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}
)
# Foxglove has no pose-with-covariance schema: PoseInFrame plus the 6x6 row-major
# covariance (x, y, z, roll, pitch, yaw) beside it, as ROS's PoseWithCovariance.
POSE_WITH_COVARIANCE = _obj(
    "foxglove.PoseInFrame",
    {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": _POSE,
        "covariance": {"type": "array", "items": {"type": "number"}},
    },
)
POINT_CLOUD = _obj(
    "foxglove.PointCloud",
    {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": _POSE,
        "point_stride": {"type": "integer"},
        "fields": {
            "type": "array",
            "items": _obj(
                "foxglove.PackedElementField",
                {
                    "name": {"type": "string"},
                    "offset": {"type": "integer"},
                    "type": {"type": "integer"},  # 7: FLOAT32
                },
            ),
        },
        "data": {"type": "string", "contentEncoding": "base64"},
    },
)
_PRIMITIVE = {
    "type": "object",
    "properties": {
        "pose": _POSE,
        "size": _VEC3,
        "color": _COLOR,
        "points": {"type": "array", "items": _VEC3},
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "type": {"type": "integer"},  # LinePrimitive: 0 strip, 1 loop, 2 list
    },
}
SCENE_UPDATE = _obj(
    "foxglove.SceneUpdate",
    {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {
            "type": "array",
            "items": _obj(
                "foxglove.SceneEntity",
                {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    "cubes": {"type": "array", "items": _PRIMITIVE},
                    "lines": {"type": "array", "items": _PRIMITIVE},
                },
            ),
        },
    },
)
GEOJSON = _obj("foxglove.GeoJSON", {"geojson": {"type": "string"}})
LOG = _obj(
    "foxglove.Log",
    {
        "timestamp": _TIME,
        "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},  # 2 INFO, 3 WARNING
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
)

SCHEMAS: dict[str, dict[str, Any]] = {
    s["title"]: s for s in (LOCATION_FIX, FRAME_TRANSFORM, POINT_CLOUD, SCENE_UPDATE, GEOJSON, LOG)
}
SCHEMAS["foxglove.PoseInFrame"] = POSE_WITH_COVARIANCE


def stamp(unix_s: float) -> dict[str, int]:
    """Foxglove's time from unix seconds."""
    ns = round(unix_s * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def yaw_quaternion(yaw_rad: float) -> dict[str, float]:
    """A rotation about z (ENU yaw from east)."""
    import math

    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}

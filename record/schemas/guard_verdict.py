"""The guard's verdict on one LiDAR frame: stop or not, why, the nearest object in
the protective field and the cycle's time."""

NAME = "turner.GuardVerdict"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "unix_s": {"type": "number"},
        "frame": {"type": "integer"},
        "stop": {"type": "boolean"},
        "reason": {"type": "string"},
        "points": {"type": "integer"},
        "nearest_m": {"type": "number"},
        "nearest_xy_m": {"type": "array", "items": {"type": "number"}},
        "cycle_ms": {"type": "number"},
    },
    "required": ["unix_s", "stop"],
}

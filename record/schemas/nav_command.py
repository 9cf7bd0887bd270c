"""Navigation's command of one control step and where the follower was: the
(V, omega, drum) handed to the PLC, the phase, the tracker's state and errors."""

NAME = "turner.NavCommand"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "unix_s": {"type": "number"},
        "linear_mps": {"type": "number"},
        "angular_radps": {"type": "number"},
        "drum": {"type": "boolean"},
        "phase": {"type": "string"},
        "tracker_state": {"type": "string"},
        "cross_track_m": {"type": "number"},
        "heading_error_rad": {"type": "number"},
        "s_m": {"type": "number"},
        "speed_cap_mps": {"type": "number"},
        "fix_quality": {"type": "string"},
    },
    "required": ["unix_s", "linear_mps", "angular_radps", "drum", "phase"],
}

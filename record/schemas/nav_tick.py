"""The inputs of one navigation control step besides the sensors' bytes: the step's
time, the PLC mode it saw, whether the start was requested, and how many samples of
each kind the step drained from the inbox. With the raw channels this is all replay
needs to run the same step again (nav/replay.py)."""

NAME = "turner.NavTick"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "now_unix_s": {"type": "number"},
        "last_unix_s": {"type": "number"},
        "plc_mode": {"type": "string"},
        "start_requested": {"type": "boolean"},
        "drained": {"type": "object", "additionalProperties": {"type": "integer"}},
    },
    "required": ["now_unix_s", "last_unix_s", "plc_mode", "start_requested", "drained"],
}

"""A sensor's bytes as they came off its port or socket, with their receive time.

Raw channels (NMEA, Xbus, VLP-32C packets, RTCM) keep the exact bytes, so a
recording can be decoded again by a later decoder. ``receive_unix_s`` is this
computer's wall clock (time.time(), the time the nodes stamp samples with; also the
MCAP log time), ``receive_monotonic_s`` its monotonic clock at the same instant."""

NAME = "turner.SensorBytes"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "receive_unix_s": {"type": "number"},
        "receive_monotonic_s": {"type": "number"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["receive_unix_s", "data"],
}

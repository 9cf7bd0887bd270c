"""A run of a sensor's datagrams (the VLP-32C's data packets), each with its own receive
time (this computer's wall clock, ``receive_unix_s``) and its exact bytes. One message
holds the packets of up to a few milliseconds, so recording 1 500 packets a second
costs one message per run, not one per packet; each packet keeps its own time."""

NAME = "turner.SensorPackets"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "receive_unix_s": {"type": "number"},  # the first packet's
        "packets": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "receive_unix_s": {"type": "number"},
                    "data": {"type": "string", "contentEncoding": "base64"},
                },
            },
        },
    },
    "required": ["receive_unix_s", "packets"],
}

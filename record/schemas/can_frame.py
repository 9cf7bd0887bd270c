"""One CAN frame as a node received it: the bus, the frame, the bus's own
timestamp (the hub's or socketcan's) and the receive time on this computer
(wall ``receive_unix_s``, monotonic ``receive_monotonic_s``)."""

NAME = "turner.CanFrame"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "bus": {"type": "string"},
        "receive_unix_s": {"type": "number"},
        "receive_monotonic_s": {"type": "number"},
        "bus_timestamp_s": {"type": "number"},
        "id": {"type": "integer"},
        "extended": {"type": "boolean"},
        "dlc": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["bus", "receive_unix_s", "id", "data"],
}

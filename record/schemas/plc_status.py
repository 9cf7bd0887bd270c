"""The PLC's mode and status as a node saw it (OPC-UA Status variables or the
MCU_Status frame): the mode's name and the numbers beside it, e.g. the measured
track speeds against the setpoints."""

NAME = "turner.PlcStatus"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "unix_s": {"type": "number"},
        "mode": {"type": "string"},
        "values": {"type": "object", "additionalProperties": {"type": ["number", "string"]}},
    },
    "required": ["unix_s", "mode"],
}

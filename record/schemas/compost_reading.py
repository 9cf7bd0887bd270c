"""A compost probe's reading tagged with the pose it was taken at (the record
gateway/compost_record.py owns; this is its recorded form)."""

NAME = "turner.CompostReading"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "properties": {
        "unix_s": {"type": "number"},
        "temperature_c": {"type": "number"},
        "moisture_pct": {"type": "number"},
        "x_m": {"type": "number"},
        "y_m": {"type": "number"},
        "windrow": {"type": "string"},
    },
    "required": ["unix_s"],
}

"""A compost probe's reading tagged with the fused pose, as navigation hands it to the
PLC: the record gateway/compost_record.py owns (its ``CompostReading.to_json_dict()``;
its fields are not repeated here, the model is their one owner)."""

NAME = "turner.CompostReading"
SCHEMA = {
    "title": NAME,
    "type": "object",
    "description": "gateway/compost_record.py CompostReading.to_json_dict()",
}

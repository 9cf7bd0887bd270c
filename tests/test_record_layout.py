"""The Foxglove layout (docs/foxglove-layout.json) names only channels and fields a
recording really has: checked against a bench guard run's summary (`turner bench
guard person`, then `turner record summary --json` of its merged recording: nav, guard
and the bus) and against the committed recordings' own messages."""

from __future__ import annotations

import json
from pathlib import Path

from record.channels import CHANNELS
from record.files import summary
from record.layout import check_layout, layout_references, load_layout
from record.reader import read_recording

DATA = Path(__file__).parent / "data"


def test_the_layout_opens_a_bench_run_whole():
    run = json.loads((DATA / "windrow-run-summary.json").read_text())
    channels = {t: c["schema"] for t, c in run["channels"].items()}
    fields = {t: c["fields"] for t, c in run["channels"].items()}
    layout = load_layout()
    assert check_layout(layout, channels, fields) == []
    topics = {ref.split(".")[0] for _, ref in layout_references(layout)}
    # the map, windrows, route, pose and path, LiDAR frame, field, modes, speeds, fix
    assert {"/nav/fix", "/nav/route", "/nav/windrows", "/nav/pose", "/guard/points"} <= topics
    assert {"/guard/field", "/nav/plc_status", "/can/plc_status", "/guard/verdict"} <= topics
    assert topics <= set(CHANNELS)


def test_a_misnamed_field_or_channel_is_reported():
    s = summary(read_recording(DATA / "circle-nav-16s.mcap"))
    channels = {t: c["schema"] for t, c in s["channels"].items()}
    fields = {t: c["fields"] for t, c in s["channels"].items()}
    layout = {
        "configById": {
            "Plot!a": {"paths": [{"value": "/nav/command.linear_mps"}]},
            "Plot!b": {"paths": [{"value": "/nav/command.speed_mps"}]},
            "3D!c": {"topics": {"/guard/points": {}}},
        }
    }
    assert check_layout(layout, channels, fields) == [
        "Plot!b: /nav/command.speed_mps: /nav/command has no field speed_mps",
        "3D!c: /guard/points: no such channel",
    ]

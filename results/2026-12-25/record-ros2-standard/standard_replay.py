"""A recorded drive as a ROS machine's bag (standard topics only) replayed through
navigation, against the recorded pose. Usage:
  python results/2026-12-25/record-ros2-standard/standard_replay.py RUN/record/nav.mcap OUT_DIR
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, Writer

from record import channels as ch
from record.reader import read_recording
from record.ros2 import PREFIX, typestore

src, out = Path(sys.argv[1]), Path(sys.argv[2])
out.mkdir(parents=True, exist_ok=True)
bag, std = out / "bag", out / "ros"
subprocess.run([sys.executable, "-m", "turner", "record", "export", str(src), "--ros2", str(bag)],
               check=True, stdout=subprocess.DEVNULL)  # fmt: skip
store = typestore()
with Reader(bag) as r, Writer(std, version=9) as w:
    keep = [c for c in r.connections if not c.topic.startswith(PREFIX)]
    conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=store) for c in keep}
    for c, ns, raw in r.messages(connections=keep):
        w.write(conns[c.id], ns, raw)
with Reader(std) as r:
    topics = {c.topic: [c.msgtype, c.msgcount] for c in r.connections}
    custom = r.storage.metadata.custom or {}
setup = read_recording(src).metadata["nav.setup"]
for name, key in (("follow.toml", "plan_text"), ("sensors.toml", "sensors_text"),
                  ("site.toml", "config_text")):  # fmt: skip
    (out / name).write_text(setup[key])
replay = out / "replay.mcap"
p = subprocess.run(
    [sys.executable, "-m", "turner", "replay", str(std), "--nav", "--out", str(replay),
     "--plan", str(out / "follow.toml"), "--sensors", str(out / "sensors.toml"),
     "--config", str(out / "site.toml")],
    capture_output=True, text=True, check=True,
)  # fmt: skip


def track(rec):
    ms = rec.topic(ch.NAV_POSE)
    t = np.array([m.log_time_ns for m in ms]) / 1e9
    return t, np.array([[m.message["pose"]["position"][k] for k in "xy"] for m in ms])


rec, got = read_recording(src), read_recording(replay)
t_rec, xy_rec = track(rec)
t_got, xy_got = track(got)
start = next(m for m in rec.topic(ch.NAV_COMMAND) if m.message["phase"] == "follow")
got_start = next(m for m in got.topic(ch.NAV_COMMAND) if m.message["phase"] == "follow")
sel = t_rec >= start.log_time_ns / 1e9
d = np.hypot(np.interp(t_rec[sel], t_got, xy_got[:, 0]) - xy_rec[sel, 0],
             np.interp(t_rec[sel], t_got, xy_got[:, 1]) - xy_rec[sel, 1])  # fmt: skip
phases = [m.message["phase"] for m in got.topic(ch.NAV_COMMAND)]
print(json.dumps({
    "recording": str(src),
    "bag_topics": topics,
    "bag_custom_data": sorted(custom),
    "replay": p.stdout.strip(),
    "follow_start_difference_s": round((got_start.log_time_ns - start.log_time_ns) / 1e9, 3),
    "final_phase": {"recorded": rec.topic(ch.NAV_COMMAND)[-1].message["phase"],
                    "replayed": phases[-1]},
    "pose_difference_while_following_mm": {
        "poses": int(sel.sum()), "median": round(float(np.median(d)) * 1e3, 3),
        "p95": round(float(np.percentile(d, 95)) * 1e3, 3), "max": round(float(d.max()) * 1e3, 3),
    },
}, indent=2))  # fmt: skip

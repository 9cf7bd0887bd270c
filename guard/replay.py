"""Replay of a recorded guard run (``turner replay RUN.mcap --guard``).

The recording (guard/recording.py) holds the VLP-32C's packets with their receive
times and, per frame, the times and motion it was judged at. Replay decodes the
packets with the same decoder, judges each frame with a ``GuardNode`` built from
the recorded site configuration at the recorded times and motion, and writes the
verdicts and fields through the same ``GuardRecording``: on the same code
bit-identical to the recorded ones (nav/replay.py's ``compare`` shows otherwise).
"""

from __future__ import annotations

import base64
import tempfile
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from guard.node import GuardNode, Motion
from guard.recording import GuardRecording
from record import channels as ch
from record.compare import compare, format_compare  # noqa: F401 - replay's
from record.raw import payload
from record.reader import Recording, RecordingError
from record.writer import Recorder
from sensing.velodyne.decoder import Vlp32cDecoder
from siteconf.config import load_site_config

SETUP = "guard.setup"  # the metadata record: the site configuration's text
NEEDED = (ch.GUARD_VLP_DATA, ch.GUARD_VERDICT)
DERIVED = (ch.GUARD_VERDICT, ch.GUARD_FIELD)


@dataclass
class GuardReplay:
    frames: int = 0
    unmatched: int = 0  # frames decoded without a recorded verdict (a cut-off file)
    summary: str = ""


def replay_guard(rec: Recording, out: str | Path) -> GuardReplay:
    """Judge the recorded frames again; the verdicts and fields to ``out``."""
    rec.require(NEEDED, "the guard replay")
    setup = rec.metadata.get(SETUP, {})
    with tempfile.TemporaryDirectory(prefix="turner-replay-") as tmp:
        path = None
        if "config_text" in setup:
            path = Path(tmp) / "site.toml"
            path.write_text(setup["config_text"])
        config = load_site_config(path)
    node = GuardNode(config)
    recorder = Recorder(out, "guard-replay")
    recording = GuardRecording(recorder, node.params)
    verdicts = deque(m.message for m in rec.messages if m.topic == ch.GUARD_VERDICT)
    decoder = Vlp32cDecoder()
    result = GuardReplay()

    def packets():
        for m in rec.messages:
            if m.topic == ch.GUARD_VLP_DATA:
                for p in m.message["packets"]:
                    yield "data", base64.b64decode(p["data"]), p["receive_unix_s"]
            elif m.topic == ch.GUARD_VLP_POSITION:
                yield "position", payload(m.message), m.message["receive_unix_s"]

    for kind, data, received in packets():
        frame = decoder.feed(kind, data, received)
        if frame is None:
            continue
        if not verdicts:
            result.unmatched += 1
            continue
        v = verdicts.popleft()
        if "motion" in v:
            cmd, meas = v["motion"]
            with node.lock:
                node.commanded, node.measured = Motion(*cmd), Motion(*meas)
        judged = None
        try:
            judged = node.on_stamped_frame(
                frame.counter, frame.t_unix, frame.points_sensor_m, v["unix_s"], v["mono_s"]
            )
        except Exception:  # noqa: BLE001 - latched FAULT, as live
            judged = None
        recording.judged(node, frame, v["unix_s"], v["mono_s"], judged)
        result.frames += 1
    recorder.close()
    if recorder.failed:
        raise RecordingError(f"{out}: {recorder.failed}")
    result.summary = (
        f"{result.frames} frames judged, {result.unmatched} without a recorded verdict; "
        + ", ".join(f"{t} {n}" for t, n in sorted(recorder.counts.items()))
    )
    return result

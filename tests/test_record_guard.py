"""The guard's recording replayed: the same verdicts and fields, bit for bit.

tests/data/guard-person-start.mcap is the first 2.5 s of `turner bench guard person`'s
guard recording (`turner record cut ... --seconds 2.5`): the VLP-32C's packets as the
live guard received them, its CAN frames and its verdicts."""

from __future__ import annotations

from pathlib import Path

from guard.replay import DERIVED, replay_guard
from record import channels as ch
from record.compare import compare
from record.reader import read_recording

FIXTURE = Path(__file__).parent / "data" / "guard-person-start.mcap"


def test_the_guard_replay_is_bit_identical(tmp_path):
    rec = read_recording(FIXTURE)
    result = replay_guard(rec, tmp_path / "g.mcap")
    assert result.frames == len(rec.topic(ch.GUARD_VERDICT)) >= 8 and result.unmatched == 0
    out = read_recording(tmp_path / "g.mcap")
    assert all(d.identical for d in compare(rec, out, DERIVED))
    judged = [m.message for m in out.topic(ch.GUARD_VERDICT) if m.message["judged"]]
    assert judged and all(v["points"] > 10_000 for v in judged)  # whole VLP-32C frames
    assert out.channels[ch.GUARD_FIELD] == "foxglove.SceneUpdate"
    assert out.channels[ch.GUARD_POINTS] == "foxglove.PointCloud"

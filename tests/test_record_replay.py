"""Replay of a recorded drive through navigation: bit-identical on the same code.

tests/data/circle-nav-16s.mcap is the first 16 s of a bench circle run's
recording (`turner bench run circle`, then `turner record cut ... --seconds 16`):
the settle at standstill and 10 s of following, recorded by the live nav process
(the real readers, the real control loop). Replay feeds its bytes through the same
decoding, EKF and follower and must give the recorded derived channels exactly."""

from __future__ import annotations

from pathlib import Path

import pytest

from nav.replay import DERIVED, replay_nav
from record import channels as ch
from record.compare import compare
from record.reader import RecordingError, read_recording

FIXTURE = Path(__file__).parent / "data" / "circle-nav-16s.mcap"


@pytest.fixture(scope="module")
def recorded():
    return read_recording(FIXTURE)


@pytest.fixture(scope="module")
def replayed(recorded, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "a.mcap"
    result = replay_nav(recorded, out)
    return result, read_recording(out)


def test_the_replay_is_bit_identical_to_the_recorded_drive(recorded, replayed):
    result, rec = replayed
    assert result.steps == len(recorded.topic(ch.NAV_TICK)) > 700
    assert result.short_samples == 0
    assert result.phase == "follow"  # the cut ends while following
    diffs = compare(recorded, rec, DERIVED)
    assert all(d.identical for d in diffs), [d for d in diffs if not d.identical]
    assert len(rec.topic(ch.NAV_POSE)) > 700 and len(rec.topic(ch.NAV_FIX)) > 100
    moving = [m for m in rec.topic(ch.NAV_COMMAND) if m.message["linear_mps"] > 0.3]
    assert moving  # it did follow: the commands compared are not only zeros


def test_a_second_replay_from_the_merged_run_gives_the_same_output(replayed, tmp_path):
    """Merged with the guard's file (`turner record merge`: log-time order, both
    files' metadata), the drive replays to the same output as the first replay."""
    from record.files import merge

    merged = tmp_path / "run.mcap"
    merge([FIXTURE, Path(__file__).parent / "data" / "guard-person-start.mcap"], merged)
    run = read_recording(merged)
    assert {"nav.setup", "guard.setup"} <= set(run.metadata)
    assert [m.log_time_ns for m in run.messages] == sorted(m.log_time_ns for m in run.messages)
    replay_nav(run, tmp_path / "b.mcap")
    diffs = compare(replayed[1], read_recording(tmp_path / "b.mcap"), DERIVED)
    assert all(d.identical for d in diffs)


def test_a_changed_gain_shows_in_the_commands_not_in_the_pose(recorded, tmp_path):
    replay_nav(recorded, tmp_path / "c.mcap", tracker={"k_heading_per_s": 2.5})
    diffs = {d.topic: d for d in compare(recorded, read_recording(tmp_path / "c.mcap"), DERIVED)}
    assert diffs[ch.NAV_POSE].identical  # the pose comes from the recorded sensors
    cmd = diffs[ch.NAV_COMMAND]
    assert cmd.differing > 100 and cmd.max_abs["angular_radps"] > 1e-3


def _cli(capsys, *args: str) -> tuple[int, str, str]:
    """`turner ARGS` in this process (the CLI's own code; no interpreter start-up)."""
    from turner.cli import main

    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_a_cut_off_recording_replays_what_is_there_and_says_where_it_ended(tmp_path, capsys):
    data = FIXTURE.read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: len(data) * 2 // 5])
    rec = read_recording(cut)
    assert not rec.complete and "cut off at byte" in rec.end
    rc, out, err = _cli(capsys, "replay", str(cut), "--nav", "--out", str(tmp_path / "r.mcap"))
    assert rc == 0, err
    assert "cut off at byte" in err and "replaying what is there" in err
    assert "replayed" in out and "the recording ended: cut off" in out


def test_a_missing_channel_or_a_file_that_is_not_mcap_exits_2_naming_it(tmp_path, capsys):
    guard_only = tmp_path / "nmea-only.mcap"
    from record.writer import Recorder

    w = Recorder(guard_only, "test")
    w.write(ch.NAV_NMEA, {"receive_unix_s": 1.0, "data": ""}, 1.0)
    w.close()
    rc, _, err = _cli(capsys, "replay", str(guard_only), "--nav")
    assert rc == 2 and "no /nav/tick channel" in err
    csv = tmp_path / "run.csv"
    csv.write_text("t_s\n0\n")
    rc, _, err = _cli(capsys, "replay", str(csv), "--nav")
    assert rc == 2 and "not an MCAP file" in err
    rc, _, err = _cli(capsys, "record", "summary", str(csv))
    assert rc == 2 and "not an MCAP file" in err
    w = Recorder(tmp_path / "no-setup.mcap", "test")
    w.write(ch.NAV_NMEA, {"receive_unix_s": 1.0, "data": ""}, 1.0)
    w.write(ch.NAV_TICK, {"now_unix_s": 1.0}, 1.0)
    w.close()
    with pytest.raises(RecordingError, match="no nav.setup metadata"):
        replay_nav(read_recording(tmp_path / "no-setup.mcap"), tmp_path / "x.mcap")

"""The recording core: channels and schemas, the writer that never raises, the
reader of a cut-off file, the errors that name what is missing."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from record import channels as ch
from record.raw import can_frame, payload, sensor_bytes
from record.reader import RecordingError, read_recording
from record.writer import Recorder


def _write(path: Path, n: int = 200, chunk_size: int = 4096) -> Recorder:
    rec = Recorder(path, "test", chunk_size=chunk_size)
    t0 = 1_800_000_000.0
    for i in range(n):
        t = t0 + 0.01 * i
        rec.write(ch.NAV_NMEA, sensor_bytes(os.urandom(60), t, 5.0 + 0.01 * i), t)
        rec.write(ch.NAV_CAN, can_frame("can0", 0x123, bytes([i % 256] * 8), t, t), t)
    rec.close()
    return rec


def test_every_channel_names_a_known_json_schema():
    for c in ch.CHANNELS.values():
        assert c.schema["title"] == c.schema_name
        json.dumps(c.schema)  # serialisable as MCAP's jsonschema encoding


def test_a_recording_reads_back_exactly(tmp_path):
    rec = _write(tmp_path / "a.mcap")
    assert not rec.failed and rec.counts == {ch.LOG: 2, ch.NAV_NMEA: 200, ch.NAV_CAN: 200}
    got = read_recording(tmp_path / "a.mcap")
    assert got.complete and got.end.startswith("complete")
    assert got.channels[ch.NAV_NMEA] == "turner.SensorBytes"
    frames = got.topic(ch.NAV_CAN)
    assert payload(frames[7].message) == bytes([7] * 8)
    assert frames[7].message["bus"] == "can0"
    assert frames[7].log_time_ns == int((1_800_000_000.0 + 0.07) * 1e9)


def test_a_file_cut_off_mid_chunk_reads_up_to_its_last_complete_chunk(tmp_path):
    _write(tmp_path / "a.mcap", n=400)
    whole = read_recording(tmp_path / "a.mcap")
    data = (tmp_path / "a.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    got = read_recording(cut)
    assert not got.complete and got.end.startswith("cut off at byte")
    assert "complete chunks" in got.end
    assert 0 < len(got.messages) < len(whole.messages)
    # what is there is a prefix of the whole, message for message
    assert got.messages == whole.messages[: len(got.messages)]
    assert got.chunks < whole.chunks


def test_a_file_that_is_not_mcap_is_a_clear_error(tmp_path):
    bad = tmp_path / "run.csv"
    bad.write_text("t_s,x_m\n0,0\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(bad)
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "missing.mcap")


def test_a_missing_channel_is_named(tmp_path):
    _write(tmp_path / "a.mcap", n=5)
    got = read_recording(tmp_path / "a.mcap")
    with pytest.raises(RecordingError, match=r"no /nav/tick, /nav/imu/xbus channels"):
        got.require([ch.NAV_NMEA, ch.NAV_TICK, ch.NAV_XBUS], "the nav replay")


def test_close_writes_a_long_queue_whole_however_long_it_takes(tmp_path, monkeypatch):
    """A big merge (or a node behind at shutdown) queues more than the writer drains
    in close()'s wait: close waits while the queue shrinks, and every message is in
    the file; it must not finish and close the file under the writer thread."""
    from record import writer

    monkeypatch.setattr(writer, "CLOSE_WAIT_S", 0.2)

    def slow(k: int):
        def build() -> dict:
            time.sleep(0.005)  # a point cloud's bytes, built on the writer thread
            return sensor_bytes(bytes([k % 256]) * 8, 1_800_000_000.0 + k * 0.01)

        return build

    rec = Recorder(tmp_path / "big.mcap", "test", flush_s=1e9, events=False)
    for k in range(200):  # about 1 s of drain: five times the wait
        rec.write(ch.NAV_NMEA, slow(k), 1_800_000_000.0 + k * 0.01)
    rec.close()
    assert not rec.failed and rec.counts == {ch.NAV_NMEA: 200}
    got = read_recording(tmp_path / "big.mcap")
    assert got.complete and len(got.topic(ch.NAV_NMEA)) == 200


def test_close_gives_up_on_a_writer_that_makes_no_progress(tmp_path, monkeypatch):
    """A writer stuck in one message (a hung disk) fails the recording after the
    wait instead of hanging the node's shutdown."""
    from record import writer

    monkeypatch.setattr(writer, "CLOSE_WAIT_S", 0.2)
    release = __import__("threading").Event()

    def stuck() -> dict:
        release.wait(5.0)
        return sensor_bytes(b"x", 1_800_000_000.0)

    rec = Recorder(tmp_path / "stuck.mcap", "test", flush_s=1e9, events=False)
    rec.write(ch.NAV_NMEA, stuck, 1_800_000_000.0)
    rec.write(ch.NAV_NMEA, sensor_bytes(b"y", 1_800_000_000.1), 1_800_000_000.1)
    t0 = time.monotonic()
    rec.close()
    assert time.monotonic() - t0 < 2.0
    assert "did not finish" in rec.failed
    release.set()


def test_a_full_disk_stops_recording_not_the_process():
    # /dev/full: every write fails with ENOSPC, as a full disk does.
    rec = Recorder("/dev/full", "test", flush_s=0.0, chunk_size=256)
    for _ in range(50):
        rec.write(ch.NAV_NMEA, sensor_bytes(b"$GPGGA" * 20, time.time()), time.time())
    deadline = time.monotonic() + 5.0
    while not rec.failed and time.monotonic() < deadline:
        time.sleep(0.02)
    assert "No space left" in rec.failed
    rec.write(ch.NAV_NMEA, sensor_bytes(b"x", time.time()), time.time())  # no raise
    rec.close()
    assert rec.dropped >= 1 and "FAILED" in rec.summary()


def test_a_folder_that_cannot_be_made_fails_the_recording_only(tmp_path):
    (tmp_path / "file").write_text("")
    rec = Recorder(tmp_path / "file" / "a.mcap", "test")
    rec.write(ch.NAV_NMEA, sensor_bytes(b"x", 1.0), 1.0)
    rec.close()
    assert rec.failed.startswith("cannot open")


def test_the_bus_recorder_writes_frames_and_the_plc_status_beside_the_speeds(tmp_path):
    import can

    from dbc import load_database
    from record.bus import BusRecorder

    db = load_database()
    drive, mcu = db.get_message_by_name("PLC_DriveCommand"), db.get_message_by_name("MCU_Status")
    zero = {s.name: 0 for s in drive.signals}
    cmd = drive.encode({**zero, "LeftTrackSetpoint": 0.3, "RightTrackSetpoint": 0.35, "PlcMode": 2})
    zero = {s.name: 0 for s in mcu.signals}
    status = mcu.encode({**zero, "LeftTrackSpeed": 0.29, "RightTrackSpeed": 0.34, "McuMode": 1})
    bus = BusRecorder(tmp_path, "hub0")
    bus.on_message_received(
        can.Message(arbitration_id=drive.frame_id, data=cmd, timestamp=5.0, is_extended_id=False)
    )
    bus.on_message_received(
        can.Message(arbitration_id=mcu.frame_id, data=status, timestamp=5.01, is_extended_id=False)
    )
    bus.on_message_received(can.Message(arbitration_id=0x7FF, data=b"\x01", timestamp=5.02))
    bus.stop()
    rec = read_recording(tmp_path / "bus.mcap")
    frames = rec.topic(ch.BUS_CAN)
    assert [f.message["id"] for f in frames] == [drive.frame_id, mcu.frame_id, 0x7FF]
    assert frames[0].message["bus"] == "hub0" and frames[0].message["bus_timestamp_s"] == 5.0
    (st,) = rec.topic(ch.BUS_PLC)
    v = st.message["values"]
    assert st.message["mode"] == "AUTO" and v["mcu_mode"] == "REMOTE"
    assert (v["left_setpoint_mps"], v["left_speed_mps"]) == (0.3, 0.29)


def test_a_tagged_compost_reading_is_recorded_in_its_own_json_form(tmp_path):
    from nav.recording import NavRecording
    from sensing.frames import LocalFrame
    from tests.compost_helpers import reading

    r = reading(3)
    nav = NavRecording(Recorder(tmp_path / "nav.mcap", "nav"), LocalFrame(48.0, 11.0, 500.0))
    nav.compost(r)
    nav.close()
    assert not nav.recorder.failed
    (m,) = read_recording(tmp_path / "nav.mcap").topic(ch.COMPOST)
    assert m.message == json.loads(json.dumps(r.to_json_dict())) and m.schema_name == (
        "turner.CompostReading"
    )

"""The compost probe on CAN: the EDS and the DBC describe the same frames; the
bench's probe (a canopen LocalNode) and navigation's reader on a real
python-can bus (virtual: one bus object per node, as separate processes
would have); classification, marks, tagging and the windrow lookup."""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Iterator

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dbc import bus_load, load_database
from dbc.compost_probe import (
    HEARTBEAT_MESSAGE,
    HEARTBEAT_MS,
    PROBE_NODE_ID,
    SAMPLE_PERIOD_MS,
    SIGNAL_NAMES,
    TPDO_MAPPING,
    TPDO_MESSAGES,
    cob_ids,
    heartbeat_cob_id,
    load_probe_od,
    quantity,
    tpdo_cob_id,
)
from nav.compost import ProbeReader, ProbeSample, TaggedPose, WindrowMap, classify, tag
from sim.compost_probe import CompostModel, ProbeNode, ProbeSite

DB = load_database()


def test_dbc_probe_frames_are_the_eds_tpdo_mapping():
    od = load_probe_od()
    for pdo, objects in TPDO_MAPPING.items():
        msg = DB.get_message_by_name(TPDO_MESSAGES[pdo])
        assert msg.frame_id == tpdo_cob_id(pdo)
        assert msg.cycle_time == SAMPLE_PERIOD_MS
        offset = 0
        for index in objects:
            var = od[index]
            sig = msg.get_signal_by_name(SIGNAL_NAMES[index])
            bits = len(var)  # canopen: the data type's size in bits
            assert (sig.start, sig.length) == (offset, bits), sig.name
            assert sig.is_signed == (var.data_type in (0x2, 0x3, 0x4)), sig.name
            assert sig.byte_order == "little_endian"
            q = quantity(index)
            assert sig.scale == pytest.approx(q.factor), sig.name
            assert sig.minimum == pytest.approx(q.raw_min * q.factor), sig.name
            assert sig.maximum == pytest.approx(q.raw_max * q.factor), sig.name
            if q.unit:
                assert sig.unit == q.unit
            offset += bits
        assert msg.length == offset // 8
    hb = DB.get_message_by_name(HEARTBEAT_MESSAGE)
    assert hb.frame_id == heartbeat_cob_id() and hb.cycle_time == HEARTBEAT_MS


def test_probe_identifiers_collide_with_no_other_frame_and_bus_load_is_low():
    probe = {m.frame_id for m in DB.messages if "COMPOST" in m.senders}
    others = {m.frame_id for m in DB.messages} - probe
    assert not set(cob_ids(PROBE_NODE_ID).values()) & others
    assert set(cob_ids(PROBE_NODE_ID).values()) >= probe
    assert "Compost_Sensors" not in {m.name for m in DB.messages}  # replaced by the PDOs
    assert bus_load()["total"] < 30.0
    # The PLC does not receive the probe (navigation tags and forwards it).
    plc_ids = {m.frame_id for m in DB.messages if "PLC" in m.receivers}
    assert not plc_ids & probe


@pytest.mark.parametrize(
    ("raw", "status", "want"),
    [
        ((12000, 250, 650), 0, "ok"),
        ((12000, 250, 650), 1, "bad_status"),
        ((12000, 250, 650), 8, "bad_status"),  # warming up
        ((65535, 250, 650), 0, "out_of_range"),
        ((12000, 10001, 650), 0, "out_of_range"),
        ((12000, 250, 1201), 0, "out_of_range"),
        ((12000, 250, -401), 0, "out_of_range"),
    ],
)
def test_classify(raw, status, want):
    assert classify(*raw, status) == want


@given(st.floats(0, 200), st.floats(0, 200), st.floats(0, 30), st.floats(0, 1), st.floats(0, 1))
def test_model_is_hotter_and_richer_in_ch4_in_young_cores(a1, a2, since, lat1, lat2):
    """A younger windrow (past its first 10 days of heating up) is at least as hot and rich in
    CH4 at the same place; the core is at least as hot as nearer the edge; CO2
    never falls while the days since the last turning grow."""
    m = CompostModel()
    young, old = sorted((max(a1, 10.0), max(a2, 10.0)))
    inner, outer = sorted((lat1, lat2))
    s = lambda age, since_, lat: m.mean(ProbeSite(age, since_, lat))  # noqa: E731
    assert s(young, since, inner)[2] >= s(old, since, inner)[2] - 1e-9
    assert s(young, since, inner)[1] >= s(old, since, inner)[1] - 1e-9
    assert s(young, since, inner)[2] >= s(young, since, outer)[2] - 1e-9
    assert s(young, since + 1.0, inner)[0] >= s(young, since, inner)[0] - 1e-9


@pytest.fixture
def probe_and_reader() -> Iterator[tuple[ProbeNode, ProbeReader, list[ProbeSample]]]:
    channel = f"compost-{time.monotonic_ns()}"
    probe_bus = can.Bus(interface="virtual", channel=channel)
    reader_bus = can.Bus(interface="virtual", channel=channel)
    sniff = can.Bus(interface="virtual", channel=channel)
    samples: list[ProbeSample] = []
    probe = ProbeNode(probe_bus, lambda: ProbeSite(12.0, 2.0, 0.1))
    probe.start()
    reader = ProbeReader(reader_bus, samples.append, sample_period_ms=40, heartbeat_ms=50)
    reader.sniff = sniff  # type: ignore[attr-defined]
    try:
        yield probe, reader, samples
    finally:
        reader.stop()
        probe.close()
        for b in (probe_bus, reader_bus, sniff):
            b.shutdown()


def _wait(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def test_probe_is_silent_until_configured_by_sdo_then_samples_pair(probe_and_reader):
    probe, reader, samples = probe_and_reader
    time.sleep(0.3)
    assert probe.samples_sent == 0  # TPDOs disabled in the EDS, no NMT start yet
    reader.start()
    assert reader.wait_configured(10.0)
    assert _wait(lambda: len(samples) >= 10)
    assert all(s.quality == "ok" for s in samples)
    assert reader.counters["unpaired"] == 0
    co2, ch4, temp = samples[-1].values()
    mean = CompostModel().mean(ProbeSite(12.0, 2.0, 0.1))
    assert co2 == pytest.approx(mean[0], rel=0.25) and temp == pytest.approx(mean[2], abs=4)
    assert ch4 == pytest.approx(mean[1], rel=0.3)
    assert probe.node.sdo[0x1017].raw == 50 and probe.node.nmt.state == "OPERATIONAL"
    # Frames on the bus decode with the DBC, the other view of the same contract.
    seen: dict[int, list] = {}
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        msg = reader.sniff.recv(0.2)
        if msg is not None and msg.arbitration_id in {0x1A0, 0x2A0, 0x720}:
            seen.setdefault(msg.arbitration_id, []).append(
                DB.decode_message(msg.arbitration_id, msg.data)
            )
        if len(seen) == 3 and "OPERATIONAL" in {str(d["NmtState"]) for d in seen[0x720]}:
            break
    assert set(seen) == {0x1A0, 0x2A0, 0x720}
    assert "OPERATIONAL" in {str(d["NmtState"]) for d in seen[0x720]}
    gas = {d["SampleCounter"] for d in seen[0x1A0]}
    temperature = {d["SampleCounter"] for d in seen[0x2A0]}
    assert gas & temperature  # the two TPDOs of a sample carry the same counter


def test_bad_status_out_of_range_stop_and_reboot_are_marked(probe_and_reader):
    probe, reader, samples = probe_and_reader
    reader.start()
    assert reader.wait_configured(10.0) and _wait(lambda: len(samples) >= 3)
    probe.status_bits = 4
    assert _wait(lambda: reader.counters["bad_status"] >= 3)
    probe.status_bits = 0
    probe.out_of_range = True
    assert _wait(lambda: reader.counters["out_of_range"] >= 3)
    probe.out_of_range = False
    probe.stop()  # NMT STOPPED: heartbeats go on, no samples
    assert _wait(lambda: reader.counters["stopped"] >= 3)
    probe.silence()  # dead: no heartbeat at all
    n = reader.counters["stopped"]
    assert _wait(lambda: reader.counters["stopped"] >= n + 3)
    probe.silence(False)
    probe.reboot()  # boot-up message: the reader configures it again
    ok_before = reader.counters["ok"]
    assert _wait(
        lambda: reader.counters["configured"] >= 2 and reader.counters["ok"] > ok_before + 3
    )
    kinds = {s.quality for s in samples}
    assert kinds == {"ok", "bad_status", "out_of_range", "stopped"}
    assert all(s.co2_raw is None for s in samples if s.quality == "stopped")


GEO = {
    "type": "FeatureCollection",
    "features": [
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [[0, 0, 1.5], [50, 2, 1.6]]},
            "properties": {"id": "A", "base_width_m": 3.0, "length_m": 50.0},
        },
        {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": [[0, 6], [20, 6], [50, 9]]},
            "properties": {"id": "B", "base_width_m": 2.6},
        },
    ],
}


def test_windrow_lookup_by_position():
    m = WindrowMap(GEO)
    assert m.locate(25, 1.0) == "A"
    assert m.locate(25, 2.5) == "A"  # within 1.5 m of the ridge
    assert m.locate(25, 3.5) is None  # between the windrows
    assert m.locate(10, 6.9) == "B" and m.locate(10, 7.5) is None
    assert m.locate(60, 0) is None
    with pytest.raises(ValueError, match="LineString"):
        WindrowMap({"type": "FeatureCollection", "features": [{"geometry": {"type": "Point"}}]})


def test_tag_makes_the_contract_record():
    pose = TaggedPose(25.0, 1.0, 0.1, (1e-4, 0, 0, 1e-4, 0, 1e-5))
    t = dt.datetime(2026, 6, 1, 12, tzinfo=dt.UTC)
    ok = tag(ProbeSample(0, "ok", 1, 15000, 320, 612, 0), pose, t, True, WindrowMap(GEO))
    assert (ok.windrow_id, ok.drum_on, ok.co2_ppm, ok.ch4_pct_vol) == ("A", True, 15000, 3.2)
    assert ok.core_temperature_c == pytest.approx(61.2) and ok.is_measurement()
    bad = tag(ProbeSample(0, "out_of_range", 2, 65535, 320, 612, 0), pose, t, False, None)
    assert bad.co2_ppm is None and not bad.is_measurement() and bad.windrow_id is None


def test_detected_windrows_file_in_the_detection_format():
    """The format windrow detection writes (ridge LineStrings in the plant frame, z the
    ridge height; id, length_m, base_width_m, height_m, volume_m3, confidence)."""
    from pathlib import Path

    m = WindrowMap.load(Path(__file__).with_name("data") / "detected_windrows.geojson")
    assert m.ids == ["1", "2"]
    assert m.locate(20.0, 0.6) == "1" and m.locate(20.0, 1.9) == "1" and m.locate(20.0, 2.2) is None
    assert m.locate(25.0, 8.4 - 1.2) == "2" and m.locate(25.0, 8.4 - 1.4) is None
    with pytest.raises(ValueError, match="missing.geojson"):
        WindrowMap.load("missing.geojson")

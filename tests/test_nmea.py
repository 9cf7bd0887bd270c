"""NMEA GGA/HDT/GST/ZDA/RMC: round trips, checksums, stream framing, the simulator's TCP port."""

from __future__ import annotations

import math
import socket
import time
from dataclasses import replace

import numpy as np
import pynmea2
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav.gnss_port import GnssPort
from sensing.frames import LocalFrame, heading_deg_to_yaw
from sensing.nmea import (
    FixQuality,
    GgaFix,
    GstError,
    HdtHeading,
    NmeaParser,
    RmcFix,
    ZdaTime,
    format_gga,
    format_gst,
    format_hdt,
    format_rmc,
    format_zda,
    utc_age_s,
)
from sim.gnss_errors import GnssErrorParams
from sim.sensors import GnssSimParams, GnssSimulator, NmeaTcpServer, TrueState

# The textbook receiver: the datasheet's sigmas as white noise, no fix changes.
WHITE = GnssErrorParams().ideal()
QUIET = GnssErrorParams(rtk_loss_rate_per_s=0.0)


def _with_checksum(body: str) -> str:
    return f"${body}*{pynmea2.NMEASentence.checksum(body):02X}"


def test_gga_round_trip_keeps_rtk_precision():
    line = format_gga(
        utc_s=45296.37,
        lat_deg=48.208173123456,
        lon_deg=16.373819876543,
        h_m=212.3456,
        quality=FixQuality.RTK_FIXED,
        num_sats=17,
        hdop=0.72,
        age_s=1.4,
        station_id="0042",
        geoid_sep_m=43.2,
    )
    assert line.startswith("$GNGGA,123456.37,4812.")
    fix = NmeaParser().feed_line(line)
    assert isinstance(fix, GgaFix)
    assert fix.quality == FixQuality.RTK_FIXED
    # 8 decimals of minutes: 1.7e-10 deg, 2e-5 m.
    assert fix.lat_deg == pytest.approx(48.208173123456, abs=2e-10)
    assert fix.lon_deg == pytest.approx(16.373819876543, abs=2e-10)
    assert fix.h_m == pytest.approx(212.3456, abs=1e-4)  # altitude + separation
    assert fix.utc_s == pytest.approx(45296.37)
    assert (fix.num_sats, fix.hdop, fix.age_s, fix.station_id) == (17, 0.72, 1.4, "0042")
    assert fix.has_position


@pytest.mark.parametrize(
    ("lat", "lon"), [(-33.8688, 151.2093), (40.7128, -74.006), (-0.0001, -0.0001), (0.0, 0.0)]
)
def test_gga_hemispheres(lat, lon):
    fix = NmeaParser().feed_line(format_gga(0.0, lat, lon, 10.0, FixQuality.RTK_FLOAT))
    assert fix.lat_deg == pytest.approx(lat, abs=1e-10)
    assert fix.lon_deg == pytest.approx(lon, abs=1e-10)
    assert fix.quality == FixQuality.RTK_FLOAT


def test_gga_without_fix_has_no_position():
    line = format_gga(100.0, None, None, None, FixQuality.INVALID)
    fix = NmeaParser().feed_line(line)
    assert isinstance(fix, GgaFix)
    assert fix.quality == FixQuality.INVALID
    assert not fix.has_position
    assert fix.lat_deg is None and fix.h_m is None


@given(
    lat=st.floats(-89.999, 89.999),
    lon=st.floats(-179.999, 179.999),
    heading=st.floats(0.0, 359.999),
    quality=st.sampled_from([1, 2, 4, 5]),
)
@settings(max_examples=200)
def test_round_trip_property(lat, lon, heading, quality):
    """Whatever position and heading the simulator formats, the parser reads back the
    same values to 1e-9 deg (position) and 1e-3 deg (heading), with the same quality."""
    parser = NmeaParser()
    fix = parser.feed_line(format_gga(3600.0, lat, lon, 100.0, quality))
    hdt = parser.feed_line(format_hdt(heading))
    assert fix.lat_deg == pytest.approx(lat, abs=1e-9)
    assert fix.lon_deg == pytest.approx(lon, abs=1e-9)
    assert int(fix.quality) == quality
    assert isinstance(hdt, HdtHeading)
    assert math.isclose(hdt.heading_deg, heading % 360.0, abs_tol=1e-3) or math.isclose(
        abs(hdt.heading_deg - heading), 360.0, abs_tol=1e-3
    )
    assert parser.counters.checksum_errors == 0 and parser.counters.malformed == 0


def test_hdt_round_trip_and_yaw():
    parser = NmeaParser()
    hdt = parser.feed_line(format_hdt(90.0))
    assert hdt.heading_deg == pytest.approx(90.0)
    assert hdt.yaw_rad == pytest.approx(0.0)  # east
    assert parser.feed_line(format_hdt(0.0)).yaw_rad == pytest.approx(math.pi / 2)
    assert parser.feed_line(format_hdt(270.0)).yaw_rad == pytest.approx(math.pi)
    assert heading_deg_to_yaw(180.0) == pytest.approx(-math.pi / 2)
    assert parser.feed_line(format_hdt(None)) is None  # baseline not resolved
    assert parser.counters.no_heading == 1


def test_bad_checksum_counted_and_dropped():
    parser = NmeaParser()
    good = format_gga(10.0, 48.0, 16.0, 200.0, FixQuality.RTK_FIXED)
    body, cs = good[1:].split("*")
    wrong_cs = f"${body}*{(int(cs, 16) ^ 0x01):02X}"
    corrupted = "$" + body.replace("4800.", "4801.", 1) + "*" + cs  # a flipped digit
    missing = "$" + body  # no checksum at all: strict parsing refuses it
    for line in (wrong_cs, corrupted, missing):
        assert parser.feed_line(line) is None
    assert parser.counters.checksum_errors == 3
    assert parser.counters.gga == 0
    assert isinstance(parser.feed_line(good), GgaFix)  # the next good one still parses
    assert parser.counters.gga == 1


@pytest.mark.parametrize(
    "body",
    [
        "GNGGA,120000.00,48AB.0000,N,01600.0000,E,4,12,0.8,200.0,M,0.0,M,,",  # bad latitude
        "GNGGA,120000.00,4800.0000,X,01600.0000,E,4,12,0.8,200.0,M,0.0,M,,",  # bad hemisphere
        "GNGGA,120000.00,4800.0000,N,01600.0000,E,9,12,0.8,200.0,M,0.0,M,,",  # unknown quality
        "GNGGA,120000.00,,,,,4,12,0.8,,,,,,",  # RTK quality without a position
        "GNGGA,250000.00,4800.0000,N,01600.0000,E,4,12,0.8,200.0,M,0.0,M,,",  # hour 25
        "GNGGA,120000.00,4800.0000,N,01600.0000,E,4,12,nan,200.0,M,0.0,M,,",  # NaN HDOP
        "GNHDT,400.0,T",  # heading out of range
        "GNHDT,abc,T",
    ],
)
def test_malformed_fields_counted_and_dropped(body):
    parser = NmeaParser()
    assert parser.feed_line(_with_checksum(body)) is None
    assert parser.counters.malformed == 1
    assert parser.counters.gga == parser.counters.hdt == 0


def test_other_sentences_ignored():
    parser = NmeaParser()
    vtg = _with_checksum("GPVTG,054.7,T,034.4,M,005.5,N,010.2,K")
    assert parser.feed_line(vtg) is None
    assert parser.counters.ignored == 1


def test_stream_framing_and_garbage():
    parser = NmeaParser()
    gga = format_gga(1.0, 48.0, 16.0, 200.0, FixQuality.RTK_FIXED)
    hdt = format_hdt(45.0)
    stream = (
        f"{gga}\r\n".encode()
        + b"\xff\xfe garbage\r\n"
        + (b"$" + b"X" * 500 + b"\r\n")  # runaway line
        + f"{hdt}\r\n".encode()
    )
    msgs = []
    for i in range(0, len(stream), 7):  # arbitrary chunking
        msgs.extend(parser.feed(stream[i : i + 7]))
    assert [type(m) for m in msgs] == [GgaFix, HdtHeading]
    assert parser.counters.garbage == 2  # not ASCII, overlong: no sentence at all
    assert parser.counters.malformed == 0


@given(cuts=st.lists(st.integers(0, 400), max_size=20))
@settings(max_examples=100)
def test_chunking_does_not_matter(cuts):
    """However the TCP stream is split into chunks, the parser yields the same messages."""
    lines = [format_gga(t, 48.0 + t * 1e-6, 16.0, 200.0, 4) for t in range(3)] + [format_hdt(12.5)]
    stream = "".join(f"{x}\r\n" for x in lines).encode()
    whole = NmeaParser().feed(stream)
    parser = NmeaParser()
    parts, last = [], 0
    for c in sorted(min(c, len(stream)) for c in cuts):
        parts.append(stream[last:c])
        last = c
    parts.append(stream[last:])
    got = [m for p in parts for m in parser.feed(p)]
    assert got == whole and len(got) == 4


def test_utc_age_across_midnight():
    assert utc_age_s(86399.9, 0.1) == pytest.approx(0.2)
    assert utc_age_s(100.0, 100.05) == pytest.approx(0.05)
    assert utc_age_s(100.05, 100.0) == pytest.approx(-0.05)  # from the future: negative


def test_simulator_sentences_parse_back_to_the_truth():
    frame = LocalFrame(48.2082, 16.3738, 171.0)
    sim = GnssSimulator(
        GnssSimParams(
            errors=replace(WHITE, white_m=0.0, vertical_white_m=0.0, heading_white_rad=0.0)
        ),
        frame,
        seed=3,
    )
    parser = NmeaParser()
    truth = TrueState(t_s=0.0, x_m=123.456, y_m=-78.9, yaw_rad=2.5)
    lines = []
    for k in range(20):  # 0.2 s at 100 Hz: the epoch at t=0, delivered after latency
        lines += sim.step(TrueState(k * 0.01, truth.x_m, truth.y_m, truth.yaw_rad))
    msgs = [parser.feed_line(x) for x in lines]
    fix = next(m for m in msgs if isinstance(m, GgaFix))
    hdt = next(m for m in msgs if isinstance(m, HdtHeading))
    e, n, _ = frame.to_enu(fix.lat_deg, fix.lon_deg, fix.h_m)
    assert (e, n) == (pytest.approx(123.456, abs=1e-4), pytest.approx(-78.9, abs=1e-4))
    assert hdt.yaw_rad == pytest.approx(2.5, abs=1e-4)


def test_tcp_server_to_nav_port_and_rtcm_back():
    """The simulator's TCP port on 127.0.0.1 to navigation's pyserial reader
    (socket://), and bytes written on that port (RTCM) back to the simulator."""
    frame = LocalFrame(48.0, 16.0, 0.0)
    sim = GnssSimulator(GnssSimParams(errors=QUIET), frame, seed=1)
    received: list = []
    with NmeaTcpServer("127.0.0.1", 0) as server:
        port = GnssPort(
            f"socket://127.0.0.1:{server.port}", 115200, lambda t, m, g: received.append((m, g))
        )
        port.start()
        try:
            deadline = time.monotonic() + 5.0
            while not server.clients and time.monotonic() < deadline:
                time.sleep(0.01)
            assert server.clients == 1
            t = 0.0
            while len(received) < 16 and time.monotonic() < deadline:
                server.publish(sim.step(TrueState(t, 1.0, 2.0, 0.3, 0.0, 0.0)))
                t += 0.01
                time.sleep(0.002)
            assert port.write(b"\xd3\x00\x00RTCM")
            back = b""
            while len(back) < 7 and time.monotonic() < deadline:
                back += server.take_received()
                time.sleep(0.01)
        finally:
            port.stop()
    assert back == b"\xd3\x00\x00RTCM"
    kinds = {type(m) for m, _ in received}
    assert {GgaFix, GstError, HdtHeading} <= kinds
    assert port.parser.counters.checksum_errors == 0
    fix, gst = next((m, g) for m, g in received if isinstance(m, GgaFix))
    assert gst is not None and gst.utc_s == fix.utc_s  # the epoch's GST goes with its GGA
    e, n, _ = frame.to_enu(fix.lat_deg, fix.lon_deg, fix.h_m)
    assert math.hypot(e - 1.0, n - 2.0) < 0.06  # RTK noise, 1 cm sigma


def test_tcp_server_drops_a_stalled_client():
    """A reader that stops reading is dropped once its backlog passes the bound;
    publish never blocks the simulator."""
    with NmeaTcpServer("127.0.0.1", 0, max_backlog_bytes=4096) as server:
        stalled = socket.create_connection(("127.0.0.1", server.port))
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        try:
            for _ in range(500):
                if server.clients:
                    break
                time.sleep(0.005)
            batch = [format_gga(0.0, 48.0, 16.0, 0.0, 4)] * 1000  # ~80 kB
            for _ in range(1000):  # never read: the kernel buffers fill, then the backlog
                server.publish(batch)
                if server.dropped_clients:
                    break
            assert server.dropped_clients == 1
            assert server.clients == 0
        finally:
            stalled.close()


# -- the GNSS simulator's model ----------------------------------------------------------


def _epochs(params: GnssSimParams, duration_s: float, seed: int = 0, truth_xy=(0.0, 0.0)):
    frame = LocalFrame(48.0, 16.0, 0.0)
    sim = GnssSimulator(params, frame, seed)
    out = []
    for k in range(round(duration_s / 0.01)):
        out += sim.due(TrueState(k * 0.01, truth_xy[0], truth_xy[1], 0.0))
    return out, sim


def test_gnss_rate_latency_and_rtk_noise():
    gp = GnssSimParams(errors=WHITE)
    epochs, _ = _epochs(gp, 200.0)
    assert len(epochs) == pytest.approx(2000, abs=2)  # 10 Hz
    t = np.array([m.t_s for m in epochs])
    assert np.allclose(np.diff(t), 0.1, atol=1e-6)
    lat = np.array([m.deliver_s - m.t_s for m in epochs])
    assert lat.min() >= gp.latency_s and lat.max() <= gp.latency_s + gp.latency_jitter_s
    e = np.array([m.e_m for m in epochs])
    n = np.array([m.n_m for m in epochs])
    assert np.std(e) == pytest.approx(gp.errors.white_m, rel=0.1)
    assert np.std(n) == pytest.approx(gp.errors.white_m, rel=0.1)
    yaw = np.array([heading_deg_to_yaw(m.heading_deg) for m in epochs])
    assert np.std(yaw) == pytest.approx(gp.errors.heading_white_rad, rel=0.1)
    assert all(m.quality == FixQuality.RTK_FIXED for m in epochs)


def test_gnss_occasional_rtk_loss():
    """Loss events at 1/20 s lasting 3 s on average: about 13 % of epochs not fixed,
    some float, some with no fix at all (no position, empty heading)."""
    gp = GnssSimParams(errors=GnssErrorParams(rtk_loss_rate_per_s=1 / 20, rtk_loss_mean_s=3.0))
    epochs, _ = _epochs(gp, 600.0, seed=5)
    q = [m.quality for m in epochs]
    lost = sum(x != FixQuality.RTK_FIXED for x in q) / len(q)
    assert 0.05 < lost < 0.25  # expected 3 / (20 + 3) = 0.13
    assert FixQuality.RTK_FLOAT in q and FixQuality.INVALID in q
    none = next(m for m in epochs if m.quality == FixQuality.INVALID)
    assert none.e_m is None and none.heading_deg is None
    gga, gst, hdt, *_ = none.sentences()
    assert NmeaParser().feed_line(gga).has_position is False
    assert NmeaParser().feed_line(gst).lat_sigma_m is None  # no fix, no error estimate
    assert NmeaParser().feed_line(hdt) is None
    floats = [m for m in epochs if m.quality == FixQuality.RTK_FLOAT]
    err = np.hypot([m.e_m for m in floats], [m.n_m for m in floats])
    assert 0.05 < float(np.sqrt(np.mean(err**2))) < 1.5  # ~0.15 m per axis, correlated


def test_gnss_scripted_outage_and_offset_are_repeatable():
    gp = GnssSimParams(errors=replace(QUIET, outages=((1.0, 2.0),)))
    a, sim = _epochs(gp, 3.0, seed=9)
    b, _ = _epochs(gp, 3.0, seed=9)
    assert a == b  # seeded
    in_outage = [m for m in a if 1.0 <= m.t_s < 2.0]
    assert len(in_outage) == 10 and all(m.quality == FixQuality.INVALID for m in in_outage)
    frame = LocalFrame(48.0, 16.0, 0.0)
    sim = GnssSimulator(gp, frame, 0)
    sim.inject_offset(5.0, -2.0, epochs=1)
    first = sim.measure(TrueState(0.0, 0.0, 0.0, 0.0))
    second = sim.measure(TrueState(0.1, 0.0, 0.0, 0.0))
    assert (first.e_m, first.n_m) == (pytest.approx(5.0, abs=0.05), pytest.approx(-2.0, abs=0.05))
    assert math.hypot(second.e_m, second.n_m) < 0.05


# -- GST, ZDA, RMC --------------------------------------------------------------------


def test_gst_round_trip():
    line = format_gst(45296.25, 0.012, 0.009, 0.021, rms_m=0.004)
    gst = NmeaParser().feed_line(line)
    assert isinstance(gst, GstError)
    assert gst.utc_s == pytest.approx(45296.25)
    assert (gst.lat_sigma_m, gst.lon_sigma_m, gst.alt_sigma_m) == (0.012, 0.009, 0.021)
    assert (gst.semi_major_m, gst.semi_minor_m, gst.orientation_deg) == (0.012, 0.009, 0.0)
    assert gst.rms_m == 0.004
    empty = NmeaParser().feed_line(format_gst(1.0, None, None, None))
    assert isinstance(empty, GstError) and empty.lat_sigma_m is None  # no estimate: no sigma


def test_zda_and_rmc_round_trip_the_date():
    unix = 1_798_199_999.95  # 2026-12-25 11:59:59.95 UTC
    p = NmeaParser()
    zda = p.feed_line(format_zda(unix))
    assert isinstance(zda, ZdaTime) and zda.unix_s == pytest.approx(unix, abs=1e-6)
    rmc = p.feed_line(format_rmc(unix, 48.2, -16.3, 1.25, 271.5))
    assert isinstance(rmc, RmcFix) and rmc.valid
    assert rmc.unix_s == pytest.approx(unix, abs=1e-6)
    assert (rmc.lat_deg, rmc.lon_deg) == (pytest.approx(48.2), pytest.approx(-16.3))
    assert rmc.speed_mps == pytest.approx(1.25, abs=1e-3) and rmc.course_deg == 271.5
    late = p.feed_line(format_zda(1_798_243_199.999))  # rounds into the next day
    assert isinstance(late, ZdaTime) and late.unix_s == pytest.approx(1_798_243_200.0)
    void = p.feed_line(format_rmc(unix, None, None))
    assert isinstance(void, RmcFix) and not void.valid and void.lat_deg is None
    assert (p.counters.zda, p.counters.rmc) == (2, 2)


@pytest.mark.parametrize("make", [
    lambda: format_gst(1.0, 0.01, 0.01, 0.02),
    lambda: format_zda(1_798_199_999.0),
    lambda: format_rmc(1_798_199_999.0, 48.0, 16.0),
])  # fmt: skip
def test_gst_zda_rmc_bad_or_missing_checksum_dropped(make):
    line = make()
    body, cs = line.rsplit("*", 1)
    bad = f"{body}*{int(cs, 16) ^ 0x55:02X}"
    p = NmeaParser()
    assert p.feed_line(bad) is None and p.feed_line(body) is None
    assert p.counters.checksum_errors + p.counters.malformed == 2
    assert (p.counters.gst, p.counters.zda, p.counters.rmc) == (0, 0, 0)


@pytest.mark.parametrize("body", [
    "GNGST,120000.00,0.01,0.02,0.01,400.0,0.01,0.01,0.02",  # orientation > 360
    "GNGST,120000.00,0.01,0.02,0.01,10.0,-0.01,0.01,0.02",  # negative sigma
    "GNZDA,120000.00,32,12,2026,00,00",  # no 32nd
    "GNRMC,120000.00,X,4800.0,N,01600.0,E,0.0,,251226,,,A",  # status X
    "GNRMC,120000.00,A,4800.0,N,01600.0,E,0.0,,2512,,,A",  # short date
])  # fmt: skip
def test_gst_zda_rmc_out_of_range_fields_dropped(body):
    p = NmeaParser()
    assert p.feed_line(_with_checksum(body)) is None
    assert p.counters.malformed == 1

"""Network RTK: RTCM 3 frames, the NTRIP client against the bench's caster on loopback,
the receiver's port on a real pty, the simulated receiver's fix against the
corrections' age, and GST as the EKF's measurement noise with its floor."""

from __future__ import annotations

import asyncio
import io
import os
import time
import tty

import pytest
from pyrtcm import RTCMReader

from nav.ekf import PoseEkf
from nav.fusion import SensorFusion
from nav.gnss_port import GnssPort
from nav.ntrip_client import NtripClient
from sensing.frames import LocalFrame
from sensing.nmea import (
    FixQuality,
    GstError,
    NmeaParser,
    format_gga,
    format_gst,
    format_hdt,
    format_zda,
)
from sensing.ntrip import (
    ChunkDecoder,
    NtripCredentials,
    NtripCredentialsError,
    chunk,
    read_credentials,
    write_credentials,
)
from sensing.rtcm import RtcmReader, msm7, station_1005
from sim.gnss_errors import CorrectionState, CorrectionTimes, GnssErrorParams, reported_sigma_m
from sim.ntrip_caster import NtripCaster, rtcm_epoch
from sim.sensors import GnssSimParams, GnssSimulator, NmeaPty, TrueState

ROVER = NtripCredentials("rover", "s3cret")
GGA = format_gga(43200.0, 48.2, 16.37, 171.0, FixQuality.RTK_FIXED)


# -- RTCM 3 -------------------------------------------------------------------------


def test_rtcm_messages_parse_back_with_pyrtcm_and_garbage_is_skipped():
    data = rtcm_epoch(1_798_200_000.0, 7, (4_085_000.0, 1_190_000.0, 4_720_000.0))
    parsed = [p for _, p in RTCMReader(io.BytesIO(data))]
    assert [p.identity for p in parsed] == ["1005", "1077", "1087"]
    assert parsed[0].DF003 == 7 and pytest.approx(4_085_000.0, abs=1e-4) == parsed[0].DF025
    assert parsed[1].NSat == 10 and parsed[2].NSat == 7
    reader = RtcmReader()
    bad = bytearray(station_1005(1, (1.0, 2.0, 3.0)))
    bad[8] ^= 0xFF  # CRC fails
    stream = b"\xd3\x00garbage" + bytes(bad) + data + msm7(1077, 1, 0, {5: 2.0e7})
    got = [m for i in range(0, len(stream), 13) for m in reader.feed(stream[i : i + 13])]
    assert [m.identity for m in got] == ["1005", "1077", "1087", "1077"]
    c = reader.counters
    assert c.crc_errors >= 1 and c.garbage_bytes > 0 and c.frames == 4  # a false preamble too


def test_chunked_body_decodes_in_any_pieces():
    body = b"".join(chunk(p) for p in (b"abc", b"\r\n", b"x" * 300)) + b"0\r\n\r\n"
    dec = ChunkDecoder()
    out = b"".join(dec.feed(body[i : i + 5]) for i in range(0, len(body), 5))
    assert out == b"abc\r\n" + b"x" * 300 and dec.finished


# -- credentials --------------------------------------------------------------------


def test_credentials_file_errors_name_the_file_and_the_key(tmp_path):
    ok = write_credentials(tmp_path / "ntrip.toml", ROVER)
    assert read_credentials(ok) == ROVER and (ok.stat().st_mode & 0o777) == 0o600
    with pytest.raises(NtripCredentialsError, match=r"credentials_file .*missing.toml.*read"):
        read_credentials(tmp_path / "missing.toml")
    (tmp_path / "nopw.toml").write_text('user = "rover"\n')
    with pytest.raises(NtripCredentialsError, match=r"nopw.toml: no 'password'"):
        read_credentials(tmp_path / "nopw.toml")
    (tmp_path / "bad.toml").write_text("user = \n")
    with pytest.raises(NtripCredentialsError, match="not TOML"):
        read_credentials(tmp_path / "bad.toml")


# -- the NTRIP client against the caster ----------------------------------------------


async def _wait(cond, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError
        await asyncio.sleep(0.02)


async def test_ntrip_client_streams_forwards_byte_exact_and_sends_gga_every_interval():
    with NtripCaster(ROVER, rate_hz=10.0, keep_sent=True) as caster:
        forwarded = bytearray()
        client = NtripClient(caster.url, "TURNER0", ROVER, forwarded.extend, lambda: GGA, 0.2)
        task = asyncio.create_task(client.run())
        try:
            assert await client.first_result(3.0) == "ok"
            await _wait(lambda: len(caster.stats.gga) >= 5 and caster.stats.epochs_sent >= 8)
            await _wait(lambda: len(forwarded) >= 8 * 100)
            sent = bytes(caster.sent)
            assert bytes(forwarded) == sent[: len(forwarded)]  # byte for byte
            times = [t for t, _ in caster.stats.gga]
            gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
            assert all(0.15 < g < 1.0 for g in gaps), gaps  # a loaded machine sleeps long
            assert 0.18 < sorted(gaps)[len(gaps) // 2] < 0.35, gaps  # every 0.2 s
            assert {line for _, line in caster.stats.gga} == {GGA}
            reader = RtcmReader()
            reader.feed(bytes(forwarded))
            assert reader.counters.crc_errors == 0 and reader.counters.garbage_bytes == 0
            assert {1005, 1077, 1087} <= set(reader.counters.by_type or {})
            # An outage: the caster goes and comes back; the client reconnects.
            caster.stop()
            await _wait(lambda: not client.connected)
            caster.start()
            await _wait(lambda: client.counters.connects == 2, 8.0)
            n = len(forwarded)
            await _wait(lambda: len(forwarded) > n)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    assert client.counters.failures >= 1 and client.counters.refusals == 0


async def test_ntrip_wrong_password_is_refused_at_start():
    with NtripCaster(ROVER) as caster:
        wrong = NtripCredentials("rover", "guess")
        client = NtripClient(caster.url, "TURNER0", wrong, lambda b: None, lambda: GGA)
        task = asyncio.create_task(client.run())
        try:
            first = await client.first_result(3.0)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        other = NtripClient(caster.url, "ELSEWHERE", ROVER, lambda b: None, lambda: GGA)
        task = asyncio.create_task(other.run())
        try:
            missing = await other.first_result(3.0)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    assert first.startswith("refused") and "401" in first
    assert missing.startswith("refused") and "404" in missing
    assert caster.stats.unauthorized == 1 and caster.stats.not_found == 1


async def test_ntrip_unreachable_caster_is_not_a_refusal():
    with NtripCaster(ROVER) as caster:
        url = caster.url
    client = NtripClient(url, "TURNER0", ROVER, lambda b: None, lambda: GGA)
    task = asyncio.create_task(client.run())
    try:
        first = await client.first_result(3.0)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    assert first.startswith("unreachable")


# -- the receiver's port on a pty ---------------------------------------------------------


def test_receiver_port_on_a_pty_counts_garbage_and_writes_rtcm():
    master, slave = os.openpty()
    tty.setraw(slave)  # the receiver's side of the line: no echo, no line discipline
    got: list = []
    port = GnssPort(os.ttyname(slave), 115200, lambda t, m, g: got.append((t, m, g)))
    port.start()
    try:
        deadline = time.monotonic() + 5.0
        while not port.counters.connects and time.monotonic() < deadline:
            time.sleep(0.01)
        lines = []
        for k in range(3):  # three epochs 10 ms apart (written at once: the clock agrees)
            utc = 43200.0 + 0.01 * k
            lines += [format_gga(utc, 48.2, 16.37, 171.0, 4), format_gst(utc, 0.02, 0.03, 0.04)]
            lines += [format_hdt(10.0), format_zda(1_798_156_800.0 + utc)]
        text = "\r\n".join(lines) + "\r\n"
        os.write(master, b"\x00\xff\xfe noise \r\n$GPGGA,broken*00\r\n")
        os.write(master, text.encode())
        deadline = time.monotonic() + 5.0
        while len(got) < 12 and time.monotonic() < deadline:
            time.sleep(0.01)
        rtcm = station_1005(1, (1.0, 2.0, 3.0))
        assert port.write(rtcm)
        back = b""
        while len(back) < len(rtcm) and time.monotonic() < deadline:
            back += os.read(master, 4096)
    finally:
        port.stop()
        os.close(master)
        os.close(slave)
    assert back == rtcm
    c = port.parser.counters
    assert c.garbage == 1 and c.checksum_errors == 1  # counted, dropped, the rest read
    assert (c.gga, c.gst, c.hdt, c.zda) == (3, 3, 3, 3)
    paired = [g for _, m, g in got if g is not None]
    assert len(paired) == 3 and paired[0].lon_sigma_m == 0.03
    assert port.date_unix_s == 1_798_156_800.0
    est = port.clock.estimate  # the receiver's UTC (with ZDA's date) against the receive time
    assert est.samples >= 1 and est.jumps == 0
    assert est.offset_s == pytest.approx(got[0][0] - (1_798_156_800.0 + 43200.0), abs=0.5)


# -- the simulated receiver against the corrections' age -----------------------------------


def test_correction_state_machine_follows_the_age():
    times = CorrectionTimes(fix_after_s=3.0, float_after_s=10.0, dgps_after_s=60.0)
    s = CorrectionState(times)
    assert s.quality(0.0) == FixQuality.SINGLE  # never any corrections
    s.received(0.0)
    assert s.quality(1.0) == FixQuality.RTK_FLOAT  # resolving the ambiguities
    for t in range(1, 20):
        s.received(float(t))
    assert s.quality(19.0) == FixQuality.RTK_FIXED
    assert s.quality(29.0) == FixQuality.RTK_FIXED  # 10 s without: still fixed
    assert s.quality(29.5) == FixQuality.RTK_FLOAT
    assert s.quality(80.0) == FixQuality.DGPS
    assert s.quality(140.0) == FixQuality.SINGLE
    s.received(140.0)  # they return: float, then fixed after the receiver's time
    assert s.quality(141.0) == FixQuality.RTK_FLOAT
    s.received(143.0)
    assert s.quality(143.0) == FixQuality.RTK_FIXED
    s.received(150.0)  # a gap of 7 s: below float_after, the fix holds
    assert s.quality(150.0) == FixQuality.RTK_FIXED


def test_simulated_receiver_fix_and_gst_follow_the_corrections():
    errors = GnssErrorParams(rtk_loss_rate_per_s=0.0)
    params = GnssSimParams(errors=errors, corrections=True)
    sim = GnssSimulator(params, LocalFrame(48.0, 16.0, 0.0), seed=2)
    by_t: dict[float, tuple] = {}
    for k in range(0, 6000):  # 60 s at 100 Hz; corrections at 1 Hz in [5, 30) s
        t = k * 0.01
        if k % 100 == 0 and 5.0 <= t < 30.0:
            sim.corrections_received(t)
        for m in sim.due(TrueState(t, 0.0, 0.0, 0.0)):
            by_t[round(m.t_s, 1)] = (m.quality, m.sigma_m, m.correction_age_s, m)
    assert by_t[4.0][0] == FixQuality.SINGLE and by_t[4.0][2] is None
    assert by_t[6.0][0] == FixQuality.RTK_FLOAT
    assert by_t[20.0][0] == FixQuality.RTK_FIXED and by_t[20.0][2] < 1.0
    assert by_t[38.0][0] == FixQuality.RTK_FIXED  # 9 s after the last correction
    assert by_t[41.0][0] == FixQuality.RTK_FLOAT  # 12 s after
    fixed, floating, single = by_t[20.0][1], by_t[41.0][1], by_t[4.0][1]
    assert fixed == reported_sigma_m(errors, FixQuality.RTK_FIXED)
    assert fixed[0] < 0.01 < 0.1 < floating[0] < 1.0 < single[0]
    gga, gst, *_ = by_t[41.0][3].sentences()
    assert ",5," in gga  # GGA's quality 5
    assert f"{floating[0]:.4f}" in gst


# -- GST as the measurement noise -----------------------------------------------------------


def _fusion(min_sigma_m: float) -> SensorFusion:
    return SensorFusion(PoseEkf(), LocalFrame(48.0, 16.0, 0.0), 0.3, min_sigma_m=min_sigma_m)


def test_gst_sigma_becomes_the_fix_noise_above_the_correlated_part_with_a_floor():
    ekf = PoseEkf()
    p = ekf.params
    carried = (p.gnss_short_sigma_m**2 + p.gnss_long_sigma_m**2) ** 0.5
    assert ekf.gst_white_sigma_m(carried, FixQuality.RTK_FIXED, 0.005) == 0.005  # the floor
    big = ekf.gst_white_sigma_m(0.05, FixQuality.RTK_FIXED, 0.005)
    assert big == pytest.approx((0.05**2 - carried**2) ** 0.5)
    fl = ekf.gst_white_sigma_m(0.3, FixQuality.RTK_FLOAT, 0.005)
    assert fl == pytest.approx((0.3**2 - carried**2 - p.float_sigma_m**2) ** 0.5)
    assert ekf.gst_white_sigma_m(0.3, FixQuality.INVALID, 0.005) is None
    f = _fusion(0.02)
    gga = NmeaParser().feed_line(GGA)
    gst_small = GstError(43200.0, None, None, None, None, 0.001, 0.001, 0.002)
    gst_large = GstError(43200.0, None, None, None, None, 0.08, 0.05, 0.1)
    assert f._fix_sigma(gga, gst_small) == (0.02, 0.02)  # floored at min_sigma_m
    e, n = f._fix_sigma(gga, gst_large)
    assert e == pytest.approx((0.05**2 - carried**2) ** 0.5)  # east from the lon sigma
    assert n == pytest.approx((0.08**2 - carried**2) ** 0.5)
    assert f.gst_sigma_m == pytest.approx((0.08**2 + 0.05**2) ** 0.5)
    stale = GstError(43100.0, None, None, None, None, 0.08, 0.05, 0.1)
    g = _fusion(0.005)
    g._gst(stale)
    assert g._fix_sigma(gga, None) is None  # a GST of another epoch: the table


def test_a_larger_gst_sigma_grows_the_fused_covariance():
    """The same fixes with a larger GST sigma leave a larger position covariance."""
    results = []
    for sigma in (0.005, 0.2):
        ekf = PoseEkf()
        ekf.initialize(0.0, 0.0, 0.0)
        for _ in range(50):
            ekf.predict(0.1, 0.0, 0.0)
            ekf.update_position(0.0, 0.0, FixQuality.RTK_FIXED, sigma_en_m=(sigma, sigma))
        results.append(ekf.P[0, 0] + ekf.P[1, 1])
    assert results[1] > 2.0 * results[0]


def test_a_start_on_an_autonomous_fix_takes_the_rtk_fix_without_gating():
    """The receiver starts autonomous (no corrections yet) and fixes a metre away
    once they flow: the filter started on the single fix must take the fix as
    the expected jump, not gate it until a re-seed. (Failed before the start's
    sigma included the single solution's own error: 20 gated fixes, a reset.)"""
    ekf = PoseEkf()
    ekf.update_position(1.2, -0.8, FixQuality.SINGLE, sigma_en_m=(0.005, 0.005))
    assert ekf.update_heading(0.0)  # initialises on the pending single fix
    for _ in range(30):
        ekf.predict(0.1, 0.0, 0.0)
        ekf.update_position(1.2, -0.8, FixQuality.SINGLE, sigma_en_m=(0.005, 0.005))
    for _ in range(30):
        ekf.predict(0.1, 0.0, 0.0)
        ekf.update_position(0.0, 0.0, FixQuality.RTK_FIXED, sigma_en_m=(0.005, 0.005))
    assert ekf.counters.position_gated == 0 and ekf.counters.resets == 0
    est = ekf.estimate()
    assert abs(est.x_m) < 0.02 and abs(est.y_m) < 0.02


def test_simulated_receiver_on_a_pty_fixes_on_the_rtcm_navigation_writes():
    """The bench's receiver on a real pty, navigation's pyserial reader on its tty:
    NMEA one way, the caster's RTCM the other, and the fix follows it."""
    errors = GnssErrorParams(rtk_loss_rate_per_s=0.0)
    sim = GnssSimulator(
        GnssSimParams(errors=errors, corrections=True), LocalFrame(48.0, 16.0, 0.0), seed=4
    )
    got: list = []
    rtcm = RtcmReader()
    with NmeaPty() as line:
        port = GnssPort(line.path, 115200, lambda t, m, g: got.append(m))
        port.start()
        try:
            # pyserial flushes the tty's input when it opens: the receiver talks after
            # that (on a loaded host the reader's thread can open late).
            deadline = time.monotonic() + 10.0
            while port.counters.connects == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.05)
            for k in range(800):  # 8 s of the receiver's time, faster than real time
                t = k * 0.01
                if k >= 100 and k % 50 == 0:  # the NTRIP client's forwarding from 1 s, 2 Hz
                    port.write(rtcm_epoch(1_798_200_000.0 + t, 1, (4.0e6, 1.2e6, 4.7e6)))
                frames = len(rtcm.feed(line.take_received()))
                sim.corrections_received(t, frames)
                line.publish(sim.step(TrueState(t, 0.0, 0.0, 0.0)))
                time.sleep(0.0005)
            deadline = time.monotonic() + 10.0  # the reader's thread catches up
            while time.monotonic() < deadline:
                fixes = [m for m in got if hasattr(m, "quality")]
                if fixes and fixes[-1].quality == FixQuality.RTK_FIXED:
                    break
                time.sleep(0.01)
        finally:
            port.stop()
    qualities = [m.quality for m in got if hasattr(m, "quality")]
    assert qualities[0] == FixQuality.SINGLE  # no corrections yet
    assert FixQuality.RTK_FLOAT in qualities and qualities[-1] == FixQuality.RTK_FIXED
    assert rtcm.counters.crc_errors == 0 and rtcm.counters.frames >= 3 * 6
    assert port.parser.counters.checksum_errors == 0

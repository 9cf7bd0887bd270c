"""The MTi's Xbus: the bench's encoder against the node's decoder, bad input, a real pty."""

from __future__ import annotations

import math
import os
import struct
import tty

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sensing.xbus import MtData2, XbusDecoder, encode_message, encode_mtdata2
from sensing.xbus.protocol import (
    FORMAT_FLOAT32,
    FORMAT_FLOAT64,
    FORMAT_FP1220,
    MAX_DATA_LENGTH,
    QUATERNION,
    RATE_OF_TURN,
    encode_item,
    euler_from_quaternion,
    parse_mtdata2,
    quaternion_from_euler,
)


def _sample(k: int = 0, coordinates: str = "ENU") -> MtData2:
    q = quaternion_from_euler(0.02 + 1e-4 * k, -0.03, 1.0 + 0.01 * k)
    return MtData2(
        sample_time_fine=(123_456 + 100 * k) % 2**32,
        quaternion=q,
        acceleration_mps2=(0.1 * k, -0.2, 9.81),
        rate_of_turn_radps=(0.001, -0.002, 0.05 + 1e-3 * k),
        status_word=0x7,
        packet_counter=k & 0xFFFF,
        coordinates=coordinates,
    )


def _close(a: MtData2, b: MtData2, tol: float) -> bool:
    if (a.sample_time_fine, a.status_word, a.packet_counter, a.coordinates) != (
        b.sample_time_fine,
        b.status_word,
        b.packet_counter,
        b.coordinates,
    ):
        return False
    for name in ("quaternion", "acceleration_mps2", "rate_of_turn_radps"):
        x, y = getattr(a, name), getattr(b, name)
        if (x is None) != (y is None):
            return False
        if x is not None and max(abs(u - v) for u, v in zip(x, y, strict=True)) > tol:
            return False
    return True


def test_the_wire_layout_is_the_protocols() -> None:
    """Preamble, bus id, MID 0x36, length, items of id + size, checksum to 0 mod 256."""
    msg = encode_mtdata2(MtData2(sample_time_fine=0x01020304, status_word=3))
    assert msg[:3] == b"\xfa\xff\x36"
    assert msg[3] == len(msg) - 5
    assert msg[4:11] == b"\x10\x60\x04\x01\x02\x03\x04"  # SampleTimeFine, big-endian
    assert msg[11:14] == b"\xe0\x20\x04"  # StatusWord
    assert sum(msg[1:]) % 256 == 0
    # The extended form: length byte 0xFF, then two bytes.
    long = encode_message(0x36, encode_item(0x0810, bytes(4)) * 60)
    assert long[3] == 0xFF and struct.unpack(">H", long[4:6])[0] == 420
    assert sum(long[1:]) % 256 == 0


@pytest.mark.parametrize("fmt,tol", [(FORMAT_FLOAT32, 1e-6), (FORMAT_FLOAT64, 1e-12)])
@pytest.mark.parametrize("coordinates", ["ENU", "NED", "NWU"])
def test_round_trip_every_item(fmt: int, tol: float, coordinates: str) -> None:
    dec = XbusDecoder()
    sent = [_sample(k, coordinates) for k in range(5)]
    got = dec.feed(b"".join(encode_mtdata2(s, fmt) for s in sent))
    assert len(got) == 5 and all(_close(a, b, tol) for a, b in zip(got, sent, strict=True))
    assert dec.counters.messages == 5 and dec.counters.resyncs == 0


def test_byte_by_byte_and_the_extended_length() -> None:
    dec = XbusDecoder()
    unknown = encode_item(0x0810, bytes(4)) * 70  # temperature items: not read here
    msg = encode_mtdata2(_sample(1), extra_items=unknown)
    assert msg[3] == 0xFF
    got = [m for b in msg + encode_mtdata2(_sample(2)) for m in dec.feed(bytes([b]))]
    assert [m.packet_counter for m in got] == [1, 2]
    assert dec.counters.unknown_ids == 70 and dec.counters.resyncs == 0


def test_fixed_point_is_read() -> None:
    value = struct.pack(">3i", *(round(v * 2**20) for v in (0.5, -0.25, 1.0)))
    m = parse_mtdata2(encode_item(RATE_OF_TURN | FORMAT_FP1220, value))
    assert m is not None and m.rate_of_turn_radps == (0.5, -0.25, 1.0)


def test_the_quaternion_gives_roll_pitch_yaw() -> None:
    for angles in [(0.1, -0.2, 2.5), (-0.3, 0.25, -3.0), (0.0, 0.0, 0.0)]:
        back = euler_from_quaternion(quaternion_from_euler(*angles))
        assert max(abs(a - b) for a, b in zip(angles, back, strict=True)) < 1e-12


def test_bad_input_is_counted_and_resynchronised() -> None:
    good = [encode_mtdata2(_sample(k)) for k in range(6)]
    bad_sum = bytearray(good[1])
    bad_sum[8] ^= 0x10
    oversize = b"\xfa\xff\x36\xff" + struct.pack(">H", MAX_DATA_LENGTH + 1) + bytes(10)
    wrong_size = encode_message(0x36, encode_item(QUATERNION, bytes(12)))  # 3 floats, not 4
    other = encode_message(0x3E, b"")  # WakeUp: another message
    stream = (
        good[0] + bad_sum + b"\x00\x13garbage\xfa" + good[2] + oversize + good[3]
        + wrong_size + good[4] + other + good[5][:7]
    )  # fmt: skip
    dec = XbusDecoder()
    got = dec.feed(stream)
    assert [m.packet_counter for m in got] == [0, 2, 3, 4]
    assert dec.feed(good[5][7:])[0].packet_counter == 5
    c = dec.counters
    assert (c.bad_checksums, c.oversize, c.malformed, c.other_messages) == (1, 1, 1, 1)
    assert c.resyncs >= 3 and c.messages == 5


def test_a_message_of_unknown_ids_only_is_kept() -> None:
    dec = XbusDecoder()
    got = dec.feed(encode_message(0x36, encode_item(0x7777, b"abc")))
    assert got == [MtData2()] and dec.counters.unknown_ids == 1


@settings(
    max_examples=120,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    garbage=st.binary(max_size=300),
    cuts=st.lists(st.integers(min_value=1, max_value=97), max_size=8),
)
def test_never_raises_never_loses_a_good_message_after_garbage(
    garbage: bytes, cuts: list[int]
) -> None:
    """Garbage (maybe a preamble and a length of its own) then good messages, fed in
    arbitrary pieces: every good message comes out, in order, once the stream goes on."""
    good = [_sample(k) for k in range(3)]
    # After the good ones, enough of the stream for any fake length in the garbage to pass.
    tail = b"".join(encode_mtdata2(_sample(10 + k)) for k in range(MAX_DATA_LENGTH // 60 + 2))
    stream = garbage + b"".join(encode_mtdata2(s) for s in good) + tail
    dec = XbusDecoder()
    out: list[MtData2] = []
    i = 0
    for n in [*cuts, len(stream)]:
        out += dec.feed(stream[i : i + n])
        i += n
    counters = [m.packet_counter for m in out]
    pos = [counters.index(k) for k in range(3)]
    assert pos == sorted(pos)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(data=st.binary(max_size=600))
def test_any_bytes_never_raise(data: bytes) -> None:
    dec = XbusDecoder()
    dec.feed(data)
    dec.feed(b"\xfa\xff\x36" + data)
    assert dec.pending_bytes <= MAX_DATA_LENGTH + 7


def test_through_a_real_pty_opened_by_pyserial() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    port = serial.serial_for_url(path, baudrate=115200, timeout=0.5)
    try:
        sent = [_sample(k) for k in range(20)]
        os.write(master, b"\x00\x0a\x0d" + b"".join(encode_mtdata2(s) for s in sent))
        dec = XbusDecoder()
        got: list[MtData2] = []
        while len(got) < 20:
            chunk = port.read(4096)
            assert chunk, "the pty went quiet"
            got += dec.feed(chunk)
        assert all(_close(a, b, 1e-6) for a, b in zip(got, sent, strict=True))
        assert dec.counters.resyncs == 1 and dec.counters.skipped_bytes == 3
    finally:
        port.close()
        os.close(master)
        os.close(slave)


def test_non_finite_values_are_not_a_sample() -> None:
    bad = encode_message(0x36, encode_item(RATE_OF_TURN, struct.pack(">3f", 0, 0, math.nan)))
    dec = XbusDecoder()
    assert dec.feed(bad + encode_mtdata2(_sample(4)))[0].packet_counter == 4
    assert dec.counters.malformed == 1

"""Xbus framing and MTData2 data items: the bench's encoder and the node's decoder.

An Xbus message (MT Low-Level Communication Protocol): preamble 0xFA, bus id
0xFF (the master), message id, a length byte (0xFF: a 2-byte big-endian
extended length follows), the data, a checksum chosen so that every byte
after the preamble, the checksum included, sums to 0 mod 256. MTData2 (MID
0x36) carries data items: a 2-byte data id, a 1-byte size, the value, all
big-endian. A data id's low two bits give the number format (float32,
fixed-point 12.20, fixed-point 16.32, float64), bits 2-3 the frame the
orientation is expressed in (ENU, NED, NWU).

The decoder is a byte-stream state machine: whatever the stream holds (bad
checksums, lost sync, unknown data ids, lengths beyond the protocol's
maximum), it counts, drops and resynchronises on the next 0xFA 0xFF; it
never raises and never skips a good message that follows garbage.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

PREAMBLE = 0xFA
BUS_ID = 0xFF  # the master device: what an MTi on a serial line sends
MID_MTDATA2 = 0x36
EXTENDED_LENGTH = 0xFF  # the length byte announcing a 2-byte length
MAX_DATA_LENGTH = 2048  # the protocol's longest message (extended length)
SAMPLE_TIME_FINE_HZ = 10_000.0  # SampleTimeFine ticks
SAMPLE_TIME_FINE_WRAP_S = 2**32 / SAMPLE_TIME_FINE_HZ  # the counter wraps after ~4.97 days

# Data ids without their format bits (XDI_*, the protocol document's names).
PACKET_COUNTER = 0x1020  # uint16
SAMPLE_TIME_FINE = 0x1060  # uint32, 10 kHz
QUATERNION = 0x2010  # q0..q3: sensor frame -> the local frame (ENU/NED/NWU)
ACCELERATION = 0x4020  # m/s^2, sensor frame
RATE_OF_TURN = 0x8020  # rad/s, sensor frame
STATUS_WORD = 0xE020  # uint32

FORMAT_FLOAT32 = 0x0
FORMAT_FP1220 = 0x1
FORMAT_FP1632 = 0x2
FORMAT_FLOAT64 = 0x3
COORDINATES = {0x0: "ENU", 0x4: "NED", 0x8: "NWU"}
_COORD_BITS = {v: k for k, v in COORDINATES.items()}
_VECTORS = {QUATERNION: 4, ACCELERATION: 3, RATE_OF_TURN: 3}  # float values per item
_FLOAT = {FORMAT_FLOAT32: ("f", 4), FORMAT_FLOAT64: ("d", 8)}

# Status word bits the node looks at (MTi-G-710).
STATUS_SELFTEST = 1 << 0
STATUS_FILTER_VALID = 1 << 1
STATUS_GNSS_FIX = 1 << 2


@dataclass(frozen=True, slots=True)
class MtData2:
    """One MTData2 message's items (None: not in the message)."""

    sample_time_fine: int | None = None  # 10 kHz ticks, wraps at 2**32
    quaternion: tuple[float, float, float, float] | None = None  # q0 (w), q1, q2, q3
    acceleration_mps2: tuple[float, float, float] | None = None  # sensor frame
    rate_of_turn_radps: tuple[float, float, float] | None = None  # sensor frame
    status_word: int | None = None
    packet_counter: int | None = None
    coordinates: str = "ENU"  # the local frame the orientation refers to


# -- encoder (the bench's) ------------------------------------------------------------


def checksum(body: bytes) -> int:
    """The byte that makes ``body`` (bus id .. data) plus itself sum to 0 mod 256."""
    return (-sum(body)) & 0xFF


def encode_message(mid: int, data: bytes, bus_id: int = BUS_ID) -> bytes:
    """A whole Xbus message; the extended length form for data of 255 bytes or more."""
    if len(data) > MAX_DATA_LENGTH:
        raise ValueError(f"Xbus data of {len(data)} bytes (at most {MAX_DATA_LENGTH})")
    if len(data) < EXTENDED_LENGTH:
        body = bytes((bus_id, mid, len(data))) + data
    else:
        body = bytes((bus_id, mid, EXTENDED_LENGTH)) + struct.pack(">H", len(data)) + data
    return bytes((PREAMBLE,)) + body + bytes((checksum(body),))


def encode_item(data_id: int, value: bytes) -> bytes:
    if len(value) > 255:
        raise ValueError("a data item holds at most 255 bytes")
    return struct.pack(">HB", data_id, len(value)) + value


def encode_mtdata2(
    sample: MtData2, number_format: int = FORMAT_FLOAT32, extra_items: bytes = b""
) -> bytes:
    """The MTData2 message of ``sample`` (items in the MTi's order), floats as
    ``number_format`` (float32 or float64); ``extra_items`` appended raw."""
    if number_format not in _FLOAT:
        raise ValueError("the encoder writes float32 or float64")
    code, _ = _FLOAT[number_format]
    coord = _COORD_BITS[sample.coordinates]
    items = b""
    if sample.packet_counter is not None:
        items += encode_item(PACKET_COUNTER, struct.pack(">H", sample.packet_counter & 0xFFFF))
    if sample.sample_time_fine is not None:
        items += encode_item(SAMPLE_TIME_FINE, struct.pack(">I", sample.sample_time_fine % 2**32))
    for data_id, values, c in (
        (QUATERNION, sample.quaternion, coord),
        (ACCELERATION, sample.acceleration_mps2, 0),
        (RATE_OF_TURN, sample.rate_of_turn_radps, 0),
    ):
        if values is not None:
            items += encode_item(
                data_id | c | number_format, struct.pack(f">{len(values)}{code}", *values)
            )
    if sample.status_word is not None:
        items += encode_item(STATUS_WORD, struct.pack(">I", sample.status_word & 0xFFFFFFFF))
    return encode_message(MID_MTDATA2, items + extra_items)


# -- decoder (the node's) -------------------------------------------------------------


@dataclass
class XbusCounters:
    """What the decoder has seen; every problem counted, none raised."""

    messages: int = 0  # MTData2 messages decoded
    other_messages: int = 0  # good checksum, another message id: skipped
    bad_checksums: int = 0
    oversize: int = 0  # a length beyond MAX_DATA_LENGTH: not a message start
    malformed: int = 0  # good checksum, items that do not add up: dropped
    unknown_ids: int = 0  # data items not known here (or in a format not read): skipped
    resyncs: int = 0  # times bytes were skipped to find the next preamble
    skipped_bytes: int = 0
    bytes_in: int = 0

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _fixed(value: bytes, number_format: int, n: int) -> tuple[float, ...] | None:
    """Floats of one item, or None when its size does not fit the format."""
    if number_format in _FLOAT:
        code, size = _FLOAT[number_format]
        if len(value) != n * size:
            return None
        return struct.unpack(f">{n}{code}", value)
    if number_format == FORMAT_FP1220:
        if len(value) != 4 * n:
            return None
        return tuple(v / 2**20 for v in struct.unpack(f">{n}i", value))
    # FP16.32: per value the 32-bit fraction, then the signed 16-bit integer part.
    if len(value) != 6 * n:
        return None
    out = []
    for i in range(n):
        frac, whole = struct.unpack(">Ih", value[6 * i : 6 * i + 6])
        out.append(whole + frac / 2**32)
    return tuple(out)


def parse_mtdata2(data: bytes, counters: XbusCounters | None = None) -> MtData2 | None:
    """The items of an MTData2 message's data, or None when they do not add up
    (an item running past the end, a known item of the wrong size)."""
    c = counters if counters is not None else XbusCounters()
    fields: dict[str, object] = {}
    i = 0
    while i < len(data):
        if i + 3 > len(data):
            return None
        data_id, size = struct.unpack_from(">HB", data, i)
        value = data[i + 3 : i + 3 + size]
        if len(value) != size:
            return None
        i += 3 + size
        base, number_format = data_id & 0xFFF0, data_id & 0x3
        if data_id == SAMPLE_TIME_FINE:
            if size != 4:
                return None
            fields["sample_time_fine"] = struct.unpack(">I", value)[0]
        elif data_id == PACKET_COUNTER:
            if size != 2:
                return None
            fields["packet_counter"] = struct.unpack(">H", value)[0]
        elif data_id == STATUS_WORD:
            if size != 4:
                return None
            fields["status_word"] = struct.unpack(">I", value)[0]
        elif base in _VECTORS and (data_id & 0xC) in COORDINATES:
            values = _fixed(value, number_format, _VECTORS[base])
            if values is None:
                return None
            if not all(math.isfinite(v) for v in values):
                return None
            if base == QUATERNION:
                fields["quaternion"] = values
                fields["coordinates"] = COORDINATES[data_id & 0xC]
            elif base == ACCELERATION:
                fields["acceleration_mps2"] = values
            else:
                fields["rate_of_turn_radps"] = values
        else:
            c.unknown_ids += 1
    return MtData2(**fields)  # type: ignore[arg-type]


@dataclass
class XbusDecoder:
    """Bytes in, MTData2 out, in order (``feed``); see the module doc."""

    counters: XbusCounters = field(default_factory=XbusCounters)
    _buf: bytearray = field(default_factory=bytearray)

    def feed(self, chunk: bytes) -> list[MtData2]:
        c = self.counters
        c.bytes_in += len(chunk)
        buf = self._buf
        buf += chunk
        out: list[MtData2] = []
        while True:
            start = buf.find(b"\xfa\xff")
            if start < 0:
                keep = 1 if buf and buf[-1] == PREAMBLE else 0
                self._skip(len(buf) - keep)
                return out
            if start:
                self._skip(start)
            if len(buf) < 4:
                return out
            header, length = 4, buf[3]
            if length == EXTENDED_LENGTH:
                if len(buf) < 6:
                    return out
                header, length = 6, (buf[4] << 8) | buf[5]
                if length > MAX_DATA_LENGTH:
                    c.oversize += 1
                    self._skip(1)
                    continue
            total = header + length + 1
            if len(buf) < total:
                return out
            if sum(memoryview(buf)[1:total]) & 0xFF:
                c.bad_checksums += 1
                self._skip(1)
                continue
            mid, data = buf[2], bytes(buf[header : header + length])
            if mid != MID_MTDATA2:
                c.other_messages += 1
                del buf[:total]
                continue
            sample = parse_mtdata2(data, c)
            if sample is None:
                c.malformed += 1
                self._skip(1)  # not a message after all: look inside it
                continue
            del buf[:total]
            c.messages += 1
            out.append(sample)

    def _skip(self, n: int) -> None:
        if n <= 0:
            return
        del self._buf[:n]
        self.counters.resyncs += 1
        self.counters.skipped_bytes += n

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)


# -- the orientation ------------------------------------------------------------------


def quaternion_from_euler(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """q0..q3 of the rotation body -> local frame, Z-Y-X (yaw, pitch, roll) angles."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(
    q: tuple[float, float, float, float],
) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a body -> local frame rotation (normalised first)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0:
        return math.nan, math.nan, math.nan
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw

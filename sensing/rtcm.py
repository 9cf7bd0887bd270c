"""RTCM 3 for the network-RTK corrections: frames, the caster's messages, the receiver's reader.

A frame is the preamble 0xD3, six zero bits, a 10-bit payload length, the
payload and a CRC-24Q over all of it. The bench's caster sends a reference
station (1005: its antenna reference point in ECEF) and MSM7 observations of
GPS (1077) and GLONASS (1087); the simulated receiver reads them back to
know how old its corrections are. Payloads are built from pyrtcm's own
payload definitions (the field order, widths and groups of RTCM 10403.3),
so what pyrtcm parses is what was meant; the frame's CRC is pyrtcm's too.

``RtcmReader`` takes a byte stream (as it comes off a serial line, in any
chunks), resynchronises on the preamble, and counts what it drops: bytes
outside a frame, frames whose CRC fails, payloads pyrtcm cannot parse.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from pyrtcm import RTCMMessage
from pyrtcm.rtcmhelpers import calc_crc24q
from pyrtcm.rtcmtypes_core import RTCM_DATA_FIELDS
from pyrtcm.rtcmtypes_get import RTCM_PAYLOADS_GET
from pyrtcm.rtcmtypes_get_msm import RTCM_PAYLOADS_GET_MSM

PREAMBLE = 0xD3
MAX_PAYLOAD_BYTES = 1023
_DERIVED = ("PRN", "CPR", "CSG")  # pyrtcm's derived attributes: no bits on the wire
GPS_MSM7 = 1077
GLONASS_MSM7 = 1087
STATION = 1005


def _definition(message_type: int) -> dict:
    key = str(message_type)
    d = RTCM_PAYLOADS_GET_MSM.get(key) or RTCM_PAYLOADS_GET.get(key)
    if not d:
        raise ValueError(f"no pyrtcm definition for RTCM {message_type}")
    return d


class _Bits:
    def __init__(self) -> None:
        self.value = 0
        self.length = 0

    def put(self, value: int, width: int) -> None:
        if width <= 0:
            return
        self.value = (self.value << width) | (value & ((1 << width) - 1))
        self.length += width

    def payload(self) -> bytes:
        pad = (-self.length) % 8
        return (self.value << pad).to_bytes((self.length + pad) // 8, "big")


def encode_payload(message_type: int, fields: Mapping[str, int]) -> bytes:
    """The payload of ``message_type`` from raw (unscaled) field values by pyrtcm's names
    (``DF025``; in a group with its index, ``DF398_01``); absent fields are 0."""
    values = {"DF002": message_type, **fields}
    bits = _Bits()
    counts: dict[str, int] = {}

    def walk(definition: Mapping, index: tuple[int, ...]) -> None:
        for name, item in definition.items():
            if name.endswith("_grp"):
                size_name, group = item
                n = size_name if isinstance(size_name, int) else counts[size_name]
                for i in range(n):
                    walk(group, (*index, i + 1))
                continue
            kind, width, _, _ = RTCM_DATA_FIELDS[name]
            if kind in _DERIVED:
                continue
            key = name + "".join(f"_{i:02d}" for i in index)
            value = int(values.get(key, 0))
            if name == "DF396":
                width = counts["NSat"] * counts["NSig"]
            if kind == "INT" and not -(1 << (width - 1)) <= value < (1 << (width - 1)):
                raise ValueError(f"{key}={value} does not fit INT{width}")
            if kind != "INT" and not 0 <= value < (1 << width):
                raise ValueError(f"{key}={value} does not fit {width} bits")
            bits.put(value, width)
            if name == "DF394":
                counts["NSat"] = bin(value).count("1")
            elif name == "DF395":
                counts["NSig"] = bin(value).count("1")
            elif name == "DF396":
                counts["NCell"] = bin(value).count("1")

    walk(_definition(message_type), ())
    return bits.payload()


def frame(payload: bytes) -> bytes:
    """A payload in its RTCM 3 frame (preamble, length, CRC-24Q)."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"payload of {len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    head = bytes((PREAMBLE, len(payload) >> 8, len(payload) & 0xFF)) + payload
    return head + calc_crc24q(head).to_bytes(3, "big")


def station_1005(station_id: int, ecef_m: tuple[float, float, float]) -> bytes:
    """The reference station's antenna reference point (ECEF, 0.1 mm), framed."""
    x, y, z = (round(v / 0.0001) for v in ecef_m)
    fields = {"DF003": station_id, "DF022": 1, "DF023": 1, "DF025": x, "DF026": y, "DF027": z}
    return frame(encode_payload(STATION, fields))


def msm7(
    message_type: int,
    station_id: int,
    epoch_ms: int,
    satellites: Mapping[int, float],
    signal_ids: tuple[int, ...] = (2,),
    multiple: bool = False,
) -> bytes:
    """An MSM7 observation message (1077 GPS, 1087 GLONASS), framed: ``satellites`` maps
    a PRN (1..64) to its rough range (m); each satellite has every signal in
    ``signal_ids`` (1..32), with zero fine ranges (the bench's receiver needs the
    age of the corrections, not a solution), CNR 45 dB-Hz, a long lock time.
    ``epoch_ms``: GPS time of week (1077) or GLONASS time of day (1087), ms."""
    prns = sorted(satellites)
    if not prns or not all(1 <= p <= 64 for p in prns):
        raise ValueError("satellites: PRNs 1..64, at least one")
    sat_mask = sum(1 << (64 - p) for p in prns)
    sig_mask = sum(1 << (32 - s) for s in signal_ids)
    n_sig = len(signal_ids)
    fields: dict[str, int] = {
        "DF003": station_id,
        "DF393": int(multiple),
        "DF394": sat_mask,
        "DF395": sig_mask,
        "DF396": (1 << (len(prns) * n_sig)) - 1,
    }
    if message_type == GLONASS_MSM7:
        fields["DF416"] = (epoch_ms // 86_400_000) % 7
        fields["DF034"] = epoch_ms % 86_400_000
    else:
        fields["DF004"] = epoch_ms % (7 * 86_400_000)
    light_ms = 299_792.458  # metres per millisecond
    for i, prn in enumerate(prns, start=1):
        rough = satellites[prn] / light_ms
        whole = int(math.floor(rough))
        fields[f"DF397_{i:02d}"] = whole & 0xFF
        fields[f"DF398_{i:02d}"] = int((rough - whole) * 1024) & 0x3FF
    for c in range(1, len(prns) * n_sig + 1):
        fields[f"DF407_{c:02d}"] = 700
        fields[f"DF408_{c:02d}"] = 45 * 16
    return frame(encode_payload(message_type, fields))


@dataclass(slots=True)
class RtcmCounters:
    frames: int = 0  # good frames
    bytes_in: int = 0
    garbage_bytes: int = 0  # outside any frame: skipped while resynchronising
    crc_errors: int = 0
    unparsed: int = 0  # good CRC, pyrtcm cannot parse it
    by_type: dict[int, int] | None = None


class RtcmReader:
    """Frames and parses RTCM 3 from a byte stream, counting what it drops."""

    def __init__(self) -> None:
        self.counters = RtcmCounters(by_type={})
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[RTCMMessage]:
        c = self.counters
        c.bytes_in += len(data)
        self._buf.extend(data)
        out: list[RTCMMessage] = []
        buf = self._buf
        while True:
            start = buf.find(bytes((PREAMBLE,)))
            if start < 0:
                c.garbage_bytes += len(buf)
                buf.clear()
                break
            if start:
                c.garbage_bytes += start
                del buf[:start]
            if len(buf) < 3:
                break
            if buf[1] & 0xFC:  # the six reserved bits are zero in a frame
                c.garbage_bytes += 1
                del buf[:1]
                continue
            n = ((buf[1] & 0x03) << 8) | buf[2]
            if len(buf) < n + 6:
                break
            whole = bytes(buf[: n + 6])
            if calc_crc24q(whole[: n + 3]) != int.from_bytes(whole[n + 3 :], "big"):
                c.crc_errors += 1
                del buf[:1]  # resynchronise on the next preamble
                continue
            del buf[: n + 6]
            try:
                msg = RTCMMessage(payload=whole[3 : n + 3])
            except Exception:  # noqa: BLE001 - pyrtcm raises several kinds: count, drop
                c.unparsed += 1
                continue
            c.frames += 1
            t = int(msg.identity) if str(msg.identity).isdigit() else -1
            c.by_type[t] = c.by_type.get(t, 0) + 1  # type: ignore[index]
            out.append(msg)
        return out

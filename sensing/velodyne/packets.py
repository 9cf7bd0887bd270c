"""The VLP-32C's two UDP packets, byte for byte: the bench's encoder and the checks before decoding.

**Data packet** (1206-byte payload, port 2368): 12 blocks of 100 bytes (flag
0xFFEE on the wire, azimuth in 0.01 deg, then 32 x (distance in 4 mm units,
0 = no return; reflectivity)), the timestamp (microseconds past the top of
the hour, of the packet's first firing), the return mode (0x37 strongest,
0x38 last, 0x39 dual: blocks in pairs of the same firing, last return first)
and the product id (0x28, VLP-32C). All little-endian.

**Position packet** (512 bytes, port 8308): the timestamp at 0xC6 (us past the
hour), the PPS status at 0xCA (0 none, 1 synchronising, 2 locked, 3 error) and
the NMEA sentence ($GPRMC, the hour and the date) at 0xCE, null-padded.

``check_data_packet`` is what a reader asks before handing bytes to
velodyne-decoder: a packet that is short, long, or not a VLP-32C's is counted
and dropped (the decoder itself would skip mangled blocks silently).
"""

from __future__ import annotations

import datetime as dt
import struct

import numpy as np

from sensing.velodyne.vlp32c import AZIMUTH_UNITS, BLOCKS_PER_PACKET, LASERS

DATA_PACKET_BYTES = 1206
POSITION_PACKET_BYTES = 512
BLOCK_FLAG = 0xEEFF  # bytes FF EE
PRODUCT_ID_VLP32C = 0x28
RETURN_MODE_BYTES = {"strongest": 0x37, "last": 0x38, "dual": 0x39}
RETURN_MODE_NAMES = {v: k for k, v in RETURN_MODE_BYTES.items()}
PPS_ABSENT, PPS_SYNCHRONIZING, PPS_LOCKED, PPS_ERROR = 0, 1, 2, 3
US_PER_HOUR = 3_600_000_000

BLOCK_DTYPE = np.dtype(
    [
        ("flag", "<u2"),
        ("azimuth", "<u2"),
        ("returns", [("distance", "<u2"), ("reflectivity", "u1")], (LASERS,)),
    ]
)
PACKET_DTYPE = np.dtype(
    [
        ("blocks", BLOCK_DTYPE, (BLOCKS_PER_PACKET,)),
        ("toh_us", "<u4"),
        ("return_mode", "u1"),
        ("product_id", "u1"),
    ]
)
assert PACKET_DTYPE.itemsize == DATA_PACKET_BYTES


def encode_data_packets(
    azimuth_cdeg: np.ndarray,
    distance_units: np.ndarray,
    reflectivity: np.ndarray,
    toh_us: np.ndarray,
    return_mode: str = "strongest",
) -> list[bytes]:
    """Data packets from (P*12,) block azimuths, (P*12, 32) distances (4 mm
    units, 0 = no return) and reflectivities, and (P,) timestamps. In dual
    return the blocks come in pairs (last, strongest) of one firing."""
    az = np.asarray(azimuth_cdeg)
    n = len(az) // BLOCKS_PER_PACKET
    if len(az) != n * BLOCKS_PER_PACKET or len(toh_us) != n:
        raise ValueError("a data packet is 12 blocks and one timestamp")
    out = np.zeros(n, dtype=PACKET_DTYPE)
    blocks = out["blocks"]  # (n, 12): a view, so assign field by field
    blocks["flag"] = BLOCK_FLAG
    blocks["azimuth"] = np.mod(az, AZIMUTH_UNITS).reshape(n, BLOCKS_PER_PACKET)
    shape = (n, BLOCKS_PER_PACKET, LASERS)
    blocks["returns"]["distance"] = np.clip(distance_units, 0, 0xFFFF).reshape(shape)
    blocks["returns"]["reflectivity"] = np.clip(reflectivity, 0, 255).reshape(shape)
    out["toh_us"] = np.mod(toh_us, US_PER_HOUR)
    out["return_mode"] = RETURN_MODE_BYTES[return_mode]
    out["product_id"] = PRODUCT_ID_VLP32C
    raw = out.tobytes()
    return [raw[i : i + DATA_PACKET_BYTES] for i in range(0, len(raw), DATA_PACKET_BYTES)]


def data_packet_fields(payload: bytes) -> np.void:
    """The packet as one PACKET_DTYPE record (no checks: see check_data_packet)."""
    return np.frombuffer(payload, dtype=PACKET_DTYPE, count=1)[0]


def check_data_packet(payload: bytes) -> str | None:
    """Why these bytes are no VLP-32C data packet ("truncated", "garbage"), or None."""
    if len(payload) < DATA_PACKET_BYTES:
        return "truncated"
    if len(payload) > DATA_PACKET_BYTES:
        return "garbage"
    rec = data_packet_fields(payload)
    blocks = rec["blocks"]
    if (
        rec["product_id"] != PRODUCT_ID_VLP32C
        or int(rec["return_mode"]) not in RETURN_MODE_NAMES
        or not (blocks["flag"] == BLOCK_FLAG).all()
        or not (blocks["azimuth"] < AZIMUTH_UNITS).all()
    ):
        return "garbage"
    return None


def nmea_checksum(body: str) -> str:
    x = 0
    for ch in body.encode("ascii"):
        x ^= ch
    return f"{x:02X}"


def rmc_sentence(utc: dt.datetime, lat_deg: float, lon_deg: float, valid: bool = True) -> str:
    """$GPRMC as a GNSS receiver feeds the VLP's GPS input (whole seconds)."""
    la, lo = abs(lat_deg), abs(lon_deg)
    lat = f"{int(la):02d}{(la - int(la)) * 60:07.4f},{'N' if lat_deg >= 0 else 'S'}"
    lon = f"{int(lo):03d}{(lo - int(lo)) * 60:07.4f},{'E' if lon_deg >= 0 else 'W'}"
    body = (
        f"GPRMC,{utc:%H%M%S},{'A' if valid else 'V'},{lat},{lon},000.0,000.0,"
        f"{utc:%d%m%y},,,{'A' if valid else 'N'}"
    )
    return f"${body}*{nmea_checksum(body)}\r\n"


def encode_position_packet(toh_us: int, pps_status: int, nmea: str) -> bytes:
    """A 512-byte position packet: timestamp, PPS status, the NMEA sentence."""
    sentence = nmea.encode("ascii")[:128]
    out = bytearray(POSITION_PACKET_BYTES)
    struct.pack_into("<IB", out, 0xC6, int(toh_us) % US_PER_HOUR, pps_status)
    out[0xCE : 0xCE + len(sentence)] = sentence
    return bytes(out)


def position_packet_for(
    utc_s: float, lat_deg: float, lon_deg: float, pps_status: int = 2, clock_offset_s: float = 0.0
) -> bytes:
    """The position packet a PPS-locked VLP sends at this UTC time (seconds);
    ``clock_offset_s``: how far the sensor's own clock is off (its timestamp)."""
    toh_us = round(((utc_s + clock_offset_s) % 3600.0) * 1e6)
    fix = dt.datetime.fromtimestamp(float(int(utc_s)), dt.UTC)  # the last whole second
    return encode_position_packet(toh_us, pps_status, rmc_sentence(fix, lat_deg, lon_deg))


def struct_toh_us(payload: bytes) -> int:
    """A data packet's timestamp (us past the hour)."""
    return struct.unpack_from("<I", payload, 1200)[0]

"""The VLP-32C's geometry and timing, as the packets carry them and velodyne-decoder reads them.

One table for both sides: the bench's encoder (sim/) casts its rays along
exactly the beams the decoder will put the returns on, so what goes into a
packet comes out of velodyne-decoder unchanged (to the 4 mm and 0.01 deg the
format resolves). The beams are velodyne-decoder's own bundled VLP-32C
calibration (per laser: elevation, azimuth offset, the small vertical offset
of its origin), read from the library at first use, never copied.

Firing (the VLP-32C manual, and velodyne-decoder's timing table): a firing
sequence fires the 32 lasers in 16 pairs, 2.304 us apart, one sequence every
55.296 us; one data block holds one sequence (two in dual return, the same
azimuth twice). The decoder interpolates each pair's azimuth from the
packet's mean step between its sequences: ``firing_azimuths_cdeg`` is that
rule (measured against velodyne-decoder 3.1, tests/test_velodyne.py).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

LASERS = 32
BLOCKS_PER_PACKET = 12
FIRING_CYCLE_S = 55.296e-6  # one firing sequence (32 lasers)
LASER_PAIR_S = 2.304e-6  # two lasers fire together; the next pair this much later
DISTANCE_UNIT_M = 0.004  # the distance field's resolution
AZIMUTH_UNIT_DEG = 0.01
AZIMUTH_UNITS = 36000
MAX_DISTANCE_UNITS = 0xFFFF


@dataclass(frozen=True)
class Beams:
    """The 32 lasers in packet order (laser id = channel in a block)."""

    elevation_rad: np.ndarray  # (32,)
    azimuth_offset_rad: np.ndarray  # (32,) subtracted from the firing's azimuth
    vertical_offset_m: np.ndarray  # (32,) the laser's origin above the sensor's
    ring: np.ndarray  # (32,) the elevation's rank, lowest 0 (velodyne-decoder's ring)

    @property
    def fov_down_deg(self) -> float:
        return float(np.degrees(self.elevation_rad.min()))

    @property
    def fov_up_deg(self) -> float:
        return float(np.degrees(self.elevation_rad.max()))


@lru_cache(maxsize=1)
def beams() -> Beams:
    """velodyne-decoder's bundled VLP-32C calibration as arrays."""
    import velodyne_decoder as vd

    text = vd.Calibration.default_calibs[vd.Model.VLP32C].to_string()
    lasers: list[dict[str, float]] = []
    for line in text.splitlines():
        m = re.match(r"\s*(-\s*)?(\w+):\s*(\S+)\s*$", line)
        if m is None:
            continue
        key, value = m.group(2), m.group(3)
        if m.group(1):
            lasers.append({})
        if lasers and key != "num_lasers" and key != "distance_resolution":
            lasers[-1][key] = float(value)
    if len(lasers) != LASERS or [int(la["laser_id"]) for la in lasers] != list(range(LASERS)):
        raise RuntimeError("velodyne-decoder's VLP-32C calibration is not 32 lasers in order")
    el = np.array([la["vert_correction"] for la in lasers])
    return Beams(
        elevation_rad=el,
        azimuth_offset_rad=np.array([la.get("rot_correction", 0.0) for la in lasers]),
        vertical_offset_m=np.array([la.get("vert_offset_correction", 0.0) for la in lasers]),
        ring=np.argsort(np.argsort(el, kind="stable"), kind="stable"),
    )


def firing_azimuths_cdeg(packet_cdeg: np.ndarray) -> np.ndarray:
    """(packets, firings, 32) azimuth of each laser's firing in 0.01 deg from
    (packets, firings) azimuths of the packets' firing sequences, as the decoder
    interpolates it: the packet's mean azimuth step (first to last firing),
    times the pair's share of the sequence (2.304 / 55.296 = 1/24), rounded
    half up to 0.01 deg."""
    az = np.asarray(packet_cdeg, dtype=np.int64)
    n = az.shape[1]
    rate = np.mod(az[:, -1] - az[:, 0], AZIMUTH_UNITS) / max(n - 1, 1)  # per sequence
    pair = np.arange(LASERS) // 2
    f = az[:, :, None] + rate[:, None, None] * (pair / 24.0)
    return np.mod(np.floor(f + 0.5).astype(np.int64), AZIMUTH_UNITS)


def azimuth_step_cdeg(rpm: float) -> int:
    """The azimuth a firing sequence advances at this rotation speed (0.01 deg):
    600 rpm -> 20 (0.2 deg, 1800 firings a turn)."""
    if not (math.isfinite(rpm) and 300.0 <= rpm <= 1200.0):
        raise ValueError(f"the VLP-32C turns at 300..1200 rpm, got {rpm!r}")
    return max(1, round(rpm / 60.0 * 360.0 * FIRING_CYCLE_S / AZIMUTH_UNIT_DEG))


def rpm_for_period(frame_period_s: float) -> float:
    """The rotation speed for a frame period (0.1 s -> 600 rpm)."""
    return 60.0 / frame_period_s


@lru_cache(maxsize=1)
def _azimuth_table() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """cos and sin of every 0.01 deg, and each laser's offset in 0.01 deg (the
    VLP-32C's are whole hundredths: 1.4 and 4.2 deg) with its elevation's cos."""
    a = np.radians(np.arange(AZIMUTH_UNITS) * AZIMUTH_UNIT_DEG)
    b = beams()
    offset = np.rint(np.degrees(b.azimuth_offset_rad) / AZIMUTH_UNIT_DEG).astype(np.int64)
    exact = np.allclose(np.radians(offset * AZIMUTH_UNIT_DEG), b.azimuth_offset_rad, atol=1e-9)
    return np.cos(a), np.sin(a), offset if exact else None, np.cos(b.elevation_rad)


def ray_directions(azimuth_cdeg: np.ndarray, b: Beams | None = None) -> tuple[np.ndarray, ...]:
    """Unit rays and their origins (sensor frame: x forward, y left, z up) of
    (..., 32) laser azimuths: velodyne-decoder's geometry (the azimuth turns
    clockwise seen from above; the laser's origin sits its vertical offset
    above the sensor's: z = d sin(elevation) + offset, measured against 3.1)."""
    b = b or beams()
    cos_t, sin_t, offset_cdeg, ce = _azimuth_table()
    cdeg = np.asarray(azimuth_cdeg)
    d = np.empty((*cdeg.shape, 3))
    if offset_cdeg is not None and b is beams() and np.issubdtype(cdeg.dtype, np.integer):
        i = np.mod(cdeg - offset_cdeg, AZIMUTH_UNITS)  # whole hundredths: a table lookup
        d[..., 0] = ce * cos_t[i]
        d[..., 1] = -ce * sin_t[i]
    else:
        a = np.radians(cdeg * AZIMUTH_UNIT_DEG) - b.azimuth_offset_rad
        ce = np.cos(b.elevation_rad)
        d[..., 0] = ce * np.cos(a)
        d[..., 1] = -ce * np.sin(a)
    d[..., 2] = np.sin(b.elevation_rad)
    o = np.zeros(d.shape)
    o[..., 2] = b.vertical_offset_m
    return d, o

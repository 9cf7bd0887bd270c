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


def ray_directions(azimuth_cdeg: np.ndarray, b: Beams | None = None) -> tuple[np.ndarray, ...]:
    """Unit rays and their origins (sensor frame: x forward, y left, z up) of
    (..., 32) laser azimuths: velodyne-decoder's geometry (the azimuth turns
    clockwise seen from above; the laser's origin sits its vertical offset
    above the sensor's: z = d sin(elevation) + offset, measured against 3.1)."""
    b = b or beams()
    a = np.radians(np.asarray(azimuth_cdeg, dtype=np.float64) * AZIMUTH_UNIT_DEG)
    a = a - b.azimuth_offset_rad
    ce, se = np.cos(b.elevation_rad), np.sin(b.elevation_rad)
    d = np.stack([ce * np.cos(a), -ce * np.sin(a), np.broadcast_to(se, a.shape)], axis=-1)
    o = np.zeros(d.shape)
    o[..., 2] = b.vertical_offset_m
    return d, o

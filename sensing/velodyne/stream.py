"""The VLP-32C's firings as one continuous stream: what a simulated sensor casts and sends.

A real VLP-32C fires a sequence every 55.296 us whatever its speed, its head
turning at ``rpm`` (600 rpm: 0.19906 deg a sequence, 10 turns a second); the
packets carry each sequence's azimuth rounded to 0.01 deg and the first
firing's time. ``FiringStream`` is that schedule: ``due(until_unix)`` gives
the whole packets fired since the last call (their sequences' azimuths, each
laser's azimuth as velodyne-decoder will interpolate it, each firing's time),
the simulator casts those rays (sim/lidar.py) and ``encode`` turns the
distances into the packets' bytes. Phase: the head passes ``phase_azimuth_deg``
at ``phase_unix`` (and every turn after), so a simulator can put the cut of
its frames just before its own ticks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sensing.velodyne.packets import RETURN_MODE_BYTES, US_PER_HOUR, encode_data_packets
from sensing.velodyne.vlp32c import (
    AZIMUTH_UNITS,
    BLOCKS_PER_PACKET,
    DISTANCE_UNIT_M,
    FIRING_CYCLE_S,
    LASER_PAIR_S,
    LASERS,
    MAX_DISTANCE_UNITS,
    beams,
    firing_azimuths_cdeg,
    ray_directions,
)


@dataclass
class Firings:
    """Whole packets' firings: (P, n) sequences (n = 12, or 6 in dual return)."""

    first_packet: int  # the stream's packet index of the first
    sequence_cdeg: np.ndarray  # (P, n) the packets' block azimuths
    laser_cdeg: np.ndarray  # (P, n, 32) each laser's azimuth (the decoder's)
    time_unix: np.ndarray  # (P, n, 32) each laser's firing time
    toh_us: np.ndarray  # (P,) the packets' timestamps

    @property
    def packets(self) -> int:
        return len(self.toh_us)

    def rays_sensor(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays and their origins, (P, n, 32, 3), in the sensor frame."""
        return ray_directions(self.laser_cdeg)


def distance_units(distance_m: np.ndarray) -> np.ndarray:
    """Metres -> the packet's 4 mm units; no return (NaN, inf, <= 0) -> 0."""
    d = np.asarray(distance_m, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    units = np.zeros(d.shape, dtype=np.int64)
    units[ok] = np.clip(np.rint(d[ok] / DISTANCE_UNIT_M), 1, MAX_DISTANCE_UNITS)
    return units


class FiringStream:
    """The sensor's schedule (see the module doc)."""

    def __init__(
        self,
        rpm: float = 600.0,
        return_mode: str = "strongest",
        phase_unix: float = 0.0,
        phase_azimuth_deg: float = 180.0,
        max_backlog_s: float = 0.15,
    ) -> None:
        if return_mode not in RETURN_MODE_BYTES:
            raise ValueError(f"return_mode: expected one of {sorted(RETURN_MODE_BYTES)}")
        if not (math.isfinite(rpm) and 300.0 <= rpm <= 1200.0):
            raise ValueError(f"the VLP-32C turns at 300..1200 rpm, got {rpm!r}")
        self.rpm, self.return_mode = rpm, return_mode
        self.dual = return_mode == "dual"
        self.per_packet = BLOCKS_PER_PACKET // (2 if self.dual else 1)
        self.rate_cdeg_per_s = rpm / 60.0 * AZIMUTH_UNITS
        self.phase_unix, self.phase_cdeg = phase_unix, phase_azimuth_deg * 100.0
        self.max_backlog_s = max_backlog_s
        self.next_packet: int | None = None
        self.beams = beams()

    @property
    def sequences_per_turn(self) -> float:
        return 60.0 / self.rpm / FIRING_CYCLE_S

    def packet_start_unix(self, packet: int) -> float:
        return self.phase_unix + packet * self.per_packet * FIRING_CYCLE_S

    def _packet_at(self, t_unix: float) -> int:
        return math.floor((t_unix - self.phase_unix) / (self.per_packet * FIRING_CYCLE_S))

    def packets(self, first: int, count: int) -> Firings:
        """``count`` packets from the stream's packet index ``first``."""
        n = self.per_packet
        k = first * n + np.arange(count * n, dtype=np.int64)  # sequence indices
        t_seq = self.phase_unix + k * FIRING_CYCLE_S
        seq = np.mod(
            np.rint(self.phase_cdeg + self.rate_cdeg_per_s * (k * FIRING_CYCLE_S)), AZIMUTH_UNITS
        ).astype(np.int64)
        seq = seq.reshape(count, n)
        laser = firing_azimuths_cdeg(seq)
        pair_s = (np.arange(LASERS) // 2) * LASER_PAIR_S
        t = t_seq.reshape(count, n)[:, :, None] + pair_s
        toh = np.mod(np.rint(np.mod(t_seq.reshape(count, n)[:, 0], 3600.0) * 1e6), US_PER_HOUR)
        return Firings(first, seq, laser, t, toh.astype(np.int64))

    def turn(self, start_unix: float | None = None) -> Firings:
        """The whole packets of one turn from ``start_unix`` (default: the phase)."""
        first = self._packet_at(self.phase_unix if start_unix is None else start_unix)
        count = math.ceil(self.sequences_per_turn / self.per_packet)
        return self.packets(first, count)

    def due(self, until_unix: float) -> Firings | None:
        """The whole packets fired since the last call, up to ``until_unix`` (None:
        nothing new). A backlog beyond ``max_backlog_s`` (a stalled simulator) is
        skipped: the sensor's packets of that time are lost, as on a busy link
        (casting them all would only make the next tick later still)."""
        last = self._packet_at(until_unix - (self.per_packet - 1) * FIRING_CYCLE_S) - 1
        if self.next_packet is None:
            self.next_packet = self._packet_at(until_unix)
        backlog = int(self.max_backlog_s / (self.per_packet * FIRING_CYCLE_S))
        first = max(self.next_packet, last + 1 - backlog)
        if last < first:
            return None
        self.next_packet = last + 1
        return self.packets(first, last + 1 - first)

    def encode(
        self, f: Firings, distance_m: np.ndarray, reflectivity: np.ndarray | None = None
    ) -> list[bytes]:
        """The packets: ``distance_m`` (P, n, 32), or (P, n, 32, 2) as (last,
        strongest) in dual return; NaN = no return. Reflectivity 0..255."""
        units = distance_units(distance_m)
        refl = np.full(units.shape, 40) if reflectivity is None else np.asarray(reflectivity)
        p, n = f.sequence_cdeg.shape
        az = f.sequence_cdeg
        if self.dual:
            if units.ndim == 3:  # one return per ray: both blocks alike
                units = np.stack([units, units], axis=-1)
                refl = np.stack([refl, refl], axis=-1)
            units = np.moveaxis(units, -1, 2).reshape(p, 2 * n, LASERS)
            refl = np.moveaxis(refl, -1, 2).reshape(p, 2 * n, LASERS)
            az = np.repeat(az, 2, axis=1)
        return encode_data_packets(
            az.reshape(-1),
            units.reshape(-1, LASERS),
            refl.reshape(-1, LASERS),
            f.toh_us,
            self.return_mode,
        )

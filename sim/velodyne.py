"""The bench's VLP-32C: the firings since the last tick, cast into the scene, sent as packets.

``Vlp32cSim.tick(now)`` takes the sensor's firing schedule
(sensing/velodyne/stream.py: a sequence every 55.296 us, the head at
``rpm``), casts those rays from the machine's pose into the scene
(sim/lidar.py ``Lidar.cast_rays``, the VLP-32C's own beams), lets the caller
change the distances (dust, a dirty window, a blind sensor) and sends the
data packets to the receiver's data port; once a second a position packet
($GPRMC, PPS locked) goes to its position port. ``VelodyneSender`` is the
UDP side, optionally recording every packet into a PCAP
(sensing/velodyne/io.py ``PcapWriter``) for ``record_s`` seconds.

The schedule's phase puts the head at the frames' cut (behind the sensor)
just before each tick of a 10 Hz caller, so a frame's packets leave in one
burst and the receiver completes it at once. A tick that comes late sends
what was fired meanwhile (cast from the pose of the tick: motion within a
turn is not modelled); a stall of more than half a second loses packets.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sensing.velodyne.packets import position_packet_for

DistanceHook = Callable[[np.ndarray], np.ndarray]


class VelodyneSender:
    """UDP to the receiver's two ports (and a PCAP of the first ``record_s``)."""

    def __init__(
        self,
        host: str,
        data_port: int,
        position_port: int,
        pcap: str | Path | None = None,
        record_s: float = math.inf,
    ) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
        self.addr = {"data": (host, data_port), "position": (host, position_port)}
        self.sent = {"data": 0, "position": 0}
        self.send_errors = 0
        self._pcap = None
        self._pcap_path = pcap
        self.record_s = record_s
        self._record_until: float | None = None

    def start_recording(self, now_unix: float) -> None:
        """Record from now on for ``record_s`` (once)."""
        if self._pcap_path is None or self._record_until is not None:
            return
        from sensing.velodyne.io import PcapWriter

        _, data_port = self.addr["data"]
        _, position_port = self.addr["position"]
        self._pcap = PcapWriter(self._pcap_path, data_port, position_port)
        self._record_until = now_unix + self.record_s

    def send(self, kind: str, payload: bytes, t_unix: float) -> None:
        try:
            self._sock.sendto(payload, self.addr[kind])
            self.sent[kind] += 1
        except OSError:
            self.send_errors += 1  # nobody listening yet: the packet is lost, as on a link
        if self._pcap is not None:
            if t_unix <= self._record_until:
                self._pcap.write(t_unix, kind, payload)
            else:
                self._pcap.close()
                self._pcap = None

    def close(self) -> None:
        if self._pcap is not None:
            self._pcap.close()
            self._pcap = None
        self._sock.close()


class Vlp32cSim:
    """One simulated VLP-32C (see the module doc)."""

    def __init__(
        self,
        lidar,
        scene,
        sender: VelodyneSender,
        origin_deg: tuple[float, float] = (0.0, 0.0),
        phase_unix: float = 0.0,
    ) -> None:
        self.lidar, self.scene, self.sender = lidar, scene, sender
        self.stream = lidar.params.stream(phase_unix)
        self.origin_deg = origin_deg
        self.clock_offset_s = 0.0  # added to the sensor's own time (a clock jump: faults)
        self._last_position_s: int | None = None
        self.last_firings = None
        self.last_range_m: np.ndarray | None = None
        self.last_kind: np.ndarray | None = None

    def tick(
        self,
        now_unix: float,
        position_m: np.ndarray,
        attitude,
        objects=(),
        distances: DistanceHook | None = None,
    ) -> int:
        """Cast and send what the sensor fired up to ``now_unix``; the number of data packets."""
        whole = math.floor(now_unix)
        if whole != self._last_position_s:
            self._last_position_s = whole
            lat, lon = self.origin_deg
            packet = position_packet_for(now_unix, lat, lon, clock_offset_s=self.clock_offset_s)
            self.sender.send("position", packet, now_unix)
        f = self.stream.due(now_unix)
        if f is None:
            return 0
        d, o = f.rays_sensor()
        r, kind = self.lidar.cast_rays(
            self.scene, position_m, attitude, d.reshape(-1, 3), o.reshape(-1, 3), objects
        )
        r = r.reshape(f.laser_cdeg.shape)
        self.last_firings, self.last_range_m = f, r
        self.last_kind = kind.reshape(f.laser_cdeg.shape)
        if distances is not None:
            r = distances(r)
        if self.clock_offset_s:
            f.toh_us = np.mod(f.toh_us + round(self.clock_offset_s * 1e6), 3_600_000_000)
        for payload in self.stream.encode(f, r):
            self.sender.send("data", payload, now_unix)
        return f.packets

    def close(self) -> None:
        self.sender.close()


def dust_ranges(
    rng: np.random.Generator, range_m: np.ndarray, n_mean: int, return_mode: str
) -> np.ndarray:
    """Dust thrown up by the drum: some rays within 10 m meet a dust cloud on
    their way, at a random point of the ray. Strongest return: the dust's
    return replaces the surface's; last return: the surface still comes back
    last (no dust); dual: (last = the surface, strongest = the dust)."""
    r = np.asarray(range_m, dtype=float)
    flat = r.reshape(-1)
    near = np.flatnonzero(np.isfinite(flat) & (flat > 1.0) & (flat < 10.0))
    n = min(int(rng.poisson(n_mean)), len(near))
    dusty = flat.copy()
    if n:
        idx = rng.choice(near, n, replace=False)
        dusty[idx] *= rng.uniform(0.15, 0.95, n)
    dusty = dusty.reshape(r.shape)
    if return_mode == "last":
        return r
    if return_mode == "dual":
        return np.stack([r, dusty], axis=-1)
    return dusty

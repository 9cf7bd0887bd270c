"""The mapper's LiDAR input: decoded frames from the sensor's packets, on the poses' clock.

The mapping drive leaves the LiDAR's own bytes (a PCAP recording, or UDP
datagrams live); the package that owns the wire format decodes them
(sensing/velodyne/, through velodyne-decoder) into frames of returns in the
sensor frame, each return with its own firing time. This module only puts
those times on the clock the poses are stamped with and keeps the input's
counters (packets, dropped, frames) for the mapper's summary.

The time: a VLP-32C stamps its packets in microseconds past the hour,
synchronised to the GNSS receiver's PPS, and the fused poses are stamped in
Unix seconds. The hour comes from a reference time (the poses'), so a
recording is placed on the poses' time line whatever the capturing
computer's clock said; a frame whose time cannot be placed within the
poses is counted and left out by the mapper, never guessed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

HOUR_S = 3600.0


@dataclass
class MapFrame:
    """One LiDAR frame for the mapper: returns in the sensor frame, each with its time."""

    t_s: np.ndarray  # (N,) firing time of each return, on the poses' clock (Unix s)
    points_sensor_m: np.ndarray  # (N, 3) float64

    @property
    def span_s(self) -> tuple[float, float]:
        return float(self.t_s.min()), float(self.t_s.max())


@dataclass
class InputCounters:
    """What came in: for the mapper's output and the bench's summary."""

    packets: int = 0
    dropped: int = 0  # packets the decoder refused (bad size, garbage, out of order)
    frames: int = 0
    returns: int = 0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "packets": self.packets,
            "dropped": self.dropped,
            "frames": self.frames,
            "returns": self.returns,
            **self.extra,
        }


def on_hour_of(seconds_past_hour: float, reference_s: float) -> float:
    """Unix seconds of a time given past the hour, in the hour that puts it nearest
    ``reference_s`` (a recording's times are within minutes of its poses')."""
    base = np.floor(reference_s / HOUR_S) * HOUR_S + seconds_past_hour
    return float(base + HOUR_S * np.round((reference_s - base) / HOUR_S))


def map_frames(
    decoded: Iterable[tuple[float, float, np.ndarray]],
    reference_s: float | Callable[[], float],
    counters: InputCounters,
) -> Iterator[MapFrame]:
    """Decoded frames (host stamp, device seconds past the hour, velodyne-decoder's
    points: x, y, z, intensity, time relative to the stamp, ...) as MapFrames."""
    for _host_s, device_s, pts in decoded:
        if len(pts) == 0:
            continue
        ref = reference_s() if callable(reference_s) else reference_s
        t_frame = on_hour_of(device_s, ref)
        counters.frames += 1
        counters.returns += len(pts)
        yield MapFrame(t_frame + pts[:, 4].astype(np.float64), pts[:, :3].astype(np.float64))


def _decode_stub(stamped: Iterable[tuple[float, bytes]], counters: InputCounters):
    """TEMPORARY until the lidar package's reader is merged."""
    import velodyne_decoder as vd

    dec = vd.StreamDecoder(vd.Config(model=vd.Model.VLP32C))
    for stamp, data in stamped:
        counters.packets += 1
        if len(data) != vd.PACKET_SIZE:
            counters.dropped += 1
            continue
        r = dec.decode(stamp, data)
        if r is not None:
            yield r[0].host, r[0].device, r[1]
    r = dec.finish()
    if r is not None:
        yield r[0].host, r[0].device, r[1]


def pcap_frames(path, reference_s, counters: InputCounters) -> Iterator[MapFrame]:
    """The frames of a PCAP recording (the batch mapper)."""
    from velodyne_decoder.util import iter_pcap

    return map_frames(_decode_stub(iter_pcap(str(path)), counters), reference_s, counters)


def udp_frames(sock, reference_s, counters: InputCounters, stop) -> Iterator[MapFrame]:
    """TEMPORARY: the frames of live UDP datagrams until ``stop`` is set."""

    sock.settimeout(0.2)

    def datagrams():
        import time

        while not stop.is_set():
            try:
                data = sock.recv(2048)
            except TimeoutError:
                continue
            yield time.time(), data

    return map_frames(_decode_stub(datagrams(), counters), reference_s, counters)

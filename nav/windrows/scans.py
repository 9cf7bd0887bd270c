"""The mapper's LiDAR input: frames decoded from the sensor's packets, each return timed.

The mapping drive leaves the LiDAR's own bytes: a PCAP recording, or UDP
datagrams live. Both are read as the same items (capture time, port kind,
payload) and go through the same decoder (sensing/velodyne/: velodyne-decoder,
with the model and rotation speed from the packets and the bad ones counted
and dropped); this module only turns the decoder's frames into what the
mapper uses, every return with its own firing time on the poses' clock (UTC:
the VLP-32C's clock follows the GNSS receiver's PPS, its position packets give
the hour), and keeps the input's counters (packets, dropped, frames) for the
mapper's summary. A frame whose time is unknown (no PPS lock and the
sensor's clock not yet trusted) is counted and left out, never guessed.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class MapFrame:
    """One LiDAR frame for the mapper: returns in the sensor frame, each with its time."""

    t_s: np.ndarray  # (N,) firing time of each return, UTC (Unix s)
    points_sensor_m: np.ndarray  # (N, 3) float64

    @property
    def span_s(self) -> tuple[float, float]:
        return float(self.t_s.min()), float(self.t_s.max())


class PacketInput:
    """Packets -> MapFrames through the LiDAR's decoder, with its counters."""

    def __init__(self) -> None:
        from sensing.velodyne.decoder import Vlp32cDecoder

        self.decoder = Vlp32cDecoder()
        self.untimed = 0  # frames without a known time
        self.empty = 0
        self.returns = 0  # in the frames given out

    def frames(self, items: Iterable[tuple[float, str, bytes]]) -> Iterator[MapFrame]:
        """The frames of these items (capture time, "data" | "position", payload);
        the last, partial turn at the end."""
        for received, kind, payload in items:
            frame = self.decoder.feed(kind, payload, received)
            if frame is not None:
                out = self._map_frame(frame)
                if out is not None:
                    yield out
        last = self.decoder.finish()
        if last is not None:
            out = self._map_frame(last)
            if out is not None:
                yield out

    def _map_frame(self, frame) -> MapFrame | None:
        if not len(frame.points_sensor_m):
            self.empty += 1
            return None
        if not np.isfinite(frame.t_unix):
            self.untimed += 1
            return None
        self.returns += len(frame.points_sensor_m)
        return MapFrame(frame.t_unix + frame.time_s, frame.points_sensor_m)

    def counters(self) -> dict:
        """packets, dropped (and why), frames, the frames left out; model, rpm, clock."""
        return {
            **self.decoder.status(),
            "returns": self.returns,
            "frames_untimed": self.untimed,
            "frames_empty": self.empty,
        }


def pcap_frames(path: str | Path, source: PacketInput) -> Iterator[MapFrame]:
    """The frames of a PCAP recording (the batch mapper)."""
    from sensing.velodyne.io import pcap_packets

    return source.frames(pcap_packets(path))


def udp_frames(udp, source: PacketInput, stop: threading.Event) -> Iterator[MapFrame]:
    """The frames of live datagrams (sensing.velodyne.io.UdpPackets) until ``stop``."""

    def items():
        while not stop.is_set():
            yield from udp.recv(0.2)
        yield from udp.recv(0.0)  # what is left in the buffers

    return source.frames(items())

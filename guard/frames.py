"""The guard's LiDAR input: the VLP-32C's packets, decoded and judged frame by frame.

A reader thread (``judge_frames``) receives the sensor's UDP packets (data and
position ports, sensing/velodyne/io.py), decodes them with velodyne-decoder
(sensing/velodyne/decoder.py: bad packets counted and dropped, the capture
time from the packets' timestamps and the position packet's hour) and hands
each frame to ``GuardNode.on_stamped_frame`` (a frame whose capture time is
no number, lies in the future beyond ``guard.clock_tolerance_s`` or is
already older than ``guard.frame_timeout_s`` is a bad frame: counted, not
judged), then writes the frame's row to the log (guard/log.py) with the
input's counters and the sensor clock's estimate. Whatever ends the thread
latches FAULT.

``judge_pcap`` runs the same decoder and node over a recording, offline, at
the recording's own times: one row per frame, as the live log.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from guard.log import write_row
from guard.node import GuardNode, Motion
from sensing.velodyne.decoder import LidarFrame, Vlp32cDecoder
from sensing.velodyne.io import UdpPackets, pcap_packets

STATUS_EVERY_S = 10.0  # the input's counters on stderr this often


@dataclass(frozen=True)
class LidarInput:
    """Where the packets come from: the sensor's host and ports ([sensors.lidar])."""

    host: str
    data_port: int
    position_port: int

    @classmethod
    def from_config(cls, config, data_port: int | None = None) -> LidarInput:
        w = config.sensors.lidar
        return cls(w.host, data_port or w.data_port, w.position_port)


def _judge(
    node: GuardNode,
    decoder: Vlp32cDecoder,
    frame: LidarFrame,
    log,
    wall_s: float,
    mono_s: float,
    recording=None,
) -> None:
    pts = frame.points_sensor_m
    judged = None
    try:
        judged = node.on_stamped_frame(frame.counter, frame.t_unix, pts, wall_s, mono_s)
    finally:
        if recording is not None:  # a refused or failed frame too: replay pairs them in order
            recording.judged(node, frame, wall_s, mono_s, judged)
    if judged is None:
        if node.bad_frames % 50 == 1:
            print(
                f"guard: LiDAR frame {frame.counter}: bad capture time {frame.t_unix!r} "
                f"({node.bad_frames} so far): not judged",
                file=sys.stderr,
                flush=True,
            )
        return
    fv, dt = judged
    if log is not None:
        with node.lock:
            measured = (node.measured.linear_mps, node.measured.angular_radps)
        memory = len(node.memory.xy_m) if node.memory is not None else 0
        write_row(
            log, wall_s, frame.t_unix, frame.counter, fv, dt, decoder.status(), memory, measured
        )


def _read(
    node: GuardNode,
    source: LidarInput,
    log,
    stop: threading.Event,
    t0: float,
    decoder: Vlp32cDecoder,
    ready,
    recording=None,
) -> None:
    with UdpPackets(source.host, source.data_port, source.position_port) as udp:
        if ready is not None:
            ready(udp.ports)
        next_status = time.monotonic() + STATUS_EVERY_S
        while not stop.is_set():
            for received, kind, payload in udp.recv(0.2):
                if recording is not None:
                    recording.packet(received, kind, payload)
                frame = decoder.feed(kind, payload, received)
                if frame is not None:
                    wall, mono = time.time(), time.monotonic() - t0
                    _judge(node, decoder, frame, log, wall, mono, recording)
            if time.monotonic() >= next_status:
                next_status += STATUS_EVERY_S
                print(f"guard: LiDAR input {decoder.status()}", file=sys.stderr, flush=True)


def judge_frames(
    node: GuardNode,
    source: LidarInput,
    log,
    stop: threading.Event,
    t0: float,
    decoder: Vlp32cDecoder | None = None,
    ready: Callable[[dict[str, int]], None] | None = None,
    recording=None,
) -> None:
    """The reader thread: whatever ends it (an error, or the end of its loop
    while the guard runs) latches FAULT. ``decoder`` (the caller's, to read its
    counters; else a new one); ``ready`` gets the bound ports."""
    try:
        _read(node, source, log, stop, t0, decoder or Vlp32cDecoder(), ready, recording)
    except BaseException as err:  # noqa: BLE001 - whatever it is, the judge is gone
        node.fail(f"LiDAR reader: {err!r}")
        print(f"guard: the LiDAR reader died: {err!r}: FAULT", file=sys.stderr, flush=True)
        return
    if not stop.is_set():
        node.fail("LiDAR reader ended")


def judge_packets(
    node: GuardNode, packets: Iterable[tuple[float, str, bytes]], speed_mps: float, log
) -> Vlp32cDecoder:
    """A recording's packets judged offline at its own times (the capture
    time of each frame's last packet is "now"), the machine taken as going
    straight at ``speed_mps`` (commanded and measured). The recording's last,
    partial turn is not judged (it is no whole frame)."""
    decoder = Vlp32cDecoder()
    first: float | None = None

    def judge(frame: LidarFrame) -> None:
        nonlocal first
        now = frame.received_unix
        first = now if first is None else first
        mono = now - first
        with node.lock:
            node.commanded = Motion(speed_mps, 0.0, mono)
            node.measured = Motion(speed_mps, 0.0, mono)
        _judge(node, decoder, frame, log, now, mono)

    for received, kind, payload in packets:
        frame = decoder.feed(kind, payload, received)
        if frame is not None:
            judge(frame)
    return decoder


def judge_pcap(node: GuardNode, path: str, speed_mps: float, log, config) -> Vlp32cDecoder:
    """``judge_packets`` over a PCAP file (the ports from ``[sensors.lidar]``)."""
    w = config.sensors.lidar
    return judge_packets(node, pcap_packets(path, w.data_port, w.position_port), speed_mps, log)

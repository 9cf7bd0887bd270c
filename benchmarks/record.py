"""What recording costs the guard at the VLP-32C's full rate (`turner perf record`).

The guard's packets of benchmarks/guard.py (the bench's VLP-32C, 600 rpm, a full
frame under a hall's roof) are played at the sensor's own rate, one frame's packets
every 100 ms, through what `turner guard` does per frame (the decoder, then
``GuardNode.on_frame``), frame by frame interleaved: A without recording, B with the
guard's recording (guard/recording.py: every packet, the verdict, the field, the
point cloud every 5th frame) to an MCAP in a temporary folder. So a busy neighbour
shows in both. Reports the guard's time per frame (wall and this thread's CPU, p50,
p99, max) in A and B, B's p99 over A's, and the recorder thread's CPU time as a
share of one core while recording at the full rate (its CPU seconds over the
seconds of the B frames), with the file's size per minute.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks.guard import T0_UNIX, _stats, frame_packets


def measure(frames: int = 200, period_s: float = 0.1) -> dict[str, object]:
    """``frames`` frames (half with recording), one every ``period_s``."""
    from dbc.contract import MCU_STATUS_ID
    from guard.node import GuardNode
    from guard.recording import GuardRecording
    from record.writer import Recorder
    from sensing.velodyne.decoder import Vlp32cDecoder
    from siteconf.config import SiteConfig

    if frames < 10:
        raise ValueError(f"frames must be >= 10, got {frames}")
    cfg = SiteConfig()
    ticks = frame_packets(frames + 2, "strongest", cfg)
    node = GuardNode(cfg)
    node.on_can(MCU_STATUS_ID, b"", 0.0)
    decoder = Vlp32cDecoder()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="turner-perf-record-") as tmp:
        path = Path(tmp) / "guard.mcap"
        recorder = Recorder(path, "guard")
        recording = GuardRecording(recorder, node.params)
        wall: dict[str, list[float]] = {"A": [], "B": []}
        cpu: dict[str, list[float]] = {"A": [], "B": []}
        packets = 0
        b_frames = 0
        next_t = time.perf_counter()
        for i, items in enumerate(ticks):
            rec = i % 2 == 1  # A B A B ...
            t_rx = T0_UNIX + 0.1 * i + 0.001
            t0, c0 = time.perf_counter(), time.thread_time()
            done = None
            for kind, payload in items:
                if rec:
                    recording.packet(t_rx, kind, payload)
                got = decoder.feed(kind, payload, t_rx)
                done = got if got is not None else done
            if done is not None:
                judged = node.on_frame(done.counter, done.points_sensor_m, 0.1 * i)
                if rec:
                    recording.judged(node, done, t_rx, 0.1 * i, judged)
            dt, dc = time.perf_counter() - t0, time.thread_time() - c0
            packets += len(items)
            if done is not None and i >= 2:
                wall["B" if rec else "A"].append(dt * 1e3)
                cpu["B" if rec else "A"].append(dc * 1e3)
                b_frames += rec
            next_t += period_s
            time.sleep(max(0.0, next_t - time.perf_counter()))
        recording.flush()
        time.sleep(0.3)  # the writer thread's last drain
        recorder.close()
        size = path.stat().st_size
        recorder_cpu_s = recorder.cpu_s
    a, b = _stats(wall["A"]), _stats(wall["B"])
    recorded_s = b_frames * period_s
    return {
        "benchmark": "record",
        "what": "guard per frame from VLP-32C packets at 10 Hz, A without, B with recording",
        "frames": len(wall["A"]) + len(wall["B"]),
        "packets_per_frame": round(packets / len(ticks), 1),
        "without_recording": a,
        "with_recording": b,
        "without_recording_cpu": _stats(cpu["A"]),
        "with_recording_cpu": _stats(cpu["B"]),
        "p99_ratio": round(b["p99_ms"] / a["p99_ms"], 3),
        "recorder_cpu_s": round(recorder_cpu_s, 3),
        "recorded_s": round(recorded_s, 2),
        "recorder_core_share": round(recorder_cpu_s / recorded_s, 4),
        "mcap_bytes": size,
        "mcap_mb_per_minute": round(size / 1e6 / (recorded_s / 60.0), 2),
        "messages": dict(recorder.counts),
        "load_average": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    }

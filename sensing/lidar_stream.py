"""The LiDAR frame stream: what the guard reads from its sensor's TCP port.

Per frame a header ``<4sIdI`` (b"TLF1", frame counter, capture time as Unix
seconds, number of returns) and the returns as float32 x, y, z in the
*sensor frame*, as a sensor's driver delivers them. The simulated LiDAR
(sim/guard_scene.py ``FrameServer``) writes it; the guard (guard/frames.py)
and `turner doctor` read it.
"""

from __future__ import annotations

import struct

import numpy as np

FRAME_MAGIC = b"TLF1"
FRAME_HEADER = struct.Struct("<4sIdI")


def encode_frame(counter: int, t_unix: float, points_sensor_m: np.ndarray) -> bytes:
    """One frame as it goes on the stream (the counter wraps at 32 bits)."""
    data = np.ascontiguousarray(points_sensor_m, dtype="<f4").tobytes()
    header = FRAME_HEADER.pack(FRAME_MAGIC, counter & 0xFFFFFFFF, t_unix, len(points_sensor_m))
    return header + data


def read_frame(sock_file) -> tuple[int, float, np.ndarray] | None:
    """One frame from the stream (None at its end); a bad header raises ValueError."""
    header = sock_file.read(FRAME_HEADER.size)
    if len(header) < FRAME_HEADER.size:
        return None
    magic, counter, t_unix, n = FRAME_HEADER.unpack(header)
    if magic != FRAME_MAGIC or n > 10_000_000:
        raise ValueError(f"not a LiDAR frame (magic {magic!r}, {n} returns)")
    body = sock_file.read(12 * n)
    if len(body) < 12 * n:
        return None
    return counter, t_unix, np.frombuffer(body, dtype="<f4").reshape(n, 3).astype(np.float64)

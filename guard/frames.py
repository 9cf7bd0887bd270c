"""The guard's LiDAR input: frames off the sensor's TCP stream, judged as they arrive.

A reader thread (``judge_frames``) connects to the stream
(sensing/lidar_stream.py's format), hands each frame to
``GuardNode.on_stamped_frame`` (a frame whose capture time is no number, lies
in the future beyond ``guard.clock_tolerance_s`` or is already older than
``guard.frame_timeout_s`` is a bad frame: counted, not judged) and writes the
frame's row to the log (guard/log.py). Whatever ends the thread latches FAULT.
"""

from __future__ import annotations

import socket
import sys
import threading
import time

from guard.log import write_row
from guard.node import GuardNode
from sensing.lidar_stream import read_frame


def _read(node: GuardNode, host: str, port: int, log, stop: threading.Event, t0: float) -> None:
    while not stop.is_set():
        try:
            sock = socket.create_connection((host, port), timeout=2.0)
        except OSError:
            stop.wait(0.2)
            continue
        sock.settimeout(None)
        with sock, sock.makefile("rb") as f:
            while not stop.is_set():
                try:
                    got = read_frame(f)
                except (OSError, ValueError) as err:
                    print(f"guard: LiDAR stream: {err}", file=sys.stderr, flush=True)
                    break
                if got is None:
                    break
                counter, t_unix, pts = got
                judged = node.on_stamped_frame(
                    counter, t_unix, pts, time.time(), time.monotonic() - t0
                )
                if judged is None:
                    if node.bad_frames % 50 == 1:
                        print(
                            f"guard: LiDAR frame {counter}: bad capture time {t_unix!r} "
                            f"({node.bad_frames} so far): not judged",
                            file=sys.stderr,
                            flush=True,
                        )
                    continue
                fv, dt = judged
                if log is not None:
                    write_row(log, time.time(), t_unix, counter, fv, dt)


def judge_frames(
    node: GuardNode, host: str, port: int, log, stop: threading.Event, t0: float
) -> None:
    """The reader thread: whatever ends it (an error, or the end of its loop
    while the guard runs) latches FAULT."""
    try:
        _read(node, host, port, log, stop, t0)
    except BaseException as err:  # noqa: BLE001 - whatever it is, the judge is gone
        node.fail(f"LiDAR reader: {err!r}")
        print(f"guard: the LiDAR reader died: {err!r}: FAULT", file=sys.stderr, flush=True)
        return
    if not stop.is_set():
        node.fail("LiDAR reader ended")

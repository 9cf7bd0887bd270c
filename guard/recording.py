"""The guard's recording (``turner guard --record DIR``, or ``[record] dir``): to
DIR/guard.mcap (record/).

Raw: the VLP-32C's data and position packets as they came off the sockets (their
receive time is this computer's wall clock, as the decoder takes it) and the CAN
frames the guard read (MCU_Status, PLC_DriveCommand). Derived, per judged frame:
the verdict with what it was judged on (the frame's judge time on both clocks and
the commanded and measured motion: what replay, guard/replay.py, needs to judge it
again), the protective and warning fields and the nearest object as a
``foxglove.SceneUpdate`` and the frame, every ``stride``-th return, as a
``foxglove.PointCloud``. The messages are built on the recorder's thread, not in
the guard's cycle.
"""

from __future__ import annotations

import base64
import math
import time
from typing import Any

import numpy as np

from record import channels as ch
from record.raw import can_frame, sensor_bytes
from record.schemas.foxglove import stamp
from record.writer import Recorder

SENSOR_FRAME = "vlp32c"
BODY_FRAME = "base_link"
BATCH = 50  # data packets a message (a third of a frame)
POINT_STRIDE = 8  # every 8th return: ~7 000 points a frame, the scene still plain
POINT_FRAMES = 5  # every 5th frame's cloud (2 Hz at 600 rpm): a view, not a record


class GuardRecording:
    """Writes the guard's channels to a ``Recorder`` (see the module doc)."""

    def __init__(self, recorder: Recorder, params: Any, stride: int = POINT_STRIDE) -> None:
        self.recorder = recorder
        self.params = params  # FieldParams: the field's width and front
        self.stride = stride
        self.frames = 0
        self._batch: list[tuple[float, bytes]] = []

    def packet(self, received_unix: float, kind: str, payload: bytes) -> None:
        """A datagram as received: position packets one by one, data packets in runs of
        up to ``BATCH`` (written when full and before each verdict)."""
        if kind != "data":
            mono = time.monotonic()
            msg = lambda: sensor_bytes(payload, received_unix, mono)  # noqa: E731
            self.recorder.write(ch.GUARD_VLP_POSITION, msg, received_unix)
            return
        self._batch.append((received_unix, payload))
        if len(self._batch) >= BATCH:
            self.flush()

    def flush(self) -> None:
        """The data packets received so far, as one message."""
        if not self._batch:
            return
        batch, self._batch = self._batch, []

        def message() -> dict[str, Any]:
            packets = [
                {"receive_unix_s": t, "data": base64.b64encode(p).decode("ascii")} for t, p in batch
            ]
            return {"receive_unix_s": batch[0][0], "packets": packets}

        self.recorder.write(ch.GUARD_VLP_DATA, message, batch[0][0])

    def can(self, frame_id: int, data: bytes, wall_s: float, mono_s: float) -> None:
        d = bytes(data)

        def message() -> dict[str, Any]:
            return {**can_frame("can0", frame_id, d, wall_s, wall_s, False, mono_s)}

        self.recorder.write(ch.GUARD_CAN, message, wall_s)

    def judged(self, node: Any, frame: Any, wall_s: float, mono_s: float, judged: Any) -> None:
        """A frame off the stream and what became of it (``judged``: None when refused)."""
        self.frames += 1
        self.flush()  # the packets of this frame before its verdict
        motion = node.last_motion if judged is not None else None
        fv = judged[0] if judged is not None else None
        verdict = verdict_message(frame.counter, frame.t_unix, wall_s, mono_s, motion, fv)
        self.recorder.write(ch.GUARD_VERDICT, verdict, wall_s)
        if fv is not None:
            self.recorder.write(
                ch.GUARD_FIELD, lambda: field_scene(fv, self.params, wall_s), wall_s
            )
        if self.frames % POINT_FRAMES == 1:
            pts = frame.points_sensor_m[:: self.stride]
            self.recorder.write(ch.GUARD_POINTS, lambda: point_cloud(pts, wall_s), wall_s)


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def verdict_message(
    counter: int, t_unix: float, wall_s: float, mono_s: float, motion: Any, fv: Any
) -> dict[str, Any]:
    """The GuardVerdict message: the verdict and, for replay, its inputs."""
    msg: dict[str, Any] = {
        "unix_s": wall_s,
        "mono_s": mono_s,
        "frame": counter,
        "capture_unix_s": _num(t_unix),
        "judged": fv is not None,
    }
    if motion is not None:
        msg["motion"] = [[m.linear_mps, m.angular_radps, m.received_s] for m in motion]
    if fv is not None:
        msg.update(
            verdict=fv.verdict.name,
            stop=fv.verdict.name in ("PROTECTIVE_STOP", "FAULT"),
            nearest_m=_num(fv.object_distance_m),
            protective_m=fv.protective_length_m,
            warning_m=fv.warning_length_m,
            curvature_1pm=fv.curvature_1pm,
            object_cells=fv.object_cells,
            remembered_cells=fv.remembered_cells,
            points=fv.returns,
            field_returns=fv.field_returns,
        )
        xy = np.asarray(fv.objects_xy_m).reshape(-1, 2)
        if len(xy):
            i = int(np.argmin(np.hypot(xy[:, 0], xy[:, 1])))
            msg["nearest_xy_m"] = [float(xy[i, 0]), float(xy[i, 1])]
    else:
        msg["stop"] = False
    return msg


def _arc(k: float, x0: float, length: float, offset: float, n: int = 24) -> list[dict]:
    """Points along the path of curvature ``k`` from the front, ``offset`` to its left."""
    out = []
    for i in range(n + 1):
        s = length * i / n
        if abs(k) < 1e-6:
            x, y, h = x0 + s, 0.0, 0.0
        else:
            h = k * s
            x, y = x0 + math.sin(h) / k, (1 - math.cos(h)) / k
        out.append({"x": x - offset * math.sin(h), "y": y + offset * math.cos(h), "z": 0.05})
    return out


def _outline(k: float, x0: float, length: float, half: float) -> list[dict]:
    left = _arc(k, x0, length, half)
    right = _arc(k, x0, length, -half)
    return [*left, *reversed(right), left[0]]


def field_scene(fv: Any, p: Any, wall_s: float) -> dict[str, Any]:
    """The protective (red) and warning (yellow) fields and the nearest object."""
    ts = stamp(wall_s)
    ident = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"w": 1.0}}
    k = fv.curvature_1pm
    lines = [
        {
            "type": 0,
            "pose": ident,
            "thickness": 0.05,
            "scale_invariant": False,
            "color": color,
            "points": _outline(k, p.front_x_m, length, p.half_width_m),
        }
        for length, color in (
            (fv.warning_length_m, {"r": 1.0, "g": 0.8, "b": 0.0, "a": 1.0}),
            (fv.protective_length_m, {"r": 1.0, "g": 0.0, "b": 0.0, "a": 1.0}),
        )
    ]
    cubes = []
    xy = np.asarray(fv.objects_xy_m).reshape(-1, 2)
    for x, y in xy[:50]:
        pose = {"position": {"x": float(x), "y": float(y), "z": 0.5}, "orientation": {"w": 1.0}}
        size = {"x": p.cell_m, "y": p.cell_across_m, "z": 1.0}
        cubes.append(
            {"pose": pose, "size": size, "color": {"r": 1.0, "g": 0.2, "b": 0.2, "a": 0.8}}
        )
    entity = {
        "timestamp": ts,
        "frame_id": BODY_FRAME,
        "id": "protective_field",
        "lifetime": {"sec": 0, "nsec": 300_000_000},
        "frame_locked": True,
        "lines": lines,
        "cubes": cubes,
    }
    return {"deletions": [], "entities": [entity]}


def point_cloud(points_sensor_m: np.ndarray, wall_s: float) -> dict[str, Any]:
    """Returns (sensor frame) as a PointCloud of float32 x, y, z."""
    pts = np.asarray(points_sensor_m, dtype=np.float32).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    return {
        "timestamp": stamp(wall_s),
        "frame_id": SENSOR_FRAME,
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"w": 1.0}},
        "point_stride": 12,
        "fields": [{"name": n, "offset": 4 * i, "type": 7} for i, n in enumerate("xyz")],
        "data": base64.b64encode(pts.tobytes()).decode("ascii"),
    }

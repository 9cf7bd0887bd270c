"""The guard's state between frames: CAN in, LiDAR frames in, the verdict out.

``GuardNode`` takes the commanded and measured motion off the bus
(PLC_DriveCommand, MCU_Status), judges each LiDAR frame with
safety/protective_field.py's pure ``judge`` (sensor frame -> body frame with
the ``[lidar]`` mount; the field's length from the larger of the two speeds,
its curvature from the command, the blind-zone memory moved by the measured
motion) and gives the cycle's Guard_Status (guard/status.py), FAULT when the
latest frame is late or the judging path has died. The caller hands in every
time, so the same class runs in the process (guard/cycle.py), in tests and in
the benchmark.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from dbc.contract import DRIVE_COMMAND, MCU_STATUS
from guard.field import field_params
from guard.status import StatusSender

# Sensor-frame returns within this (each coordinate) are cut in their own
# float type: its rounding (under 1 mm here) stays well inside the crop's pad.
CROP_RANGE_M = 1000.0


@dataclass
class Motion:
    linear_mps: float = 0.0
    angular_radps: float = 0.0
    received_s: float | None = None


class GuardNode:
    """The guard's state between frames; the caller hands in every time."""

    def __init__(self, config) -> None:
        from dbc import load_database
        from safety.protective_field import NO_OBJECT_M, ObjectMemory
        from sensing.lidar_mount import Mount

        self.config = config
        self.params = field_params(config)
        self.mount = Mount.from_config(config.lidar)
        self._to_body = self.mount.rotation  # sensor -> body (scipy builds it in 0.2 ms: once)
        self._rotation = self._to_body.as_matrix()
        self._lever_arm_m = np.asarray(self.mount.lever_arm_m)
        db = load_database()
        self.status = StatusSender(db)  # Guard_Status: the DBC's layout, E2E, bench faults
        self.mcu = db.get_message_by_name(MCU_STATUS)
        self.drive = db.get_message_by_name(DRIVE_COMMAND)
        self.memory = ObjectMemory()
        self.commanded = Motion()
        self.measured = Motion()
        self.last_motion: tuple[Motion, Motion] | None = None
        self.lock = threading.Lock()
        self.verdict = None  # latest FieldVerdict
        self.frame_counter = 0  # frames judged (Guard_Status.FrameCounter)
        self.failed: str | None = None  # why the judging path died (latched FAULT)
        self.bad_frames = 0  # frames refused for their capture time
        self.frame_s: float | None = None  # when the latest frame was judged
        self.detect_s = 0.0
        self._last_frame_s: float | None = None
        self.faults: dict[str, float] = {}  # kind -> until (monotonic)
        self.no_object_m = NO_OBJECT_M

    # -- CAN in --------------------------------------------------------------------
    def on_can(self, frame_id: int, data: bytes, now_s: float) -> None:
        from safety.e2e import check_frame

        b = self.config.machine.track_gauge_m
        for msg, target in ((self.mcu, self.measured), (self.drive, self.commanded)):
            if frame_id != msg.frame_id:
                continue
            if len(data) != msg.length or check_frame(frame_id, msg.length, data) is not None:
                return
            v = msg.decode(bytes(data), decode_choices=False)
            left = v.get("LeftTrackSpeed", v.get("LeftTrackSetpoint"))
            right = v.get("RightTrackSpeed", v.get("RightTrackSetpoint"))
            with self.lock:
                target.linear_mps = 0.5 * (left + right)
                target.angular_radps = (right - left) / b
                target.received_s = now_s

    def _motion(self, now_s: float) -> tuple[float, float, float, float]:
        """(speed for the length, V and omega for the curvature, V and omega
        that move the memory)."""
        timeout = self.config.guard.timeout_s
        with self.lock:
            cmd, meas = self.commanded, self.measured
            # What this frame is judged on, copied (on_can changes them in place): the
            # recording keeps it so a replay judges the frame on the same motion.
            self.last_motion = (
                Motion(cmd.linear_mps, cmd.angular_radps, cmd.received_s),
                Motion(meas.linear_mps, meas.angular_radps, meas.received_s),
            )
            cmd_ok = cmd.received_s is not None and now_s - cmd.received_s < timeout
            meas_ok = meas.received_s is not None and now_s - meas.received_s < timeout
            if not (cmd_ok or meas_ok):
                v_max = self.config.limits.drum_off.max_linear_mps
                return v_max, 0.0, 0.0, 0.0, 0.0
            speed = max(
                abs(cmd.linear_mps) if cmd_ok else 0.0, abs(meas.linear_mps) if meas_ok else 0.0
            )
            src = cmd if cmd_ok else meas
            mv = meas if meas_ok else cmd
            return speed, src.linear_mps, src.angular_radps, mv.linear_mps, mv.angular_radps

    # -- LiDAR in ----------------------------------------------------------------
    def capture_time_s(self, t_unix: float, wall_s: float, mono_s: float) -> float | None:
        """The frame's capture on the monotonic clock (its age counts from its
        capture, not from its arrival), or None for a bad stamp: no number, in
        the future beyond ``guard.clock_tolerance_s``, or older than
        ``guard.frame_timeout_s`` (such a frame could never be fresh)."""
        g = self.config.guard
        age = wall_s - t_unix
        if not math.isfinite(age) or age < -g.clock_tolerance_s or age > g.frame_timeout_s:
            return None
        return mono_s - max(age, 0.0)

    def on_stamped_frame(
        self, counter: int, t_unix: float, points_sensor_m: np.ndarray, wall_s: float, mono_s: float
    ):
        """A frame off the stream: judged when its stamp is good, else counted
        and dropped (None). Any error judging it latches FAULT and is raised."""
        if self.failed is not None:
            return None
        at = self.capture_time_s(t_unix, wall_s, mono_s)
        if at is None:
            self.bad_frames += 1
            return None
        try:
            return self.on_frame(counter, points_sensor_m, at)
        except Exception as err:
            self.fail(f"judging LiDAR frame {counter}: {err!r}")
            raise

    def fail(self, why: str) -> None:
        """The judging path died: FAULT on the bus from now on (until restart)."""
        with self.lock:
            if self.failed is None:
                self.failed = why

    def on_frame(self, counter: int, points_sensor_m: np.ndarray, now_s: float):
        from safety.protective_field import (
            curvature_1pm,
            judge_returns,
            region_box_m,
            warning_length_m,
        )

        if not math.isfinite(now_s):
            raise ValueError(f"LiDAR frame {counter}: its time is no number ({now_s!r})")
        t0 = time.perf_counter()
        speed, v, w, mv, mw = self._motion(now_s)
        if self._last_frame_s is not None:
            self.memory.move(mv, mw, now_s - self._last_frame_s)
        self._last_frame_s = now_s
        # The length from the larger speed, the curvature from the command.
        scale = speed / abs(v) if abs(v) > 1e-6 else 0.0
        linear = speed if abs(v) <= 1e-6 else math.copysign(speed, v)
        angular = w * scale if scale else 0.0
        p = self.params
        k = curvature_1pm(linear, angular, p)
        box = region_box_m(k, warning_length_m(linear, p) + p.lookahead_m, p)
        fv = judge_returns(
            self.crop(points_sensor_m, box),
            linear,
            angular,
            p,
            self.memory,
            now_s,
            self.config.guard.memory_s,
        )
        dt = time.perf_counter() - t0
        with self.lock:
            self.verdict, self.frame_s, self.detect_s = fv, now_s, dt
            self.frame_counter += 1
        return fv, dt

    def crop(self, points_sensor_m: np.ndarray, box: tuple[float, float, float, float]):
        """The frame (sensor frame, the ``[lidar]`` mount) cut to the body-frame
        ``box`` (safety.protective_field.region_box_m) before the transform:
        each return's body x and y in the frame's own float type picks the few
        in the box (with the box's pad for its rounding), and only those go to
        the body frame, by the mount's own transform (the same numbers as
        transforming the whole frame). A frame of another shape or type, or
        with a coordinate beyond ``CROP_RANGE_M`` (the rounding's bound), goes
        to the body frame whole."""
        from safety.protective_field import FrameReturns, crop

        pts = np.asarray(points_sensor_m)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.dtype not in (np.float32, np.float64):
            return crop(self.to_body(pts), box)
        if len(pts) == 0:
            return FrameReturns(0, 0, np.empty((0, 3)))
        x_lo, x_hi, y_lo, y_hi = box
        lx, ly, _ = self.mount.lever_arm_m
        flat = pts.reshape(-1)
        if flat.min() >= -CROP_RANGE_M and flat.max() <= CROP_RANGE_M:
            # Every coordinate a number within range (the usual frame): every
            # row finite; y for all, x only for those within y's bounds.
            finite = len(pts)
            cols = np.ascontiguousarray(pts.T)  # x, y, z: contiguous rows
            by = self._rotated(cols, 1)
            idx = np.flatnonzero((by >= y_lo - ly) & (by <= y_hi - ly))
            b = self._rotated(cols[:, idx], 0)
        elif np.fmin.reduce(flat) >= -CROP_RANGE_M and np.fmax.reduce(flat) <= CROP_RANGE_M:
            # Rows with a coordinate no number among numbers within range.
            cols = np.ascontiguousarray(pts.T)
            bx, by = self._rotated(cols, 0), self._rotated(cols, 1)
            # A row with any coordinate no number has bx + by no number (NaN * 0 is NaN).
            finite = int(np.count_nonzero(np.isfinite(bx + by)))
            idx = np.flatnonzero((by >= y_lo - ly) & (by <= y_hi - ly))
            b = bx[idx]
        else:
            return crop(self.to_body(pts), box)  # huge, infinite or no number at all
        idx = idx[(b >= x_lo - lx) & (b <= x_hi - lx)]
        near = crop(self.to_body(pts[idx]), box)
        return FrameReturns(len(points_sensor_m), finite, near.points_body_m)

    def to_body(self, points_sensor_m: np.ndarray) -> np.ndarray:
        """The mount's sensor -> body (sensing.lidar_mount.Mount.to_body: the
        same rotation, built once)."""
        return self._to_body.apply(points_sensor_m) + self._lever_arm_m

    def _rotated(self, cols: np.ndarray, axis: int) -> np.ndarray:
        """Body ``axis`` (0: x, 1: y) of the sensor-frame columns, without the
        lever arm, in their float type. Terms whose factor is 0 are left out,
        but every column is in x or y, so a coordinate that is no number
        still makes one of them no number."""
        r = self._rotation
        used = [j for j in range(3) if r[axis, j] != 0.0]
        if axis == 0:  # a column in neither row goes into x with its 0
            used += [j for j in range(3) if r[0, j] == 0.0 and r[1, j] == 0.0]
        if used == [axis] and r[axis, axis] == 1.0:
            return cols[axis]
        out = cols[used[0]] * cols.dtype.type(r[axis, used[0]])
        for j in used[1:]:
            out += cols[j] * cols.dtype.type(r[axis, j])
        return out

    # -- CAN out ---------------------------------------------------------------------
    def status_frame(self, now_s: float) -> bytes | None:
        """Guard_Status for this cycle (None while ``silent``)."""
        from safety.protective_field import Verdict

        if self.faults.get("silent", -1.0) > now_s:
            return None
        with self.lock:
            fv, frame_s, counter, dt = self.verdict, self.frame_s, self.frame_counter, self.detect_s
            failed = self.failed is not None
        # Written so that a time that is no number is late too.
        late = frame_s is None or not (now_s - frame_s <= self.config.guard.frame_timeout_s)
        state = Verdict.FAULT if failed or late or fv is None else fv.verdict
        return self.status.frame(state, fv, counter, dt, self.no_object_m, self.faults, now_s)

    def control(self, line: str, now_s: float) -> str:
        parts = line.split()
        if len(parts) == 2 and parts[0] in ("silent", "crc", "freeze"):
            try:
                seconds = float(parts[1])
            except ValueError:
                return f"ERR {line}: expected seconds"
            self.faults[parts[0]] = now_s + seconds
            return f"OK {parts[0]} {seconds:g} s"
        return f"ERR unknown command {line!r} (silent S, crc S, freeze S)"

"""`turner guard`: the protective field guard as its own process (issue 15).

LiDAR frames in (a TCP stream, sim/guard_scene.py's format), the verdict
out on CAN as Guard_Status (E2E Profile 11, 50 ms cycle), like a safety
laser scanner's OSSD. The decision is safety/protective_field.py's (pure);
this module only wires it:

* frames are read and judged as they arrive (a reader thread): sensor frame
  -> body frame with the ``[lidar]`` mount, the field's length from the
  larger of the commanded speed (PLC_DriveCommand) and the measured one
  (MCU_Status), its curvature from the command, the blind-zone memory moved
  by the measured motion. With no valid speed for ``guard.timeout_s`` the
  field is sized for the fastest the limits allow;
* every cycle the latest verdict goes out; a LiDAR frame captured longer
  than ``guard.frame_timeout_s`` ago (or none yet) makes it FAULT. A frame
  whose capture time is no number, lies in the future (beyond
  ``guard.clock_tolerance_s``) or is already older than the timeout is a bad
  frame: not judged, so the timeout runs on from the last good one;
* any error on the judging path (a frame that cannot be judged, the reader
  thread ended) latches FAULT: the sender never goes on sending the last
  verdict of a judge that no longer judges (``GuardNode.fail``; the main loop
  watches the reader thread). FrameCounter counts the frames judged, so it
  advances exactly when a new frame was judged;
* ``--log FILE``: one CSV row per frame (verdict, distances, field, the
  detector's time);
* stdin takes fault lines for the bench (acknowledged on stdout):
  ``silent S`` (send nothing for S seconds), ``crc S`` (a wrong CRC),
  ``freeze S`` (the alive counter frozen).
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from dbc.contract import DRIVE_COMMAND, GUARD_STATUS, MCU_STATUS


def field_params(config):
    """The protective field from the configuration (one source for the guard
    and the bench): machine footprint, stop ramp, [guard], [lidar] mount."""
    from safety.protective_field import FieldParams
    from sensing.lidar_mount import Mount

    g, m = config.guard, config.machine
    front = 0.5 * m.length_m
    sx, sz, slope = lowest_beam(Mount.from_config(config.lidar), g)
    return FieldParams(
        reaction_time_s=g.reaction_time_s,
        decel_mps2=config.stop.decel_mps2,
        margin_m=g.margin_m,
        min_length_m=g.min_length_m,
        half_width_m=0.5 * m.outer_width_m + g.width_margin_m,
        front_x_m=front,
        warning_time_s=g.warning_time_s,
        warning_min_m=g.warning_min_m,
        min_object_height_m=g.min_object_height_m,
        min_points=g.min_points,
        sensor_x_m=sx,
        sensor_z_m=sz,
        beam_down_slope=slope,
        sensor_y_m=config.lidar.lever_arm_y_m,
        min_range_m=g.min_range_m,
        blocked_share=g.blocked_share,
    )


def lowest_beam(mount, guard) -> tuple[float, float, float]:
    """The sensor's origin (body x, z) and how fast its lowest beam straight
    ahead drops per metre (from the mount and ``guard.lidar_fov_down_deg``)."""
    el = math.radians(guard.lidar_fov_down_deg)
    d = mount.rotation.apply([math.cos(el), 0.0, math.sin(el)])
    lx, _, lz = mount.lever_arm_m
    if d[0] <= 1e-6 or d[2] >= -1e-6:
        raise ValueError("the LiDAR's lowest beam does not look down ahead: no protective field")
    return float(lx), float(lz), float(-d[2] / d[0])


@dataclass
class Motion:
    linear_mps: float = 0.0
    angular_radps: float = 0.0
    received_s: float | None = None


class GuardNode:
    """The guard's state between frames; the caller hands in every time."""

    def __init__(self, config) -> None:
        from dbc import e2e_profile, load_database
        from safety.e2e import E2ESender
        from safety.protective_field import NO_OBJECT_M, ObjectMemory

        self.config = config
        self.params = field_params(config)
        db = load_database()
        self.msg = db.get_message_by_name(GUARD_STATUS)
        profile = e2e_profile(self.msg)
        self.sender = E2ESender(profile["data_id"], profile["ext_bit"])
        self.mcu = db.get_message_by_name(MCU_STATUS)
        self.drive = db.get_message_by_name(DRIVE_COMMAND)
        self.memory = ObjectMemory()
        self.commanded = Motion()
        self.measured = Motion()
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
        from safety.protective_field import judge
        from sensing.lidar_mount import Mount

        if not math.isfinite(now_s):
            raise ValueError(f"LiDAR frame {counter}: its time is no number ({now_s!r})")
        t0 = time.perf_counter()
        speed, v, w, mv, mw = self._motion(now_s)
        if self._last_frame_s is not None:
            self.memory.move(mv, mw, now_s - self._last_frame_s)
        self._last_frame_s = now_s
        body = Mount.from_config(self.config.lidar).to_body(points_sensor_m)
        # The length from the larger speed, the curvature from the command.
        scale = speed / abs(v) if abs(v) > 1e-6 else 0.0
        fv = judge(
            body,
            speed if abs(v) <= 1e-6 else math.copysign(speed, v),
            w * scale if scale else 0.0,
            self.params,
            self.memory,
            now_s,
            self.config.guard.memory_s,
        )
        dt = time.perf_counter() - t0
        with self.lock:
            self.verdict, self.frame_s, self.detect_s = fv, now_s, dt
            self.frame_counter += 1
        return fv, dt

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
        values = {
            "E2E_CRC": 0, "E2E_Counter": 0, "E2E_DataIDNibble": 0, "E2E_CounterExt": 0,
            "GuardState": int(state), "Reserved": 0,
            "ObjectDistance": min(fv.object_distance_m, 40.95) if fv else self.no_object_m,
            "FieldLength": min(fv.protective_length_m, 12.75) if fv else 0.0,
            "DetectTime": min(dt, 0.1275), "FrameCounter": counter % 4096,
        }  # fmt: skip
        data = bytearray(self.sender.protect(self.msg.encode(values, strict=False)))
        if self.faults.get("freeze", -1.0) > now_s:
            if getattr(self, "_frozen", None) is None:
                self._frozen = bytes(data)
            data = bytearray(self._frozen)
        else:
            self._frozen = None
        if self.faults.get("crc", -1.0) > now_s:
            data[0] ^= 0x5A
        return bytes(data)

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


# -- the process ---------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="turner TOML configuration")
    parser.add_argument("--can-interface", help="python-can interface (default: config / env)")
    parser.add_argument("--can-channel", help="python-can channel (default: config / env)")
    parser.add_argument("--lidar", required=True, metavar="tcp://127.0.0.1:PORT", help="frames")
    parser.add_argument("--log", metavar="FILE", help="CSV, one row per LiDAR frame")


def _reader(node: GuardNode, host: str, port: int, log, stop: threading.Event, t0: float) -> None:
    from sim.guard_scene import read_frame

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
                    log.write(
                        f"{time.time():.3f},{t_unix:.3f},{counter},{fv.verdict.name},"
                        f"{fv.object_distance_m:.3f},{fv.protective_length_m:.3f},"
                        f"{fv.warning_length_m:.3f},{fv.curvature_1pm:.4f},{fv.object_cells},"
                        f"{fv.remembered_cells},{fv.returns},{dt * 1e3:.2f}\n"
                    )


def _judge_frames(
    node: GuardNode, host: str, port: int, log, stop: threading.Event, t0: float
) -> None:
    """The reader thread: whatever ends it (an error, or the end of its loop
    while the guard runs) latches FAULT."""
    try:
        _reader(node, host, port, log, stop, t0)
    except BaseException as err:  # noqa: BLE001 - whatever it is, the judge is gone
        node.fail(f"LiDAR reader: {err!r}")
        print(f"guard: the LiDAR reader died: {err!r}: FAULT", file=sys.stderr, flush=True)
        return
    if not stop.is_set():
        node.fail("LiDAR reader ended")


def run(args: argparse.Namespace) -> int:
    import can

    from dbc import cycle_time_s
    from plc.config import ConfigError, load_config
    from sim.mcu_sim import close_bus, open_bus, serve_console, start_stdin_reader

    try:
        config = load_config(args.config)
    except ConfigError as err:
        print(f"guard: {err}", file=sys.stderr)
        return 2
    target = args.lidar.removeprefix("tcp://").rstrip("/")
    host, _, port_text = target.rpartition(":")
    if host not in ("127.0.0.1", "localhost") or not port_text.isdigit():
        print(f"guard: --lidar: expected tcp://127.0.0.1:PORT, got {args.lidar!r}", file=sys.stderr)
        return 2
    try:
        bus = open_bus(args, config.can)
    except Exception as err:  # python-can raises many kinds; all mean "no bus"
        print(f"guard: cannot open CAN bus: {err}", file=sys.stderr)
        return 1
    from dbc import load_database

    db = load_database()
    bus.set_filters(
        [
            {"can_id": db.get_message_by_name(n).frame_id, "can_mask": 0x7FF, "extended": False}
            for n in (MCU_STATUS, DRIVE_COMMAND)
        ]
    )
    node = GuardNode(config)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    log = open(args.log, "w", buffering=1) if args.log else None  # noqa: SIM115
    if log is not None:
        log.write(
            "t_unix,capture_unix,frame,verdict,object_distance_m,protective_m,warning_m,"
            "curvature_1pm,object_cells,remembered_cells,returns,detect_ms\n"
        )
    t0 = time.monotonic()
    reader = threading.Thread(
        target=_judge_frames,
        args=(node, host, int(port_text), log, stop, t0),
        name="guard-lidar-reader",
        daemon=True,
    )
    reader.start()
    console = start_stdin_reader()
    period = cycle_time_s(GUARD_STATUS)
    next_s = 0.0
    rc = 0
    from gateway.sd_notify import Notifier, Watchdog

    notifier = Notifier()  # systemd: READY now, WATCHDOG=1 from the cycle (no-ops outside it)
    watchdog = Watchdog(notifier)
    notifier.ready("guard cycling")
    print(f"READY guard, field {node.params}", flush=True)
    try:
        while not stop.is_set():
            now = time.monotonic() - t0
            serve_console(console, node.control, now, stop)
            if not reader.is_alive() and not stop.is_set():
                node.fail("LiDAR reader thread not running")  # a watch on top of its own
            if now >= next_s:
                data = node.status_frame(now)
                if data is not None:
                    bus.send(
                        can.Message(
                            arbitration_id=node.msg.frame_id, data=data, is_extended_id=False
                        )
                    )
                watchdog.beat(data is not None)  # a silent or stalled cycle: no ping
                next_s += period
                if next_s <= now:
                    next_s = now + period
            wait = max(0.0, min(next_s - (time.monotonic() - t0), 0.02))
            msg = bus.recv(wait)
            for _ in range(500):  # bounded: a flood cannot starve the cycle
                if msg is None:
                    break
                if not msg.is_extended_id and not msg.is_error_frame:
                    node.on_can(msg.arbitration_id, msg.data, time.monotonic() - t0)
                msg = bus.recv(0)
    except Exception as err:  # the bus went away
        print(f"guard: CAN bus lost: {err!r}", file=sys.stderr)
        rc = 1
    finally:
        stop.set()
        close_bus(bus)
        if log is not None:
            log.close()
    print("STOPPED", flush=True)
    return rc

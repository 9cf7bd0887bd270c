"""The live VLP-32C for the protective field guard, on the bench.

The windrow bench's LiDAR (sim/lidar.py: the plant's meshes in one
raycasting scene, the VLP-32C's beams, the sensor's mount and tilt from
``[lidar]``) cast at 10 Hz from the machine's *true* pose, with moving
objects and dust, and sent as the sensor's own UDP packets (sim/velodyne.py):

* ``GuardScript``: what moves in the scene, scripted against the machine's
  true pose so each scenario meets the machine where it means to:
  ``person`` (a person walks in from the side and stands in the path while
  the machine turns a windrow), ``loader`` (a wheel loader crosses the road
  during the approach and stops across it), ``hidden`` (a person lies on the
  ground just beyond the far end of the windrow being turned, behind its
  cap) and ``none`` (scenario 3 as it is: ground, windrows, dust).
* dust: a few dozen rays per frame within 10 m meet dust on their way
  (``DUST_RETURNS``), as a turned windrow throws up: in strongest return the
  dust's return replaces the surface's, in dual return it comes as the
  strongest beside the surface's last (sim/velodyne.py ``dust_ranges``).
* the packets: VLP-32C data packets to ``[sensors.lidar]`` host:data_port and a
  position packet ($GPRMC, PPS locked) a second to its position_port, in the
  configured return mode; ``--lidar-pcap`` records them (from the script's
  object, or the start) for ``--lidar-pcap-s`` seconds.
* ``lidar person`` (mcu-sim's console): a person steps in front of the machine
  now, as the ``person`` script does 6 s into a windrow; ``lidar clear``: the
  objects walk on, 10 m out of the way, seen all the way (a person who vanished
  next to the machine would be one the guard still assumes in its blind zone),
  and leave the yard; the operator may then reset and arm again.
* fault lines (mcu-sim's console, ``GuardLidar.control``) for S seconds, in
  the wire's own terms: ``lidar nan-stamp S`` (the sensor's clock jumps
  ``CLOCK_JUMP_S`` ahead: its timestamps make no sense against the receiver's
  clock), ``lidar nan-points S`` (every distance 0: no return at all, a blind
  sensor), ``lidar dirty-window S`` (every return ``DIRTY_RANGE_M`` in front
  of the window: mud on it).
* ``objects.csv``: per frame the true distance from the machine's footprint
  (``machine.length_m`` x ``machine.outer_width_m``, centred on the drum) to
  each object's (shapely), the scenario's ``min_object_distance_m``.

It runs as a thread of ``turner mcu-sim`` (``--lidar-port``), because that
process holds the plant's true state; the guard itself is its own process
(`turner guard`) and sees only the frames and the CAN bus.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.lidar import Lidar, MovingObject, Scene, Vlp32cParams, box_mesh, pose_on_ground
from sim.velodyne import VelodyneSender, Vlp32cSim, dust_ranges

DUST_RETURNS = 40  # mean stray returns per frame
SCRIPTS = ("none", "person", "loader", "hidden")
HIDDEN_BEYOND_M = 3.0  # the lying person, beyond the tip of the windrow's base
DIRTY_RANGE_M = 0.05  # mud on the window: returns this far from the sensor
CLOCK_JUMP_S = 1200.0  # the sensor's clock leaps 20 minutes ahead
SCENE_FAULTS = ("nan-stamp", "nan-points", "dirty-window")

PERSON_STANDING = box_mesh(0.35, 0.5, 1.75)
PERSON_LYING = box_mesh(1.8, 0.5, 0.3)
WHEEL_LOADER = box_mesh(6.5, 2.5, 3.0)


def machine_footprint(x_m: float, y_m: float, yaw_rad: float, length_m: float, width_m: float):
    import shapely

    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    hl, hw = 0.5 * length_m, 0.5 * width_m
    corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
    return shapely.Polygon([(x_m + c * a - s * b, y_m + s * a + c * b) for a, b in corners])


def object_outline(ob: MovingObject):
    import shapely

    return shapely.MultiPoint(ob.world().vertices[:, :2]).convex_hull


@dataclass
class _Mover:
    name: str
    mesh: object
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    stop_after_s: float = math.inf  # moving time, then standing
    moving_s: float = 0.0
    leaving: bool = False  # gone from the scene once its walk ends (``lidar clear``)


@dataclass
class GuardScript:
    """Objects of one scenario, placed when the machine's true pose triggers them."""

    kind: str
    plant: object
    front_x_m: float = 2.5
    movers: list[_Mover] = field(default_factory=list)
    triggered_s: float | None = None
    _start_xy: tuple[float, float] | None = None
    _on_windrow_since: float | None = None
    log: list[str] = field(default_factory=list)
    _footprints: list | None = None

    def __post_init__(self) -> None:
        if self.kind not in SCRIPTS:
            raise ValueError(f"guard script: expected one of {', '.join(SCRIPTS)}, got {self.kind}")

    def _windrow_under(self, x_m: float, y_m: float):
        import shapely

        if self._footprints is None:  # once: each is a simplified polygon
            self._footprints = [(w, w.footprint()) for w in self.plant.windrows]
        p = shapely.Point(x_m, y_m)
        for w, fp in self._footprints:
            if fp.contains(p):
                return w
        return None

    def step(self, t_s: float, x_m: float, y_m: float, yaw_rad: float, dt_s: float) -> None:
        for m in self.movers:
            if m.moving_s < m.stop_after_s:
                m.x_m += m.vx_mps * dt_s
                m.y_m += m.vy_mps * dt_s
                m.moving_s += dt_s
        self.movers = [m for m in self.movers if not (m.leaving and m.moving_s >= m.stop_after_s)]
        if self.triggered_s is not None or self.kind == "none":
            return
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        if self._start_xy is None:
            self._start_xy = (x_m, y_m)
        on = self._windrow_under(x_m, y_m)
        if on is None:
            self._on_windrow_since = None
        elif self._on_windrow_since is None:
            self._on_windrow_since = t_s
        if self.kind == "loader":
            travelled = math.hypot(x_m - self._start_xy[0], y_m - self._start_xy[1])
            if on is None and travelled >= 3.0:
                # 9 m ahead of the front, coming from 9 m to the left, 1.5 m/s,
                # stops across the road (its centre on the path) for good.
                ahead, side, speed = self.front_x_m + 9.0, 9.0, 1.5
                px, py = x_m + c * ahead - s * side, y_m + s * ahead + c * side
                self.movers.append(
                    _Mover(
                        "wheel_loader", WHEEL_LOADER, px, py, yaw_rad - math.pi / 2,
                        vx_mps=s * speed, vy_mps=-c * speed, stop_after_s=side / speed,
                    )
                )  # fmt: skip
                self._fire(t_s, "wheel loader crossing the road ahead")
        elif self.kind == "person" and on is not None and t_s - self._on_windrow_since >= 6.0:
            self.person_steps_in(t_s, x_m, y_m, yaw_rad)
        elif self.kind == "hidden" and on is not None:
            tips = on.tips_m()
            ahead = [tp for tp in tips if (tp[0] - x_m) * c + (tp[1] - y_m) * s > 0]
            tip = max(ahead, key=lambda tp: math.hypot(tp[0] - x_m, tp[1] - y_m))
            px, py = tip[0] + HIDDEN_BEYOND_M * c, tip[1] + HIDDEN_BEYOND_M * s  # lying across
            self.movers.append(_Mover("person_lying", PERSON_LYING, px, py, yaw_rad + math.pi / 2))
            self._fire(t_s, "person lying hidden behind the windrow's end")

    def person_steps_in(
        self, t_s: float, x_m: float, y_m: float, yaw_rad: float, ahead_m: float = 6.0
    ) -> None:
        """A person walks in from the side (5 m, 1 m/s) and stands in the path,
        ``ahead_m`` before the machine's front."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        ahead, side, speed = self.front_x_m + ahead_m, 5.0, 1.0
        px, py = x_m + c * ahead + s * side, y_m + s * ahead - c * side
        self.movers.append(
            _Mover(
                "person", PERSON_STANDING, px, py, yaw_rad + math.pi / 2,
                vx_mps=-s * speed, vy_mps=c * speed, stop_after_s=side / speed,
            )
        )  # fmt: skip
        self._fire(t_s, "person steps in front of the machine")

    def _fire(self, t_s: float, what: str) -> None:
        self.triggered_s = t_s
        self.log.append(what)

    def objects(self) -> list[MovingObject]:
        out = []
        for m in self.movers:
            z = float(self.plant.surface_height_m(np.array([m.x_m]), np.array([m.y_m]))[0])
            out.append(MovingObject(m.mesh, m.x_m, m.y_m, z, m.yaw_rad, m.name))
        return out


def dust(rng: np.random.Generator, points_sensor_m: np.ndarray, n_mean: int = DUST_RETURNS):
    """Dust thrown up by the drum: some returns within 10 m come back early,
    from a random point of their ray in the air (so above whatever surface
    the ray would have hit), as a dust cloud's returns do."""
    pts = np.array(points_sensor_m, dtype=float)
    r = np.linalg.norm(pts, axis=1)
    near = np.flatnonzero((r > 1.0) & (r < 10.0))
    n = min(int(rng.poisson(n_mean)), len(near))
    if n:
        idx = rng.choice(near, n, replace=False)
        pts[idx] *= rng.uniform(0.15, 0.95, n)[:, None]
    return pts


class GuardLidar:
    """The 10 Hz loop: pose -> objects -> the firings cast + dust -> packets + objects.csv."""

    def __init__(
        self,
        plant,
        script: GuardScript,
        lidar: Lidar,
        pose: Callable[[], tuple[float, float, float]],
        sender: VelodyneSender,
        objects_log: Path | None,
        machine,
        rate_hz: float = 10.0,
        seed: int = 0,
        origin_deg: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.plant, self.script, self.lidar, self.pose = plant, script, lidar, pose
        self.sender, self.machine, self.period_s = sender, machine, 1.0 / rate_hz
        self._rng = np.random.default_rng(seed + 15)
        self._stop = threading.Event()
        self._log = open(objects_log, "w", buffering=1) if objects_log else None  # noqa: SIM115
        if self._log:
            self._log.write("t_unix,t_s,x_m,y_m,yaw_rad,object,ox_m,oy_m,distance_m\n")
        self.frames = 0
        self.faults: dict[str, float] = {}  # kind -> until (time.monotonic())
        self.scene = Scene(plant)  # the BVH, once (1-2 s)
        self.origin_deg = origin_deg
        self.sensor: Vlp32cSim | None = None
        self._thread = threading.Thread(target=self._loop, name="guard-lidar", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _loop(self) -> None:
        start = t0 = time.monotonic()
        wall0 = time.time()
        # The head passes the frames' cut 2 ms before each tick: a frame leaves whole.
        self.sensor = Vlp32cSim(
            self.lidar, self.scene, self.sender, self.origin_deg, phase_unix=wall0 - 0.002
        )
        k = 0
        while not self._stop.is_set():
            due = t0 + k * self.period_s
            wait = due - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                break
            if time.monotonic() - due > 1.0:  # a long stall: restart the schedule
                t0, k = time.monotonic(), 0
            k += 1
            # Scene time never restarts (the scripts' triggers count on it).
            self.frame(time.monotonic() - start, time.time())

    def frame(self, t_s: float, t_unix: float) -> int:
        """One tick: the data packets sent."""
        if self.sensor is None:
            self.sensor = Vlp32cSim(
                self.lidar, self.scene, self.sender, self.origin_deg, phase_unix=t_unix - 0.002
            )
        x, y, yaw = self.pose()
        self.script.step(t_s, x, y, yaw, self.period_s)
        objects = self.script.objects()
        if self.script.triggered_s is not None or self.script.kind == "none":
            self.sender.start_recording(t_unix)
        position, attitude = pose_on_ground(
            self.plant, x, y, yaw, self.machine.length_m, self.machine.track_gauge_m
        )
        mode = self.lidar.params.return_mode
        now = time.monotonic()
        on = {kind for kind, until in self.faults.items() if until > now}
        self.sensor.clock_offset_s = CLOCK_JUMP_S if "nan-stamp" in on else 0.0

        def distances(r: np.ndarray) -> np.ndarray:
            return self._misbehave(dust_ranges(self._rng, r, DUST_RETURNS, mode), on)

        sent = self.sensor.tick(t_unix, position, attitude, objects, distances)
        if self.sensor.last_kind is not None:
            self.last_kind = self.sensor.last_kind  # what each ray hit (tests, diagnosis)
        self.frames += 1
        if self._log is not None:
            fp = machine_footprint(x, y, yaw, self.machine.length_m, self.machine.outer_width_m)
            rows = [(ob.name, ob.x_m, ob.y_m, fp.distance(object_outline(ob))) for ob in objects]
            for name, ox, oy, dist in rows or [("", math.nan, math.nan, math.inf)]:
                self._log.write(
                    f"{t_unix:.3f},{t_s:.3f},{x:.3f},{y:.3f},{yaw:.4f},{name},"
                    f"{ox:.3f},{oy:.3f},{dist:.3f}\n"
                )
        return sent

    @staticmethod
    def _misbehave(range_m: np.ndarray, on: set[str]) -> np.ndarray:
        """The distances as a faulty sensor sends them (``control``)."""
        if "nan-points" in on:
            return np.full_like(range_m, math.nan)  # 0 on the wire: no return
        if "dirty-window" in on:
            return np.full_like(range_m, DIRTY_RANGE_M)
        return range_m

    def control(self, line: str, now_s: float) -> str | None:
        """``lidar KIND SECONDS`` (KIND one of SCENE_FAULTS), or None when the
        line is not for the LiDAR."""
        words = line.split()
        if not words or words[0] != "lidar":
            return None
        if words[1:] == ["clear"]:  # the objects walk on, out of the machine's way
            for m in self.script.movers:
                speed = math.hypot(m.vx_mps, m.vy_mps)
                if speed == 0.0:  # one that never moved goes off to its left
                    m.vx_mps, m.vy_mps = -math.sin(m.yaw_rad), math.cos(m.yaw_rad)
                m.moving_s, m.stop_after_s, m.leaving = 0.0, 10.0 / max(speed, 1.0), True
            return f"OK lidar clear: {len(self.script.movers)} objects walk out of the way"
        if words[1:2] == ["person"] and len(words) <= 3:  # a person steps in front now
            try:
                ahead = float(words[2]) if len(words) == 3 else 6.0
            except ValueError:
                ahead = math.nan
            if not (math.isfinite(ahead) and 0.0 < ahead <= 40.0):
                return "ERR usage: lidar person [AHEAD_M] (0 < AHEAD_M <= 40, default 6)"
            x, y, yaw = self.pose()
            self.script.person_steps_in(now_s, x, y, yaw, ahead)
            return f"OK lidar person: steps in front of the machine, {ahead:g} m ahead"
        kind = words[1] if len(words) == 3 else ""
        try:
            seconds = float(words[2]) if len(words) == 3 else math.nan
        except ValueError:
            seconds = math.nan
        if kind not in SCENE_FAULTS or not (math.isfinite(seconds) and seconds > 0):
            return f"ERR usage: lidar {'|'.join(SCENE_FAULTS)} SECONDS (finite, > 0)"
        self.faults[kind] = time.monotonic() + seconds
        return f"OK lidar {kind} {seconds:g} s"

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        skipped = self.sensor.stream.skipped_turns if self.sensor is not None else 0
        print(
            f"LIDAR sent {self.sender.sent} packets ({self.sender.send_errors} errors), "
            f"{self.frames} ticks, {skipped} turns skipped (the simulator behind)",
            flush=True,
        )
        self.sender.close()
        if self._log:
            self._log.close()


# -- the mcu-sim hook ---------------------------------------------------------------------


def _origin_deg(args: Any) -> tuple[float, float]:
    """The bench site's latitude and longitude (the position packets' RMC)."""
    lat, lon, *_ = (float(v) for v in str(args.gnss_origin).split(","))
    return lat, lon


def start(args: Any, config, pose: Callable[[], tuple[float, float, float]]):
    """The loop for `turner mcu-sim --lidar-port`, or None without it; ``args``:
    sim.mcu_sim.McuSimSettings (its lidar_* fields). The packets go to
    ``[sensors.lidar]`` host and ports (``--lidar-port`` other than 0: that data port)."""
    if args.lidar_port is None:
        return None
    from sensing.lidar_mount import Mount
    from sim.plants import generate

    wire = config.sensors.lidar
    layout, _, seed = args.lidar_plant.partition(":")
    plant = generate(int(seed or 1), layout)
    script = GuardScript(args.lidar_script, plant, front_x_m=0.5 * config.machine.length_m)
    rate_hz = 1.0 / config.guard.frame_period_s
    params = Vlp32cParams(rpm=60.0 * rate_hz, return_mode=wire.return_mode)
    lidar = Lidar(params=params, mount=Mount.from_config(config.lidar), seed=plant.seed + 7)
    data_port = args.lidar_port or wire.data_port
    sender = VelodyneSender(
        wire.host, data_port, wire.position_port, args.lidar_pcap, args.lidar_pcap_s
    )
    loop = GuardLidar(
        plant,
        script,
        lidar,
        pose,
        sender,
        Path(args.lidar_objects_log) if args.lidar_objects_log else None,
        config.machine,
        rate_hz=rate_hz,
        seed=plant.seed,
        origin_deg=_origin_deg(args),
    )
    loop.start()
    print(
        f"LIDAR VLP-32C packets to udp://{wire.host}:{data_port} (position "
        f"{wire.position_port}, {wire.return_mode}, {params.rpm:g} rpm; script {script.kind})",
        flush=True,
    )
    return loop

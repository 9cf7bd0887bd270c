"""Closed-loop navigation: sensors -> EKF -> path tracker -> (V, omega) to the PLC over OPC-UA.

The nav process of the design, as ``turner nav --follow PLAN``:

* Sensor input and fusion (nav/fusion.py): IMU_Motion, IMU_Attitude,
  MCU_Encoders and MCU_Status (the drum's speed) from the CAN bus (a
  listener: it never sends; the hub filters the four IDs for it), GNSS NMEA
  from the receiver's TCP port into a local ENU frame with a configurable
  origin, all applied to ``PoseEkf`` in time order.
* A control loop (50 Hz; 20 Hz for the MPC) steps the controller (nav.controller:
  ``PathTracker`` by default, ``MpcTracker`` with ``controller = "mpc"`` in the plan
  or ``--controller mpc``) on the pose brought forward to
  now and hands (V, omega, drum) to ``NavClient``, which sends it whole with
  its sequence number. Cross-track error is printed every second and logged per tick.

The antennas' mounting (lever arm forward, left, up; heading baseline offset)
and the filter's noise model come from ``--sensors FILE`` (its ``[mounting]``
and ``[filter]`` tables, as the bench writes them), else sensing/sensor_specs.py's
turner mounting and the correlated (datasheet) error model.

Phases: wait for a fix and a heading (the filter initialises from them),
settle at standstill (the gyro bias is learned; meanwhile the operator arms
and the PLC reaches AUTO), then follow: ``SCRIPT START unix_s=...`` is printed
at that instant (the bench runner aligns its time axis on it, as for
``--script``). At the path's end the tracker holds zero; if the PLC leaves
AUTO while following (safe stop, disable, maintenance switch) navigation
stops following and commands zero: resuming is an operator act. While
following, the fix decides the speed (nav/fix_policy.py): RTK float or a large
filter sigma creeps, DGPS, autonomous or no fix stops and holds (the degraded
state a silent IMU uses), RTK fixed back resumes after a settle time.

The plan and the sensors file: nav/follow_plan.py; the process from start to
end: nav/follow_run.py; the log, afterwards: bench/analysis/follow.py.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path as FilePath
from typing import Any, TextIO

from nav.controller import CONTROLLER_RATE_HZ, CONTROLLERS, make_controller
from nav.fix_policy import FixPolicy, FixPolicyParams, SpeedLevel
from nav.follow_plan import FollowError, FollowPlan, SensorConfig
from nav.fusion import Inbox, SensorFusion
from nav.tracker import TrackerParams, TrackerState
from record.writer import FAILED_FLAG
from siteconf.config import DEFAULT_ORIGIN, Can, SiteConfig

LOG_COLUMNS = (
    "t_s",
    "unix_s",
    "phase",
    "x_m",
    "y_m",
    "yaw_rad",
    "sigma_xy_m",
    "speed_mps",
    "gyro_bias_radps",
    "speed_scale",
    "cross_track_m",
    "heading_error_rad",
    "s_m",
    "curvature_1pm",
    "linear_mps",
    "angular_radps",
    "drum",
    "tracker",
    "plc_mode",
    "fix",
    "p_xx_m2",
    "p_xy_m2",
    "p_yy_m2",
    "nis",
    "gst_sigma_m",
    "gnss_clock_offset_s",
    "gnss_clock_drift_ppm",
    "gnss_clock_trusted",
    "gnss_clock_jumps",
    "ntrip_rtcm_age_s",
    "nav_policy",  # the fix policy's level (nav/fix_policy.py): full, creep, stop
    "speed_cap_mps",  # the speed it allows now, ramped (empty: no cap)
    "imu_ok",  # an IMU sample within [sensors.imu] timeout_s
    "imu_clock_offset_s",  # the IMU's own clock against this computer's (Xbus)
    "imu_clock_drift_ppm",
    "imu_clock_jumps",
    "imu_clock_trusted",
)


# -- the follower ---------------------------------------------------------------------


@dataclass
class FollowSettings:
    plan: FollowPlan
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    gnss_host: str = "127.0.0.1"
    gnss_port: int = 0
    gnss_url: str = ""  # the receiver's pyserial URL or device; "": [sensors.gnss] port
    can_interface: str | None = None
    can_channel: str | None = None
    log_path: str | None = None
    settle_s: float = 2.0  # standstill before following: the gyro bias is learned
    init_timeout_s: float = 20.0  # no fix + heading within this: give up
    rate_hz: float | None = None  # None: the controller's own (CONTROLLER_RATE_HZ)
    quiet: bool = False
    tracker: TrackerParams = field(default_factory=TrackerParams)
    controller: str | None = None  # None: the plan's
    sensors: SensorConfig = field(default_factory=SensorConfig)
    compost_probe: bool = False  # read the compost probe on the bus, tag, forward
    compost_windrows: str | None = None  # detected windrows (GeoJSON) to name a reading's
    imu_port: str | None = None  # None: [sensors.imu] port
    imu_raw_log: str | None = None  # the Xbus bytes as they came off the port
    fix_policy: FixPolicyParams = field(default_factory=FixPolicyParams)  # speed by the fix
    record_path: str | None = None  # an MCAP of the sensors' bytes and every step (replay)
    record_setup: dict[str, str] = field(default_factory=dict)  # the files, for replay
    record_live_port: int | None = None  # the recording live over Foxglove's WebSocket

    def __post_init__(self) -> None:
        if self.controller is not None and self.controller not in CONTROLLERS:
            raise FollowError(
                f"--controller: expected one of {', '.join(CONTROLLERS)}, got {self.controller!r}"
            )
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise FollowError(f"--control-rate-hz: must be finite and > 0, got {self.rate_hz!r}")

    @property
    def controller_kind(self) -> str:
        return self.controller or self.plan.controller

    @property
    def control_rate_hz(self) -> float:
        return self.rate_hz or CONTROLLER_RATE_HZ[self.controller_kind]


class FollowLog:
    """CSV of every control tick (a ``--log`` file), flushed every second."""

    def __init__(self, path: str | None) -> None:
        self._file: TextIO | None = None
        if path:
            FilePath(path).parent.mkdir(parents=True, exist_ok=True)
            self._file = open(path, "w", newline="")  # noqa: SIM115
            self._csv = csv.writer(self._file)
            self._csv.writerow(LOG_COLUMNS)
        self._last_flush = time.monotonic()

    def write(self, row: tuple[object, ...]) -> None:
        if self._file is None:
            return
        self._csv.writerow(row)
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class Follower:
    """The control loop's state: phases, tracker, what was last commanded."""

    def __init__(self, settings: FollowSettings, config: SiteConfig, fusion: SensorFusion) -> None:
        self.settings = settings
        self._config = config
        self._use_plan(settings.plan)
        self.fusion = fusion
        self.phase = "wait_fix"  # wait_fix -> settle -> follow -> done | aborted
        self.start_unix: float | None = None
        self.start_requested = False
        self.plc_mode = ""
        self.seen_auto = False
        self.status = None
        self.command = (0.0, 0.0, False)
        self.reason = ""
        self.imu_clock: Any = None  # the Xbus reader's SensorClock, when the IMU has one
        self.recording: Any = None  # nav/recording.py's NavRecording, when recording
        # Degraded: the IMU is silent (no yaw rate to predict with). While following,
        # the machine is brought to a stop and held; once the IMU is back and the
        # machine stands, following resumes from where it stands.
        # The same degraded state stops and holds on a poor fix (nav/fix_policy.py:
        # DGPS or worse, no fix, a large sigma); RTK float creeps. Both ramp the
        # speed cap with the tracker's acceleration limits.
        self.degraded = ""
        self.degraded_events = 0
        self.fix_policy = FixPolicy(settings.fix_policy)
        self.speed_cap_mps = math.inf  # inf: no cap (full speed)
        self.max_abs_cross_track_m = 0.0
        self._sum_e2 = 0.0
        self._n_e = 0

    def _use_plan(self, plan: FollowPlan) -> None:
        config = self._config
        self.plan = plan
        self.tracker = make_controller(
            self.settings.controller_kind,
            plan.path,
            config.limits,
            config.machine.track_gauge_m,
            cruise_speed_mps=plan.speed_mps,
            tracker=self.settings.tracker,
        )
        # A route's drum stretches: the drum-on limits apply from each stretch's
        # start until the drum has ramped down after its end (the PLC keeps the
        # drum-on set while the drum turns), and the speed is planned for them.
        lim = config.limits
        ramp_down_m = lim.drum_on.max_linear_mps * lim.drum_speed_rps / lim.drum_decel_rps2
        self.drum_zones_s = tuple((a, b + 1.5 * ramp_down_m + 0.5) for a, b in plan.drum_s)
        if self.drum_zones_s:
            self.tracker.set_drum_zones(self.drum_zones_s)

    def load(self, plan: FollowPlan) -> None:
        """A new plan (the operator's job, nav/job.py): back to standing, not started;
        following it needs ``start_requested`` and the PLC in AUTO again."""
        self._use_plan(plan)
        self.phase = "settle" if self.fusion.ready else "wait_fix"
        self.start_unix = None
        self.start_requested = False
        self.seen_auto = False
        self.status = None
        self.command = (0.0, 0.0, False)
        self.reason = ""
        self.speed_cap_mps = math.inf
        self.max_abs_cross_track_m = 0.0
        self._sum_e2 = 0.0
        self._n_e = 0

    @property
    def rms_cross_track_m(self) -> float:
        return math.sqrt(self._sum_e2 / self._n_e) if self._n_e else 0.0

    def tick(self, now: float, dt_s: float) -> tuple[float, float, bool]:
        """One control step at unix time ``now``: the command to send."""
        f = self.fusion
        if self.phase == "wait_fix" and f.ready:
            self.phase = "settle"
            f.standstill_s = 0.0
        if self.phase == "settle" and self.start_requested and self.can_start(now):
            self.phase = "follow"
            self.start_unix = now
            self.tracker.reset()
        if self.plc_mode == "AUTO":
            self.seen_auto = True
        left_auto = self.seen_auto and self.plc_mode not in ("AUTO", "")
        if self.phase in ("wait_fix", "settle", "follow") and left_auto:
            # A safe stop, a fault, a disable: resuming is an operator act.
            self.reason = f"PLC left AUTO ({self.plc_mode}) while {self.phase.replace('_', ' ')}"
            self.phase = "aborted"
        if self.phase != "follow":
            self.command = (0.0, 0.0, False)
            if f.ready and self.start_unix is None:  # before the start: where it stands
                self.status = self.tracker_status(now)
            return self.command
        if self._degraded(now, dt_s):
            self.command = (0.0, 0.0, False)
            return self.command
        t = now - (self.start_unix or now)
        if self.plan.drum_s:  # a route: by where the machine is on it
            s = float(getattr(self.status, "s_m", 0.0))
            drum = self.plan.drum_at_s(s)
            limits_on = any(a <= s < b for a, b in self.drum_zones_s)
        else:
            drum = limits_on = self.plan.drum_at(t)
        if limits_on != self.tracker.drum_on:
            self.tracker.set_drum(limits_on)
        v, w, status = self.tracker.step(f.pose_at(now), dt_s)
        self.status = status
        cap = self.speed_cap_mps
        if v > cap:  # the fix policy's cap: the same curvature, slower
            w = w * cap / v
            v = cap
        if status.state in (TrackerState.FOLLOWING, TrackerState.STOPPING):
            e = abs(status.cross_track_m)
            self.max_abs_cross_track_m = max(self.max_abs_cross_track_m, e)
            self._sum_e2 += e * e
            self._n_e += 1
        if status.state == TrackerState.DONE:
            self.phase = "done"
        elif status.state == TrackerState.OFF_PATH:
            self.phase = "aborted"
            self.reason = f"off the path ({status.cross_track_m:+.3f} m)"
        self.command = (v, w, drum and self.phase == "follow")
        return self.command

    def _degraded(self, now: float, dt_s: float) -> bool:
        """The IMU-silence and fix policies (see ``degraded``): True while the command
        is a stop. A poor fix ramps the speed cap down first (the tracker steers
        meanwhile), then holds; a silent IMU stops at once (no yaw rate to steer on)."""
        f = self.fusion
        level = self._fix_level(now)
        self._ramp_speed_cap(dt_s)
        if f.imu_silent(now):
            if not self.degraded:
                self.degraded_events += 1
            self.degraded = "IMU silent: stopping"
            return True
        if level == SpeedLevel.STOP:
            if not self.degraded:
                self.degraded_events += 1
            holding = self.speed_cap_mps <= 0.0 and f.standing
            self.degraded = f"{self.fix_policy.reason}: {'holding' if holding else 'stopping'}"
            return self.speed_cap_mps <= 0.0
        if not self.degraded:
            return False
        if not f.standing:
            what = "fix" if self.degraded.startswith(("fix", "no fix")) else "IMU"
            self.degraded = f"{what} back: waiting for standstill"
            return True
        # Back, standing: resume on the path from here, from standstill.
        s = float(getattr(self.status, "s_m", 0.0))
        self.tracker.reset(s)
        self.speed_cap_mps = min(self.speed_cap_mps, 0.0)  # and ramp up from it
        self._ramp_speed_cap(dt_s)
        self.degraded = ""
        return False

    def _fix_level(self, now: float) -> SpeedLevel:
        """The fix policy's level for the fix and the filter's sigma now."""
        f = self.fusion
        est = f.ekf.estimate()
        sigma = math.hypot(est.sigma_x_m, est.sigma_y_m)
        age = now - f.fix_t if f.fix_t is not None else math.inf
        return self.fix_policy.update(now, f.fix_quality, sigma, age)

    def _ramp_speed_cap(self, dt_s: float) -> None:
        """Bring the cap to the level's share of the plan's speed within the tracker's
        acceleration limits (the PLC's, with their margin): never a step."""
        full = self.plan.speed_mps
        target = self.fix_policy.fraction * full
        cap = self.speed_cap_mps
        if math.isinf(cap):
            if target >= full:
                return
            cap = abs(self.command[0])  # from what is commanded now
        lim = self.tracker.active_limits
        if target < cap:
            cap = max(target, cap - lim.linear_decel_mps2 * dt_s)
        else:
            cap = min(target, cap + lim.linear_accel_mps2 * dt_s)
        self.speed_cap_mps = math.inf if cap >= full else cap

    def tracker_status(self, now: float):
        """Where the machine is on the path, without stepping the tracker."""
        pose = self.fusion.pose_at(now)
        return self.plan.path.project(pose.x_m, pose.y_m, 0.0, 0.5, 1.5)

    def can_start(self, now: float | None = None) -> bool:
        """Standing long enough to know the gyro bias, in AUTO, the IMU alive, and on
        an RTK fixed solution for as long (a float or single start would jump when it
        fixes)."""
        f = self.fusion
        settle = self.settings.settle_s
        t = time.time() if now is None else now
        fixed = f.fixed_since_t is not None and t - f.fixed_since_t >= settle
        return (
            f.ready
            and fixed
            and f.standstill_s >= settle
            and self.plc_mode == "AUTO"
            and not f.imu_silent(t)
        )

    def log_row(self, now: float) -> tuple[object, ...]:
        f = self.fusion
        t = now - self.start_unix if self.start_unix is not None else float("nan")
        nan = float("nan")
        cov_row: tuple[object, ...] = (nan,) * 4
        if not f.ready:
            est_row: tuple[object, ...] = (nan,) * 7
        else:
            est = f.ekf.estimate()
            pose = f.pose_at(now)
            P = f.ekf.P
            nis = f.ekf.last_mahalanobis2
            cov_row = (
                f"{P[0, 0]:.4e}",
                f"{P[0, 1]:.4e}",
                f"{P[1, 1]:.4e}",
                f"{nis:.4f}" if nis is not None else nan,
            )
            est_row = (
                f"{pose.x_m:.5f}",
                f"{pose.y_m:.5f}",
                f"{pose.yaw_rad:.6f}",
                f"{math.hypot(est.sigma_x_m, est.sigma_y_m):.5f}",
                f"{est.speed_mps:.5f}",
                f"{est.gyro_bias_radps:.6f}",
                f"{est.speed_scale:.5f}",
            )
        st = self.status
        if st is None:
            path_row: tuple[object, ...] = ("", "", "", "")
            state = ""
        elif hasattr(st, "state"):
            path_row = (
                f"{st.cross_track_m:.5f}",
                f"{st.heading_error_rad:.6f}",
                f"{st.s_m:.4f}",
                f"{st.curvature_1pm:.5f}",
            )
            state = "degraded" if self.degraded else st.state.value
        else:  # a projection while not following
            path_row = (f"{st.cross_track_m:.5f}", "", f"{st.s_m:.4f}", f"{st.curvature_1pm:.5f}")
            state = ""
        v, w, drum = self.command
        return (
            f"{t:.4f}",
            f"{now:.6f}",
            self.phase,
            *est_row,
            *path_row,
            f"{v:.5f}",
            f"{w:.6f}",
            int(drum),
            state,
            self.plc_mode,
            f.fix_quality.name,
            *cov_row,
            *_gnss_row(f, now),
            self.fix_policy.level.value,
            "" if math.isinf(self.speed_cap_mps) else f"{self.speed_cap_mps:.4f}",
            *self._imu_row(now),
        )

    def _imu_row(self, now: float) -> tuple[object, ...]:
        f = self.fusion
        ok = int(f.imu_t is not None and now - f.imu_t <= f.imu_timeout_s)
        if self.imu_clock is None:
            return (ok, "", "", "", "")
        e = self.imu_clock.estimate
        return (ok, f"{e.offset_s:.6f}", f"{e.drift_ppm:.2f}", e.jumps, int(e.trusted))


def _gnss_row(f: Any, now: float) -> tuple[object, ...]:
    """The receiver's GST sigma, its clock against ours, the corrections' age."""
    nan = float("nan")
    clock = f.gnss_clock.estimate if f.gnss_clock is not None else None
    ntrip = f.ntrip
    age = nan
    if ntrip is not None and ntrip.counters.last_rtcm_unix > 0.0:
        age = now - ntrip.counters.last_rtcm_unix
    return (
        f"{f.gst_sigma_m:.4f}",
        nan if clock is None else f"{clock.offset_s:.4f}",
        nan if clock is None else f"{clock.drift_ppm:.2f}",
        "" if clock is None else int(clock.trusted),
        "" if clock is None else clock.jumps,
        f"{age:.2f}",
    )


class CompostTagging:
    """The compost probe inside the nav process: reader -> tagger -> forwarder."""

    def __init__(
        self,
        settings: FollowSettings,
        config: SiteConfig,
        fusion: SensorFusion,
        make_forwarder: Callable[[], Any] | None,
        out: Callable[..., None],
        flush_s: float = 0.1,
    ) -> None:
        from nav.compost import ProbeReader, ProbeTagger, WindrowMap

        if make_forwarder is None:
            raise FollowError("compost probe: no forwarder to the PLC")
        windrows = None
        if settings.compost_windrows:
            try:
                windrows = WindrowMap.load(settings.compost_windrows)
            except (OSError, ValueError, KeyError) as err:
                raise FollowError(f"--compost-windrows {settings.compost_windrows}: {err}") from err
        self.fusion = fusion
        self.forwarder = make_forwarder()
        self.recording: Any = None  # nav/recording.py's NavRecording: each reading recorded
        self.tagger = ProbeTagger(self._put, self._pose, windrows)
        self.bus = open_can(settings, config.can, [])
        self.reader = ProbeReader(
            self.bus, self.tagger.on_sample, on_drum_speed=self.tagger.on_drum_speed
        )
        self.flush_s = flush_s
        self.out = out
        self._tasks: list[asyncio.Task] = []

    def _put(self, reading: Any) -> None:
        if self.recording is not None:
            self.recording.compost(reading)
        self.forwarder.put(reading)

    def _pose(self):  # type: ignore[no-untyped-def]
        from nav.compost import pose_of
        from nav.ekf import YAW, X, Y

        ekf = self.fusion.ekf
        # Before the first RTK fix the filter holds an autonomous start (metres):
        # no reading is placed on it. Later degradations keep their honest covariance.
        if not self.fusion.ready or self.fusion.first_fixed_t is None:
            return None
        return pose_of(ekf.x, ekf.P, X, Y, YAW)

    def start(self) -> None:
        self.reader.start()
        self._tasks = [
            asyncio.create_task(self.forwarder.run(), name="compost-forwarder"),
            asyncio.create_task(self._flush_loop(), name="compost-tagger"),
        ]

    async def _flush_loop(self) -> None:
        while True:
            self.tagger.flush()
            await asyncio.sleep(self.flush_s)

    async def stop(self, drain_s: float = 3.0) -> None:
        from gateway.can_bus import close_bus

        self.reader.stop()
        self.tagger.flush()
        await self.forwarder.drain(drain_s)
        self.forwarder.stop()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        close_bus(self.bus)

    def summary(self) -> str:
        t, f, r = self.tagger.counters, self.forwarder.stats, self.reader.counters
        return (
            f"compost: {r['samples']} samples ({r['ok']} ok), {t['tagged']} tagged "
            f"({t['in_windrow']} in a windrow, {t['drum_on']} drum on, {t['no_pose']} before "
            f"a pose), {f['submitted']} submitted, {self.forwarder.pending} waiting"
        )


def open_can(settings: FollowSettings, can_config: Can, filters: list[dict[str, Any]]):
    from gateway.can_bus import open_bus

    return open_bus(can_config, settings.can_interface, settings.can_channel, can_filters=filters)


async def _control_loop(
    settings: FollowSettings,
    follower: Follower,
    inbox: Inbox,
    nav: Any,
    log: FollowLog,
    stop: asyncio.Event,
    out: Callable[..., None],
) -> None:
    """Drain the sensors into the filter, step the follower, hand the command on,
    at the controller's rate."""
    loop = asyncio.get_running_loop()
    period = 1.0 / settings.control_rate_hz
    deadline = loop.time()
    last = time.time()
    next_print = 0.0
    started = False
    recording = follower.recording
    while not stop.is_set():
        samples = inbox.drain()
        now = time.time()
        plc_mode = str(nav.status.get("Mode", "")) if nav.connected else follower.plc_mode
        if recording is not None:
            recording.tick(now, last, plc_mode, follower.start_requested, samples)
        v, w, drum = control_step(follower, samples, now, last, plc_mode)
        last = now
        nav.set_command(v, w, drum)
        if follower.start_unix is not None and not started:
            started = True
            # The bench aligns its time axis on this line (as for --script).
            print(f"SCRIPT START unix_s={follower.start_unix:.6f}", flush=True)
        log.write(follower.log_row(now))
        if follower.phase == "follow" and follower.start_unix is not None:
            t = now - follower.start_unix
            if t >= next_print:
                out(_progress(follower, t))
                next_print = math.floor(t) + 1.0
        deadline += period
        delay = deadline - loop.time()
        if delay < -period:  # far behind (a stalled process): no burst
            deadline = loop.time()
            delay = 0.0
        if delay > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), delay)
    nav.set_command(0.0, 0.0, False)


def control_step(
    follower: Follower, samples: list[Any], now: float, last: float, plc_mode: str
) -> tuple[float, float, bool]:
    """One control step, live or replayed (nav/replay.py): the drained samples into the
    filter, the follower at unix time ``now`` (the step before was at ``last``) with
    the PLC mode seen, the command out; recorded when the follower records."""
    fusion = follower.fusion
    for sample in samples:
        fusion.apply(sample)
    follower.plc_mode = plc_mode
    try:
        v, w, drum = follower.tick(now, min(max(now - last, 1e-3), 0.1))
    except ValueError as err:  # a non-finite pose: never drive on it
        follower.phase, follower.reason = "aborted", f"bad estimate: {err}"
        v, w, drum = 0.0, 0.0, False
        follower.command = (v, w, drum)
    if follower.recording is not None:
        follower.recording.derived(follower, samples, now)
    return v, w, drum


def _progress(f: Follower, t: float) -> str:
    st = f.status
    v, w, drum = f.command
    est = f.fusion.ekf.estimate()
    sigma = math.hypot(est.sigma_x_m, est.sigma_y_m)
    if st is None or not hasattr(st, "state"):
        return f"t={t:6.1f} s  {f.phase}"
    return (
        f"t={t:6.1f} s  s={st.s_m:6.2f}/{f.plan.path.length_m:.2f} m  "
        f"e_y={st.cross_track_m * 1e3:+6.1f} mm  e_psi={math.degrees(st.heading_error_rad):+6.2f} "
        f"deg  V={v:+.3f} m/s  w={w:+.4f} rad/s  drum={'on ' if drum else 'off'}  "
        f"sigma={sigma * 1e3:.1f} mm  fix={f.fusion.fix_quality.name}  PLC {f.plc_mode}"
        f"{_policy_progress(f)}{_imu_progress(f)}{_clock_note(f.fusion)}{_record_note(f)}"
    )


def _record_note(f: Follower) -> str:
    """The recording's flag on the progress line once it stopped (a full disk)."""
    rec = getattr(f.recording, "recorder", None)
    return f"  {FAILED_FLAG}" if rec is not None and rec.failed else ""


def _policy_progress(f: Follower) -> str:
    """Why the speed is capped: the fix policy's level, its reason, the share allowed."""
    p = f.fix_policy
    if p.level == SpeedLevel.FULL and math.isinf(f.speed_cap_mps):
        return ""
    share = 1.0 if math.isinf(f.speed_cap_mps) else f.speed_cap_mps / f.plan.speed_mps
    why = "" if f.degraded else f" ({p.reason})"  # else DEGRADED (...) says it
    return f"  {p.level.value.upper()} speed x{share:.2f}{why}"


def _clock_note(fusion: Any) -> str:
    """The receiver's clock against ours, when it is known."""
    clock = fusion.gnss_clock
    if clock is None or not clock.estimate.samples:
        return ""
    k = clock.estimate
    return f"  GNSS clock {k.offset_s * 1e3:+.1f} ms{'' if k.trusted else ' (not trusted)'}"


def _imu_progress(f: Follower) -> str:
    """The IMU's state on the progress line: degraded, and its clock (Xbus)."""
    text = f"  DEGRADED ({f.degraded})" if f.degraded else ""
    if f.imu_clock is not None:
        e = f.imu_clock.estimate
        text += (
            f"  imu clock {e.offset_s:+.4f} s {e.drift_ppm:+.0f} ppm"
            f"{'' if e.trusted else ' NOT trusted'}{f' jumps {e.jumps}' if e.jumps else ''}"
        )
    return text

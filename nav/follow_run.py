"""The nav process's closed loop from start to end: open the bus, the receiver's
port and the NTRIP corrections, initialise the filter, settle, follow, stop
(``run_follow``).

A missing or unreadable NTRIP credentials file, or a caster that refuses
them (401), stops navigation at start with exit 2 and a message naming the
file; a caster that cannot be reached at start does not (the corrections
may come later: the receiver's fix says how good the position is).

The wiring around the control loop (nav/follow.py): which connections open
in which order, how the PLC is armed and watched, what is printed.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from typing import Any

from nav.ekf import PoseEkf
from nav.follow import (
    CompostTagging,
    Follower,
    FollowLog,
    FollowSettings,
    _control_loop,
    open_can,
)
from nav.follow_plan import ekf_params_for
from nav.fusion import CanReader, GnssInput, Inbox, InputCounters, SensorFusion, sensor_filters
from nav.imu_xbus import XbusReader
from nav.ntrip_client import NtripClient
from nav.recording import SETUP, NavRecording
from sensing.frames import LocalFrame
from sensing.ntrip import NtripCredentialsError, read_credentials
from siteconf.config import SiteConfig


def make_follower(settings: FollowSettings, config: SiteConfig, frame: LocalFrame) -> Follower:
    """The filter, the fusion and the follower as the nav process builds them (replay,
    nav/replay.py, builds them here too: the same code with the recorded inputs)."""
    ekf = PoseEkf(ekf_params_for(settings.sensors))
    fusion = SensorFusion(
        ekf,
        frame,
        config.machine.sprocket_radius_m,
        imu_timeout_s=config.sensors.imu.timeout_s,
        track_gauge_m=config.machine.track_gauge_m,
        min_sigma_m=config.sensors.gnss.min_sigma_m,
    )
    return Follower(settings, config, fusion)


async def run_follow(
    settings: FollowSettings,
    config: SiteConfig,
    make_client: Callable[[], Any],
    operator: Callable[[str], Awaitable[None]],
    arm: bool = False,
    reset: bool = False,
    disable: bool = False,
    wait_auto_s: float = 10.0,
    make_forwarder: Callable[[], Any] | None = None,
    on_record_failed: Callable[[str], None] | None = None,
    job: Any = None,
) -> int:
    """The nav process's closed loop; returns the exit code (0: followed to the end).

    With ``settings.compost_probe`` it also reads the compost probe (its own
    connection to the bus: canopen runs its own notifier), tags each sample with
    the fused pose and forwards it through ``make_forwarder()`` (a
    nav.compost.ReadingForwarder) to the PLC's compost method. ``on_record_failed(why)``
    raises the process's flag when the recording stops (turner/nav.py: systemd STATUS).
    With ``job`` (a nav.job.JobRunner) it follows the operator's jobs until stopped
    instead of one plan: it plans, follows and reports through the PLC's Turner/Job.
    """
    from gateway.can_bus import CanBusOpenError, close_bus

    out = (lambda *a: None) if settings.quiet else (lambda *a: print(*a, flush=True))
    counters = InputCounters()
    inbox = Inbox()
    frame = LocalFrame(*settings.origin)
    gnss_cfg = config.sensors.gnss
    gnss_url = settings.gnss_url or gnss_cfg.port
    credentials = None
    if gnss_cfg.ntrip.enabled:
        try:
            credentials = read_credentials(gnss_cfg.ntrip.credentials_file)
        except NtripCredentialsError as err:
            print(f"turner nav: {err}", file=sys.stderr)
            return 2
    follower = make_follower(settings, config, frame)
    fusion = follower.fusion
    imu_wire = config.sensors.imu
    plan = settings.plan
    imu_on_can = imu_wire.kind == "can"
    xbus: XbusReader | None = None
    if not imu_on_can:
        xbus = XbusReader(
            settings.imu_port or imu_wire.port,
            imu_wire.baud_rate,
            inbox,
            counters,
            raw_log=settings.imu_raw_log,
        )
        follower.imu_clock = xbus.clock
    log = FollowLog(settings.log_path)
    try:
        bus = open_can(settings, config.can, sensor_filters(imu_on_can))
    except CanBusOpenError as err:
        print(f"turner nav: {err}", file=sys.stderr)
        return 1
    reader = CanReader(bus, inbox, counters, imu_on_can=imu_on_can)
    recording = None
    if settings.record_path:
        from record.writer import Recorder

        meta = {SETUP: settings.record_setup} if settings.record_setup else {}
        live = None
        if settings.record_live_port is not None:
            from record.live import LiveServer

            live = LiveServer(settings.record_live_port, name="turner nav")
            out(f"live: Foxglove WebSocket on ws://127.0.0.1:{live.port}")
        rec = Recorder(
            settings.record_path, "nav", metadata=meta, live=live, on_failed=on_record_failed
        )
        recording = NavRecording(rec, frame, setup=settings.record_setup)
        reader.on_frame = recording.can
        if xbus is not None:
            xbus.on_bytes = recording.xbus
        follower.recording = recording
    reader.start()
    if xbus is not None:
        xbus.start()
    compost = None
    if settings.compost_probe:
        try:
            compost = CompostTagging(settings, config, fusion, make_forwarder, out)
            compost.recording = recording
        except CanBusOpenError as err:
            reader.stop()
            close_bus(bus)
            print(f"turner nav: compost probe: {err}", file=sys.stderr)
            return 1
    gnss = GnssInput(gnss_url, gnss_cfg.baud_rate, inbox, counters)
    if recording is not None:
        gnss.port.on_bytes = recording.nmea
        gnss.port.on_write = recording.rtcm
    gnss.start()
    fusion.gnss_clock = gnss.port.clock
    ntrip = ntrip_task = None
    if credentials is not None:
        n = gnss_cfg.ntrip
        ntrip = NtripClient(
            n.url,
            n.mountpoint,
            credentials,
            gnss.port.write,
            lambda: gnss.port.parser.last_gga_line,
            n.gga_interval_s,
        )
        fusion.ntrip = ntrip
        ntrip_task = asyncio.create_task(ntrip.run(), name="ntrip")
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    nav = make_client()
    nav_task = nav.start()
    out(
        f"follow {plan.name}: {plan.path.length_m:.2f} m at up to {plan.speed_mps:.2f} m/s "
        f"with the {settings.controller_kind} at {settings.control_rate_hz:g} Hz; "
        f"GNSS {gnss_url}, origin {settings.origin}"
        + (f"; NTRIP {ntrip.host}:{ntrip.port}/{ntrip.mountpoint}" if ntrip is not None else "")
        + "; IMU "
        + (f"Xbus on {xbus.port}" if xbus is not None else "on the CAN bus")
    )
    control = asyncio.create_task(_control_loop(settings, follower, inbox, nav, log, stop, out))
    if compost is not None:
        compost.start()
    rc = 0
    try:
        if ntrip is not None:
            first = await ntrip.first_result(5.0)
            if first.startswith("refused"):
                print(
                    f"turner nav: NTRIP caster {gnss_cfg.ntrip.url}/{ntrip.mountpoint} "
                    f"{first.removeprefix('refused: ')}: check [sensors.gnss.ntrip] "
                    f"credentials_file {gnss_cfg.ntrip.credentials_file} and mountpoint",
                    file=sys.stderr,
                )
                return 2
            out(f"NTRIP {first}")
        if not await _first(nav.wait_connected(10.0), stop, control):
            if nav_task.done() and nav_task.exception() is not None:
                raise nav_task.exception()  # type: ignore[misc]
            print(
                f"cannot connect to {nav.endpoint}: {nav.last_error or 'timeout'}", file=sys.stderr
            )
            return 1
        out(f"connected to {nav.endpoint}")
        await asyncio.sleep(0.2)
        if job is not None:
            out("JOB waiting for the operator's job (Turner/Job)")
            job_task = asyncio.create_task(job.run(follower, nav, stop), name="nav-job")
            await asyncio.wait({job_task, control}, return_when=asyncio.FIRST_COMPLETED)
            stop.set()
            for task in (job_task, control):
                if task.done() and not task.cancelled() and task.exception() is not None:
                    raise task.exception()  # type: ignore[misc]
            return 0
        if reset:
            await operator("reset")
        if arm:
            await operator("arm")
            if not await nav.wait_status("Mode", lambda m: m == "AUTO", wait_auto_s):
                print(f"warning: PLC not in AUTO after {wait_auto_s} s", file=sys.stderr)
        deadline = time.monotonic() + settings.init_timeout_s
        while not fusion.ready and not stop.is_set():
            if time.monotonic() > deadline:
                print(
                    f"turner nav: no GNSS fix and heading within {settings.init_timeout_s} s "
                    f"({counters.gga} GGA, {counters.hdt} HDT, {counters.imu_frames} IMU frames)",
                    file=sys.stderr,
                )
                return 1
            await asyncio.sleep(0.05)
        follower.start_requested = True
        while follower.phase in ("wait_fix", "settle") and not stop.is_set():
            if control.done():
                break
            await asyncio.sleep(0.01)
        if follower.start_unix is not None:
            est = fusion.ekf.estimate()
            out(
                f"following from x={est.x_m:+.3f} y={est.y_m:+.3f} m, "
                f"yaw={math.degrees(est.yaw_rad):+.2f} deg, gyro bias "
                f"{est.gyro_bias_radps * 1e3:+.3f} mrad/s"
            )
        done_at: float | None = None
        while not stop.is_set() and not control.done():
            if follower.phase in ("done", "aborted") and done_at is None:
                done_at = time.monotonic()
                out(_summary_line(follower))
                if disable and follower.phase == "done":
                    await asyncio.sleep(1.0)
                    await operator("disable")
            if done_at is not None and follower.plc_mode not in ("AUTO", "ARMING", ""):
                break  # disabled or stopped: nothing left to hold
            await asyncio.sleep(0.05)
        if control.done() and control.exception() is not None:
            raise control.exception()  # type: ignore[misc]
        rc = 0 if follower.phase == "done" else 1
    finally:
        stop.set()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await asyncio.wait_for(control, 2.0)
        if compost is not None:
            await compost.stop()
        if ntrip_task is not None:
            ntrip_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await ntrip_task
        gnss.stop()
        await nav.stop()
        reader.stop()
        if xbus is not None:
            xbus.stop()
            out(xbus.summary())
        close_bus(bus)
        log.close()
        if recording is not None:
            recording.close()
            out(recording.recorder.summary())
        if compost is not None:
            out(compost.summary())
        c, e, n = counters, fusion.ekf.counters, gnss.port.parser.counters
        why = f" ({follower.reason})" if follower.reason else ""
        out(
            f"done: phase {follower.phase}{why};"
            f" {nav.stats['commands_ok']} commands ok, {nav.stats['commands_refused']} refused; "
            f"IMU {c.imu_frames}, encoders {c.encoder_frames}, bad frames {c.bad_frames}"
            f"{', CAN: ' + reader.error if reader.error else ''}; "
            f"GGA {c.gga}, HDT {c.hdt}, GST {c.gst}, ZDA {c.zda}, RMC {c.rmc}, "
            f"NMEA checksum errors {n.checksum_errors}, malformed {n.malformed}, "
            f"garbage {n.garbage}; {_gnss_summary(gnss, ntrip)}; "
            f"EKF position used {e.position_accepted}, gated "
            f"{e.position_gated}, heading used {e.heading_accepted}, gated {e.heading_gated}, "
            f"resets {e.resets}; stale fixes {fusion.counters.stale_fixes}, IMU gaps "
            f"{fusion.counters.imu_gaps}, IMU timeouts {fusion.counters.imu_timeouts}, "
            f"encoder predictions {fusion.counters.encoder_predictions}"
        )
    if nav.stats["commands_refused"]:
        rc = 1
    return rc


def _gnss_summary(gnss: GnssInput, ntrip: NtripClient | None) -> str:
    """The receiver's port, its clock against ours, the corrections."""
    p, k = gnss.port.counters, gnss.port.clock.estimate
    text = (
        f"GNSS port opens {p.connects}, bytes in {p.bytes_in}, RTCM out {p.bytes_out}; "
        f"receiver clock offset {k.offset_s * 1e3:+.1f} ms, drift {k.drift_ppm:+.1f} ppm, "
        f"jumps {k.jumps}, trusted {'yes' if k.trusted else 'no'}"
    )
    if ntrip is not None:
        c = ntrip.counters
        text += (
            f"; NTRIP connects {c.connects}, failures {c.failures}, refusals {c.refusals}, "
            f"RTCM {c.rtcm_bytes} bytes, GGA sent {c.gga_sent}"
        )
    return text


def _summary_line(f: Follower) -> str:
    where = f"FOLLOW {'DONE' if f.phase == 'done' else 'ABORTED: ' + f.reason}"
    spells = {level.value: n for level, n in f.fix_policy.spells.items()}
    return (
        f"{where}; cross-track error (estimated) max {f.max_abs_cross_track_m * 1e3:.1f} mm, "
        f"rms {f.rms_cross_track_m * 1e3:.1f} mm; fix policy: creep {spells['creep']}, "
        f"stop {spells['stop']}, degraded spells {f.degraded_events}"
    )


async def _first(aw: Awaitable[bool], stop: asyncio.Event, control: asyncio.Task) -> bool:
    """``aw``'s result, or False when stopped (or the control loop failed) first."""
    task = asyncio.ensure_future(aw)
    stopper = asyncio.create_task(stop.wait())
    await asyncio.wait({task, stopper, control}, return_when=asyncio.FIRST_COMPLETED)
    stopper.cancel()
    if not task.done():
        task.cancel()
        return False
    return bool(task.result())

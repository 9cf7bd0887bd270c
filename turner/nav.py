"""`turner nav`: follow a path closed-loop, replay a command script, or operator actions.

    turner nav --follow bench/scenarios/circle.toml --gnss-port 5018
    turner nav --follow plan.toml --gnss-url /dev/ttyUSB0   # or [sensors.gnss] port
    turner nav --script bench/scenarios/example_nav.toml --arm --disable \\
        --operator-password-file pki/credentials/operator.toml
    turner nav --reset --operator-password-file FILE   # operator: ResetFault
    turner nav --arm --operator-password-file FILE     # operator: Arm (navigation commanding)

With --follow (nav/follow.py, nav/follow_run.py), navigation reads the encoders from the CAN
bus (--can-interface/--can-channel, else the configuration's [can]), the IMU (the MTi's
Xbus on [sensors.imu] port or --imu-port; on the bus with [sensors.imu] kind = "can") and
the receiver's NMEA from --gnss-url (a serial device or pyserial URL; else
socket://--gnss-host:--gnss-port; else [sensors.gnss] port), with the NTRIP
corrections of [sensors.gnss.ntrip] forwarded to the receiver on the same
port, fuses them (EKF) in the local ENU frame of
--origin, follows the plan's path and sends (V, omega) to the PLC; it prints
``SCRIPT START unix_s=...`` when it starts to follow, the cross-track error
every second, and logs every control tick to --log.

With --script, --reset and --arm run after navigation is connected and
commanding (the PLC arms only on a fresh command from the session holding
the command authority), --disable after the script. The script runs as the
navigation user with the nav certificate; its password comes from
<pki-dir>/credentials/navigation.toml (written by `turner certs`) unless
--password-file names another file, which must hold no other user's
password. Operator actions (--arm, --reset, --disable: a person's acts, on
the bench done by this command for them) log in as the operator user with
the hmi certificate, and only with the credentials given explicitly by
--operator-password-file: navigation's never include the operator's.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

from asyncua import ua

from gateway.certs import PkiLayout
from gateway.users import UsersFileError, read_own_password, read_password
from nav.client import NavClient, NavClientError, call_operator
from nav.controller import CONTROLLERS
from nav.script import ScriptError, load_script
from siteconf.config import ConfigError, load_site_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--script", metavar="FILE", help="command script (TOML or CSV)")
    parser.add_argument("--config", metavar="FILE", help="PLC configuration (endpoint, pki_dir)")
    parser.add_argument("--endpoint", metavar="URL", help="default: opcua.endpoint of the config")
    parser.add_argument("--pki-dir", metavar="DIR", help="default: opcua.pki_dir of the config")
    parser.add_argument(
        "--user", default="navigation", help="navigation user (default: navigation)"
    )
    parser.add_argument(
        "--password-file",
        metavar="FILE",
        help="navigation's password (default: <pki-dir>/credentials/<user>.toml)",
    )
    parser.add_argument("--rate-hz", type=float, default=50.0, help="command rate (default 50)")
    parser.add_argument("--arm", action="store_true", help="operator Arm (before the script)")
    parser.add_argument("--reset", action="store_true", help="operator ResetFault (before Arm)")
    parser.add_argument(
        "--disable", action="store_true", help="operator Disable (after the script)"
    )
    parser.add_argument("--operator-user", default="operator", help="default: operator")
    parser.add_argument(
        "--operator-password-file",
        metavar="FILE",
        help="the operator's credentials, required by --arm/--reset/--disable (no default: "
        "navigation's credentials never include the operator's)",
    )
    parser.add_argument(
        "--wait-auto-s", type=float, default=5.0, help="after --arm, wait this long for AUTO"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    f = parser.add_argument_group("closed-loop following (--follow)")
    f.add_argument(
        "--follow",
        metavar="PLAN",
        help="follow a path: a scenario or path TOML (its path table) or a CSV of x_m,y_m",
    )
    f.add_argument("--speed-mps", type=float, help="cruise speed (default: the plan's)")
    f.add_argument(
        "--controller",
        choices=CONTROLLERS,
        help="path follower (default: the plan's controller key, else tracker)",
    )
    f.add_argument(
        "--control-rate-hz",
        type=float,
        help="control loop rate (default: 50 for the tracker, 20 for the MPC)",
    )
    f.add_argument(
        "--gnss-url",
        metavar="URL",
        help="the receiver's port: a device or pyserial URL (default: [sensors.gnss] port)",
    )
    f.add_argument("--gnss-host", default="127.0.0.1", help="with --gnss-port: socket://HOST")
    f.add_argument("--gnss-port", type=int, help="the receiver's TCP port: socket://HOST:PORT")
    f.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON[,H]",
        help="local ENU origin (default: the bench site)",
    )
    f.add_argument("--can-interface", help="python-can interface (default: config / env)")
    f.add_argument("--can-channel", help="python-can channel (default: config / env)")
    f.add_argument("--log", metavar="FILE", help="CSV of every control tick")
    f.add_argument(
        "--sensors",
        metavar="FILE",
        help="a TOML with [mounting] (antenna_lever_m = [fwd, left, up], heading_offset_deg) "
        "and [filter] (noise = correlated|white); default: the turner's (sensing/sensor_specs.py)",
    )
    f.add_argument(
        "--compost-probe",
        action="store_true",
        help="read the compost probe (CANopen) on the bus, tag each reading with the fused "
        "pose and send it to the PLC's compost method",
    )
    f.add_argument(
        "--compost-windrows",
        metavar="GEOJSON",
        help="detected windrows (turner windrows detect) that name each reading's windrow",
    )
    f.add_argument(
        "--imu-port",
        metavar="URL",
        help="the MTi's serial port: a device, a pty or socket://host:port (default: "
        '[sensors.imu] port; with kind = "can" the IMU is read from the bus)',
    )
    f.add_argument(
        "--imu-raw-log", metavar="FILE", help="the Xbus bytes as they came off the IMU's port"
    )
    f.add_argument(
        "--record",
        metavar="DIR",
        help="record the sensors' bytes and every control step to DIR/nav.mcap "
        "(default: [record] dir; replay with `turner replay DIR/nav.mcap --nav`)",
    )
    f.add_argument(
        "--live",
        type=int,
        metavar="PORT",
        help="serve the recorded channels live over the Foxglove WebSocket on 127.0.0.1:PORT "
        "(needs --record or [record] dir)",
    )
    j = parser.add_argument_group("the operator's jobs (the HMI's, through Turner/Job)")
    j.add_argument(
        "--job-windrows",
        metavar="GEOJSON",
        help="follow the operator's jobs through these detected windrows instead of one "
        "--follow plan: plan each from where the machine stands, follow it once armed, "
        "publish the plan and the progress (nav/job.py)",
    )
    j.add_argument("--job-site", metavar="GEOJSON", help="the site: boundary, obstacles, park")
    j.add_argument(
        "--job-dir", metavar="DIR", default="jobs", help="each job's route (default jobs/)"
    )
    j.add_argument(
        "--job-offset-xy",
        default="0,0",
        metavar="E,N",
        help="map coordinates of the local origin (the route's offset_xy_m; default 0,0)",
    )
    j.add_argument("--job-no-park", action="store_true", help="end each job at the last windrow")
    f.add_argument(
        "--settle-s",
        type=float,
        default=2.0,
        help="standstill before following, to learn the gyro bias (default 2)",
    )


def _fmt_status(status: dict[str, object]) -> str:
    mode = status.get("Mode", "?")
    left = status.get("LeftTrackSetpoint")
    right = status.get("RightTrackSetpoint")
    if isinstance(left, float) and isinstance(right, float):
        return f"mode={mode} tracks L={left:+.2f} R={right:+.2f} m/s"
    return f"mode={mode}"


async def _run_notified(args: argparse.Namespace, endpoint: str, pki_dir: Path) -> int:
    """``_run`` under systemd: READY once the loop runs, WATCHDOG=1 from the loop."""
    from gateway.sd_notify import Notifier, Watchdog, loop_watchdog

    notifier = Notifier()
    pinger = asyncio.ensure_future(loop_watchdog(Watchdog(notifier)))
    notifier.ready("navigation running")
    try:
        return await _run(args, endpoint, pki_dir)
    finally:
        pinger.cancel()
        notifier.close()


async def _run(args: argparse.Namespace, endpoint: str, pki_dir: Path) -> int:
    pw_file = (
        Path(args.password_file)
        if args.password_file
        else PkiLayout(pki_dir).credentials_file(args.user)
    )
    op_file = Path(args.operator_password_file) if args.operator_password_file else None

    async def operator(action: str) -> None:
        if op_file is None:  # checked in run(); never fall back to navigation's file
            raise NavClientError(f"--{action} needs --operator-password-file")
        password = read_password(op_file, args.operator_user)
        await call_operator(endpoint, pki_dir, args.operator_user, password, action)
        print(f"operator {action}: ok")

    if args.follow or args.job_windrows:
        return await _follow(args, endpoint, pki_dir, pw_file, operator)
    if not args.script:
        for action in ("reset", "arm", "disable"):
            if getattr(args, action):
                await operator(action)
        return 0

    script = load_script(args.script)
    nav = NavClient(
        endpoint, pki_dir, args.user, read_own_password(pw_file, args.user), args.rate_hz
    )
    task = nav.start()
    try:
        if not await nav.wait_connected(10.0):
            if task.done() and task.exception() is not None:
                raise task.exception()  # type: ignore[misc]
            print(f"cannot connect to {endpoint}: {nav.last_error or 'timeout'}", file=sys.stderr)
            return 1
        print(
            f"connected to {endpoint} as {args.user}; {len(script.steps)} steps, "
            f"{script.duration_s:.1f} s"
        )
        nav.set_command(0.0, 0.0, False)
        await asyncio.sleep(0.2)
        if args.reset:
            await operator("reset")
        if args.arm:
            await operator("arm")
            if not await nav.wait_status("Mode", lambda m: m == "AUTO", args.wait_auto_s):
                print(
                    f"warning: PLC not in AUTO after {args.wait_auto_s} s "
                    f"({_fmt_status(nav.status)}); replaying anyway",
                    file=sys.stderr,
                )
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        # The bench aligns the script's time 0 with the bus log and the truth log.
        print(f"SCRIPT START unix_s={time.time():.6f}", flush=True)
        next_print = 0.0
        while True:
            t = loop.time() - t0
            if t >= script.duration_s:
                break
            linear, angular, drum = script.command_at(t)
            nav.set_command(linear, angular, drum)
            if not args.quiet and t >= next_print:
                print(
                    f"t={t:6.1f} s  V={linear:+.2f} m/s  w={angular:+.3f} rad/s  "
                    f"drum={'on ' if drum else 'off'}  seq={nav.sequence}  "
                    f"{_fmt_status(nav.status)}{'' if nav.connected else '  (link down)'}"
                )
                next_print += 1.0
            await asyncio.sleep(nav.period_s)
        last = script.steps[-1]
        nav.set_command(last.linear_mps, last.angular_radps, last.drum)
        await asyncio.sleep(0.5)
        if args.disable:
            await operator("disable")
    finally:
        await nav.stop()
    s = nav.stats
    print(
        f"done: {s['commands_ok']} commands ok, {s['commands_refused']} refused, "
        f"{s['link_losses']} link losses; {_fmt_status(nav.status)}"
    )
    return 1 if s["commands_refused"] else 0


async def _follow(
    args: argparse.Namespace,
    endpoint: str,
    pki_dir: Path,
    pw_file: Path,
    operator: Callable[[str], Awaitable[None]],
) -> int:
    from nav.follow import FollowSettings
    from nav.follow_plan import load_plan, load_sensor_config, parse_origin
    from nav.follow_run import run_follow
    from siteconf.config import DEFAULT_ORIGIN

    config = args.loaded_config
    job = None
    if args.job_windrows:
        from nav.job import JobFiles, JobRunner, idle_plan

        ox, oy = (float(v) for v in args.job_offset_xy.split(","))
        files = JobFiles(
            Path(args.job_windrows),
            Path(args.job_site),
            Path(args.job_dir),
            (ox, oy),
            park=not args.job_no_park,
        )
        job = JobRunner(files, config, out=lambda *a: print(*a, flush=True))
        plan = idle_plan()
    else:
        plan = load_plan(args.follow, args.speed_mps)
    sensors = load_sensor_config(args.sensors)
    record_dir = args.record or config.record.dir
    settings = FollowSettings(
        plan=plan,
        origin=parse_origin(args.origin) if args.origin else DEFAULT_ORIGIN,
        gnss_host=args.gnss_host,
        gnss_port=args.gnss_port or 0,
        gnss_url=args.gnss_url
        or (f"socket://{args.gnss_host}:{args.gnss_port}" if args.gnss_port else ""),
        can_interface=args.can_interface,
        can_channel=args.can_channel,
        log_path=args.log,
        settle_s=args.settle_s,
        quiet=args.quiet,
        controller=args.controller,
        rate_hz=args.control_rate_hz,
        sensors=sensors,
        compost_probe=args.compost_probe,
        compost_windrows=args.compost_windrows,
        imu_port=args.imu_port,
        imu_raw_log=args.imu_raw_log,
        record_path=str(Path(record_dir) / "nav.mcap") if record_dir else None,
        # a job has no one plan file: its recording is not for replay (its setup empty)
        record_setup=_record_setup(args) if record_dir and args.follow else {},
        record_live_port=args.live if record_dir else None,
    )
    password = read_own_password(pw_file, args.user)

    def make_forwarder():  # type: ignore[no-untyped-def]
        from nav.compost import ReadingForwarder

        return ReadingForwarder(endpoint, pki_dir, args.user, password)

    return await run_follow(
        settings,
        config,
        lambda: NavClient(endpoint, pki_dir, args.user, password, args.rate_hz),
        operator,
        arm=args.arm,
        reset=args.reset,
        disable=args.disable,
        wait_auto_s=max(args.wait_auto_s, 10.0),
        make_forwarder=make_forwarder,
        on_record_failed=_record_failed,
        job=job,
    )


def _record_failed(why: str) -> None:
    """The recording stopped (a full disk): the flag in navigation's systemd STATUS
    (``systemctl status`` shows it; the process's READY came from the same PID)."""
    from gateway.sd_notify import Notifier
    from record.writer import FAILED_FLAG

    notifier = Notifier()
    notifier.status(f"navigation running; {FAILED_FLAG}: {why}")
    notifier.close()


def _record_setup(args: argparse.Namespace) -> dict[str, str]:
    """What replay needs to build the same follower (nav/replay.py): the files' texts
    and the options that shape the plan, the filter and the controller."""
    from nav.replay import setup_of

    return setup_of(
        plan=args.follow,
        sensors=args.sensors,
        config=args.config,
        speed_mps=args.speed_mps,
        origin=args.origin,
        controller=args.controller,
        control_rate_hz=args.control_rate_hz,
        settle_s=args.settle_s,
    )


def _follow_errors(args: argparse.Namespace) -> tuple[type[Exception], ...]:
    """FollowError, imported only when following (--script stays light)."""
    if not args.follow:
        return ()
    from nav.follow_plan import FollowError

    return (FollowError,)


def run(args: argparse.Namespace) -> int:
    if args.job_windrows and (args.follow or args.script or not args.job_site):
        print(
            "turner nav: --job-windrows needs --job-site and excludes --follow/--script",
            file=sys.stderr,
        )
        return 2
    if args.job_windrows:
        args.follow = None
    if not (
        args.script or args.follow or args.job_windrows or args.arm or args.reset or args.disable
    ):
        print(
            "turner nav: nothing to do: give --follow PLAN, --script FILE and/or "
            "--arm/--reset/--disable",
            file=sys.stderr,
        )
        return 2
    if args.script and args.follow:
        print("turner nav: --script and --follow exclude each other", file=sys.stderr)
        return 2
    acts = [f"--{a}" for a in ("arm", "reset", "disable") if getattr(args, a)]
    if acts and not args.operator_password_file:
        print(
            f"turner nav: {'/'.join(acts)} is an operator act: give the operator's "
            "credentials with --operator-password-file FILE (navigation's never include them)",
            file=sys.stderr,
        )
        return 2
    if acts and args.operator_user == args.user:
        print(
            f"turner nav: --operator-user {args.operator_user} is navigation's user: "
            "operator acts need the operator's own user",
            file=sys.stderr,
        )
        return 2
    if args.compost_windrows and not args.compost_probe:
        print("turner nav: --compost-windrows needs --compost-probe", file=sys.stderr)
        return 2
    if args.compost_probe and not args.follow:
        print("turner nav: --compost-probe needs --follow (the fused pose)", file=sys.stderr)
        return 2
    if args.gnss_url and args.gnss_port is not None:
        print("turner nav: --gnss-url and --gnss-port exclude each other", file=sys.stderr)
        return 2
    if (
        args.follow
        and args.speed_mps is not None
        and not (math.isfinite(args.speed_mps) and args.speed_mps > 0)
    ):
        print("turner nav: --speed-mps must be > 0", file=sys.stderr)
        return 2
    try:
        config = load_site_config(args.config)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    args.loaded_config = config
    endpoint = args.endpoint or config.opcua.endpoint
    pki_dir = Path(args.pki_dir or config.opcua.pki_dir)
    try:
        return asyncio.run(_run_notified(args, endpoint, pki_dir))
    except (ScriptError, UsersFileError, NavClientError, *_follow_errors(args)) as err:
        print(f"turner nav: {err}", file=sys.stderr)
        return 2
    except ua.UaError as err:
        print(f"turner nav: refused by the PLC at {endpoint}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except (ConnectionError, OSError, TimeoutError) as err:
        print(f"turner nav: cannot reach the PLC at {endpoint}: {err}", file=sys.stderr)
        return 1

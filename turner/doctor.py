"""`turner doctor`: check this host before the first drive; a checklist, exit 1 on any failure.

On the machine (the IIoT module, the navigation module): the CAN interface up at
the DBC's bit rate and ERROR-ACTIVE (``ip -details -json link``), MCU_Status and
the IMU's frames on the bus, the real-time rights (RLIMIT_RTPRIO, RLIMIT_MEMLOCK),
the clock synchronised (adjtimex), the PKI present with its owner and modes, the
site configuration valid, GNSS and LiDAR data arriving on their ports, free disk
for recordings, and the installed versions equal to requirements.lock.

``--bench``: the bench's own bus instead of can0 (the loopback hub, `turner hub`,
through the configuration's [can] section) and the simulator's ports; the clock
check is informational there (one host, one clock).

Examples:
  sudo -u turner-plc turner doctor --config /etc/turner/site.toml
  turner doctor --bench --config runs/bench/turner.toml --gnss tcp://127.0.0.1:5018 \\
      --lidar udp://127.0.0.1:2368
"""

from __future__ import annotations

import argparse
import json
import os
import pwd
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", metavar="SITE.toml", help="site configuration (default: built-in)"
    )
    parser.add_argument("--bench", action="store_true", help="the bench: the hub, not can0")
    parser.add_argument(
        "--interface", default="can0", help="the SocketCAN interface (default can0)"
    )
    parser.add_argument("--gnss", default="tcp://127.0.0.1:10110", help="the GNSS receiver's NMEA")
    parser.add_argument(
        "--lidar",
        help="udp://HOST:PORT: the VLP-32C's data packets (default: [sensors.lidar])",
    )
    parser.add_argument("--lock", metavar="FILE", help="requirements.lock (default: found)")
    parser.add_argument(
        "--user", help="the PKI's owner (default: turner-plc if it exists, else me)"
    )
    parser.add_argument("--min-free-gib", type=float, default=2.0, help="for recordings")
    parser.add_argument("--timeout-s", type=float, default=2.0, help="per bus and port check")
    parser.add_argument("--json", action="store_true", help="the rows as JSON")


def _lock_path(args: argparse.Namespace, config) -> Path:  # noqa: ANN001
    if args.lock:
        return Path(args.lock)
    for candidate in (ROOT / "requirements.lock", Path(config.deploy.prefix) / "requirements.lock"):
        if candidate.is_file():
            return candidate
    return ROOT / "requirements.lock"


def _owner_uid(args: argparse.Namespace) -> int:
    name = args.user or ("" if args.bench else "turner-plc")
    if name:
        try:
            return pwd.getpwnam(name).pw_uid
        except KeyError:
            if args.user:
                raise SystemExit(f"turner doctor: --user {name}: no such user") from None
    return os.getuid()


def _split(url: str) -> tuple[str, int]:
    host, _, port = url.removeprefix("tcp://").rstrip("/").rpartition(":")
    return host, int(port) if port.isdigit() else -1


def checks(args: argparse.Namespace) -> list:
    """Every row, in the order of the checklist."""
    from dbc.contract import BITRATE_BPS, IMU_MOTION, MCU_STATUS, frame_id
    from turner import doctor_checks as dc

    row, config = dc.config_check(args.config)
    rows = [row]
    if config is None:  # nothing else can be judged without it
        from plc.config import TurnerConfig

        config = TurnerConfig()
    bus = None
    if args.bench:
        from gateway.can_bus import open_bus

        try:
            bus = open_bus(config.can)
            rows.append(dc.Check("bench bus (hub)", dc.PASS, f"{config.can.channel}: connected"))
        except Exception as err:  # python-can raises many kinds; all mean "no bus"
            rows.append(dc.Check("bench bus (hub)", dc.FAIL, f"{config.can.channel}: {err}"))
    else:
        rows += dc.link_checks(dc.read_link(args.interface), BITRATE_BPS, args.interface)
        if not any(r.failed for r in rows[-3:]):
            import can

            try:
                bus = can.Bus(interface="socketcan", channel=args.interface)
            except Exception as err:  # noqa: BLE001
                rows.append(dc.Check(f"{args.interface} open", dc.FAIL, str(err)))
    ids = {MCU_STATUS: frame_id(MCU_STATUS), IMU_MOTION: frame_id(IMU_MOTION)}
    if bus is not None:
        try:
            rows += dc.frames_seen(bus, ids, args.timeout_s)
        finally:
            bus.shutdown()
    else:
        rows += [dc.Check(f"{n} on the bus", dc.FAIL, "no bus to listen on") for n in ids]
    rt = getattr(getattr(config, "runtime", None), "rt_priority", 0)
    rows += dc.realtime_checks(rt)
    rows.append(dc.clock_check(bench=args.bench))
    rows += dc.pki_checks(config.opcua.pki_dir, config.opcua.users_file, _owner_uid(args))
    host, port = _split(args.gnss)
    rows.append(dc.nmea_check(host, port, args.timeout_s))
    wire = config.sensors.lidar
    rows.append(dc.lidar_check(args.lidar or f"udp://{wire.host}:{wire.data_port}", args.timeout_s))
    rows.append(dc.disk_check(config.can.log_dir, int(args.min_free_gib * 2**30)))
    rows.append(dc.versions_check(_lock_path(args, config)))
    return rows


def run(args: argparse.Namespace) -> int:
    rows = checks(args)
    failed = sum(r.failed for r in rows)
    skipped = sum(r.state == "SKIP" for r in rows)
    if args.json:
        print(json.dumps([r.__dict__ for r in rows], indent=1))
    else:
        print(f"turner doctor ({'bench' if args.bench else 'machine'})")
        width = max(len(r.name) for r in rows)
        for r in rows:
            print(f"  [{r.state}] {r.name:<{width}}  {r.detail}")
        print(
            f"{len(rows)} checks: {len(rows) - failed - skipped} passed, {failed} failed, "
            f"{skipped} skipped"
        )
    sys.stdout.flush()
    return 1 if failed else 0

"""The systemd units of each host, written from the site configuration
(`turner deploy units --site SITE.toml --host iiot|nav|server --out DIR`).

Hosts: ``iiot`` (the IIoT module: the PLC - its scan process and, as its child,
the communication process - and the guard), ``nav`` (the navigation module:
navigation) and ``server`` (the plant's server: the plant server and the
distribution's PostgreSQL). The HMI does not exist yet: no unit for it.

Every service runs under a system user of its own (sysusers.d), in a state
directory made by tmpfiles.d with owner-only modes, with a read-only view of
the system (``ProtectSystem=strict``) except the paths it writes. The units
depend only on systemd >= 252 (Debian 12).
"""

from __future__ import annotations

import posixpath
from dataclasses import dataclass

from dbc.contract import BITRATE_BPS

HOSTS = ("iiot", "nav", "server")
USERS = {
    "plc": "turner-plc",
    "guard": "turner-guard",
    "nav": "turner-nav",
    "server": "turner-server",
}


@dataclass(frozen=True)
class Unit:
    """One generated file: its path below the output folder and its text."""

    path: str
    text: str


def _seconds(value_s: float) -> str:
    """A systemd time span: whole milliseconds."""
    ms = max(1, round(value_s * 1000))
    return f"{ms // 1000}s" if ms % 1000 == 0 else f"{ms}ms"


def _under(base: str, path: str) -> str:
    return posixpath.normpath(path if posixpath.isabs(path) else posixpath.join(base, path))


def _hardening(user: str, writable: list[str], realtime: bool = False) -> str:
    paths = " ".join(dict.fromkeys(writable))
    # The scan needs SCHED_FIFO (LimitRTPRIO): RestrictRealtime only elsewhere.
    rt = "" if realtime else "RestrictRealtime=yes\n"
    return f"""User={user}
Group={user}
NoNewPrivileges=yes
ProtectSystem=strict
ProtectHome=yes
PrivateTmp=yes
PrivateDevices=yes
ProtectKernelTunables=yes
ProtectKernelModules=yes
ProtectKernelLogs=yes
ProtectControlGroups=yes
ProtectClock=yes
ProtectHostname=yes
RestrictSUIDSGID=yes
RestrictNamespaces=yes
LockPersonality=yes
SystemCallArchitectures=native
CapabilityBoundingSet=
# SocketCAN (AF_CAN), OPC-UA and the LiDAR/GNSS ports (AF_INET*), netlink (link state).
RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_CAN AF_NETLINK
{rt}UMask=0077
# Writable: its logs, recordings and the uplink queue only (all else read-only).
ReadWritePaths={paths}
"""


def _restart(d) -> str:  # noqa: ANN001 - siteconf.deploy.Deploy
    return f"Restart=on-failure\nRestartSec={_seconds(d.restart_s)}\n"


def _start_limit(d) -> str:  # noqa: ANN001
    return (
        f"StartLimitIntervalSec={_seconds(d.start_limit_interval_s)}\n"
        f"StartLimitBurst={d.start_limit_burst}\n"
    )


def can_network(bitrate_bps: int, restart_s: float, name: str = "can0") -> Unit:
    """systemd-networkd brings ``can0`` up at the DBC's bit rate and restarts it
    ``restart_s`` after a bus-off (the controller's automatic recovery)."""
    return Unit(
        f"systemd/network/80-turner-{name}.network",
        f"""# The machine's CAN bus, brought up by systemd-networkd (systemctl enable
# systemd-networkd). BitRate is the DBC's BusSpeed; after bus-off the controller
# restarts after RestartSec. Instead of networkd, the same by hand:
#   ip link set {name} type can bitrate {bitrate_bps} restart-ms {round(restart_s * 1000)}
#   ip link set {name} up
# `turner doctor` checks the result (up, bit rate, ERROR-ACTIVE, MCU_Status seen).
[Match]
Name={name}

[CAN]
BitRate={bitrate_bps}
RestartSec={_seconds(restart_s)}
""",
    )


def _plc(config, turner: str, base: str) -> list[Unit]:  # noqa: ANN001 - TurnerConfig
    d = config.deploy
    user = USERS["plc"]
    home = posixpath.join(base, "plc")
    logs = posixpath.join(d.log_dir, "plc")
    can_logs = _under(home, config.can.log_dir)
    uplink = posixpath.dirname(_under(home, config.uplink.queue_path))
    pki = _under(home, config.opcua.pki_dir)
    rt = getattr(config, "runtime", None)
    rtprio = max(getattr(rt, "rt_priority", 0), getattr(config.comm, "rt_priority", 0))
    cpu = config.comm.scan_cpu
    affinity = f"CPUAffinity={cpu}\n" if cpu >= 0 else "# CPUAffinity: comm.scan_cpu is -1 (none)\n"
    watchdog = _seconds(d.plc_watchdog_s)
    text = f"""# The PLC (`turner plc`): the scan process and, as its child, the communication
# process (OPC-UA server, uplink, /metrics on {config.metrics.comm_address or "off"}).
#
# Ready: READY=1 once the communication process listens and the first scan is done.
# Watchdog: the scan thread itself sends WATCHDOG=1 while its scans are healthy
# (no overrun fault); a hung or starved scan stops the pings and systemd kills the
# PLC after WatchdogSec={watchdog} (deploy.plc_watchdog_s). The MCU's own timeout on
# PLC_DriveCommand has by then returned the machine to stock.
# Restart: on failure, at most {d.start_limit_burst} starts in {_seconds(d.start_limit_interval_s)}.
# A restarted PLC comes back in STOCK and never arms by itself: arming needs an
# operator's Arm call (and the MCU's remote acknowledgement) after every start.
# Memory: the scan process locks its memory (mlockall, LimitMEMLOCK) and logs so.
[Unit]
Description=turner PLC (scan process, CAN link, communication process)
After=network.target sys-subsystem-net-devices-can0.device
Wants=sys-subsystem-net-devices-can0.device
{_start_limit(d)}
[Service]
Type=notify
NotifyAccess=main
ExecStart={turner} plc --config {d.config_path}
WorkingDirectory={home}
WatchdogSec={watchdog}
TimeoutStartSec=90s
# SIGTERM: a clean disable first (ramp to zero, MCU back to stock), then exit.
KillSignal=SIGTERM
TimeoutStopSec=15s
{_restart(d)}LimitRTPRIO={max(rtprio, 1)}
LimitMEMLOCK=infinity
{affinity}{_hardening(user, [logs, can_logs, uplink, posixpath.join(pki, "rejected")], True)}\
# The PKI ({pki}) is read-only here and its secrets owner-only (0600): the PLC
# refuses to start on a key or credentials file that others can read, naming it.
# pki/rejected stays writable: a refused client certificate lands there for the
# trust workflow (docs/opcua-clients.md).
StandardOutput=journal
StandardError=journal

[Install]
WantedBy=multi-user.target
"""
    return [Unit("systemd/system/turner-plc.service", text)]


def _guard(config, turner: str, base: str) -> list[Unit]:  # noqa: ANN001
    d = config.deploy
    home = posixpath.join(base, "guard")
    logs = posixpath.join(d.log_dir, "guard")
    watchdog = _seconds(d.guard_watchdog_s)
    text = f"""# The protective field guard (`turner guard`): the VLP-32C's UDP packets in
# ([sensors.lidar] host, data_port, position_port), Guard_Status on CAN.
# Ready once its cycle runs; WATCHDOG=1 from the cycle each time it sends a
# Guard_Status; stalled: systemd kills it after WatchdogSec={watchdog}
# (deploy.guard_watchdog_s), and the PLC, missing Guard_Status, stops the machine.
[Unit]
Description=turner protective field guard
After=network.target sys-subsystem-net-devices-can0.device turner-plc.service
Wants=sys-subsystem-net-devices-can0.device
{_start_limit(d)}
[Service]
Type=notify
NotifyAccess=main
ExecStart={turner} guard --config {d.config_path} --log {logs}/guard.csv
WorkingDirectory={home}
WatchdogSec={watchdog}
{_restart(d)}{_hardening(USERS["guard"], [logs])}StandardOutput=journal

[Install]
WantedBy=multi-user.target
"""
    return [Unit("systemd/system/turner-guard.service", text)]


def _nav(config, turner: str, base: str) -> list[Unit]:  # noqa: ANN001
    d = config.deploy
    home = posixpath.join(base, "nav")
    logs = posixpath.join(d.log_dir, "nav")
    pki = _under(home, config.opcua.pki_dir)
    watchdog = _seconds(d.nav_watchdog_s)
    text = f"""# Navigation (`turner nav`): an OPC-UA client of the PLC on the IIoT module.
# Ready once its event loop runs; WATCHDOG=1 from that loop: a loop blocked or hung
# stops the pings and systemd kills it after WatchdogSec={watchdog}
# (deploy.nav_watchdog_s). The PLC, missing navigation's commands, stops the machine;
# a restarted navigation does not arm: the PLC needs the operator's Arm.
# Its PKI ({pki}): navigation's certificate, key and credentials, copied from the
# PLC's `turner certs` output, owner-only.
[Unit]
Description=turner navigation
After=network-online.target sys-subsystem-net-devices-can0.device
Wants=network-online.target
{_start_limit(d)}
[Service]
Type=notify
NotifyAccess=main
ExecStart={turner} nav --config {d.config_path} --pki-dir {pki} {d.nav_args} --log {logs}/nav.csv
WorkingDirectory={home}
WatchdogSec={watchdog}
{_restart(d)}{_hardening(USERS["nav"], [logs])}StandardOutput=journal

[Install]
WantedBy=multi-user.target
"""
    return [Unit("systemd/system/turner-nav.service", text)]


def _server(config, turner: str, base: str) -> list[Unit]:  # noqa: ANN001
    d = config.deploy
    home = posixpath.join(base, "server")
    logs = posixpath.join(d.log_dir, "server")
    host, _, port = d.server_listen.rpartition(":")
    metrics = config.metrics.server_address
    db = d.server_database_url
    hardening = _hardening(USERS["server"], [logs, posixpath.join(home, "tls")])
    text = f"""# The plant server (`turner server`: starlette under uvicorn), on the plant's server.
# PostgreSQL is the distribution's package (apt-get install postgresql; its own
# postgresql.service); once, as root:
#   runuser -u postgres -- createuser {USERS["server"]}
#   runuser -u postgres -- createdb -O {USERS["server"]} turner
# The schema migration (Alembic) runs before every start (ExecStartPre); ready
# (READY=1) once uvicorn listens. /metrics on {metrics or "off"}.
[Unit]
Description=turner plant server
After=network-online.target postgresql.service
Wants=network-online.target
Requires=postgresql.service
{_start_limit(d)}
[Service]
Type=notify
NotifyAccess=main
ExecStartPre={turner} server --database {db} --migrate-only
ExecStart={turner} server --database {db} --host {host} --port {port} \
--tls-dir {home}/tls{f" --metrics {metrics}" if metrics else ""}
WorkingDirectory={home}
{_restart(d)}{hardening}StandardOutput=journal

[Install]
WantedBy=multi-user.target
"""
    return [Unit("systemd/system/turner-server.service", text)]


SERVICES = {"iiot": ("plc", "guard"), "nav": ("nav",), "server": ("server",)}
_MAKERS = {"plc": _plc, "guard": _guard, "nav": _nav, "server": _server}


def _sysusers(host: str, base: str) -> Unit:
    lines = ["# System users of turner's services on this host (systemd-sysusers)."]
    for svc in SERVICES[host]:
        lines.append(f'u {USERS[svc]} - "turner {svc}" {posixpath.join(base, svc)}')
    return Unit("sysusers.d/turner.conf", "\n".join(lines) + "\n")


def _chain(home: str, folder: str) -> list[str]:
    """``folder`` and the folders between ``home`` and it (tmpfiles makes each with
    the service's owner: no root-owned step inside a service's home)."""
    rel = posixpath.relpath(folder, home)
    if rel.startswith(".."):
        return [folder]
    parts = rel.split("/")
    return [posixpath.join(home, *parts[: i + 1]) for i in range(len(parts))]


def _tmpfiles(config, host: str, base: str) -> Unit:  # noqa: ANN001
    d = config.deploy
    lines = [
        "# State and log folders of turner's services (systemd-tmpfiles --create).",
        "# Secrets (the PKI) owner-only: 0700 folders, 0600 files.",
        f"d {base} 0755 root root -",
        f"d {d.log_dir} 0755 root root -",
        f"z {d.config_path} 0644 root root -",
    ]
    for svc in SERVICES[host]:
        user = USERS[svc]
        home = posixpath.join(base, svc)
        lines.append(f"d {home} 0750 {user} {user} -")
        lines.append(f"d {posixpath.join(d.log_dir, svc)} 0750 {user} {user} -")
        if svc == "plc":
            for folder, mode in (
                (_under(home, config.can.log_dir), "0750"),
                (posixpath.dirname(_under(home, config.uplink.queue_path)), "0700"),
            ):
                lines += [f"d {p} {mode} {user} {user} -" for p in _chain(home, folder)]
        if svc in ("plc", "nav"):
            pki = _under(home, config.opcua.pki_dir)
            lines.append(f"d {pki} 0700 {user} {user} -")
            lines.append(f"Z {pki} - {user} {user} -")  # owned by the service; keys stay 0600
            if svc == "plc":
                lines.append(f"d {posixpath.join(pki, 'rejected')} 0700 {user} {user} -")
        if svc == "server":
            lines.append(f"d {posixpath.join(home, 'tls')} 0700 {user} {user} -")
    return Unit("tmpfiles.d/turner.conf", "\n".join(lines) + "\n")


def host_units(config, host: str, turner: str | None = None) -> list[Unit]:  # noqa: ANN001
    """Every file for ``host``: its services, sysusers and tmpfiles snippets, and
    (on the machine's two computers) the CAN interface's .network file.
    ``turner``: the command in ExecStart (default: <deploy.prefix>/venv/bin/turner)."""
    if host not in HOSTS:
        raise ValueError(f"host must be one of {', '.join(HOSTS)}, got {host!r}")
    d = config.deploy
    turner = turner or posixpath.join(d.prefix, "venv", "bin", "turner")
    base = d.state_dir
    units: list[Unit] = []
    for svc in SERVICES[host]:
        units += _MAKERS[svc](config, turner, base)
    units.append(_sysusers(host, base))
    units.append(_tmpfiles(config, host, base))
    if host in ("iiot", "nav"):
        bitrate = getattr(config.can, "bitrate", BITRATE_BPS) or BITRATE_BPS
        units.append(can_network(int(bitrate), d.can_restart_s))
    return units


def unit_bitrate(network_text: str) -> int:
    """The BitRate of a generated .network file (for the doctor and the tests)."""
    for line in network_text.splitlines():
        if line.startswith("BitRate="):
            return int(line.split("=", 1)[1])
    return 0

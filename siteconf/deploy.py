"""How the processes run on the machine's two computers and the plant's server:
the ``[deploy]`` and ``[metrics]`` sections (`turner deploy units` writes the
systemd units from them; `turner doctor` checks a host against them).

The IIoT module runs the PLC (scan process and its communication process) and
the guard; the navigation module runs navigation; the plant server runs the
plant server and its PostgreSQL.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from safety.params import Strict


def _address(value: str) -> str:
    if value == "":
        return value
    host, sep, port = value.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{value!r}: expected HOST:PORT (or '' for off)")
    return value


class Metrics(Strict):
    """Prometheus endpoints (prometheus-client), each off the scan's process."""

    comm_address: str = Field(
        default="",
        description="the communication process's /metrics listens here, e.g. 127.0.0.1:9464 "
        "('': off)",
    )
    server_address: str = Field(
        default="", description="the plant server's /metrics, e.g. 127.0.0.1:9465 ('': off)"
    )

    _check = field_validator("comm_address", "server_address")(_address)


class Deploy(Strict):
    """The systemd units of each host (`turner deploy units`)."""

    prefix: str = Field(default="/opt/turner", description="installation: <prefix>/venv/bin/turner")
    config_path: str = Field(
        default="/etc/turner/site.toml", description="the site configuration on every host"
    )
    state_dir: str = Field(
        default="/var/lib/turner", description="recordings, CAN logs, the uplink queue, PKI"
    )
    log_dir: str = Field(default="/var/log/turner", description="each service's own logs")
    plc_watchdog_s: float = Field(
        default=2.0,
        gt=0,
        le=60,
        allow_inf_nan=False,
        description="WatchdogSec of the PLC: no healthy scan this long, systemd kills it",
    )
    guard_watchdog_s: float = Field(
        default=2.0, gt=0, le=60, allow_inf_nan=False, description="WatchdogSec of the guard"
    )
    nav_watchdog_s: float = Field(
        default=5.0, gt=0, le=60, allow_inf_nan=False, description="WatchdogSec of navigation"
    )
    restart_s: float = Field(
        default=2.0, gt=0, allow_inf_nan=False, description="RestartSec after a failure"
    )
    start_limit_burst: int = Field(
        default=5, ge=1, description="at most this many starts per start_limit_interval_s"
    )
    start_limit_interval_s: float = Field(
        default=60.0, gt=0, allow_inf_nan=False, description="the start limit's window"
    )
    can_restart_s: float = Field(
        default=0.1,
        gt=0,
        le=60,
        allow_inf_nan=False,
        description="can0 restart delay after bus-off (systemd-networkd RestartSec)",
    )
    lock_memory: Literal["auto", "on", "off"] = Field(
        default="auto",
        description="mlockall in the scan process (auto: when systemd started it)",
    )
    nav_args: str = Field(
        default="--follow /etc/turner/route.json --gnss-port 10110",
        description="the navigation unit's arguments after `turner nav --config ...`",
    )
    server_listen: str = Field(
        default="0.0.0.0:8443", description="the plant server's HTTPS address (uvicorn)"
    )
    server_database_url: str = Field(
        default="postgresql+psycopg:///turner?host=/run/postgresql",
        description="the plant server's database (the distribution's PostgreSQL)",
    )

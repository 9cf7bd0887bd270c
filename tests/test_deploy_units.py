"""`turner deploy units`: the systemd units of the IIoT module, the navigation module
and the plant server, checked by systemd's own tools on this machine:

- ``systemd-analyze verify`` on every service (syntax, every key known, the
  ExecStart/ExecStartPre commands executable, the units they name resolvable);
- ``systemd-sysusers --root`` and ``systemd-tmpfiles --create --root`` apply the
  users and folders into a scratch root (owners, modes, no unsafe path step);
- what each unit must say (notify + watchdog from the configuration, its own user,
  the real-time limits, the sandbox, the start limit, can0's bit rate from the DBC).

A restarted PLC comes back in STOCK and does not arm by itself: a real stack is
driven in AUTO, its PLC killed as systemd's watchdog kills it, and a new one started.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomli_w

from dbc.contract import BITRATE_BPS
from plc.config import TurnerConfig
from siteconf.units import USERS, host_units

ROOT = Path(__file__).resolve().parents[1]
SITE = {
    "comm": {"scan_cpu": 1},
    "deploy": {"plc_watchdog_s": 1.5, "guard_watchdog_s": 0.8, "nav_watchdog_s": 4.0},
    "metrics": {"comm_address": "127.0.0.1:9464", "server_address": "127.0.0.1:9465"},
}
needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed"
)


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """A unit file's sections -> key -> values (keys may repeat)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for line in text.splitlines():
        if not line.strip() or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            current = sections.setdefault(line.strip("[]"), {})
            continue
        key, _, val = line.partition("=")
        current.setdefault(key, []).append(val)  # type: ignore[union-attr]
    return sections


@pytest.fixture(scope="module")
def units(tmp_path_factory):
    """Every host's files, written by the command, ExecStart at a real executable."""
    out = tmp_path_factory.mktemp("units")
    site = out / "site.toml"
    site.write_text(tomli_w.dumps(SITE))
    turner = out / "bin" / "turner"
    turner.parent.mkdir()
    turner.write_text(f'#!/bin/sh\nexec {sys.executable} -m turner "$@"\n')
    turner.chmod(0o755)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    files: dict[str, dict[str, Path]] = {}
    for host in ("iiot", "nav", "server"):
        proc = subprocess.run(
            [sys.executable, "-m", "turner", "deploy", "units", "--site", str(site)]
            + ["--host", host, "--out", str(out / host), "--turner", str(turner)],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        files[host] = {Path(p).name: Path(p) for p in proc.stdout.split()}
    return files


def test_each_host_gets_its_services_and_no_hmi(units):
    assert sorted(units["iiot"]) == [
        "80-turner-can0.network",
        "turner-guard.service",
        "turner-plc.service",
        "turner.conf",  # sysusers.d and tmpfiles.d (two folders)
    ]
    assert sorted(units["nav"]) == ["80-turner-can0.network", "turner-nav.service", "turner.conf"]
    assert sorted(units["server"]) == ["turner-server.service", "turner.conf"]
    assert not any("hmi" in name for host in units.values() for name in host)


@needs_systemd
def test_systemd_analyze_verify_accepts_every_service(units):
    checked = []
    for host in units.values():
        for name, path in host.items():
            if not name.endswith(".service"):
                continue
            proc = subprocess.run(
                ["systemd-analyze", "verify", str(path)], capture_output=True, text=True, timeout=60
            )
            # rc 0 and not a word: an unknown key or a bad value is only a warning.
            assert proc.returncode == 0 and not (proc.stdout + proc.stderr).strip(), (
                name,
                proc.stdout + proc.stderr,
            )
            checked.append(name)
    assert len(checked) == 4


@needs_systemd
def test_verify_catches_a_broken_unit(units, tmp_path):
    """The check above can fail: a misspelt key and a missing binary are reported."""
    text = units["iiot"]["turner-guard.service"].read_text()
    bad = tmp_path / "turner-guard.service"
    bad.write_text(text.replace("WatchdogSec=", "WatchdogSecs="))
    proc = subprocess.run(["systemd-analyze", "verify", str(bad)], capture_output=True, text=True)
    assert "Unknown key" in proc.stderr
    bad.write_text(re.sub(r"ExecStart=\S+", "ExecStart=/nonexistent/turner", text))
    proc = subprocess.run(["systemd-analyze", "verify", str(bad)], capture_output=True, text=True)
    assert proc.returncode != 0 and "not executable" in proc.stderr


@needs_systemd
@pytest.mark.parametrize("host", ["iiot", "nav", "server"])
def test_sysusers_and_tmpfiles_apply_into_a_scratch_root(units, tmp_path, host):
    if shutil.which("systemd-sysusers") is None or shutil.which("systemd-tmpfiles") is None:
        pytest.skip("systemd-sysusers/tmpfiles not installed")
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    sysusers = units[host]["turner.conf"].parent.parent / "sysusers.d" / "turner.conf"
    tmpfiles = sysusers.parent.parent / "tmpfiles.d" / "turner.conf"
    p = subprocess.run(
        ["systemd-sysusers", f"--root={root}", str(sysusers)], capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr
    passwd = {line.split(":")[0]: int(line.split(":")[2]) for line in (root / "etc/passwd").open()}
    p = subprocess.run(
        ["systemd-tmpfiles", "--create", f"--root={root}", str(tmpfiles)],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0 and "unsafe" not in p.stderr, p.stderr
    services = {"iiot": ("plc", "guard"), "nav": ("nav",), "server": ("server",)}[host]
    for svc in services:
        home = root / "var/lib/turner" / svc
        assert home.stat().st_uid == passwd[USERS[svc]]
        assert (home.stat().st_mode & 0o007) == 0  # others: nothing
        if svc in ("plc", "nav"):
            pki = home / "pki"
            assert pki.stat().st_mode & 0o777 == 0o700 and pki.stat().st_uid == passwd[USERS[svc]]


def test_the_plc_unit_says_what_the_scan_needs(units):
    u = parse_unit(units["iiot"]["turner-plc.service"].read_text())
    s = u["Service"]
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
    assert s["WatchdogSec"] == ["1500ms"]  # deploy.plc_watchdog_s
    assert s["User"] == ["turner-plc"]
    assert s["LimitRTPRIO"] == [str(TurnerConfig().runtime.rt_priority)]
    assert s["LimitMEMLOCK"] == ["infinity"]
    assert s["CPUAffinity"] == ["1"]  # comm.scan_cpu
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp"):
        assert s[key] == ["yes"], key
    assert s["ProtectSystem"] == ["strict"]
    assert "RestrictRealtime" not in s  # the scan's SCHED_FIFO
    writable = s["ReadWritePaths"][0].split()
    assert writable == [
        "/var/log/turner/plc",
        "/var/lib/turner/plc/runs/can",
        "/var/lib/turner/plc/uplink",
        "/var/lib/turner/plc/pki/rejected",
    ]
    assert s["Restart"] == ["on-failure"]
    assert u["Unit"]["StartLimitBurst"] == ["5"]
    text = units["iiot"]["turner-plc.service"].read_text()
    assert "comes back in STOCK and never arms by itself" in text
    assert "/metrics on 127.0.0.1:9464" in text


def test_every_service_has_its_own_user_and_the_sandbox(units):
    users = set()
    for host in units.values():
        for name, path in host.items():
            if name.endswith(".service"):
                s = parse_unit(path.read_text())["Service"]
                users.add(s["User"][0])
                assert s["ProtectSystem"] == ["strict"] and s["NoNewPrivileges"] == ["yes"]
                assert s["Type"] == ["notify"] and s["Restart"] == ["on-failure"]
    assert users == set(USERS.values())
    g = parse_unit(units["iiot"]["turner-guard.service"].read_text())["Service"]
    n = parse_unit(units["nav"]["turner-nav.service"].read_text())["Service"]
    assert g["WatchdogSec"] == ["800ms"] and n["WatchdogSec"] == ["4s"]


def test_can0_comes_up_at_the_dbc_bitrate_with_bus_off_restart(units):
    for host in ("iiot", "nav"):
        net = parse_unit(units[host]["80-turner-can0.network"].read_text())
        assert net["Match"]["Name"] == ["can0"]
        assert net["CAN"]["BitRate"] == [str(BITRATE_BPS)]
        assert net["CAN"]["RestartSec"] == ["100ms"]


def test_the_plant_server_migrates_before_start_behind_postgresql(units):
    u = parse_unit(units["server"]["turner-server.service"].read_text())
    assert u["Unit"]["Requires"] == ["postgresql.service"]
    assert "postgresql.service" in u["Unit"]["After"][0]
    assert u["Service"]["ExecStartPre"][0].endswith("--migrate-only")
    assert "--metrics 127.0.0.1:9465" in u["Service"]["ExecStart"][0]


def test_migrate_only_migrates_and_exits(tmp_path):
    db = f"sqlite:///{tmp_path / 'c.sqlite'}"
    p = subprocess.run(
        [sys.executable, "-m", "turner", "server", "--database", db, "--migrate-only"],
        capture_output=True,
        text=True,
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        },
        timeout=120,
    )
    assert p.returncode == 0 and "migrated sqlite" in p.stdout, p.stderr


def test_bad_site_configuration_stops_naming_the_key(tmp_path):
    site = tmp_path / "site.toml"
    site.write_text(tomli_w.dumps({"deploy": {"plc_watchdog_s": -1}}))
    p = subprocess.run(
        [sys.executable, "-m", "turner", "deploy", "units", "--site", str(site)]
        + ["--host", "iiot", "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        },
        timeout=60,
    )
    assert p.returncode == 2 and "deploy.plc_watchdog_s" in p.stderr, p.stderr
    assert not (tmp_path / "o").exists()


def test_host_units_in_process_match_the_defaults():
    units = host_units(TurnerConfig(), "iiot")
    plc = next(u for u in units if u.path.endswith("turner-plc.service"))
    assert "ExecStart=/opt/turner/venv/bin/turner plc --config /etc/turner/site.toml" in plc.text
    assert "# CPUAffinity: comm.scan_cpu is -1 (none)" in plc.text
    with pytest.raises(ValueError, match="host must be one of"):
        host_units(TurnerConfig(), "hmi")


def test_the_plc_refuses_a_pki_secret_others_can_read(tmp_path):
    """The PLC does not start on a private key that others can read, naming it."""
    from gateway.certs import PkiLayout, create_pki

    pki = tmp_path / "pki"
    create_pki(pki, pki / "users.toml")
    key = PkiLayout(pki).server_key
    key.chmod(0o644)
    cfg = tmp_path / "turner.toml"
    cfg.write_text(
        tomli_w.dumps({"opcua": {"pki_dir": str(pki), "users_file": str(pki / "users.toml")}})
    )
    p = subprocess.run(
        [sys.executable, "-m", "turner", "plc", "--config", str(cfg), "--can-interface"]
        + ["virtual", "--duration-s", "1", "--can-log", str(tmp_path / "can.log")],
        capture_output=True,
        text=True,
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        },
        timeout=120,
    )
    assert p.returncode == 2, p.stdout + p.stderr
    assert str(key) in p.stderr and "0644" in p.stderr and "readable" in p.stderr, p.stderr


@pytest.mark.bench
@pytest.mark.hazard("H1")
def test_a_restarted_plc_comes_back_in_stock_and_does_not_arm(tmp_path):
    """Killed in AUTO as systemd's watchdog kills it (SIGABRT), started again with the
    same configuration and state folder while navigation keeps commanding: STOCK at
    READY, and it stays there (no ARMING, no AUTO) without an operator's Arm."""
    from bench.observe import TOLERANT_STACK, cruise_script, start_driving
    from bench.procs import spawn
    from bench.stack import Stack

    with Stack(tmp_path / "run", **TOLERANT_STACK) as stack:
        start_driving(stack, cruise_script(tmp_path / "cruise.toml"))
        plc = stack.procs["plc"]
        plc.popen.send_signal(6)  # SIGABRT: systemd's WatchdogSignal
        plc.popen.wait(timeout=10)
        again = spawn(
            ["plc", "--config", str(stack.config_path), "--can-log", str(tmp_path / "can2.log")],
            tmp_path / "plc2.log",
            name="plc2",
        )
        stack.group.add(again)
        m = again.wait_for_line(r"READY mode=(\w+)", 90.0)
        assert m.group(1) == "STOCK"
        time.sleep(5.0)  # navigation reconnects and commands; the MCU is in stock
        log = (tmp_path / "plc2.log").read_text()
        again.terminate(timeout_s=8.0)
    modes = re.findall(r"EVENT .*?mode=(\w+)", log)
    assert not {"ARMING", "AUTO"} & set(modes), modes


@pytest.mark.bench
def test_the_server_units_commands_migrate_then_serve_on_postgresql(tmp_path):
    """The server unit's own ExecStartPre and ExecStart, run as written, against the
    distribution's PostgreSQL (a private cluster of its binaries): the migration
    creates the schema, then the server answers /health and /metrics."""
    import shlex
    import ssl

    import httpx
    import sqlalchemy as sa

    from bench.pg_cluster import fresh_database, pg_cluster
    from bench.procs import spawn
    from tests.opcua_helpers import free_port

    turner = tmp_path / "turner"
    turner.write_text(f'#!/bin/sh\nexec {sys.executable} -m turner "$@"\n')
    turner.chmod(0o755)
    port, mport = free_port(), free_port()
    with pg_cluster() as cluster:
        db = fresh_database(cluster)
        site = tmp_path / "site.toml"
        site.write_text(
            tomli_w.dumps(
                {
                    "deploy": {
                        "server_database_url": db,
                        "server_listen": f"127.0.0.1:{port}",
                        "state_dir": str(tmp_path / "state"),
                    },
                    "metrics": {"server_address": f"127.0.0.1:{mport}"},
                }
            )
        )
        config = __import__("plc.config", fromlist=["load_config"]).load_config(site)
        text = next(u for u in host_units(config, "server", str(turner)) if "service" in u.path)
        service = parse_unit(text.text)["Service"]
        (tmp_path / "state" / "server").mkdir(parents=True)
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        }
        pre = subprocess.run(
            shlex.split(service["ExecStartPre"][0]),
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert pre.returncode == 0, pre.stderr
        engine = sa.create_engine(db.replace("postgresql://", "postgresql+psycopg://"))
        assert {"readings", "batches"} <= set(sa.inspect(engine).get_table_names())
        engine.dispose()
        args = shlex.split(service["ExecStart"][0])
        assert Path(args[0]) == turner
        proc = spawn(args[1:], tmp_path / "server.log", env=env, name="server")
        try:
            proc.wait_for_line(r"READY url=", 60.0)
            cafile = tmp_path / "state" / "server" / "tls" / "cert.pem"
            http = httpx.Client(verify=ssl.create_default_context(cafile=cafile), timeout=10)
            health = http.get(f"https://127.0.0.1:{port}/health").json()
            metrics = httpx.get(f"http://127.0.0.1:{mport}/metrics", timeout=10).text
        finally:
            proc.terminate()
    assert health == {"status": "ok", "database": "postgresql"}
    assert "turner_server_database_seconds_count" in metrics

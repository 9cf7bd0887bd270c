"""`turner doctor`: each check passes on a good host and fails on a condition made
on purpose, with a detail that says what to fix.

This machine's kernel has no AF_CAN (no SocketCAN, no vcan): the CAN interface's
checks parse ``ip -details -json link show can0`` output held as data
(tests/data/ip-link-can0.json, written in iproute2's JSON layout of a CAN link:
linkinfo.info_data with state, berr_counter, restart_ms, bittiming.bitrate) and
edited per case. The bus checks listen on real python-can buses (virtual; the
bench's hub), the port checks on real loopback sockets.
"""

from __future__ import annotations

import copy
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
import tomli_w

from dbc.contract import BITRATE_BPS, MCU_STATUS, frame_id
from turner import doctor_checks as dc

ROOT = Path(__file__).resolve().parents[1]
CAPTURED = json.loads((ROOT / "tests/data/ip-link-can0.json").read_text())


def states(rows):
    return {r.name: r.state for r in rows}


def edited(**changes):
    links = copy.deepcopy(CAPTURED)
    link = links[0]
    data = link["linkinfo"]["info_data"]
    if "flags" in changes:
        link["flags"] = changes["flags"]
    if "bitrate" in changes:
        data["bittiming"]["bitrate"] = changes["bitrate"]
    if "state" in changes:
        data["state"] = changes["state"]
    if "kind" in changes:
        link["linkinfo"]["info_kind"] = changes["kind"]
    return json.dumps(links)


def test_can_link_good_as_captured():
    rows = dc.link_checks(json.dumps(CAPTURED), BITRATE_BPS)
    assert [r.state for r in rows] == ["PASS"] * 3, rows


@pytest.mark.parametrize(
    ("change", "failing", "says"),
    [
        ({"flags": ["NOARP", "ECHO"]}, "can0 up", "flags NOARP,ECHO"),
        ({"kind": "vcan"}, "can0 up", "kind vcan"),
        ({"bitrate": 250000}, "can0 bitrate", "bitrate 500000"),
        ({"state": "ERROR-PASSIVE"}, "can0 controller state", "ERROR-PASSIVE"),
        ({"state": "BUS-OFF"}, "can0 controller state", "BUS-OFF"),
    ],
)
def test_can_link_failures(change, failing, says):
    rows = dc.link_checks(edited(**change), BITRATE_BPS)
    bad = [r for r in rows if r.failed]
    assert [r.name for r in bad] == [failing]
    assert says in bad[0].detail


def test_can_link_missing_or_unreadable():
    assert dc.link_checks("[]", BITRATE_BPS)[0].failed
    assert "no interface can0" in dc.link_checks("[]", BITRATE_BPS)[0].detail
    assert "cannot parse" in dc.link_checks("", BITRATE_BPS)[0].detail


def test_frames_seen_on_a_real_bus_and_missing():
    channel = f"doctor-{uuid.uuid4().hex}"
    listen = can.Bus(interface="virtual", channel=channel)
    send = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def mcu():
        while not stop.wait(0.02):
            send.send(
                can.Message(
                    arbitration_id=frame_id(MCU_STATUS), data=bytes(8), is_extended_id=False
                )
            )

    t = threading.Thread(target=mcu, daemon=True)
    t.start()
    try:
        rows = dc.frames_seen(listen, {MCU_STATUS: frame_id(MCU_STATUS), "Nothing": 0x7AB}, 0.5)
    finally:
        stop.set()
        t.join()
        listen.shutdown()
        send.shutdown()
    assert states(rows) == {"MCU_Status on the bus": "PASS", "Nothing on the bus": "FAIL"}
    assert "0 frames" in rows[1].detail


def test_realtime_rights():
    inf = __import__("resource").RLIM_INFINITY
    good = dc.realtime_checks(20, (99, 99), (inf, inf), caps=0)
    assert [r.state for r in good] == ["PASS", "PASS"]
    bad = dc.realtime_checks(20, (0, 0), (65536, 65536), caps=0)
    assert [r.state for r in bad] == ["FAIL", "FAIL"]
    assert "LimitRTPRIO" in bad[0].detail and "LimitMEMLOCK=infinity" in bad[1].detail
    caps = 1 << 23 | 1 << 14  # CAP_SYS_NICE, CAP_IPC_LOCK: the limits do not matter
    assert [r.state for r in dc.realtime_checks(20, (0, 0), (65536, 65536), caps)] == ["PASS"] * 2


def test_clock():
    assert dc.clock_check((0, 0x2001, 500)).state == "PASS"  # TIME_OK, PLL
    unsynced = dc.clock_check((5, 0x0040, 16_000_000))
    assert unsynced.failed and "chrony" in unsynced.detail
    assert dc.clock_check((5, 0x0040, 16_000_000), bench=True).state == "SKIP"


@pytest.fixture
def pki(tmp_path):
    from gateway.certs import create_pki

    root = tmp_path / "pki"
    create_pki(root, root / "users.toml")
    return root


def test_pki_present_owned_and_private(pki):
    assert [r.state for r in dc.pki_checks(pki, pki / "users.toml")] == ["PASS", "PASS"]


def test_pki_failures(pki):
    from gateway.certs import PkiLayout

    key = PkiLayout(pki).server_key
    key.chmod(0o640)
    rows = dc.pki_checks(pki, pki / "users.toml")
    assert rows[1].failed and str(key) in rows[1].detail and "0640" in rows[1].detail
    key.chmod(0o600)
    foreign = dc.pki_checks(pki, pki / "users.toml", uid=os.getuid() + 4242)
    assert foreign[1].failed and "not owned by uid" in foreign[1].detail
    (pki / "users.toml").unlink()
    rows = dc.pki_checks(pki, pki / "users.toml")
    assert rows[0].failed and "users.toml" in rows[0].detail and "turner certs" in rows[0].detail


def test_site_configuration(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(tomli_w.dumps({"deploy": {"plc_watchdog_s": 1.0}}))
    assert dc.config_check(str(good))[0].state == "PASS"
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps({"runtime": {"period_s": 5.0}}))
    row, config = dc.config_check(str(bad))
    assert row.failed and "runtime.period_s" in row.detail and config is None


def _serve_once(payload: bytes) -> int:
    srv = socket.create_server(("127.0.0.1", 0))

    def one():
        conn, _ = srv.accept()
        with conn:
            conn.sendall(payload)
            time.sleep(0.5)
        srv.close()

    threading.Thread(target=one, daemon=True).start()
    return srv.getsockname()[1]


def _nmea(body: str) -> bytes:
    x = 0
    for ch in body.encode():
        x ^= ch
    return f"${body}*{x:02X}\r\n".encode()


def test_gnss_port():
    port = _serve_once(_nmea("GNGGA,120000.00,4812.49,N,01622.43,E,4,12,0.7,171.0,M,0,M,,"))
    assert dc.nmea_check("127.0.0.1", port, 2.0).state == "PASS"
    port = _serve_once(b"$GNGGA,120000.00,4812.49,N*00\r\n")  # a wrong checksum
    assert dc.nmea_check("127.0.0.1", port, 1.0).failed
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()  # nothing listens there
    row = dc.nmea_check("127.0.0.1", port, 1.0)
    assert row.failed and "cannot read" in row.detail


def test_lidar_packets():
    """UDP: the sensor's own data packets (a VLP-32C's from the bench's encoder
    pass; garbage alone and silence fail)."""
    import numpy as np

    from sensing.velodyne.stream import FiringStream

    stream = FiringStream(600.0, "strongest", time.time())
    f = stream.packets(0, 1)
    good = stream.encode(f, np.full(f.laser_cdeg.shape, 5.0))[0]
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    uport = probe.getsockname()[1]
    probe.close()

    def send_later(payloads):
        time.sleep(0.3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for p in payloads:
                s.sendto(p, ("127.0.0.1", uport))

    threading.Thread(target=send_later, args=([b"\x00" * 1206, good],), daemon=True).start()
    row = dc.lidar_check(f"udp://127.0.0.1:{uport}", 2.0)
    assert row.state == "PASS" and "VLP-32C data packet (strongest return)" in row.detail
    assert "garbage" in row.detail
    threading.Thread(target=send_later, args=([b"\x00" * 1206],), daemon=True).start()
    row = dc.lidar_check(f"udp://127.0.0.1:{uport}", 1.0)
    assert row.failed and "garbage" in row.detail
    assert dc.lidar_check(f"udp://127.0.0.1:{uport}", 0.3).failed
    assert dc.lidar_check("tcp://127.0.0.1:9", 0.1).failed


def test_disk(tmp_path):
    assert dc.disk_check(tmp_path / "not" / "yet", 1).state == "PASS"  # its nearest parent
    row = dc.disk_check(tmp_path, 2**60)
    assert row.failed and "GiB free" in row.detail


def test_versions_against_the_lock(tmp_path):
    lock = tmp_path / "requirements.lock"
    lock.write_text(
        "cantools==45.1.0 \\\n    --hash=sha256:00\nPyYAML==6.0.2 \\\n    --hash=sha256:11\n"
    )
    assert dc.locked_versions(lock.read_text()) == {"cantools": "45.1.0", "pyyaml": "6.0.2"}
    good = dc.versions_check(lock, {"cantools": "45.1.0", "pyyaml": "6.0.2"})
    assert good.state == "PASS"
    bad = dc.versions_check(lock, {"cantools": "46.0.0"})
    assert bad.failed and "cantools 46.0.0 (locked 45.1.0)" in bad.detail
    assert "pyyaml missing" in bad.detail
    assert dc.versions_check(tmp_path / "none.lock").failed


def test_doctor_bench_without_a_hub_fails_with_a_checklist(tmp_path):
    cfg = tmp_path / "turner.toml"
    cfg.write_text(tomli_w.dumps({"can": {"channel": "ws://127.0.0.1:9/"}}))
    p = subprocess.run(
        [sys.executable, "-m", "turner", "doctor", "--bench", "--config", str(cfg)]
        + ["--timeout-s", "0.3", "--gnss", "tcp://127.0.0.1:9", "--lidar", "udp://127.0.0.1:9"],
        capture_output=True,
        text=True,
        env={
            **os.environ,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        },
        cwd=tmp_path,
        timeout=120,
    )
    assert p.returncode == 1, p.stdout + p.stderr
    assert re.search(r"\[FAIL\] bench bus \(hub\)", p.stdout)
    assert re.search(r"\d+ checks: \d+ passed, [1-9]\d* failed", p.stdout)


@pytest.mark.bench
def test_doctor_bench_passes_on_the_bench(tmp_path):
    """The bench's hub, MCU simulator (with its GNSS, IMU and LiDAR) and PKI: every
    check passes (the clock is informational on one host)."""
    from bench.procs import free_udp_port
    from bench.stack import Stack

    port = free_udp_port()
    config = {"sensors": {"lidar": {"data_port": port, "position_port": free_udp_port()}}}
    with Stack(tmp_path / "run", gnss=True, config=config, mcu_args=["--lidar-port", "0"]) as stack:
        p = subprocess.run(
            [sys.executable, "-m", "turner", "doctor", "--bench", "--config"]
            + [str(stack.config_path), "--gnss", f"tcp://127.0.0.1:{stack.gnss_port}"]
            + ["--lidar", f"udp://127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=120,
        )
    (tmp_path / "doctor.txt").write_text(p.stdout)
    print(p.stdout)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "[FAIL]" not in p.stdout
    assert re.search(r"\[(PASS|SKIP)\] clock synchronised", p.stdout)

"""The checks of `turner doctor`: one function per check, each returning Check rows.

Each check reads the host the way the processes will (the CAN link through the
site configuration's bus, the PKI through its layout, the versions through
importlib.metadata) and says in its detail what it saw, so a failing row tells the
field engineer what to fix. The SocketCAN link's checks read ``ip -details -json
link show can0``: ``link_checks`` parses that output (tests feed it captured data).
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import resource
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

PASS, FAIL, SKIP = "PASS", "FAIL", "SKIP"


@dataclass(frozen=True)
class Check:
    name: str
    state: str  # PASS, FAIL or SKIP (not applicable here, said why)
    detail: str

    @property
    def failed(self) -> bool:
        return self.state == FAIL


def _ok(name: str, good: bool, detail: str) -> Check:
    return Check(name, PASS if good else FAIL, detail)


# -- the CAN interface (SocketCAN) ----------------------------------------------------


def link_checks(
    ip_json: str | list[dict[str, Any]], bitrate_bps: int, name: str = "can0"
) -> list[Check]:
    """``ip -details -json link show NAME``: up, at the DBC's bit rate, ERROR-ACTIVE."""
    try:
        links = json.loads(ip_json) if isinstance(ip_json, str) else ip_json
    except ValueError as err:
        return [Check(f"{name} up", FAIL, f"cannot parse `ip -json` output: {err}")]
    link = next((item for item in links if item.get("ifname") == name), None)
    if link is None:
        return [Check(f"{name} up", FAIL, f"no interface {name} (ip link show {name})")]
    flags = link.get("flags", [])
    up = "UP" in flags and link.get("operstate") in ("UP", "UNKNOWN")
    info = link.get("linkinfo", {})
    data = info.get("info_data", {})
    rows = [
        _ok(
            f"{name} up",
            up and info.get("info_kind") == "can",
            f"kind {info.get('info_kind', '?')}, flags {','.join(flags)}, "
            f"operstate {link.get('operstate', '?')}",
        )
    ]
    got = data.get("bittiming", {}).get("bitrate")
    rows.append(
        _ok(
            f"{name} bitrate",
            got == bitrate_bps,
            f"{got} bit/s, the DBC's BusSpeed {bitrate_bps} bit/s"
            + (
                ""
                if got == bitrate_bps
                else f" (ip link set {name} type can bitrate {bitrate_bps})"
            ),
        )
    )
    state = data.get("state", "?")
    berr = data.get("berr_counter", {})
    rows.append(
        _ok(
            f"{name} controller state",
            state == "ERROR-ACTIVE",
            f"{state}, error counters tx {berr.get('tx', '?')} rx {berr.get('rx', '?')}, "
            f"restart-ms {data.get('restart_ms', '?')}",
        )
    )
    return rows


def read_link(name: str = "can0") -> str:
    """The output of ``ip -details -json link show NAME`` ('' if ip fails)."""
    try:
        p = subprocess.run(
            ["ip", "-details", "-json", "link", "show", name],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return p.stdout if p.returncode == 0 else ""


# -- frames on the bus ----------------------------------------------------------------


def frames_seen(bus: Any, frame_ids: dict[str, int], timeout_s: float) -> list[Check]:
    """Each named frame received on ``bus`` within ``timeout_s`` (counts and rates)."""
    counts = dict.fromkeys(frame_ids, 0)
    by_id = {fid: n for n, fid in frame_ids.items()}
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        msg = bus.recv(0.05)
        if msg is not None and not msg.is_error_frame and msg.arbitration_id in by_id:
            counts[by_id[msg.arbitration_id]] += 1
    span = time.monotonic() - t0
    return [
        _ok(
            f"{name} on the bus",
            n > 0,
            f"{n} frames in {span:.1f} s ({n / span:.0f}/s), id 0x{frame_ids[name]:03X}",
        )
        for name, n in counts.items()
    ]


# -- real-time rights -----------------------------------------------------------------

_CAP_IPC_LOCK, _CAP_SYS_NICE = 14, 23


def _effective_caps(status_text: str | None = None) -> int:
    text = status_text if status_text is not None else Path("/proc/self/status").read_text()
    m = re.search(r"^CapEff:\s*([0-9a-f]+)", text, re.M)
    return int(m.group(1), 16) if m else 0


def realtime_checks(
    rt_priority: int,
    rtprio_limit: tuple[int, int] | None = None,
    memlock_limit: tuple[int, int] | None = None,
    caps: int | None = None,
) -> list[Check]:
    """RLIMIT_RTPRIO at or above the scan's priority and RLIMIT_MEMLOCK unlimited, or
    the capability that makes the limit moot (CAP_SYS_NICE, CAP_IPC_LOCK)."""
    rtprio = rtprio_limit or resource.getrlimit(resource.RLIMIT_RTPRIO)
    memlock = memlock_limit or resource.getrlimit(resource.RLIMIT_MEMLOCK)
    caps = _effective_caps() if caps is None else caps
    nice, ipc = bool(caps >> _CAP_SYS_NICE & 1), bool(caps >> _CAP_IPC_LOCK & 1)
    inf = resource.RLIM_INFINITY
    rt_ok = nice or rtprio[0] == inf or rtprio[0] >= rt_priority
    mem_ok = ipc or memlock[0] == inf
    fmt = lambda v: "unlimited" if v == inf else str(v)  # noqa: E731
    return [
        _ok(
            "real-time priority",
            rt_ok,
            f"RLIMIT_RTPRIO {fmt(rtprio[0])} (the scan needs {rt_priority}: LimitRTPRIO)"
            + (", CAP_SYS_NICE" if nice else ""),
        ),
        _ok(
            "memory locking",
            mem_ok,
            f"RLIMIT_MEMLOCK {fmt(memlock[0])} (mlockall needs unlimited: LimitMEMLOCK=infinity)"
            + (", CAP_IPC_LOCK" if ipc else ""),
        ),
    ]


# -- the clock ------------------------------------------------------------------------

_STA_UNSYNC = 0x0040
_TIME_ERROR = 5


class _Timex(ctypes.Structure):
    _fields_ = [
        ("modes", ctypes.c_uint),
        ("offset", ctypes.c_long),
        ("freq", ctypes.c_long),
        ("maxerror", ctypes.c_long),
        ("esterror", ctypes.c_long),
        ("status", ctypes.c_int),
        ("constant", ctypes.c_long),
        ("precision", ctypes.c_long),
        ("tolerance", ctypes.c_long),
        ("time_sec", ctypes.c_long),
        ("time_usec", ctypes.c_long),
        ("tick", ctypes.c_long),
        ("ppsfreq", ctypes.c_long),
        ("jitter", ctypes.c_long),
        ("shift", ctypes.c_int),
        ("stabil", ctypes.c_long),
        ("jitcnt", ctypes.c_long),
        ("calcnt", ctypes.c_long),
        ("errcnt", ctypes.c_long),
        ("stbcnt", ctypes.c_long),
        ("tai", ctypes.c_int),
        ("_pad", ctypes.c_int * 11),
    ]


def kernel_clock() -> tuple[int, int, int]:
    """adjtimex(2) read-only: (state, status flags, maxerror in µs)."""
    t = _Timex()
    state = ctypes.CDLL(None, use_errno=True).adjtimex(ctypes.byref(t))
    return state, t.status, t.maxerror


def clock_check(clock: tuple[int, int, int] | None = None, bench: bool = False) -> Check:
    """The kernel's clock discipline says synchronised (chrony/ntpd/timesyncd cleared
    STA_UNSYNC): the CAN logs, recordings and the uplink's times agree across hosts."""
    state, status, maxerror = clock or kernel_clock()
    synced = state != _TIME_ERROR and not status & _STA_UNSYNC
    detail = f"adjtimex state {state}, status 0x{status:04x}, maxerror {maxerror} µs"
    if bench and not synced:
        return Check("clock synchronised", SKIP, detail + " (bench: one host, one clock)")
    return _ok("clock synchronised", synced, detail + ("" if synced else " (start chrony)"))


# -- the PKI --------------------------------------------------------------------------


def pki_checks(pki_dir: str | Path, users_file: str | Path, uid: int | None = None) -> list[Check]:
    """The server's certificate and key, the trust list and the users file exist,
    owned by the service's user, secrets readable by it alone."""
    from gateway.certs import PkiLayout
    from gateway.pki_modes import exposed_secrets

    layout = PkiLayout(Path(pki_dir))
    uid = os.getuid() if uid is None else uid
    need = [layout.server_cert, layout.server_key, layout.trusted_dir, Path(users_file)]
    missing = [str(p) for p in need if not p.exists()]
    rows = [
        _ok(
            "PKI present",
            not missing,
            f"{pki_dir}: "
            + (
                "server certificate, key, trust list, users"
                if not missing
                else "missing " + ", ".join(missing) + " (turner certs)"
            ),
        )
    ]
    files = [p for p in need if p.exists()]
    foreign = [f"{p} (uid {p.stat().st_uid})" for p in files if p.stat().st_uid != uid]
    exposed = exposed_secrets(pki_dir, users_file)
    rows.append(
        _ok(
            "PKI owners and modes",
            not foreign and not exposed,
            "; ".join(foreign and [f"not owned by uid {uid}: " + ", ".join(foreign)] or [])
            + "; ".join(exposed)
            or f"owned by uid {uid}; keys and credentials 0600",
        )
    )
    return rows


# -- configuration, ports, disk, versions ---------------------------------------------


def config_check(path: str | None) -> tuple[Check, Any]:
    from plc.config import ConfigError, load_config

    try:
        config = load_config(path)
    except ConfigError as err:
        return Check("site configuration", FAIL, str(err)), None
    return Check("site configuration", PASS, f"{path or 'built-in defaults'}: valid"), config


def nmea_check(host: str, port: int, timeout_s: float) -> Check:
    """GNSS: an NMEA sentence with a valid checksum arrives on the receiver's port."""
    name = f"GNSS NMEA on {host}:{port}"
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.settimeout(timeout_s)
            buf = b""
            limit = time.monotonic() + timeout_s
            while time.monotonic() < limit:
                chunk = sock.recv(4096)
                if not chunk:
                    break
                buf += chunk
                for line in buf.split(b"\n")[:-1]:
                    text = line.strip().decode("ascii", "replace")
                    if _nmea_valid(text):
                        return Check(name, PASS, f"{text[:40]}...")
    except OSError as err:
        return Check(name, FAIL, f"cannot read: {err}")
    return Check(name, FAIL, f"no valid NMEA sentence within {timeout_s:.1f} s")


def _nmea_valid(text: str) -> bool:
    m = re.fullmatch(r"\$([^*]+)\*([0-9A-Fa-f]{2})", text)
    if not m:
        return False
    x = 0
    for ch in m.group(1).encode():
        x ^= ch
    return x == int(m.group(2), 16)


def lidar_check(source: str, timeout_s: float) -> Check:
    """LiDAR: the VLP-32C's data packets arriving on a UDP port (udp://HOST:PORT),
    checked as the guard's reader checks them (sensing/velodyne/packets.py)."""
    from sensing.velodyne.packets import RETURN_MODE_NAMES, check_data_packet

    name = f"LiDAR on {source}"
    kind, _, rest = source.partition("://")
    host, _, port_text = rest.rstrip("/").rpartition(":")
    if kind != "udp" or not port_text.isdigit():
        return Check(name, FAIL, "expected udp://HOST:PORT (the sensor's data port)")
    bad: dict[str, int] = {}
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind((host or "0.0.0.0", int(port_text)))
            deadline = time.monotonic() + timeout_s
            while (left := deadline - time.monotonic()) > 0:
                sock.settimeout(left)
                data = sock.recv(65535)
                why = check_data_packet(data)
                if why is None:
                    mode = RETURN_MODE_NAMES[data[1204]]
                    extra = f", {sum(bad.values())} bad before it {bad}" if bad else ""
                    return Check(name, PASS, f"a VLP-32C data packet ({mode} return){extra}")
                bad[why] = bad.get(why, 0) + 1
    except (OSError, ValueError) as err:
        if not bad:
            return Check(name, FAIL, f"no packet: {err}")
    return Check(name, FAIL, f"no VLP-32C data packet in {timeout_s:g} s; bad packets {bad}")


def disk_check(path: str | Path, min_free_bytes: int) -> Check:
    """Free space where the recordings and CAN logs go."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    usage = shutil.disk_usage(p)
    gib = usage.free / 2**30
    return _ok(
        "free disk for recordings",
        usage.free >= min_free_bytes,
        f"{gib:.1f} GiB free at {p} (need {min_free_bytes / 2**30:.1f} GiB)",
    )


def locked_versions(lock_text: str) -> dict[str, str]:
    """name -> version of every ``name==version`` pin of a requirements lock."""
    pins = {}
    for m in re.finditer(
        r"^([A-Za-z0-9][A-Za-z0-9_.\-]*)(\[[^\]]*\])?==([^\s;\\]+)", lock_text, re.M
    ):
        pins[re.sub(r"[-_.]+", "-", m.group(1)).lower()] = m.group(3)
    return pins


def versions_check(lock_path: str | Path, installed: dict[str, str] | None = None) -> Check:
    """Every distribution of the lock installed at its locked version."""
    path = Path(lock_path)
    if not path.is_file():
        return Check("versions match the lock", FAIL, f"no lock file at {path}")
    pins = locked_versions(path.read_text())
    if installed is None:
        installed = {}
        for dist in metadata.distributions():
            name = dist.metadata.get("Name")
            if name:
                installed.setdefault(re.sub(r"[-_.]+", "-", name).lower(), dist.version)
    wrong = [
        f"{n} {installed.get(n, 'missing')} (locked {v})"
        for n, v in sorted(pins.items())
        if installed.get(n) != v and n not in ("pip", "setuptools")
    ]
    return _ok(
        "versions match the lock",
        not wrong,
        f"{len(pins) - len(wrong)}/{len(pins)} as locked in {path.name}"
        + (": " + ", ".join(wrong[:8]) + (" ..." if len(wrong) > 8 else "") if wrong else ""),
    )

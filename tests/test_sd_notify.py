"""systemd's notify protocol against a real NOTIFY_SOCKET: a unix datagram socket the
test binds, as systemd does for a ``Type=notify`` unit.

The PLC (a real PlcProcess on a python-can virtual bus, and a real `turner plc`
process): READY=1 only once the first scan is done; WATCHDOG=1 from the scan at
the configured rate (half of WATCHDOG_USEC); no ping while the scan is stalled
(hung) and none once it is starved (its overrun fault latched), so systemd kills it.
Navigation's loop pings from its asyncio loop and stops while it is blocked.
"""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

from gateway.sd_notify import Notifier, Watchdog, loop_watchdog, watchdog_interval_s

ROOT = Path(__file__).resolve().parents[1]


class NotifySocket:
    """The systemd side: collects (monotonic time, message) from the socket."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode()))

    def pings(self, t0: float = 0.0, t1: float = float("inf")) -> int:
        return sum(1 for t, m in list(self.messages) if m == "WATCHDOG=1" and t0 <= t < t1)

    def ready_at(self) -> float | None:
        return next((t for t, m in list(self.messages) if "READY=1" in m.split("\n")), None)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()


@pytest.fixture
def notify(tmp_path):
    # A short path: sun_path holds 108 bytes.
    path = Path("/tmp") / f"turner-notify-{uuid.uuid4().hex[:8]}.sock"
    s = NotifySocket(path)
    yield s
    s.close()
    path.unlink(missing_ok=True)


def _wait(pred, timeout_s: float, what: str) -> None:
    limit = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > limit:
            raise AssertionError(what)
        time.sleep(0.01)


def test_notifier_speaks_the_protocol_and_is_silent_outside_systemd(notify):
    n = Notifier({"NOTIFY_SOCKET": notify.path})
    assert n.ready("serving") and n.status("x") and n.stopping()
    _wait(lambda: len(notify.messages) == 3, 2.0, "messages lost")
    assert [m for _, m in notify.messages] == ["READY=1\nSTATUS=serving", "STATUS=x", "STOPPING=1"]
    off = Notifier({})
    assert not off.enabled and not off.ready() and not Watchdog(off, 0.1).beat()
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == 2.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}) == 0.0


def test_watchdog_pings_only_when_healthy_and_due(notify):
    t = [0.0]
    w = Watchdog(Notifier({"NOTIFY_SOCKET": notify.path}), 0.5, clock=lambda: t[0])
    sent = []
    for step in range(40):  # 4 s of 10 ms scans, unhealthy from 2 s on
        t[0] = step * 0.1
        sent.append(w.beat(healthy=t[0] < 2.0))
    assert sum(sent) == 4  # at 0.0, 0.5, 1.0, 1.5 s: every interval, none after
    _wait(lambda: notify.pings() == 4, 2.0, "pings lost")


def _plc(tmp_path, monkeypatch, notify, watchdog_usec: int):
    from gateway.plc_process import PlcProcess
    from plc.config import TurnerConfig

    monkeypatch.setenv("NOTIFY_SOCKET", notify.path)
    monkeypatch.setenv("WATCHDOG_USEC", str(watchdog_usec))
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    config = TurnerConfig.model_validate({"runtime": {"rt_priority": 0}})
    process = PlcProcess(
        config,
        can_interface="virtual",
        can_channel=f"notify-{uuid.uuid4().hex}",
        opcua=False,
        can_log_path=tmp_path / "can.log",
    )
    return process


def _run(process):
    shutdown = threading.Event()
    thread = threading.Thread(target=process.run, args=(shutdown, 30.0), daemon=True)
    thread.start()
    return shutdown, thread


def test_plc_ready_after_its_first_scan_then_pings_at_the_rate_and_none_while_hung(
    tmp_path, monkeypatch, notify
):
    process = _plc(tmp_path, monkeypatch, notify, 400_000)  # WatchdogSec=0.4 s: ping each 0.2 s
    hang = threading.Event()
    scans_at_ready: list[int] = []
    scan = process.program.scan

    def scan_maybe_hung(image, now_s):
        if not scans_at_ready and notify.ready_at() is not None:
            scans_at_ready.append(process.task.stats.scans)
        while hang.is_set():  # the scan thread hangs inside its cycle
            time.sleep(0.005)
        return scan(image, now_s)

    process.program.scan = scan_maybe_hung
    shutdown, thread = _run(process)
    try:
        _wait(lambda: notify.ready_at() is not None, 20.0, "no READY=1")
        t_ready = notify.ready_at()
        time.sleep(2.0)
        t1 = time.monotonic()
        healthy = notify.pings(t_ready, t1)
        hang.set()
        time.sleep(0.3)  # a ping already on its way may land
        t_hung = time.monotonic()
        time.sleep(1.5)
        during = notify.pings(t_hung, time.monotonic())
        hang.clear()
    finally:
        shutdown.set()
        thread.join(10.0)
    assert scans_at_ready and scans_at_ready[0] >= 1  # READY came after the first scan
    # 2 s at one ping per 0.2 s: ~10 (the shared machine may stall a beat or two).
    assert 7 <= healthy <= 12, healthy
    assert during == 0, f"{during} pings while the scan hung"


def test_a_starved_scan_stops_the_pings_for_good(tmp_path, monkeypatch, notify):
    """Scans that overrun their period one after another latch the runtime fault:
    from then on no ping, even though the scan still runs (systemd kills it)."""
    process = _plc(tmp_path, monkeypatch, notify, 400_000)
    starve = threading.Event()
    scan = process.program.scan
    period_s = process.config.runtime.period_s

    def scan_maybe_starved(image, now_s):
        if starve.is_set():
            time.sleep(2.5 * period_s)  # every scan overruns
        return scan(image, now_s)

    process.program.scan = scan_maybe_starved
    shutdown, thread = _run(process)
    try:
        _wait(lambda: notify.ready_at() is not None, 20.0, "no READY=1")
        time.sleep(1.0)
        assert notify.pings() >= 3
        starve.set()
        _wait(lambda: process.task.overrun_fault, 5.0, "no overrun fault")
        time.sleep(0.3)
        t0 = time.monotonic()
        time.sleep(1.5)
        after = notify.pings(t0, time.monotonic())
        still_scanning = process.task.stats.scans
    finally:
        shutdown.set()
        thread.join(10.0)
    assert after == 0, f"{after} pings from a starved scan"
    assert still_scanning > 0


def test_turner_plc_process_notifies_ready_and_pings(tmp_path, notify):
    """The real command, as systemd starts it (NOTIFY_SOCKET, WATCHDOG_USEC)."""
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "NOTIFY_SOCKET": notify.path,
        "WATCHDOG_USEC": "500000",
    }
    cmd = [sys.executable, "-m", "turner", "plc", "--can-interface", "virtual", "--no-opcua"]
    cmd += ["--can-log", str(tmp_path / "can.log"), "--duration-s", "4"]
    proc = subprocess.Popen(
        cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    t_ready = notify.ready_at()
    assert t_ready is not None, out
    assert "READY mode=STOCK" in out
    assert "memory not locked" in out  # says so at start (not under systemd here)
    pings = notify.pings(t_ready)
    assert 5 <= pings <= 18, (pings, out[-2000:])  # ~3.9 s at one per 0.25 s


def test_navigation_loop_pings_and_stops_while_blocked(notify):
    w = Watchdog(Notifier({"NOTIFY_SOCKET": notify.path}), 0.1)

    async def main() -> tuple[int, int]:
        task = asyncio.ensure_future(loop_watchdog(w))
        await asyncio.sleep(1.0)
        t0 = time.monotonic()
        time.sleep(0.3)  # noqa: ASYNC251 - the loop blocked on purpose
        t_block = time.monotonic()
        time.sleep(1.0)  # noqa: ASYNC251
        blocked = notify.pings(t_block, time.monotonic())
        task.cancel()
        return notify.pings(0, t0), blocked

    running, blocked = asyncio.run(main())
    assert running >= 6 and blocked == 0, (running, blocked)


def test_turner_guard_pings_from_its_cycle_and_not_while_silent(tmp_path, notify):
    """The guard's cycle pings with each Guard_Status it sends; told to send nothing
    (``silent S`` on its console, a stalled cycle as the PLC sees it) it stops."""
    ports = []
    for _ in range(2):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
            free.bind(("127.0.0.1", 0))
            ports.append(free.getsockname()[1])
    # No LiDAR sends there: the guard sends FAULT statuses, still one per cycle.
    config = tmp_path / "turner.toml"
    config.write_text(f"[sensors.lidar]\ndata_port = {ports[0]}\nposition_port = {ports[1]}\n")
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "NOTIFY_SOCKET": notify.path,
        "WATCHDOG_USEC": "400000",
    }
    cmd = [sys.executable, "-m", "turner", "guard", "--can-interface", "virtual"]
    cmd += ["--can-channel", f"guard-{uuid.uuid4().hex}", "--config", str(config)]
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        _wait(lambda: notify.ready_at() is not None, 60.0, "no READY=1 from the guard")
        time.sleep(1.5)
        running = notify.pings(notify.ready_at(), time.monotonic())
        proc.stdin.write("silent 3\n")
        proc.stdin.flush()
        time.sleep(0.5)
        t0 = time.monotonic()
        time.sleep(1.5)
        silent = notify.pings(t0, time.monotonic())
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    assert running >= 4, running  # ~7 at one per 0.2 s
    assert silent == 0, silent

"""A full disk stops the recording, never the process: the event line, the flag in the
node's systemd STATUS (what ``systemctl status`` shows of navigation and the guard:
neither publishes a status of its own to the PLC, and neither has a metrics endpoint),
and the node goes on.

Real files and a real process: a file object that raises ENOSPC once it holds 64 KB
(mid-run, as a disk fills), and `turner guard --record DIR` whose guard.mcap is a
symlink to /dev/full (every write: ENOSPC) under a real NOTIFY_SOCKET."""

from __future__ import annotations

import errno
import io
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

from record import channels as ch
from record.raw import sensor_bytes
from record.reader import read_recording
from record.writer import FAILED_FLAG, Recorder, status_with_flag
from tests.test_sd_notify import ROOT, NotifySocket, _wait


class FillingFile(io.FileIO):
    """A real file on disk that is full once it holds ``limit`` bytes."""

    def __init__(self, path: Path, limit: int) -> None:
        super().__init__(path, "wb")
        self.limit = limit

    def write(self, data) -> int:  # type: ignore[override]
        if self.tell() + len(data) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(data)


def test_a_disk_that_fills_mid_run_stops_the_recording_with_the_event_and_the_flag(tmp_path, capfd):
    flags: list[str] = []
    path = tmp_path / "nav.mcap"
    rec = Recorder(
        path, "nav", flush_s=0.0, chunk_size=4096,
        on_failed=flags.append, open_file=lambda p: FillingFile(p, 64 * 1024),
    )  # fmt: skip
    t = 1.0e9
    for i in range(3000):  # the node's loop: every write returns at once, none raises
        rec.write(ch.NAV_NMEA, sensor_bytes(os.urandom(96), t + i, t + i), t + i)
        if i % 100 == 0:
            time.sleep(0.005)  # the writer thread gets to write (and to fail)
    _wait(lambda: rec.failed, 5.0, "the recording did not stop")
    rec.write(ch.NAV_NMEA, sensor_bytes(b"x", t, t), t)
    rec.close()
    assert "No space left" in rec.failed and flags == [rec.failed]  # the flag, once
    assert status_with_flag("navigation running", rec) == (
        f"navigation running; {FAILED_FLAG}: {rec.failed}"
    )
    assert status_with_flag("navigation running", None) == "navigation running"
    err = capfd.readouterr().err
    assert err.count(f"nav: recording stopped ({FAILED_FLAG}): ") == 1 and "goes on" in err
    assert rec.dropped >= 1 and "FAILED" in rec.summary()
    got = read_recording(path)  # what reached the disk before it filled
    assert not got.complete and 0 < len(got.topic(ch.NAV_NMEA)) < 3000


def test_turner_guard_on_a_full_disk_keeps_cycling_with_the_flag_in_its_status(tmp_path):
    import socket

    ports = []
    for _ in range(2):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
            free.bind(("127.0.0.1", 0))
            ports.append(free.getsockname()[1])
    config = tmp_path / "turner.toml"
    config.write_text(f"[sensors.lidar]\ndata_port = {ports[0]}\nposition_port = {ports[1]}\n")
    record = tmp_path / "record"
    record.mkdir()
    (record / "guard.mcap").symlink_to("/dev/full")  # the disk is full
    sock = Path("/tmp") / f"turner-notify-{uuid.uuid4().hex[:8]}.sock"
    notify = NotifySocket(sock)
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "NOTIFY_SOCKET": notify.path,
        "WATCHDOG_USEC": "400000",
    }
    cmd = [sys.executable, "-m", "turner", "guard", "--can-interface", "virtual"]
    cmd += ["--can-channel", f"guard-{uuid.uuid4().hex}", "--config", str(config)]
    cmd += ["--record", str(record)]
    proc = subprocess.Popen(
        cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:

        def flagged() -> float | None:
            return next((t for t, m in list(notify.messages) if FAILED_FLAG in m), None)

        _wait(lambda: flagged() is not None, 60.0, f"no {FAILED_FLAG} in the guard's STATUS")
        t_flag = flagged()
        time.sleep(1.0)
        alive = proc.poll() is None
        pings = notify.pings(t_flag, time.monotonic())  # the cycle goes on after it
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
        notify.close()
        sock.unlink(missing_ok=True)
    status = next(m for _, m in notify.messages if FAILED_FLAG in m)
    assert status.startswith(f"STATUS=guard cycling; {FAILED_FLAG}: ") and "No space left" in status
    assert alive and pings >= 3, (alive, pings)  # ~5 at one per 0.2 s
    assert f"guard: recording stopped ({FAILED_FLAG}): " in out
    assert "FAILED (" in out and "STOPPED" in out  # the summary, and a clean stop


def test_navigation_raises_the_flag_in_its_systemd_status(monkeypatch):
    """turner nav's hook (run_follow's on_record_failed): the flag to the real socket."""
    from turner.nav import _record_failed

    sock = Path("/tmp") / f"turner-notify-{uuid.uuid4().hex[:8]}.sock"
    notify = NotifySocket(sock)
    try:
        monkeypatch.setenv("NOTIFY_SOCKET", notify.path)
        _record_failed("OSError: [Errno 28] No space left on device")
        _wait(lambda: notify.messages, 2.0, "no STATUS from navigation")
    finally:
        notify.close()
        sock.unlink(missing_ok=True)
    assert notify.messages[0][1] == (
        f"STATUS=navigation running; {FAILED_FLAG}: OSError: [Errno 28] No space left on device"
    )

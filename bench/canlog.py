"""Record any python-can bus to a candump log (`turner canlog`, turner/canlog.py).

The bench's independent witness of the bus where there is no hub to do it
(SocketCAN vcan0 or a real interface): a listen-only node that writes every
frame, flushed often so a killed run still has its log. With ``--candump``
(socketcan only) the witness is can-utils' ``candump -L CHANNEL`` instead, a
recorder that shares no code with the project at all (it flushes every line).
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import threading


def record_candump(channel: str, log_path: str) -> int:
    """candump -L CHANNEL > FILE until SIGTERM; its errors go to our stderr."""
    exe = shutil.which("candump")
    if exe is None:
        print("turner canlog: candump not found (apt-get install can-utils)", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with open(log_path, "wb") as log:
        # -D: keep recording when the interface goes down and up again (a fault row)
        proc = subprocess.Popen([exe, "-L", "-D", channel], stdout=log, stdin=subprocess.DEVNULL)
        if stop.wait(0.3) or proc.poll() is not None:  # bound to the socket by then
            proc.terminate()
            return proc.wait() or 2
        print(f"READY canlog candump -L {channel} -> {log_path}", flush=True)
        while not stop.wait(0.2):
            if proc.poll() is not None:
                print(f"turner canlog: candump ended (rc={proc.returncode})", file=sys.stderr)
                return 1
        proc.terminate()
        proc.wait(5.0)
    return 0


def record(
    log_path: str,
    interface: str | None = None,
    channel: str | None = None,
    record_dir: str | None = None,
) -> int:
    """Record the bus (python-can's own configuration, else [can]'s defaults)
    to ``log_path`` until SIGTERM/SIGINT; 2 if the bus cannot be opened. With
    ``record_dir`` also to ``record_dir/bus.mcap`` (record/bus.py)."""
    # here, not at the top: the candump witness starts without python-can's imports
    import can

    from gateway.can_bus import CanBusOpenError, close_bus, open_bus
    from sim.hub import FlushingLogWriter
    from siteconf.config import Can

    try:
        bus = open_bus(Can(), interface=interface, channel=channel)
    except CanBusOpenError as err:
        print(f"turner canlog: {err}", file=sys.stderr)
        return 2
    writer = FlushingLogWriter(log_path)
    listeners: list[can.Listener] = [writer]
    mcap = None
    if record_dir:
        from record.bus import BusRecorder

        mcap = BusRecorder(record_dir, str(channel or "can0"))
        listeners.append(mcap)
    notifier = can.Notifier(bus, listeners)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(f"READY canlog on {getattr(bus, 'channel_info', bus)} -> {log_path}", flush=True)
    stop.wait()
    notifier.stop()
    writer.stop()
    if mcap is not None:
        mcap.stop()
        print(mcap.recorder.summary(), flush=True)
    close_bus(bus)
    return 0

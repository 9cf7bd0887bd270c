"""The guard's verdict cycle: the process around ``GuardNode`` (`turner guard`).

Opens the bus (gateway/node_io.py: the flags, else the environment, else
``[can]``) with filters for MCU_Status and PLC_DriveCommand, starts the
LiDAR reader thread (guard/frames.py: the VLP-32C's UDP packets, its ports
bound before READY), then every Guard_Status cycle (50 ms) sends the latest
verdict (guard/status.py), pings systemd's watchdog from the cycle itself (a
silent or stalled cycle: no ping), answers the bench's fault lines on stdin
and feeds the CAN frames it receives to the node, bounded so a flood cannot
starve the cycle. A dead reader thread latches FAULT. At the end the LiDAR
input's counters and clock go to stdout.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

import can

from dbc import cycle_time_s, load_database
from dbc.contract import DRIVE_COMMAND, GUARD_STATUS, MCU_STATUS
from gateway.node_io import close_bus, open_node_bus, serve_console, start_stdin_reader
from guard.frames import LidarInput, judge_frames
from guard.log import open_log
from guard.node import GuardNode
from record.writer import status_with_flag
from sensing.velodyne.decoder import Vlp32cDecoder


def run(
    config,
    lidar: LidarInput,
    *,
    log_path: str | None,
    can_interface: str | None,
    can_channel: str | None,
    notifier,
    watchdog,
    record_dir: str | None = None,
    record_setup: dict[str, str] | None = None,
    live_port: int | None = None,
) -> int:
    """Run the guard until SIGTERM, SIGINT, ``quit`` or a lost bus; the exit code.

    ``notifier`` and ``watchdog``: systemd's (gateway/sd_notify.py; no-ops outside it)."""
    try:
        bus = open_node_bus(config.can, can_interface, can_channel)
    except Exception as err:  # python-can raises many kinds; all mean "no bus"
        print(f"guard: cannot open CAN bus: {err}", file=sys.stderr)
        return 1
    db = load_database()
    bus.set_filters(
        [
            {"can_id": db.get_message_by_name(n).frame_id, "can_mask": 0x7FF, "extended": False}
            for n in (MCU_STATUS, DRIVE_COMMAND)
        ]
    )
    node = GuardNode(config)
    recording = None
    if record_dir:
        from pathlib import Path

        from guard.recording import GuardRecording
        from record.writer import FAILED_FLAG, Recorder

        meta = {"guard.setup": record_setup} if record_setup else None
        live = None
        if live_port is not None:
            from record.live import LiveServer

            live = LiveServer(live_port, name="turner guard")
            print(f"guard: live: Foxglove WebSocket on ws://127.0.0.1:{live.port}", flush=True)
        rec = Recorder(
            Path(record_dir) / "guard.mcap",
            "guard",
            metadata=meta,
            live=live,
            on_failed=lambda why: notifier.status(f"guard cycling; {FAILED_FLAG}: {why}"),
        )
        recording = GuardRecording(rec, node.params)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    log = open_log(log_path) if log_path else None
    t0 = time.monotonic()
    decoder = Vlp32cDecoder()
    bound = threading.Event()
    reader = threading.Thread(
        target=judge_frames,
        args=(node, lidar, log, stop, t0, decoder, lambda _ports: bound.set(), recording),
        name="guard-lidar-reader",
        daemon=True,
    )
    reader.start()
    if not bound.wait(5.0):  # the ports bound before READY: no packet of the sensor's is missed
        print(
            f"guard: cannot receive the LiDAR's packets on [sensors.lidar] host {lidar.host} "
            f"data_port {lidar.data_port} position_port {lidar.position_port}: {node.failed}",
            file=sys.stderr,
        )
        stop.set()
        close_bus(bus)
        return 2
    console = start_stdin_reader()
    period = cycle_time_s(GUARD_STATUS)
    next_s = 0.0
    rc = 0
    # systemd: READY now (with the recording's flag if it could not start), WATCHDOG=1
    # from the cycle
    notifier.ready(status_with_flag("guard cycling", recording and recording.recorder))
    print(
        f"READY guard, VLP-32C on udp://{lidar.host}:{lidar.data_port} "
        f"(position {lidar.position_port}), field {node.params}",
        flush=True,
    )
    try:
        while not stop.is_set():
            now = time.monotonic() - t0
            serve_console(console, node.control, now, stop)
            if not reader.is_alive() and not stop.is_set():
                node.fail("LiDAR reader thread not running")  # a watch on top of its own
            if now >= next_s:
                data = node.status_frame(now)
                if data is not None:
                    bus.send(
                        can.Message(
                            arbitration_id=node.status.msg.frame_id, data=data, is_extended_id=False
                        )
                    )
                watchdog.beat(data is not None)  # a silent or stalled cycle: no ping
                next_s += period
                if next_s <= now:
                    next_s = now + period
            wait = max(0.0, min(next_s - (time.monotonic() - t0), 0.02))
            msg = bus.recv(wait)
            for _ in range(500):  # bounded: a flood cannot starve the cycle
                if msg is None:
                    break
                if not msg.is_extended_id and not msg.is_error_frame:
                    mono = time.monotonic() - t0
                    if recording is not None:
                        recording.can(msg.arbitration_id, msg.data, time.time(), mono)
                    node.on_can(msg.arbitration_id, msg.data, mono)
                msg = bus.recv(0)
    except Exception as err:  # the bus went away
        print(f"guard: CAN bus lost: {err!r}", file=sys.stderr)
        rc = 1
    finally:
        stop.set()
        close_bus(bus)
        if log is not None:
            log.close()
        if recording is not None:
            recording.flush()
            recording.recorder.close()
            print(f"guard: {recording.recorder.summary()}", flush=True)
    print(f"guard: LiDAR input {decoder.status()}", flush=True)
    print("STOPPED", flush=True)
    return rc

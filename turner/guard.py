"""`turner guard`: the protective field guard as its own process (guard/).

LiDAR frames in (a TCP stream, sensing/lidar_stream.py's format), the verdict
out on CAN as Guard_Status (E2E Profile 11, 50 ms cycle), like a safety
laser scanner's OSSD. The decision is safety/protective_field.py's (pure);
guard/ wires it (guard/cycle.py the process and its cycle, guard/node.py the
state between frames, guard/frames.py the LiDAR input, guard/status.py the
Guard_Status frame, guard/log.py the log); this module parses the arguments:

* frames are read and judged as they arrive (a reader thread): sensor frame
  -> body frame with the ``[lidar]`` mount, the field's length from the
  larger of the commanded speed (PLC_DriveCommand) and the measured one
  (MCU_Status), its curvature from the command, the blind-zone memory moved
  by the measured motion. With no valid speed for ``guard.timeout_s`` the
  field is sized for the fastest the limits allow;
* every cycle the latest verdict goes out; a LiDAR frame captured longer
  than ``guard.frame_timeout_s`` ago (or none yet) makes it FAULT. A frame
  whose capture time is no number, lies in the future (beyond
  ``guard.clock_tolerance_s``) or is already older than the timeout is a bad
  frame: not judged, so the timeout runs on from the last good one;
* any error on the judging path (a frame that cannot be judged, the reader
  thread ended) latches FAULT: the sender never goes on sending the last
  verdict of a judge that no longer judges (``GuardNode.fail``; the main loop
  watches the reader thread). FrameCounter counts the frames judged, so it
  advances exactly when a new frame was judged;
* ``--log FILE``: one CSV row per frame (verdict, distances, field, the
  detector's time);
* stdin takes fault lines for the bench (acknowledged on stdout):
  ``silent S`` (send nothing for S seconds), ``crc S`` (a wrong CRC),
  ``freeze S`` (the alive counter frozen).
"""

from __future__ import annotations

import argparse
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="turner TOML configuration")
    parser.add_argument("--can-interface", help="python-can interface (default: config / env)")
    parser.add_argument("--can-channel", help="python-can channel (default: config / env)")
    parser.add_argument("--lidar", required=True, metavar="tcp://127.0.0.1:PORT", help="frames")
    parser.add_argument("--log", metavar="FILE", help="CSV, one row per LiDAR frame")


def run(args: argparse.Namespace) -> int:
    from gateway.sd_notify import Notifier, Watchdog
    from guard import cycle
    from plc.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as err:
        print(f"guard: {err}", file=sys.stderr)
        return 2
    target = args.lidar.removeprefix("tcp://").rstrip("/")
    host, _, port_text = target.rpartition(":")
    if host not in ("127.0.0.1", "localhost") or not port_text.isdigit():
        print(f"guard: --lidar: expected tcp://127.0.0.1:PORT, got {args.lidar!r}", file=sys.stderr)
        return 2
    notifier = Notifier()  # systemd: READY and WATCHDOG=1 from the guard's cycle
    return cycle.run(
        config,
        host,
        int(port_text),
        log_path=args.log,
        can_interface=args.can_interface,
        can_channel=args.can_channel,
        notifier=notifier,
        watchdog=Watchdog(notifier),
    )

"""`turner guard`: the protective field guard as its own process (guard/).

The VLP-32C's UDP packets in (data and position ports from
``[sensors.lidar]``, decoded with velodyne-decoder, sensing/velodyne/), the
verdict out on CAN as Guard_Status (E2E Profile 11, 50 ms cycle), like a
safety laser scanner's OSSD. The decision is safety/protective_field.py's
(pure); guard/ wires it (guard/cycle.py the process and its cycle,
guard/node.py the state between frames, guard/frames.py the LiDAR input,
guard/status.py the Guard_Status frame, guard/log.py the log); this module
parses the arguments:

* frames are decoded and judged as they arrive (a reader thread): sensor
  frame -> body frame with the ``[lidar]`` mount, the field's length from the
  larger of the commanded speed (PLC_DriveCommand) and the measured one
  (MCU_Status), its curvature from the command, the blind-zone memory moved
  by the measured motion. With no valid speed for ``guard.timeout_s`` the
  field is sized for the fastest the limits allow. Truncated, garbage,
  reordered and duplicated packets are counted and dropped;
* every cycle the latest verdict goes out; a LiDAR frame captured longer
  than ``guard.frame_timeout_s`` ago (or none yet) makes it FAULT. A frame
  whose capture time (the packets' timestamps, the hour from the position
  packet) is no number, lies in the future (beyond
  ``guard.clock_tolerance_s``) or is already older than the timeout is a bad
  frame: not judged, so the timeout runs on from the last good one;
* any error on the judging path (a frame that cannot be judged, the reader
  thread ended) latches FAULT: the sender never goes on sending the last
  verdict of a judge that no longer judges (``GuardNode.fail``; the main loop
  watches the reader thread). FrameCounter counts the frames judged, so it
  advances exactly when a new frame was judged;
* ``--log FILE``: one CSV row per frame (verdict, distances, field, the
  detector's time, the input's counters and the sensor clock's estimate);
* ``--pcap FILE --speed-mps V``: no bus, no cycle: a recording judged
  offline frame by frame at the configured mount, the machine taken as
  going straight at V; one log row per frame, the counters at the end;
* stdin takes fault lines for the bench (acknowledged on stdout):
  ``silent S`` (send nothing for S seconds), ``crc S`` (a wrong CRC),
  ``freeze S`` (the alive counter frozen).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="turner TOML configuration")
    parser.add_argument("--can-interface", help="python-can interface (default: config / env)")
    parser.add_argument("--can-channel", help="python-can channel (default: config / env)")
    parser.add_argument(
        "--lidar",
        metavar="udp://HOST:PORT",
        help="the data packets' address (default: [sensors.lidar] host and data_port)",
    )
    parser.add_argument("--pcap", metavar="FILE", help="judge a recording offline (.pcap[.gz])")
    parser.add_argument(
        "--speed-mps", type=float, default=0.0, metavar="V", help="with --pcap: the machine's speed"
    )
    parser.add_argument("--log", metavar="FILE", help="CSV, one row per LiDAR frame")
    parser.add_argument(
        "--record",
        metavar="DIR",
        help="record the VLP-32C's packets, the CAN frames read and every verdict to "
        "DIR/guard.mcap (default: [record] dir)",
    )
    parser.add_argument(
        "--live",
        type=int,
        metavar="PORT",
        help="serve the recorded channels live over the Foxglove WebSocket on 127.0.0.1:PORT",
    )


def _lidar_input(args: argparse.Namespace, config):
    from guard.frames import LidarInput

    source = LidarInput.from_config(config)
    if args.lidar is None:
        return source
    target = args.lidar.removeprefix("udp://").rstrip("/")
    host, _, port_text = target.rpartition(":")
    if not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"--lidar: expected udp://HOST:PORT, got {args.lidar!r}")
    if int(port_text) == source.position_port:
        raise ValueError(f"--lidar: port {port_text} is [sensors.lidar] position_port")
    return LidarInput(host, int(port_text), source.position_port)


def _offline(args: argparse.Namespace, config) -> int:
    import math
    from collections import Counter

    from guard.frames import judge_pcap
    from guard.log import open_log
    from guard.node import GuardNode

    if not math.isfinite(args.speed_mps):
        print("guard: --speed-mps must be a number", file=sys.stderr)
        return 2
    node = GuardNode(config)
    verdicts: Counter[str] = Counter()
    log = open_log(args.log) if args.log else None
    try:
        decoder = judge_pcap(node, args.pcap, args.speed_mps, _Tee(log, verdicts), config)
    except OSError as err:
        print(f"guard: --pcap {args.pcap}: {err}", file=sys.stderr)
        return 2
    finally:
        if log is not None:
            log.close()
    status = decoder.status()
    print(
        f"guard: {args.pcap}: {status['frames']} frames ({node.frame_counter} judged, "
        f"{node.bad_frames} with a bad capture time), verdicts {dict(sorted(verdicts.items()))}; "
        f"LiDAR input {status}",
        flush=True,
    )
    return 0


class _Tee:
    """The log's file, counting the verdicts of the rows written."""

    def __init__(self, log, verdicts) -> None:
        self._log, self._verdicts = log, verdicts

    def write(self, row: str) -> None:
        self._verdicts[row.split(",", 4)[3]] += 1
        if self._log is not None:
            self._log.write(row)


def run(args: argparse.Namespace) -> int:
    from gateway.sd_notify import Notifier, Watchdog
    from guard import cycle
    from plc.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as err:
        print(f"guard: {err}", file=sys.stderr)
        return 2
    if args.pcap is not None:
        return _offline(args, config)
    try:
        lidar = _lidar_input(args, config)
    except ValueError as err:
        print(f"guard: {err}", file=sys.stderr)
        return 2
    notifier = Notifier()  # systemd: READY and WATCHDOG=1 from the guard's cycle
    return cycle.run(
        config,
        lidar,
        log_path=args.log,
        can_interface=args.can_interface,
        can_channel=args.can_channel,
        notifier=notifier,
        watchdog=Watchdog(notifier),
        record_dir=args.record or config.record.dir or None,
        record_setup={"config_text": Path(args.config).read_text()} if args.config else None,
        live_port=args.live,
    )

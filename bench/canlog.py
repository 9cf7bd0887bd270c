"""`turner canlog --log FILE`: record any python-can bus to a candump log.

The bench's independent witness of the bus where there is no hub to do it
(SocketCAN vcan0 or a real interface): a listen-only node that writes every
frame, flushed often so a killed run still has its log.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import can

from bench.hub import FlushingLogWriter
from gateway.can_bus import CanBusOpenError, close_bus, open_bus
from plc.config import Can


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--can-interface", help="python-can interface (e.g. socketcan)")
    parser.add_argument("--can-channel", help="python-can channel (e.g. vcan0)")
    parser.add_argument("--log", required=True, metavar="FILE", help="candump .log to write")


def run(args: argparse.Namespace) -> int:
    try:
        bus = open_bus(Can(), interface=args.can_interface, channel=args.can_channel)
    except CanBusOpenError as err:
        print(f"turner canlog: {err}", file=sys.stderr)
        return 2
    writer = FlushingLogWriter(args.log)
    notifier = can.Notifier(bus, [writer])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    print(f"READY canlog on {getattr(bus, 'channel_info', bus)} -> {args.log}", flush=True)
    stop.wait()
    notifier.stop()
    writer.stop()
    close_bus(bus)
    return 0

"""`turner canlog --log FILE`: record any python-can bus to a candump log.

The bench's independent witness of the bus where there is no hub to do it
(SocketCAN vcan0 or a real interface): a listen-only node that writes every
frame, flushed often so a killed run still has its log. With ``--candump``
(socketcan only) the witness is can-utils' ``candump -L CHANNEL`` instead, a
recorder that shares no code with the project at all (it flushes every line).

Examples:
  turner canlog --can-interface socketcan --can-channel vcan0 --log runs/bus.log
  turner canlog --candump --can-channel vcan0 --log runs/bus.log
"""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--can-interface", help="python-can interface (e.g. socketcan)")
    parser.add_argument("--can-channel", help="python-can channel (e.g. vcan0)")
    parser.add_argument("--log", required=True, metavar="FILE", help="candump .log to write")
    parser.add_argument(
        "--candump", action="store_true", help="record with can-utils' candump -L (socketcan)"
    )
    parser.add_argument(
        "--record", metavar="DIR", help="also every frame and the PLC/MCU status to DIR/bus.mcap"
    )


def run(args: argparse.Namespace) -> int:
    from bench import canlog

    if args.candump:
        return canlog.record_candump(args.can_channel or "vcan0", args.log)
    return canlog.record(args.log, args.can_interface, args.can_channel, args.record)

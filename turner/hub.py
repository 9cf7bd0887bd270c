"""`turner hub`: the bench's CAN bus without SocketCAN.

A python-can-remote websocket server whose every client gets a python-can
``virtual`` bus on one shared channel, so frames sent by one client reach all
others, as on a wire. It binds to 127.0.0.1 only: nothing leaves loopback.
With ``--log`` a listener on the same virtual channel writes every frame in
candump ``.log`` format (readable by python-can and cantools), flushed often
so a killed run still leaves its log.

Examples:
  turner hub --port 54701 --log runs/hub.log   # the default [can] channel
  turner hub --port 0                          # a free port, printed on READY
"""

from __future__ import annotations

import argparse

from sim.hub import DEFAULT_PORT, serve


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help="TCP port on 127.0.0.1 (0: pick a free one)"
    )
    parser.add_argument("--log", metavar="FILE", help="write every frame in candump .log format")
    parser.add_argument(
        "--record", metavar="DIR", help="record every frame and the PLC/MCU status to DIR/bus.mcap"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log client connections")


def run(args: argparse.Namespace) -> int:
    return serve(args.port, args.log, args.verbose, args.record)

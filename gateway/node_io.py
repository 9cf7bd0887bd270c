"""What the bench's node processes share: their bus from the command line, their console.

The simulated MCU, the IO/operator panel and the protective field guard open
their bus from ``--can-interface``/``--can-channel`` (``BusFlags``), else the
environment, else the ``[can]`` section, close it quietly when the hub has
gone, and take fault lines on stdin, answering each with ``OK`` or ``ERR``
(``serve_console``; ``quit`` stops the node). A contract module: the bench
drives every node through this console.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
from collections.abc import Callable
from typing import Protocol

import can

from siteconf.config import Can


class BusFlags(Protocol):
    """What a node was told about its bus (the --can-interface/--can-channel flags)."""

    can_interface: str | None
    can_channel: str | None


def open_bus(flags: BusFlags, config_can: Can) -> can.BusABC:
    """``open_node_bus`` with a node's bus flags."""
    return open_node_bus(config_can, flags.can_interface, flags.can_channel)


def open_node_bus(
    config_can: Can, interface: str | None = None, channel: str | None = None
) -> can.BusABC:
    """Arguments first, then CAN_INTERFACE/CAN_CHANNEL and python-can's own config
    files, then the [can] section of the turner configuration."""
    if interface or channel:
        return can.Bus(
            interface=interface or config_can.interface, channel=channel or config_can.channel
        )
    if os.environ.get("CAN_INTERFACE"):
        return can.Bus()
    return can.Bus(interface=config_can.interface, channel=config_can.channel)


def close_bus(bus: can.BusABC) -> None:
    """Shut a bus down, also one whose hub has gone (no traceback at exit)."""
    try:
        bus.shutdown()
    except Exception:  # noqa: BLE001 - a remote bus with a dead hub fails here
        bus._is_shutdown = True  # python-can would retry (and fail again) in __del__


def start_stdin_reader() -> queue.Queue[str]:
    """Lines from stdin on a queue; EOF just ends the reader (no quit)."""
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        for line in sys.stdin:
            if line.strip():
                lines.put(line.strip())

    threading.Thread(target=read, name="stdin", daemon=True).start()
    return lines


def serve_console(
    console: queue.Queue[str],
    control: Callable[[str, float], str],
    now_s: float,
    stop: threading.Event,
) -> None:
    """Answer the console lines queued so far: ``quit`` sets ``stop``, a refused
    command prints ``ERR`` and the loop goes on."""
    while not console.empty():
        line = console.get_nowait()
        if line.split()[0].lower() == "quit":
            print("OK quit", flush=True)
            stop.set()
            return
        try:
            print(control(line, now_s), flush=True)
        except ValueError as err:
            print(f"ERR {err}", flush=True)

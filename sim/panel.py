"""The IO/operator panel node on the bench's CAN bus (`turner panel`, turner/panel.py).

Sends IO_Panel (maintenance-mode disable switch, e-stop, reset button) at its
DBC cycle time with E2E protection, and takes operator actions from stdin.
`silent on` makes the node vanish from the bus, which the PLC must treat as
"maintenance switch on" (fail-safe).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import can
import cantools

from dbc import cycle_time_s, load_database
from dbc.contract import SwitchState
from gateway.can_bus import is_transient, recv_tolerant
from gateway.node_io import close_bus, open_node_bus, serve_console, start_stdin_reader
from safety.e2e import E2ESender
from sim.mcu import IO_PANEL, protected
from siteconf.config import ConfigError, load_site_config

RESET_PULSE_S = 0.2


@dataclass
class PanelNode:
    """Panel state and its frame; time comes from the caller."""

    maintenance: bool = False
    estop: bool = False
    silent: bool = False
    db: cantools.database.can.Database | None = None
    reset_until_s: float = float("-inf")
    _sender: E2ESender = field(init=False)

    def __post_init__(self) -> None:
        if self.db is None:
            self.db = load_database()
        self._msg = self.db.get_message_by_name(IO_PANEL)
        profile = protected(self._msg)
        self._sender = E2ESender(profile["data_id"], profile["ext_bit"])
        self.period_s = cycle_time_s(self._msg)

    def frame(self, now_s: float) -> can.Message | None:
        """The IO_Panel frame to send now (None while silent)."""
        if self.silent:
            return None
        raw = self._msg.encode(
            {
                "E2E_CRC": 0,
                "E2E_Counter": 0,
                "E2E_DataIDNibble": 0,
                "E2E_CounterExt": 0,
                "MaintenanceSwitch": int(SwitchState.ON if self.maintenance else SwitchState.OFF),
                "EStop": int(SwitchState.ON if self.estop else SwitchState.OFF),
                "ResetButton": int(now_s < self.reset_until_s),
                "Reserved": 0,
            }
        )
        return can.Message(
            arbitration_id=self._msg.frame_id, data=self._sender.protect(raw), is_extended_id=False
        )

    def control(self, line: str, now_s: float) -> str:
        """Apply one stdin line; returns its acknowledgement. ValueError if bad."""
        words = line.lower().split()
        if not words:
            raise ValueError("empty command")
        cmd, rest = words[0], words[1:]
        if cmd == "reset" and not rest:
            self.reset_until_s = now_s + RESET_PULSE_S
            return "OK reset"
        if cmd in ("maintenance", "estop", "silent"):
            if len(rest) != 1 or rest[0] not in ("on", "off"):
                raise ValueError(f"usage: {cmd} on|off")
            setattr(self, cmd, rest[0] == "on")
            return f"OK {cmd} {rest[0]}"
        raise ValueError(f"unknown command {cmd!r}")


def run_panel(
    config_file: str | None = None,
    can_interface: str | None = None,
    can_channel: str | None = None,
    maintenance: bool = False,
    estop: bool = False,
) -> int:
    """The panel node until SIGTERM/SIGINT (READY/STOPPED on stdout): 2 for a bad
    configuration, 1 if the bus cannot be opened or is lost."""
    try:
        config = load_site_config(config_file)
    except ConfigError as err:
        print(f"panel: {err}", file=sys.stderr)
        return 2
    try:
        bus = open_node_bus(config.can, can_interface, can_channel)
    except Exception as err:  # python-can raises many kinds; all mean "no bus"
        print(f"panel: cannot open CAN bus: {err}", file=sys.stderr)
        return 1
    node = PanelNode(maintenance=maintenance, estop=estop)
    stop = threading.Event()

    def _on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    console = start_stdin_reader()
    rc = 0
    send_errors = 0
    t0 = time.monotonic()
    next_s = 0.0
    print(f"READY panel on {getattr(bus, 'channel_info', bus)}", flush=True)
    try:
        while not stop.is_set():
            now = time.monotonic() - t0
            serve_console(console, node.control, now, stop)
            if now >= next_s:
                frame = node.frame(now)
                if frame is not None:
                    try:
                        bus.send(frame)
                    except can.CanError as err:  # vcan0 down, queue full: ride it out
                        if not is_transient(err):
                            raise
                        send_errors += 1
                        if send_errors in (1, 10, 100):
                            print(f"panel: send failed ({send_errors}x): {err}", file=sys.stderr)
                next_s += node.period_s
                if next_s <= now:
                    next_s = now + node.period_s
            # Drain what others send (a remote bus queues it otherwise) while waiting.
            recv_tolerant(bus, max(0.0, min(next_s - (time.monotonic() - t0), 0.05)))
    except Exception as err:  # the bus went away
        print(f"panel: CAN bus lost: {err!r}", file=sys.stderr)
        rc = 1
    finally:
        close_bus(bus)
    print("STOPPED", flush=True)
    return rc

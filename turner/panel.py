"""`turner panel`: the IO/operator panel node on the bench's CAN bus.

Sends IO_Panel (maintenance-mode disable switch, e-stop, reset button) at its
DBC cycle time with E2E protection, and takes operator actions from stdin.
`silent on` makes the node vanish from the bus, which the PLC must treat as
"maintenance switch on" (fail-safe).

Stdin commands: ``maintenance on|off``, ``estop on|off``, ``reset``, ``silent on|off``.

Examples:
  turner panel                                  # on the [can] bus of the defaults
  turner panel --config turner.toml --estop on  # start with the e-stop pressed
"""

from __future__ import annotations

import argparse

from turner.mcu_sim import add_bus_arguments


def _on_off(text: str) -> bool:
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError("expected on or off")
    return text == "on"


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument("--maintenance", type=_on_off, default=False, metavar="off|on")
    parser.add_argument("--estop", type=_on_off, default=False, metavar="off|on")


def run(args: argparse.Namespace) -> int:
    from sim.panel import run_panel

    return run_panel(
        args.config, args.can_interface, args.can_channel, args.maintenance, args.estop
    )

"""The `turner` command: one entry point, one subcommand per process or tool.

Subcommand modules are imported only when chosen, so `turner nav` never
loads the PLC and `turner mcu-sim` never loads OPC-UA. Each module exposes
``configure(parser)`` and ``run(args) -> int``; a module whose spellings
changed also ``upgrade_argv(argv) -> argv`` (the old spelling to the new one,
with a deprecation line), called before parsing.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from turner import __version__

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "plc": ("turner.plc", "run the PLC (scan cycle, CAN link, OPC-UA server)"),
    "plc-comm": (
        "turner.plc_comm",
        "the PLC's communication process (OPC-UA, uplink); started by `turner plc`",
    ),
    "config": ("turner.config", "print or check the configuration"),
    "perf": ("turner.perf", "benchmarks that print JSON (scan, opcua, can, nav, compost, ...)"),
    "hub": ("turner.hub", "run the loopback CAN hub (python-can-remote, virtual backend)"),
    "canlog": ("turner.canlog", "record any python-can bus (vcan0, can0) to a candump log"),
    "guard": ("turner.guard", "run the protective field guard (LiDAR frames -> Guard_Status)"),
    "mcu-sim": ("turner.mcu_sim", "run the MCU simulator with the tracked-vehicle plant"),
    "panel": ("turner.panel", "run the IO/operator panel node (maintenance switch, e-stop)"),
    "certs": ("turner.certs", "create OPC-UA certificates, trust list and users"),
    "nav": ("turner.nav", "run navigation (OPC-UA client; --script replays commands)"),
    "record": ("turner.record", "recordings (MCAP): summary, merge, cut, export to a ROS 2 bag"),
    "replay": ("turner.replay", "replay a recording through navigation or the guard, compare"),
    "imu": ("turner.imu", "read the MTi's Xbus (a recording or a live port): samples, counters"),
    "bench": (
        "turner.bench",
        "the bench's jobs: a scenario run, windrows, the guard, the fault campaign, compost",
    ),
    "hmi": ("turner.hmi", "run the operator's HMI (tablet page over HTTPS, OPC-UA client)"),
    "server": ("turner.server", "run the plant server (compost data, database, web page)"),
    "windrows": ("turner.windrows", "map the plant from LiDAR scans; detect its windrows"),
    "route": ("turner.route", "plan the route through selected windrows"),
    "vm": ("turner.vm", "run a command in a small VM whose kernel has vcan0 (SocketCAN bench)"),
    "gnss-model": ("turner.gnss_model", "plot the GNSS error model beside its published figures"),
    "safety": ("turner.safety_case", "the safety case: report, prove, explore, mutate"),
    "deploy": ("turner.deploy", "write the systemd units of a host (iiot, nav, server)"),
    "doctor": ("turner.doctor", "check this host before the first drive (CAN, RT, PKI, ...)"),
}


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
EXIT_CODES = (
    "exit codes: 0 done as asked; 1 a failure at run time (a check failed, a peer\n"
    "unreachable, the PLC ended in FAULT); 2 bad usage or configuration (nothing done);\n"
    "130 interrupted (Ctrl-C)."
)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="turner", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"turner {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    if not argv or argv[0] in ("-h", "--help", "--version") or argv[0] not in COMMANDS:
        parser.parse_args(argv or ["--help"])
        return 2
    name = argv[0]
    module = importlib.import_module(COMMANDS[name][0])
    cmd_parser = argparse.ArgumentParser(
        prog=f"turner {name}",
        description=COMMANDS[name][1],
        # The module's docstring is the command's manual page, examples included.
        epilog=(module.__doc__ or "").strip() + "\n\n" + EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    module.configure(cmd_parser)
    cmd_parser.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        help="log messages from this level on (default: the command's own, mostly INFO)",
    )
    rest = argv[1:]
    upgrade = getattr(module, "upgrade_argv", None)
    if upgrade is not None:  # the command's old spellings, kept for a release
        rest = upgrade(rest)
    args = cmd_parser.parse_args(rest)
    if args.log_level:
        # Set before the command configures logging: its own basicConfig is then a no-op.
        logging.basicConfig(
            level=args.log_level,
            stream=sys.stderr,
            format="%(asctime)s %(name)s %(levelname)s %(message)s",
        )
    return int(module.run(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())

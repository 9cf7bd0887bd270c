"""`turner plc`: the PLC's scan process: scan task, CAN link (south), and the
supervisor of its communication process (OPC-UA server and uplink, north).

The scan thread owns the program (gateway/plc_process.py); the OPC-UA server
and the uplink run in a process of their own (`turner plc-comm`) and meet
the scan only in the shared-memory process image.

SIGTERM or Ctrl-C first performs a clean disable (ramp to zero, withdraw the
remote request, wait for the MCU to report stock) and then exits; SIGKILL
leaves the MCU to stop the drives by itself when the PLC's frames stop (the
communication process dies with it). It exits 1 when it stopped in FAULT.

Examples:
  turner config --defaults > turner.toml && turner plc --config turner.toml
  turner plc --simulate                 # the program under a virtual clock, no bus
  turner plc --diagram                  # the mode machine as a Mermaid diagram
  turner plc --can-interface virtual --no-opcua --duration-s 5
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from gateway import plc_process
from plc.config import ConfigError, load_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    parser.add_argument(
        "--simulate",
        action="store_true",
        help="run the program under a virtual clock with a scripted input, no bus",
    )
    parser.add_argument(
        "--diagram",
        action="store_true",
        help="print the mode machine as a Mermaid state diagram and exit",
    )
    parser.add_argument("--can-interface", help="python-can interface (overrides config/env)")
    parser.add_argument("--can-channel", help="python-can channel (overrides config/env)")
    parser.add_argument(
        "--can-log",
        metavar="FILE",
        help="CAN log (.log candump format); default: <can.log_dir>/plc-<time>.log",
    )
    parser.add_argument("--no-opcua", action="store_true", help="run without the OPC-UA server")
    parser.add_argument("--opcua-endpoint", help="override opcua.endpoint")
    parser.add_argument("--pki-dir", help="override opcua.pki_dir")
    parser.add_argument("--duration-s", type=float, help="stop after this many seconds")
    parser.add_argument(
        "--stats-s",
        type=float,
        default=0.0,
        help="print a STATS line (scan jitter p99/max, overruns) this often (0: never)",
    )


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        config = load_config(args.config)
        overrides = {}
        if args.opcua_endpoint:
            overrides["endpoint"] = args.opcua_endpoint
        if args.pki_dir:
            overrides["pki_dir"] = args.pki_dir
            overrides["users_file"] = str(Path(args.pki_dir) / "users.toml")
        if overrides:
            config = config.model_copy(update={"opcua": config.opcua.model_copy(update=overrides)})
    except ConfigError as err:
        print(f"turner plc: {err}", file=sys.stderr)
        return 2
    if args.diagram:
        from plc.diagram import mode_diagram

        print(mode_diagram(), end="")
        return 0
    if args.simulate:
        from plc.simulate import print_trace

        return print_trace(config)
    if config.runtime.rt_priority > 1 and config.comm.process:
        # Every thread of the scan process (CAN link, supervision) at one below the
        # scan: none of them can be preempted by another process while it holds the
        # interpreter lock the scan waits for (priority inversion through the GIL).
        # The threads started from here on inherit it; the communication process
        # is set back to normal scheduling.
        from plc.runtime import set_realtime_priority

        set_realtime_priority(config.runtime.rt_priority - 1)
    from gateway.sd_notify import lock_memory

    plc_process.log.info("%s", lock_memory(config.deploy.lock_memory))
    can_log = args.can_log or str(Path(config.can.log_dir) / time.strftime("plc-%Y%m%d-%H%M%S.log"))
    Path(can_log).parent.mkdir(parents=True, exist_ok=True)
    try:
        process = plc_process.PlcProcess(
            config,
            can_interface=args.can_interface,
            can_channel=args.can_channel,
            opcua=not args.no_opcua,
            can_log_path=can_log,
        )
    except Exception as err:  # start-up must fail with a message, not a traceback
        print(f"turner plc: cannot start: {err}", file=sys.stderr)
        return 2
    plc_process.log.info("CAN log: %s", can_log)
    shutdown = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: shutdown.set())
    signal.signal(signal.SIGINT, lambda *_: shutdown.set())
    return process.run(shutdown, args.duration_s, stats_every_s=max(args.stats_s, 0.0))

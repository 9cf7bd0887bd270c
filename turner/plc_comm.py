"""`turner plc-comm`: the PLC's communication process (OPC-UA server, uplink).

Started and supervised by `turner plc` (gateway/comm_supervisor.py), never by
hand: it inherits the three shared-memory records of the process image as
file descriptors (--fds) and reads its configuration as JSON on stdin
(gateway/comm_process.py).

Example (what the supervisor runs):
  turner plc-comm --fds 5,6,7 --generation 1 --parent-pid 4242 < config.json
"""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fds", required=True, help="command,output,status record fds")
    parser.add_argument("--generation", type=int, default=1, help="restart count + 1")
    parser.add_argument("--parent-pid", type=int, default=0, help="the scan process")


def run(args: argparse.Namespace) -> int:
    from gateway.comm_process import run_comm

    return run_comm(args.fds, args.generation, args.parent_pid)

"""`turner config`: print the documented defaults or check a file."""

from __future__ import annotations

import argparse
import sys

from plc.config import ConfigError, defaults_toml, load_config


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--check", metavar="FILE", help="validate FILE and exit")


def run(args: argparse.Namespace) -> int:
    if args.check:
        try:
            load_config(args.check)
        except ConfigError as err:
            print(err, file=sys.stderr)
            return 2
        print(f"{args.check}: ok")
        return 0
    print(defaults_toml())
    return 0

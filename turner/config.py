"""`turner config`: print the documented defaults or check a file.

Examples:
  turner config --defaults > turner.toml   # every key: default, description, unit
  turner plc --config turner.toml          # starts with exactly the defaults
  turner config --check turner.toml        # validate an edited file, name a bad key
"""

from __future__ import annotations

import argparse
import sys

from plc.config import ConfigError, defaults_toml, load_config, startup_warnings


def configure(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group()
    what.add_argument(
        "--defaults",
        action="store_true",
        help="print every key with its default, description and unit as TOML (the default)",
    )
    what.add_argument("--check", metavar="FILE", help="validate FILE and exit")


def run(args: argparse.Namespace) -> int:
    if args.check:
        try:
            config = load_config(args.check)
        except ConfigError as err:
            print(err, file=sys.stderr)
            return 2
        for key, why in startup_warnings(config).items():  # valid, but said at every start
            print(f"{args.check}: warning: {key} = {why}", file=sys.stderr)
        print(f"{args.check}: ok")
        return 0
    sys.stdout.write(defaults_toml() + "\n")
    return 0

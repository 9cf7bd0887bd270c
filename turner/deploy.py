"""`turner deploy units`: the systemd units of one host, from the site configuration.

Hosts: iiot (the PLC with its communication process, and the guard), nav
(navigation), server (the plant server; PostgreSQL is the distribution's). The
HMI does not exist yet: there is no unit for it. Written below DIR as they go
below /etc: systemd/system/*.service, systemd/network/*.network (can0 at the
DBC's bit rate), sysusers.d/turner.conf and tmpfiles.d/turner.conf.

Examples:
  turner deploy units --site /etc/turner/site.toml --host iiot --out /tmp/units
  sudo cp -r /tmp/units/* /etc/ && sudo systemd-sysusers && sudo systemd-tmpfiles --create
  sudo systemctl daemon-reload && sudo systemctl enable --now systemd-networkd turner-plc
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    units = sub.add_parser("units", help="write the units of one host")
    units.add_argument("--site", metavar="SITE.toml", help="site configuration (default: built-in)")
    units.add_argument("--host", required=True, choices=("iiot", "nav", "server"))
    units.add_argument("--out", required=True, metavar="DIR", help="written below this folder")
    units.add_argument(
        "--turner",
        metavar="PATH",
        help="the turner command (default: <deploy.prefix>/venv/bin/turner)",
    )


def run(args: argparse.Namespace) -> int:
    from plc.config import ConfigError, load_config
    from siteconf.units import host_units

    try:
        config = load_config(args.site)
    except ConfigError as err:
        print(f"turner deploy: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    for unit in host_units(config, args.host, args.turner):
        path = out / unit.path
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(unit.text)
        print(path)
    return 0

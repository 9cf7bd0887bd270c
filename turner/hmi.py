"""`turner hmi`: the operator's tablet page (HTTPS) and OPC-UA client of the PLC.

    turner hmi --map-cloud plant.ply --port 8444
    turner hmi --config turner.toml --plant-url https://server:8443 \\
        --plant-token-file token.txt --plant-ca server-cert.pem

The PLC's endpoint and the PKI come from the configuration (``[opcua]``).
The HMI logs in to the PLC as the operator (``<pki-dir>/credentials/operator.toml``,
the ``hmi`` application certificate: never navigation's), serves HTTPS with
``<pki-dir>/hmi/https/`` and signs people in against ``<pki-dir>/hmi/users.toml``
(all made by `turner certs`). The map's windrows are the ones navigation plans on
(it publishes them in Turner/Job/Windrows); --map-cloud is the LiDAR map for the
top view. Job reports are kept in --reports-dir and sent
to the plant server through the PLC's uplink. Prints ``READY url=...`` once it
listens.
"""

from __future__ import annotations

import argparse
import socket
import sys
from contextlib import asynccontextmanager
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="configuration ([opcua] endpoint, pki)")
    parser.add_argument("--endpoint", metavar="URL", help="default: opcua.endpoint")
    parser.add_argument("--pki-dir", metavar="DIR", help="default: opcua.pki_dir")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (the Wi-Fi's)")
    parser.add_argument("--port", type=int, default=8444, help="TCP port (0: any free one)")
    parser.add_argument("--operator-user", default="operator", help="the PLC's operator user")
    parser.add_argument(
        "--operator-password-file",
        metavar="FILE",
        help="default: <pki-dir>/credentials/operator.toml",
    )
    parser.add_argument("--users-file", metavar="FILE", help="default: <pki-dir>/hmi/users.toml")
    parser.add_argument("--map-cloud", metavar="CLOUD", help="the LiDAR map: its top view")
    parser.add_argument("--reports-dir", default="hmi-reports", help="job reports kept here")
    parser.add_argument("--turner-id", default="turner-1", help="this turner's id (reports)")
    parser.add_argument("--plant-url", default="", help="the plant server (tonight's plan)")
    parser.add_argument("--plant-token-file", metavar="FILE", help="the turner's token there")
    parser.add_argument("--plant-ca", metavar="PEM", help="the plant server's certificate")
    parser.add_argument("--session-idle-s", type=float, default=1800.0, help="default 1800")
    parser.add_argument("--hold-s", type=float, default=1.5, help="Start's hold (default 1.5)")


def run(args: argparse.Namespace) -> int:
    from gateway.certs import PkiLayout, ensure_hmi
    from gateway.users import UsersFileError, read_password
    from hmi.app import HmiSettings, create_app
    from siteconf.config import ConfigError, load_site_config

    try:
        config = load_site_config(args.config)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    pki_dir = Path(args.pki_dir or config.opcua.pki_dir)
    layout = PkiLayout(pki_dir)
    ensure_hmi(layout)  # the HTTPS certificate and the users file, when missing
    op_file = Path(args.operator_password_file or layout.credentials_file(args.operator_user))
    try:
        password = read_password(op_file, args.operator_user)
    except UsersFileError as err:
        print(f"turner hmi: {err}", file=sys.stderr)
        return 2
    token = ""
    if args.plant_token_file:
        try:
            token = Path(args.plant_token_file).read_text().strip()
        except OSError as err:
            print(f"turner hmi: --plant-token-file: {err.strerror}", file=sys.stderr)
            return 2
    reports = Path(args.reports_dir)
    reports.mkdir(parents=True, exist_ok=True)
    image = bounds = None
    if args.map_cloud:
        from hmi.topview import write_top_view

        image = reports / "map.png"
        try:
            bounds = write_top_view(args.map_cloud, image)
        except (OSError, ValueError) as err:
            print(f"turner hmi: --map-cloud: {err}", file=sys.stderr)
            return 2
    settings = HmiSettings(
        endpoint=args.endpoint or config.opcua.endpoint,
        pki_dir=pki_dir,
        operator_user=args.operator_user,
        operator_password=password,
        users_file=Path(args.users_file or layout.hmi_users_file),
        map_image=image,
        map_bounds=bounds,
        reports_dir=reports,
        turner_id=args.turner_id,
        plant_url=args.plant_url,
        plant_token=token,
        plant_ca=args.plant_ca,
        idle_s=args.session_idle_s,
        hold_s=args.hold_s,
    )
    app = create_app(settings)
    try:
        sock = socket.socket(socket.AF_INET6 if ":" in args.host else socket.AF_INET)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((args.host, args.port))
        sock.listen(64)
    except OSError as err:
        print(
            f"turner hmi: cannot listen on {args.host}:{args.port}: {err.strerror}", file=sys.stderr
        )
        return 2
    url = f"https://{args.host}:{sock.getsockname()[1]}/"
    import uvicorn

    inner = app.router.lifespan_context

    @asynccontextmanager
    async def lifespan(a):  # type: ignore[no-untyped-def]
        async with inner(a):
            print(f"READY url={url}", flush=True)
            yield

    app.router.lifespan_context = lifespan
    server = uvicorn.Server(
        uvicorn.Config(
            app,
            ssl_certfile=str(layout.hmi_https_cert),
            ssl_keyfile=str(layout.hmi_https_key),
            log_level="warning",
            access_log=False,
            timeout_graceful_shutdown=2,
        )
    )
    server.run(sockets=[sock])
    return 0

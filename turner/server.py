"""`turner server`: the plant server (compost batches in, database, web page).

::

    turner server --database URL --host H --port P      serve (HTTPS)
    turner server --database URL --add-turner ID --plant PLANT   register a turner,
                                                        print its token, exit
    turner server ... --windrows FILE --plant PLANT     load a detected-windrows GeoJSON
    turner server --database URL --add-user NAME --role viewer --plant PLANT
                  [--password-file FILE]               add plant staff, print their
                                                        API token once, exit
    turner server ... --plant-config FILE               the plants' turning, hygienisation
                                                        and alert rules (server/plant_config.py)

``--database`` is a SQLite file or URL (default) or ``postgresql://...``.
The schema is migrated (Alembic) at every start. Prints ``READY url=...``
once it listens.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import sys
from contextlib import asynccontextmanager
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--database",
        default="compost.sqlite",
        metavar="URL",
        help="SQLite file or sqlite:///PATH (default compost.sqlite), or postgresql://...",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--port", type=int, default=8443, help="TCP port (0: any free one)")
    parser.add_argument(
        "--tls-dir", default="server-tls", help="self-signed certificate folder (made once)"
    )
    parser.add_argument("--tls-cert", help="PEM certificate (instead of the self-signed one)")
    parser.add_argument("--tls-key", help="PEM private key for --tls-cert")
    parser.add_argument("--add-turner", metavar="ID", help="register a turner, print its token")
    parser.add_argument("--token", help="with --add-turner: use this token instead of a new one")
    parser.add_argument(
        "--plant", default="plant-1", help="plant of --add-turner / --add-user / --windrows"
    )
    parser.add_argument("--windrows", metavar="FILE", help="detected-windrows GeoJSON to load")
    parser.add_argument("--add-user", metavar="NAME", help="add plant staff, print their token")
    parser.add_argument(
        "--role", default="viewer", help="with --add-user: viewer, operator or admin"
    )
    parser.add_argument(
        "--password-file", metavar="FILE", help="with --add-user: their sign-in password"
    )
    parser.add_argument(
        "--plant-config", metavar="FILE", help="TOML: turning, hygienisation and alert rules"
    )
    parser.add_argument(
        "--migrate-only", action="store_true", help="migrate the schema and exit (ExecStartPre)"
    )
    parser.add_argument(
        "--metrics", metavar="HOST:PORT", help="serve Prometheus /metrics here (port 0: any)"
    )


def _fail(message: str) -> int:
    print(f"turner server: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    from server.app import check_windrows, create_app
    from server.plant_config import PlantConfigError, load_plant_config
    from server.store import ROLES, Store, StoreError

    if not 0 <= args.port <= 65535:
        return _fail(f"--port: {args.port} is not a TCP port")
    if bool(args.tls_cert) != bool(args.tls_key):
        return _fail("--tls-cert and --tls-key go together")
    if args.add_user and args.role not in ROLES:
        return _fail(f"--role: one of {', '.join(ROLES)}, got {args.role!r}")
    try:
        plant_config = load_plant_config(args.plant_config)
    except PlantConfigError as err:
        return _fail(str(err))
    try:
        delay = float(os.environ.get("TURNER_SERVER_COMMIT_DELAY_S", "0") or 0)
        store = Store(args.database, commit_delay_s=delay)
        store.migrate()
    except StoreError as err:
        return _fail(str(err))
    except Exception as err:  # a bad URL, a missing driver
        return _fail(f"--database: cannot open {args.database!r}: {err}")
    if args.migrate_only:
        print(f"migrated {store.dialect} database", flush=True)
        return 0
    if args.add_turner:
        token = store.add_turner(args.add_turner, args.plant, args.token)
        print(token)
        return 0
    if args.add_user:
        password = None
        if args.password_file:
            try:
                password = Path(args.password_file).read_text().strip()
            except OSError as err:
                return _fail(f"--password-file: {args.password_file}: {err.strerror}")
            if len(password) < 8:
                return _fail("--password-file: the password needs at least 8 characters")
        print(store.add_user(args.add_user, args.plant, args.role, password))
        return 0
    if args.windrows:
        try:
            doc = json.loads(Path(args.windrows).read_text())
            check_windrows(doc)
        except (OSError, ValueError, KeyError, TypeError) as err:
            return _fail(f"--windrows: {args.windrows}: {err}")
        store.set_windrows(args.plant, doc)

    if args.tls_cert:
        cert, key = Path(args.tls_cert), Path(args.tls_key)
    else:
        from server.tls import ensure_certificate

        cert, key = ensure_certificate(args.tls_dir, [args.host])
    try:
        sock = socket.socket(socket.AF_INET6 if ":" in args.host else socket.AF_INET)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((args.host, args.port))
        sock.listen(128)
    except OSError as err:
        return _fail(f"--host/--port: cannot listen on {args.host}:{args.port}: {err.strerror}")
    port = sock.getsockname()[1]
    url = f"https://{args.host}:{port}/"

    import uvicorn

    from gateway.sd_notify import Notifier

    metrics = None
    if args.metrics:
        from server.metrics import ServerMetrics

        metrics = ServerMetrics()
        metrics.instrument(store)
        try:
            m_host, m_port = metrics.serve(args.metrics)
        except (OSError, ValueError) as err:
            return _fail(f"--metrics: cannot listen on {args.metrics}: {err}")
        print(f"METRICS url=http://{m_host}:{m_port}/metrics", flush=True)
    app = create_app(store, plant_config, metrics)
    notifier = Notifier()  # systemd: READY=1 once uvicorn listens (a no-op outside it)

    @asynccontextmanager
    async def lifespan(_app):  # type: ignore[no-untyped-def]
        print(f"READY url={url} database={store.dialect}", flush=True)
        notifier.ready(f"serving {url}")
        yield

    app.router.lifespan_context = lifespan
    config = uvicorn.Config(
        metrics.wrap(app) if metrics is not None else app,
        ssl_certfile=str(cert),
        ssl_keyfile=str(key),
        log_level="warning",
        access_log=False,
        timeout_graceful_shutdown=2,
    )
    uvicorn.Server(config).run(sockets=[sock])
    return 0

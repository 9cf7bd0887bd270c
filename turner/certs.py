"""`turner certs`: the OPC-UA PKI on disk, created on first run (gateway/certs.py).

Layout under the PKI directory (config ``opcua.pki_dir``)::

    server/cert.der, server/key.pem      the PLC's application instance certificate
    clients/<app>/cert.der, key.pem      one per client application (nav, hmi)
    trusted/<app>.der                    client certificates the server accepts
    trusted_servers/plc.der              the server certificate the clients pin
    rejected/<thumbprint>.der            unknown client certificates the server refused;
                                         move one to trusted/ to accept it
    hmi/https/cert.pem, key.pem          the operator HMI's HTTPS certificate (the tablet
                                         trusts it)
    hmi/users.toml, hmi/credentials/     the HMI's own sign-in users (operator, viewer),
                                         scrypt hashes, one password file per user
    credentials/<user>.toml              each user's generated password, one file per
                                         user (mode 0600): navigation.toml for the
                                         navigation computer, operator.toml for the
                                         operator's panel/HMI, viewer.toml

plus the users file (config ``opcua.users_file``) with scrypt hashes only.
Who gets what: the navigation computer clients/nav/, trusted_servers/ and
credentials/navigation.toml; the operator's HMI clients/hmi/,
trusted_servers/ and credentials/operator.toml; the PLC keeps server/,
trusted/ and the users file. Navigation never gets the operator's file.
Existing material is kept unless ``--force``; what is missing or expired is
created. Self-signed certificates, RSA 2048, SHA-256: Basic256Sha256.

Examples:
  turner certs                       # pki/ and pki/users.toml from the configuration
  turner certs --pki-dir /tmp/pki    # elsewhere; the users file beside it
  turner certs --force               # regenerate everything, then hand the files out again
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", metavar="FILE", help="PLC configuration (opcua.pki_dir/users_file)"
    )
    parser.add_argument("--pki-dir", metavar="DIR", help="PKI directory (default: from config)")
    parser.add_argument(
        "--users-file",
        metavar="FILE",
        help="users file (default: <pki-dir>/users.toml with --pki-dir, else from config)",
    )
    parser.add_argument("--force", action="store_true", help="regenerate everything")


def run(args: argparse.Namespace) -> int:
    from gateway import certs
    from gateway.users import ROLES
    from plc.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as err:
        print(err, file=sys.stderr)
        return 2
    pki_dir = Path(args.pki_dir or config.opcua.pki_dir)
    if args.users_file:
        users_file = Path(args.users_file)
    elif args.pki_dir:
        users_file = pki_dir / "users.toml"
    else:
        users_file = Path(config.opcua.users_file)
    report = certs.create_pki(pki_dir, users_file, force=args.force)
    layout = certs.PkiLayout(pki_dir)

    def state(created: object) -> str:
        return "created" if created else "kept"

    print(f"server certificate  {layout.server_cert}  ({state(report['server_certificate'])})")
    for app, created in report["client_certificates"].items():  # type: ignore[union-attr]
        print(f"client {app:<12} {layout.client_cert(app)}  ({state(created)})")
    print(f"trust list          {layout.trusted_dir}/  (client certificates the server accepts)")
    print(f"server pin          {layout.pinned_server_cert}")
    print(f"users               {users_file}  ({state(report['users'])})")
    for user in ROLES:
        print(f"credentials {user:<11} {layout.credentials_file(user)}  ({state(report['users'])})")
    print(
        f"hmi https           {layout.hmi_https_cert}  ({state(report['hmi_https'])}; "
        "the tablet trusts this certificate)"
    )
    print(f"hmi users           {layout.hmi_users_file}  ({state(report['hmi_users'])})")
    for user in certs.HMI_ROLES:
        print(f"hmi sign-in {user:<11} {layout.hmi_credentials_file(user)}")
    print(
        "  give navigation only credentials/navigation.toml, the operator's HMI only "
        "credentials/operator.toml (mode 0600; keep them private)"
    )
    if report["legacy_removed"]:
        print(f"removed {layout.legacy_passwords_file} (it held every user's password)")
    return 0

"""The OPC-UA PKI on disk, created on first run (`turner certs`, turner/certs.py).

What it does and why, its options and examples: the manual in turner/certs.py
(`--help` shows it).
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
import socket
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from gateway.opcua_contract import CLIENT_APPS, SERVER_APP_URI

CERT_VALIDITY_DAYS = 5 * 365
_RENEW_BEFORE = datetime.timedelta(days=30)


@dataclass(frozen=True)
class PkiLayout:
    """Where each piece lives; shared by the gateway, nav and bench (a file contract)."""

    root: Path

    @property
    def server_cert(self) -> Path:
        return self.root / "server" / "cert.der"

    @property
    def server_key(self) -> Path:
        return self.root / "server" / "key.pem"

    def client_cert(self, app: str) -> Path:
        return self.root / "clients" / app / "cert.der"

    def client_key(self, app: str) -> Path:
        return self.root / "clients" / app / "key.pem"

    @property
    def trusted_dir(self) -> Path:
        return self.root / "trusted"

    @property
    def trusted_servers_dir(self) -> Path:
        return self.root / "trusted_servers"

    @property
    def pinned_server_cert(self) -> Path:
        return self.trusted_servers_dir / "plc.der"

    @property
    def rejected_dir(self) -> Path:
        return self.root / "rejected"

    @property
    def credentials_dir(self) -> Path:
        return self.root / "credentials"

    def credentials_file(self, user: str) -> Path:
        """The file holding ``user``'s password only (``turner certs`` writes it)."""
        return self.credentials_dir / f"{user}.toml"

    # The operator's HMI (hmi/): its HTTPS certificate and its own web users (scrypt,
    # roles operator and viewer), apart from the OPC-UA users.
    @property
    def hmi_https_cert(self) -> Path:
        return self.root / "hmi" / "https" / "cert.pem"

    @property
    def hmi_https_key(self) -> Path:
        return self.root / "hmi" / "https" / "key.pem"

    @property
    def hmi_users_file(self) -> Path:
        return self.root / "hmi" / "users.toml"

    def hmi_credentials_file(self, user: str) -> Path:
        """An HMI sign-in's password (for whoever signs in as ``user``)."""
        return self.root / "hmi" / "credentials" / f"{user}.toml"

    @property
    def legacy_passwords_file(self) -> Path:
        """Where older versions kept every user's password in one file."""
        return self.root / "passwords.toml"


def thumbprint(der: bytes) -> str:
    """SHA-1 thumbprint in hex, the way OPC-UA tools name certificate files."""
    return hashlib.sha1(der).hexdigest()  # noqa: S324 - an identifier, not a security hash


def _write_private(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(tmp, 0o600)
    tmp.replace(path)


def _write_public(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def make_certificate(
    app_uri: str, common_name: str, server: bool, days: int = CERT_VALIDITY_DAYS
) -> tuple[bytes, bytes]:
    """A self-signed OPC-UA application instance certificate: (DER cert, PEM key).

    Extensions follow OPC 10000-6 6.2.2: the application URI as a URI SAN,
    the host names and loopback address, key usage for signing and
    encryption, and server or client authentication.
    """
    key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "turner"),
        ]
    )
    now = datetime.datetime.now(datetime.UTC)
    hosts = sorted({"localhost", socket.gethostname()})
    san: list[x509.GeneralName] = [x509.UniformResourceIdentifier(app_uri)]
    san += [x509.DNSName(h) for h in hosts]
    san.append(x509.IPAddress(ipaddress.ip_address("127.0.0.1")))
    usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.SubjectAlternativeName(san), critical=False)
        # OPC 10000-6 (1.05): a self-signed application certificate is its own issuer, cA=TRUE
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=True,
                key_encipherment=True,
                data_encipherment=True,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    key_pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    return cert.public_bytes(serialization.Encoding.DER), key_pem


def _usable(cert_path: Path, key_path: Path) -> bool:
    """True when both files exist, the certificate parses and is not about to expire."""
    if not (cert_path.is_file() and key_path.is_file()):
        return False
    try:
        cert = x509.load_der_x509_certificate(cert_path.read_bytes())
    except ValueError:
        return False
    return cert.not_valid_after_utc - datetime.datetime.now(datetime.UTC) > _RENEW_BEFORE


def ensure_server_certificate(layout: PkiLayout, force: bool = False) -> bool:
    """Create the server certificate when missing, unreadable or expiring; True if created.

    A new server certificate is also copied to trusted_servers/ so local
    clients pin the right one.
    """
    created = False
    if force or not _usable(layout.server_cert, layout.server_key):
        der, key = make_certificate(SERVER_APP_URI, "turner PLC", server=True)
        _write_private(layout.server_key, key)
        _write_public(layout.server_cert, der)
        created = True
    if created or not layout.pinned_server_cert.is_file():
        _write_public(layout.pinned_server_cert, layout.server_cert.read_bytes())
    for d in (layout.trusted_dir, layout.rejected_dir):
        d.mkdir(parents=True, exist_ok=True)
    return created


def ensure_client_certificate(
    layout: PkiLayout, app: str, force: bool = False, trust: bool = True
) -> bool:
    """Create a client application's certificate when missing or expiring; True if created.

    With ``trust`` the certificate is also put in the server's trust list;
    a client that makes its own certificate (first run outside `turner
    certs`) passes False and must be trusted by an administrator.
    """
    if app not in CLIENT_APPS:
        raise ValueError(f"unknown client application {app!r} (known: {', '.join(CLIENT_APPS)})")
    created = False
    if force or not _usable(layout.client_cert(app), layout.client_key(app)):
        der, key = make_certificate(CLIENT_APPS[app], f"turner {app}", server=False)
        _write_private(layout.client_key(app), key)
        _write_public(layout.client_cert(app), der)
        created = True
    trusted = layout.trusted_dir / f"{app}.der"
    if trust and (created or not trusted.is_file()):
        _write_public(trusted, layout.client_cert(app).read_bytes())
    return created


HMI_ROLES: tuple[str, ...] = ("operator", "viewer")  # the HMI's web users, one per role


def ensure_https_certificate(
    cert_path: Path, key_path: Path, name: str, hosts: tuple[str, ...] = ()
) -> bool:
    """A self-signed TLS server certificate (ECDSA P-256) for ``hosts``, localhost and
    this host's name, created once (or when expiring); True if it was created."""
    from cryptography.hazmat.primitives.asymmetric import ec

    if cert_path.is_file() and key_path.is_file():
        try:
            cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
            left = cert.not_valid_after_utc - datetime.datetime.now(datetime.UTC)
            if left > _RENEW_BEFORE:
                return False
        except ValueError:
            pass
    key = ec.generate_private_key(ec.SECP256R1())
    names: list[x509.GeneralName] = []
    for h in dict.fromkeys([*hosts, "localhost", "127.0.0.1", socket.gethostname()]):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=CERT_VALIDITY_DAYS))
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(
        key_path,
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        ),
    )
    # 0600 like every .pem of the PKI (the PLC refuses a PKI with a readable .pem);
    # the tablet gets its own copy to trust.
    _write_private(cert_path, cert.public_bytes(serialization.Encoding.PEM))
    return True


def ensure_hmi(layout: PkiLayout, force: bool = False) -> dict[str, bool]:
    """The HMI's HTTPS certificate and its web users file (with one credentials
    file per user), created when missing: what was created."""
    from gateway.users import generate_users

    if force:
        layout.hmi_https_cert.unlink(missing_ok=True)
    https = ensure_https_certificate(layout.hmi_https_cert, layout.hmi_https_key, "turner hmi")
    missing = [u for u in HMI_ROLES if not layout.hmi_credentials_file(u).is_file()]
    users = force or not layout.hmi_users_file.is_file() or bool(missing)
    if users:
        generate_users(layout.hmi_users_file, layout.hmi_credentials_file("x").parent, HMI_ROLES)
    return {"hmi_https": https, "hmi_users": users}


def create_pki(
    pki_dir: str | Path, users_file: str | Path, force: bool = False
) -> dict[str, object]:
    """Everything `turner certs` makes; returns what was created (for the report)."""
    from gateway.users import ROLES, generate_users

    layout = PkiLayout(Path(pki_dir))
    report: dict[str, object] = {
        "server_certificate": ensure_server_certificate(layout, force),
        "client_certificates": {
            app: ensure_client_certificate(layout, app, force) for app in CLIENT_APPS
        },
    }
    users_path = Path(users_file)
    missing = [u for u in ROLES if not layout.credentials_file(u).is_file()]
    if force or not users_path.is_file() or missing:
        generate_users(users_path, layout.credentials_dir, ROLES)
        report["users"] = True
    else:
        report["users"] = False
    report.update(ensure_hmi(layout, force))
    legacy = layout.legacy_passwords_file
    report["legacy_removed"] = legacy.is_file()
    if legacy.is_file():
        legacy.unlink()  # it held every user's password in one file
    return report

"""OPC-UA security of the PLC gateway, tested with real clients on loopback.

The None-channel tests use asyncua's low-level calls (connect_socket,
send_hello, open_secure_channel, then UaClient.create_session /
activate_session / write_attributes with hand-made parameters): the
high-level Client refuses a None endpoint on its own side and so would
prove nothing about the server. A positive control runs the same raw
client against a stock asyncua server, where it succeeds.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from asyncua import Client, Server, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from gateway.certs import PkiLayout, create_pki, make_certificate
from gateway.opcua_server import GatewayError, OpcUaGateway
from gateway.users import UsersFileError, UserStore
from tests.opcua_helpers import Pki, delta, free_port, make_config

pytest_plugins = ["tests.opcua_fixtures"]

pytestmark = pytest.mark.timeout(60)


async def raw_none_session_write(url: str, user: str, password: str, open_channel: bool) -> list:
    """What an attacker's client does: None channel (or none at all), session, write."""
    c = Client(url, timeout=2)
    await c.connect_socket()
    try:
        await c.send_hello()
        if open_channel:
            await c.open_secure_channel()
        params = ua.CreateSessionParameters()
        params.ClientDescription = ua.ApplicationDescription(
            ApplicationUri="urn:attacker", ApplicationType=ua.ApplicationType.Client
        )
        params.EndpointUrl = url
        params.SessionName = "raw"
        params.RequestedSessionTimeout = 60_000
        params.ClientNonce = os.urandom(32)
        await c.uaclient.create_session(params)
        act = ua.ActivateSessionParameters()
        act.UserIdentityToken = ua.UserNameIdentityToken(
            PolicyId="username", UserName=user, Password=password.encode()
        )
        await c.uaclient.activate_session(act)
        ns = 2
        return await c.uaclient.write_attributes(
            [ua.NodeId("Turner.Command.LinearVelocity", ns)],
            [ua.DataValue(ua.Variant(0.2, ua.VariantType.Double))],
            ua.AttributeIds.Value,
        )
    finally:
        c.disconnect_socket()


async def test_stock_asyncua_accepts_raw_none_session(pki: Pki) -> None:
    """Positive control: the raw client really exploits asyncua 2.1's default server."""
    port = free_port()
    server = Server()
    await server.init()
    server.set_endpoint(f"opc.tcp://127.0.0.1:{port}")
    await server.load_certificate(str(pki.layout.server_cert))
    await server.load_private_key(str(pki.layout.server_key))
    server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
    ns = await server.register_namespace("urn:turner:plc")
    assert ns == 2
    var = await server.nodes.objects.add_variable(
        ua.NodeId("Turner.Command.LinearVelocity", ns), "LinearVelocity", 0.0
    )
    await var.set_writable()
    async with server:
        try:
            results = await raw_none_session_write(
                f"opc.tcp://127.0.0.1:{port}", "anyone", "x", open_channel=True
            )
        except Exception as err:  # asyncua fixed it upstream: our guard is then belt and braces
            pytest.skip(f"stock asyncua now refuses a None session: {err}")
        assert results[0].is_good()
        assert await var.read_value() == 0.2


async def test_only_basic256sha256_signandencrypt_with_username_is_offered(
    shared_gateway: OpcUaGateway,
) -> None:
    gw = shared_gateway
    c = Client(gw.endpoint, timeout=2)
    endpoints = await c.connect_and_get_server_endpoints()
    assert [(e.SecurityPolicyUri, e.SecurityMode) for e in endpoints] == [
        (SecurityPolicyBasic256Sha256.URI, ua.MessageSecurityMode.SignAndEncrypt)
    ]
    tokens = [t.TokenType for t in endpoints[0].UserIdentityTokens]
    assert tokens == [ua.UserTokenType.UserName]


@pytest.mark.parametrize("open_channel", [True, False], ids=["none-channel", "no-channel"])
async def test_raw_client_without_security_is_refused(
    shared_gateway: OpcUaGateway,
    pki: Pki,
    open_channel: bool,
) -> None:
    """A None channel carries discovery only; a message with no channel at all is refused."""
    gw = shared_gateway
    before = gw.counters
    with pytest.raises((ua.UaError, ConnectionError, TimeoutError)):
        await raw_none_session_write(
            gw.endpoint, "navigation", pki.passwords["navigation"], open_channel
        )
    assert delta(gw, before) == {"refused_channel": 1}  # and no write accepted


async def test_sign_only_mode_is_refused(shared_gateway: OpcUaGateway, pki: Pki) -> None:
    gw = shared_gateway
    before = gw.counters
    c = Client(gw.endpoint, timeout=2)
    c.application_uri = "urn:turner:nav"
    layout = pki.layout
    await c.set_security(
        SecurityPolicyBasic256Sha256,
        str(layout.client_cert("nav")),
        str(layout.client_key("nav")),
        server_certificate=str(layout.pinned_server_cert),
        mode=ua.MessageSecurityMode.Sign,
    )
    c.set_user("navigation")
    c.set_password(pki.passwords["navigation"])
    with pytest.raises((ua.UaError, ConnectionError, TimeoutError)):
        await c.connect()
    assert delta(gw, before) == {"refused_channel": 1}


async def test_untrusted_client_certificate_is_refused(
    shared_gateway: OpcUaGateway,
    pki: Pki,
    tmp_path: Path,
) -> None:
    """A fresh self-signed certificate with the right URI is still unknown: refused,
    and kept in rejected/ for an administrator to review."""
    gw = shared_gateway
    before = gw.counters
    der, key = make_certificate("urn:turner:nav", "intruder", server=False)
    (tmp_path / "cert.der").write_bytes(der)
    (tmp_path / "key.pem").write_bytes(key)
    c = Client(gw.endpoint, timeout=2)
    c.application_uri = "urn:turner:nav"
    await c.set_security(
        SecurityPolicyBasic256Sha256,
        str(tmp_path / "cert.der"),
        str(tmp_path / "key.pem"),
        server_certificate=str(pki.layout.pinned_server_cert),
    )
    c.set_user("navigation")
    c.set_password(pki.passwords["navigation"])
    with pytest.raises((ua.UaError, ConnectionError, TimeoutError)):
        await c.connect()
    assert delta(gw, before) == {"refused_certificate": 1}
    assert any(p.read_bytes() == der for p in pki.layout.rejected_dir.iterdir())


async def test_anonymous_login_is_refused(shared_gateway: OpcUaGateway, pki: Pki) -> None:
    gw = shared_gateway
    c = Client(gw.endpoint, timeout=2)
    c.application_uri = "urn:turner:nav"
    await c.set_security(
        SecurityPolicyBasic256Sha256,
        str(pki.layout.client_cert("nav")),
        str(pki.layout.client_key("nav")),
        server_certificate=str(pki.layout.pinned_server_cert),
    )
    # No user: asyncua's client asks for an anonymous token, which the endpoint does not
    # list; send it anyway by hand to see the server refuse it.
    await c.connect_socket()
    try:
        await c.send_hello()
        await c.open_secure_channel()
        await c.create_session()
        act = ua.ActivateSessionParameters()
        act.UserIdentityToken = ua.AnonymousIdentityToken(PolicyId="anonymous")
        challenge = c.security_policy.peer_certificate + c._server_nonce
        act.ClientSignature.Algorithm = c.security_policy.AsymmetricSignatureURI
        act.ClientSignature.Signature = c.security_policy.asymmetric_cryptography.signature(
            challenge
        )
        with pytest.raises(ua.UaStatusCodeError) as err:
            await c.uaclient.activate_session(act)
        assert err.value.code == ua.StatusCodes.BadIdentityTokenRejected
    finally:
        c.disconnect_socket()


@pytest.mark.parametrize(
    ("user", "password"),
    [("navigation", "wrong"), ("admin", "anything"), ("Admin", ""), ("nobody", "x")],
)
async def test_bad_credentials_are_refused(
    shared_gateway: OpcUaGateway,
    pki: Pki,
    user: str,
    password: str,
) -> None:
    """Including asyncua's default-manager backdoor: "admin" with any password."""
    gw = shared_gateway
    before = gw.counters
    c = Client(gw.endpoint, timeout=2)
    c.application_uri = "urn:turner:nav"
    await c.set_security(
        SecurityPolicyBasic256Sha256,
        str(pki.layout.client_cert("nav")),
        str(pki.layout.client_key("nav")),
        server_certificate=str(pki.layout.pinned_server_cert),
    )
    c.set_user(user)
    c.set_password(password)
    with pytest.raises(ua.UaStatusCodeError) as err:
        await c.connect()
    assert err.value.code == ua.StatusCodes.BadUserAccessDenied
    assert delta(gw, before) == {"refused_login": 1}


def test_users_file_holds_hashes_only_and_passwords_are_private(pki: Pki) -> None:
    text = pki.users_file.read_text()
    for password in pki.passwords.values():
        assert password not in text
    credentials = [pki.layout.credentials_file(u) for u in ("navigation", "operator", "viewer")]
    for path in (pki.users_file, pki.layout.server_key, *credentials):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    store = UserStore.load(pki.users_file)
    assert store.names == ["navigation", "operator", "viewer"]
    user = store.authenticate("operator", pki.passwords["operator"])
    assert user is not None and user.turner_role == "operator"
    assert store.authenticate("operator", pki.passwords["navigation"]) is None


def test_a_login_verified_before_costs_no_scrypt_and_a_wrong_one_still_does(pki: Pki) -> None:
    """asyncua runs the login in the server's one loop: each scrypt (40-140 ms here)
    holds navigation's commands back, so another client's login could trip the
    command watchdog. A repeated good login is an HMAC; every other one a scrypt."""
    store = UserStore.load(pki.users_file)
    nav = pki.passwords["navigation"]
    first = store.authenticate("navigation", nav)
    assert first is not None and store.scrypt_runs == 1
    for _ in range(3):
        assert store.authenticate("navigation", nav) is first
    assert store.scrypt_runs == 1
    assert store.authenticate("navigation", nav + "x") is None  # wrong: the full price
    assert store.authenticate("navigation", pki.passwords["operator"]) is None
    assert store.authenticate("nobody", nav) is None
    assert store.scrypt_runs == 4
    assert store.authenticate("navigation", nav) is first  # the good one stays verified
    assert store.scrypt_runs == 4


def test_gateway_without_users_file_tells_to_run_turner_certs(pki: Pki, tmp_path: Path) -> None:
    cfg = make_config(pki, free_port())
    cfg = cfg.model_copy(
        update={"opcua": cfg.opcua.model_copy(update={"users_file": str(tmp_path / "none.toml")})}
    )
    with pytest.raises(GatewayError, match="turner certs"):
        OpcUaGateway(cfg).start()


def test_bad_users_file_names_the_key(tmp_path: Path) -> None:
    path = tmp_path / "users.toml"
    path.write_text('[users.navigation]\nrole = "pilot"\nsalt = "00"\nhash = "00"\n')
    with pytest.raises(UsersFileError, match=r"users\.navigation\.role"):
        UserStore.load(path)


def test_port_in_use_is_a_clear_error(pki: Pki) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(GatewayError, match="already in use"):
            OpcUaGateway(make_config(pki, port)).start()


def test_gateway_creates_a_missing_server_certificate(pki: Pki, tmp_path: Path) -> None:
    """First run: the server certificate is made when missing (users must exist)."""
    root = tmp_path / "pki"
    cfg = make_config(pki, free_port())
    cfg = cfg.model_copy(update={"opcua": cfg.opcua.model_copy(update={"pki_dir": str(root)})})
    gw = OpcUaGateway(cfg)
    gw.start()
    try:
        layout = PkiLayout(root)
        assert layout.server_cert.is_file() and layout.pinned_server_cert.is_file()
    finally:
        gw.stop()


def test_turner_certs_command_creates_and_keeps(tmp_path: Path) -> None:
    """`turner certs` in a real subprocess: first run creates, second keeps."""
    root = tmp_path / "pki"
    cmd = [sys.executable, "-m", "turner", "certs", "--pki-dir", str(root)]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    assert "created" in first.stdout
    layout = PkiLayout(root)
    cert = layout.server_cert.read_bytes()
    users = (root / "users.toml").read_text()
    assert (layout.trusted_dir / "nav.der").read_bytes() == layout.client_cert("nav").read_bytes()
    assert layout.pinned_server_cert.read_bytes() == cert
    # One credentials file per user, each with that user's password only: the file
    # navigation gets never holds the operator's.
    for user in ("navigation", "operator", "viewer"):
        data = tomllib.loads(layout.credentials_file(user).read_text())
        assert list(data["passwords"]) == [user]
    operator_pw = tomllib.loads(layout.credentials_file("operator").read_text())["passwords"]
    assert operator_pw["operator"] not in layout.credentials_file("navigation").read_text()
    assert not layout.legacy_passwords_file.exists()
    assert "credentials/navigation.toml" in first.stdout
    # An old PKI's shared passwords file goes (it held everybody's password).
    layout.legacy_passwords_file.write_text('[passwords]\noperator = "x"\n')
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    assert not layout.legacy_passwords_file.exists() and "removed" in second.stdout
    assert "created" not in second.stdout
    assert layout.server_cert.read_bytes() == cert and (root / "users.toml").read_text() == users
    create_pki(root, root / "users.toml", force=True)
    assert layout.server_cert.read_bytes() != cert

"""The OPC-UA login path: a users file that changes takes effect at once, an
unknown name costs the scrypt of a real one, and failed logins are rate-limited
per peer before any scrypt runs.

Real components: the asyncua server (OpcUaGateway) on loopback with its own
users file (a copy: the session's PKI is shared), real asyncua clients over
Basic256Sha256 SignAndEncrypt with the PKI's nav and hmi certificates.
"""

from __future__ import annotations

import asyncio
import shutil
import time
import tomllib
from pathlib import Path

import pytest
from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from gateway.opcua_contract import CLIENT_APPS
from gateway.opcua_server import OpcUaGateway
from gateway.users import (
    LOGIN_FAILURE_BURST,
    SCRYPT_N,
    UserStore,
    hash_entry,
)
from nav.client import connect_client
from plc.config import config_from_dict
from tests.opcua_helpers import FakeClock, Pki, command, free_port

pytest_plugins = ["tests.opcua_fixtures"]

pytestmark = pytest.mark.timeout(120)


def _write_users(path: Path, entries: dict[str, dict]) -> None:
    lines = []
    for name, entry in entries.items():
        lines.append(f"[users.{name}]")
        for key, value in entry.items():
            lines.append(f'{key} = "{value}"' if isinstance(value, str) else f"{key} = {value}")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)  # as an administrator rotates it: a new file in its place


def _own_gateway(pki: Pki, users_file: Path) -> OpcUaGateway:
    config = config_from_dict(
        {
            "opcua": {
                "endpoint": f"opc.tcp://127.0.0.1:{free_port()}",
                "pki_dir": str(pki.root),
                "users_file": str(users_file),
            }
        }
    )
    gw = OpcUaGateway(config, clock=FakeClock())
    gw.start()
    return gw


async def _login(gw: OpcUaGateway, pki: Pki, user: str, password: str) -> str:
    """ "Good" or the status code's name of a refused login."""
    try:
        client = await connect_client(gw.endpoint, pki.root, user, password, app="nav")
    except ua.UaStatusCodeError as err:
        return ua.StatusCodes.BadUserAccessDenied == err.code and "BadUserAccessDenied" or str(err)
    await client.disconnect()
    return "Good"


@pytest.fixture
def users_copy(pki: Pki, tmp_path: Path) -> Path:
    path = tmp_path / "users.toml"
    shutil.copy(pki.users_file, path)
    return path


@pytest.mark.hazard("H6", "H14")
async def test_a_rotated_password_takes_effect_without_restart(pki: Pki, users_copy: Path):
    """An administrator who rotates a password or removes a user needs no restart
    of the communication process: the old password (even one verified before and
    cached) and the removed user are refused at the next login."""
    gw = _own_gateway(pki, users_copy)
    try:
        old = pki.passwords["navigation"]
        assert await _login(gw, pki, "navigation", old) == "Good"  # verified, cached
        assert await _login(gw, pki, "operator", pki.passwords["operator"]) == "Good"
        entries = tomllib.loads(users_copy.read_text())["users"]
        entries["navigation"] = hash_entry("navigation", "rotated-password")
        _write_users(users_copy, entries)
        assert await _login(gw, pki, "navigation", old) == "BadUserAccessDenied"
        assert await _login(gw, pki, "navigation", "rotated-password") == "Good"
        del entries["operator"]
        _write_users(users_copy, entries)
        assert await _login(gw, pki, "operator", pki.passwords["operator"]) == "BadUserAccessDenied"
        assert await _login(gw, pki, "navigation", "rotated-password") == "Good"
    finally:
        gw.stop()


def test_a_broken_users_file_keeps_the_last_good_users(pki: Pki, users_copy: Path):
    """A users file half-written or wrong is an error in the log, not an open door
    and not a locked-out navigation: the last good users stay until a good file."""
    store = UserStore.load(users_copy)
    nav = pki.passwords["navigation"]
    assert store.authenticate("navigation", nav) is not None
    users_copy.write_text("[users.navigation]\nrole = 'navigation'\n")  # hash missing
    assert store.authenticate("navigation", nav) is not None
    assert "users.navigation.salt" in store.reload_error
    shutil.copy(pki.users_file, users_copy)
    entries = tomllib.loads(users_copy.read_text())["users"]
    del entries["navigation"]
    _write_users(users_copy, entries)
    assert store.authenticate("navigation", nav) is None
    assert store.reload_error == ""


def test_an_unknown_name_costs_the_scrypt_of_the_real_entries(tmp_path: Path):
    """No user enumeration by timing: the dummy entry an unknown name is checked
    against uses the scrypt parameters of the file's entries, not the defaults."""
    path = tmp_path / "users.toml"
    entries = {}
    for role in ("navigation", "operator"):
        entry = hash_entry(role, "pw")
        entry["n"] = SCRYPT_N // 4  # hashes made with other parameters (still valid)
        import hashlib

        entry["hash"] = hashlib.scrypt(
            b"pw", salt=bytes.fromhex(entry["salt"]), n=entry["n"], r=8, p=1, dklen=32
        ).hex()
        entries[role] = entry
    _write_users(path, entries)
    store = UserStore.load(path)
    assert store.authenticate("operator", "pw") is not None
    costs = {(e.n, e.r, e.p) for e in store._entries.values()}
    assert costs == {(SCRYPT_N // 4, 8, 1)}
    assert (store._dummy.n, store._dummy.r, store._dummy.p) == (SCRYPT_N // 4, 8, 1)


@pytest.mark.hazard("H6")
def test_failed_logins_are_rate_limited_per_peer_before_any_scrypt(pki: Pki):
    """A peer that keeps failing gets its first few scrypts, then is refused at
    once (no scrypt) until its bucket refills; another peer, and a good login from
    it, are not held back by it."""
    clock = FakeClock(0.0)
    store = UserStore.load(pki.users_file, clock=clock)
    for _ in range(LOGIN_FAILURE_BURST):
        assert store.authenticate("navigation", "wrong", peer="attacker") is None
    runs = store.scrypt_runs
    assert runs == LOGIN_FAILURE_BURST
    for _ in range(50):
        assert store.authenticate("navigation", "wrong", peer="attacker") is None
        assert store.authenticate("nobody", "x", peer="attacker") is None
    assert store.scrypt_runs == runs  # refused before any scrypt
    assert store.throttled_logins == 100
    nav = pki.passwords["navigation"]
    assert store.authenticate("navigation", nav, peer="navigation") is not None
    assert store.authenticate("navigation", "wrong", peer="navigation") is None
    assert store.scrypt_runs == runs + 2  # the other peer: its own bucket
    assert store.authenticate("navigation", nav, peer="attacker") is None  # locked out
    clock.t += 10.0  # the bucket refills
    assert store.authenticate("navigation", nav, peer="attacker") is not None


async def _failing_sessions(gw: OpcUaGateway, pki: Pki, stop: asyncio.Event, tried: list) -> None:
    """A trusted certificate (the HMI's) that loops failed ActivateSessions on one
    session: every request one wrong password, as fast as the server answers."""
    c = Client(gw.endpoint, timeout=10)
    c.application_uri = CLIENT_APPS["hmi"]
    await c.set_security(
        SecurityPolicyBasic256Sha256,
        str(pki.layout.client_cert("hmi")),
        str(pki.layout.client_key("hmi")),
        server_certificate=str(pki.layout.pinned_server_cert),
    )
    await c.connect_socket()
    try:
        await c.send_hello()
        await c.open_secure_channel()
        await c.create_session()
        while not stop.is_set():
            try:
                await c.activate_session("navigation", "wrong-password")
            except ua.UaStatusCodeError as err:
                tried.append(err.code)
    finally:
        c.disconnect_socket()


@pytest.mark.hazard("H6")
async def test_a_storm_of_wrong_passwords_does_not_delay_navigations_commands(
    pki: Pki, users_copy: Path
):
    """The server's one loop runs asyncua's synchronous login: a trusted peer
    looping wrong passwords made every one a scrypt there (40-140 ms each), and
    navigation's SetCommand waited behind them past the command watchdog's
    0.2 s. Rate-limited per peer, the storm's logins are refused before any
    scrypt and navigation's round trips stay short (a generous bound for a
    loaded 2-core host: what is left is the one scrypt per refill, 50-130 ms
    here, and the storm's own clients in this process). Measured on this host
    (load 5): before, the longest round trip 1.08 s and 5 round trips in 4 s;
    after, the longest 59-145 ms, 90-118 round trips."""
    gw = _own_gateway(pki, users_copy)
    try:
        nav = await connect_client(
            gw.endpoint, pki.root, "navigation", pki.passwords["navigation"], app="nav"
        )
        try:
            quiet = [await _round_trip(nav, i) for i in range(1, 21)]
            stop = asyncio.Event()
            tried: list = []
            storm = [asyncio.create_task(_failing_sessions(gw, pki, stop, tried)) for _ in range(4)]
            await asyncio.sleep(0.5)  # the storm under way (its burst spent)
            loud = []
            t_end = time.monotonic() + 4.0
            seq = 100
            while time.monotonic() < t_end:
                seq += 1
                loud.append(await _round_trip(nav, seq))
                await asyncio.sleep(0.02)
            stop.set()
            await asyncio.gather(*storm, return_exceptions=True)
        finally:
            await nav.disconnect()
        print(
            f"SetCommand round trip: quiet max {max(quiet) * 1e3:.1f} ms, during the storm "
            f"max {max(loud) * 1e3:.1f} ms (n={len(loud)}), refused logins {len(tried)}"
        )
        assert len(tried) > 50  # the storm ran
        assert all(code == ua.StatusCodes.BadUserAccessDenied for code in tried)
        worst = sorted(loud)
        assert worst[-1] < 0.3, worst[-5:]  # before: 1.08 s, 5 round trips in 4 s
        assert worst[int(0.9 * len(worst))] < 0.1, worst[-5:]
    finally:
        gw.stop()


async def _round_trip(client: Client, seq: int) -> float:
    t0 = time.perf_counter()
    assert await command(client, 0.0, 0.0, False, seq) == 0
    return time.perf_counter() - t0

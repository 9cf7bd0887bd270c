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
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from asyncua import Client, ua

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


_STORM = """
import asyncio, logging, sys, time
from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

endpoint, app_uri, cert, key, server_cert, seconds, sessions = sys.argv[1:8]
logging.getLogger("asyncua").setLevel(logging.CRITICAL)  # a refusal is a warning each


async def one(tried, end, closed):
    c = Client(endpoint, timeout=10)
    c.application_uri = app_uri
    await c.set_security(SecurityPolicyBasic256Sha256, cert, key, server_certificate=server_cert)
    await c.connect_socket()
    try:
        await c.send_hello()
        await c.open_secure_channel()
        await c.create_session()
        if not tried:
            print("storming", flush=True)  # the test measures from here
            tried.append(None)
        while time.monotonic() < end:
            try:
                await c.activate_session("navigation", "wrong-password")
                tried.append("accepted")
            except ua.UaStatusCodeError as err:
                tried.append(err.code)
    except (ConnectionError, TimeoutError, OSError):
        closed.append(1)  # closed or timed out: connect again, as an attacker would
    finally:
        c.disconnect_socket()


async def loop(tried, end, closed):
    while time.monotonic() < end:
        await one(tried, end, closed)


async def main():
    tried, closed = [], []
    end = time.monotonic() + float(seconds)
    await asyncio.gather(*(loop(tried, end, closed) for _ in range(int(sessions))))
    tried = [code for code in tried if code is not None]
    denied = sum(code == ua.StatusCodes.BadUserAccessDenied for code in tried)
    print(len(tried), denied, len(closed), flush=True)


asyncio.run(main())
"""


def _storm(gw: OpcUaGateway, pki: Pki, seconds: float, sessions: int = 8) -> subprocess.Popen:
    """Another peer, in a process of its own: a trusted certificate (the HMI's)
    that loops failed ActivateSessions on ``sessions`` sessions, each request one
    wrong password, as fast as the server answers."""
    layout = pki.layout
    args = [
        gw.endpoint,
        CLIENT_APPS["hmi"],
        str(layout.client_cert("hmi")),
        str(layout.client_key("hmi")),
        str(layout.pinned_server_cert),
        str(seconds),
        str(sessions),
    ]
    return subprocess.Popen(
        [sys.executable, "-c", _STORM, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.hazard("H6")
async def test_a_storm_of_wrong_passwords_does_not_delay_navigations_commands(
    pki: Pki, users_copy: Path
):
    """The server's one loop runs asyncua's synchronous login: a trusted peer
    looping wrong passwords made every one a scrypt there (40-140 ms each), and
    navigation's SetCommand waited behind them past the command watchdog's
    0.2 s. Rate-limited per peer, the storm's logins are refused before any
    scrypt and navigation's round trips stay short (generous bounds for a
    loaded 2-core host shared with other work: what is left is the one scrypt
    per refill, 50-130 ms here, and the RSA work of each refused request).
    Measured on this host (load 9), the storm in a process of its own: before,
    0.9-2.4 s per round trip on average, the longest 1.1-2.6 s; after, 5-25 ms
    on average, the longest 17-254 ms, 78-154 round trips in 4 s."""
    gw = _own_gateway(pki, users_copy)
    try:
        nav = await connect_client(
            gw.endpoint, pki.root, "navigation", pki.passwords["navigation"], app="nav"
        )
        try:
            quiet = [await _round_trip(nav, i) for i in range(1, 21)]
            storm = _storm(gw, pki, seconds=8.0)
            first = await asyncio.wait_for(asyncio.to_thread(storm.stdout.readline), 60.0)
            assert first.strip() == "storming", first
            await asyncio.sleep(1.0)  # the storm under way (its burst spent)
            loud = []
            t_end = time.monotonic() + 4.0
            seq = 100
            while time.monotonic() < t_end:
                seq += 1
                loud.append(await _round_trip(nav, seq))
                await asyncio.sleep(0.02)
            out, err = await asyncio.to_thread(storm.communicate, timeout=60)
        finally:
            await nav.disconnect()
        assert storm.returncode == 0, err[-2000:]
        tried, denied, closed = (int(x) for x in out.split())
        loud.sort()
        mean = sum(loud) / len(loud)
        print(
            f"SetCommand round trip: quiet max {max(quiet) * 1e3:.1f} ms, during the storm "
            f"mean {mean * 1e3:.1f} ms, max {loud[-1] * 1e3:.1f} ms (n={len(loud)}), "
            f"refused logins {denied} of {tried}, connections closed by the server {closed}"
        )
        assert tried >= 20 and denied == tried  # the storm ran, and was refused
        # The mean (the time navigation lost in all) and the 90th percentile: single
        # round trips of a host at load 9 stall for 0.4-0.8 s now and then anyway.
        assert mean < 0.1, loud[-5:]  # before: 0.9-2.4 s
        assert loud[int(0.9 * len(loud))] < 0.25, loud[-5:]  # before: over 0.8 s
    finally:
        gw.stop()


async def _round_trip(client: Client, seq: int) -> float:
    t0 = time.perf_counter()
    assert await command(client, 0.0, 0.0, False, seq) == 0
    return time.perf_counter() - t0

"""OPC-UA users and roles, with salted scrypt hashes on disk.

Never asyncua's default user manager (it admits "admin" with any
password). The users file (config ``opcua.users_file``) holds, per user::

    [users.navigation]
    role = "navigation"          # navigation | operator | viewer
    salt = "<hex>"
    hash = "<hex>"               # scrypt(password, salt, n, r, p), 32 bytes
    n = 16384
    r = 8
    p = 1

A login with an unknown name costs the same scrypt as a wrong password
(no user enumeration by timing): the dummy entry it is checked against uses
the scrypt parameters most of the file's entries use (all of them, as
`turner certs` writes it); the compare is constant-time.

The file is re-read when it changes (inode, size, mtime; checked at every
login, as the trust list is): a rotated password or a removed user takes
effect at the next login, without a restart, and the cache of verified
logins is cleared with it. A file that cannot be read or is wrong keeps the
last good users (the error is logged and kept in ``reload_error``) until a
good one replaces it.

asyncua calls the user manager synchronously in the server's one event loop,
so every scrypt (40 ms quiet, 140 ms on a loaded host) holds back every
other session's requests, navigation's commands included: a viewer's login
could stop the machine on its command watchdog. A login the store has
verified before (same name, same password) therefore costs one HMAC under a
key made at start and held in memory only; a wrong or new password still
costs the whole scrypt. Failed logins are rate-limited per peer (its
certificate: only trusted ones get this far), a token bucket of
``LOGIN_FAILURE_BURST`` failures refilled at ``LOGIN_FAILURE_REFILL_PER_S``,
checked before any scrypt: a peer that looped wrong passwords made the loop
run scrypt after scrypt and delayed navigation's SetCommand past its
watchdog; now its logins are refused at once (BadUserAccessDenied) while its
bucket is empty - a good password from it too, so the bucket also bounds
guessing.
"""

from __future__ import annotations

import collections
import hashlib
import hmac
import logging
import os
import secrets
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from asyncua.crypto.permission_rules import User, UserRole
from pydantic import BaseModel, ConfigDict, Field, ValidationError

Role = Literal["navigation", "operator", "viewer"]
ROLES: tuple[str, ...] = ("navigation", "operator", "viewer")

SCRYPT_N = 2**14  # ~40 ms per login here; OpenSSL runs it without the GIL
SCRYPT_R = 8
SCRYPT_P = 1
_DKLEN = 32
_MAXMEM = 64 * 1024 * 1024
LOGIN_FAILURE_BURST = 5  # failed logins (each one scrypt) a peer may make at once ...
LOGIN_FAILURE_REFILL_PER_S = 0.5  # ... and then one per 2 s
_MAX_PEERS = 256  # buckets kept (peers are trusted certificates: a handful)

_log = logging.getLogger("turner.opcua.users")


class UsersFileError(ValueError):
    """A users file that must not start the gateway (names the key)."""


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    role: Role
    salt: str = Field(pattern=r"^[0-9a-f]{32,}$")
    hash: str = Field(pattern=r"^[0-9a-f]{64}$")
    n: int = Field(default=SCRYPT_N, ge=2**10, le=2**20)
    r: int = Field(default=SCRYPT_R, ge=1, le=32)
    p: int = Field(default=SCRYPT_P, ge=1, le=16)


def _scrypt(password: str, salt: bytes, n: int, r: int, p: int) -> bytes:
    return hashlib.scrypt(
        password.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=_MAXMEM, dklen=_DKLEN
    )


def hash_entry(role: str, password: str) -> dict[str, Any]:
    """A users-file entry for ``password`` with a fresh 16-byte salt."""
    salt = os.urandom(16)
    digest = _scrypt(password, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P)
    return {
        "role": role,
        "salt": salt.hex(),
        "hash": digest.hex(),
        "n": SCRYPT_N,
        "r": SCRYPT_R,
        "p": SCRYPT_P,
    }


@dataclass
class TurnerUser(User):
    """An authenticated OPC-UA user; ``turner_role`` decides what it may do.

    asyncua's own role is always ``UserRole.User`` (read, write, call, browse;
    never add or delete nodes); our checks then narrow it per role.
    """

    turner_role: str = "viewer"


class UserStore:
    """The users of the users file (re-read when it changes); ``authenticate`` is
    what the server calls."""

    def __init__(
        self,
        entries: dict[str, _Entry],
        path: Path | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._path = path
        self._stamp = _stamp(path) if path is not None else None
        self._clock = clock
        self._key = os.urandom(32)  # for the verified-login tags; never stored
        self._buckets: collections.OrderedDict[str, tuple[float, float]] = collections.OrderedDict()
        self.scrypt_runs = 0
        self.throttled_logins = 0  # refused before any scrypt (the peer's bucket empty)
        self.reload_error = ""
        self._use(entries)

    def _use(self, entries: dict[str, _Entry]) -> None:
        self._entries = entries
        self._verified: dict[str, tuple[bytes, TurnerUser]] = {}
        # A dummy entry so unknown names cost one scrypt too: the parameters most
        # entries use, so its cost is theirs.
        n, r, p = collections.Counter((e.n, e.r, e.p) for e in entries.values()).most_common(1)[0][
            0
        ]
        salt = os.urandom(16)
        digest = _scrypt(secrets.token_hex(16), salt, n, r, p)
        self._dummy = _Entry(role="viewer", salt=salt.hex(), hash=digest.hex(), n=n, r=r, p=p)

    @classmethod
    def load(cls, path: str | Path, clock: Callable[[], float] = time.monotonic) -> UserStore:
        """The users of ``path``; UsersFileError (naming the key) for a bad file."""
        path = Path(path)
        return cls(_read_entries(path), path, clock)

    def _maybe_reload(self) -> None:
        """Re-read the users file when it changed (rotation needs no restart)."""
        if self._path is None:
            return
        stamp = _stamp(self._path)
        if stamp == self._stamp:
            return
        self._stamp = stamp
        try:
            entries = _read_entries(self._path)
        except UsersFileError as err:
            self.reload_error = str(err)
            _log.error("users file changed but not used (the last good users stay): %s", err)
            return
        self.reload_error = ""
        self._use(entries)
        _log.info("users file re-read: %d users from %s", len(entries), self._path)

    @property
    def names(self) -> list[str]:
        self._maybe_reload()
        return sorted(self._entries)

    def _may_try(self, peer: str, now: float) -> bool:
        """A failed login left for this peer (its bucket refilled up to now)?"""
        tokens, at = self._buckets.get(peer, (float(LOGIN_FAILURE_BURST), now))
        tokens = min(float(LOGIN_FAILURE_BURST), tokens + (now - at) * LOGIN_FAILURE_REFILL_PER_S)
        self._buckets[peer] = (tokens, now)
        self._buckets.move_to_end(peer)
        while len(self._buckets) > _MAX_PEERS:
            self._buckets.popitem(last=False)
        return tokens >= 1.0

    def _failed(self, peer: str) -> None:
        tokens, at = self._buckets[peer]
        self._buckets[peer] = (tokens - 1.0, at)

    def authenticate(
        self, username: str | None, password: str | None, peer: str = ""
    ) -> TurnerUser | None:
        """The user if name and password match, else None (same cost either way;
        nothing at all while ``peer`` has no failed login left)."""
        if not username or password is None:
            return None
        self._maybe_reload()
        if not self._may_try(peer, self._clock()):
            self.throttled_logins += 1
            return None
        tag = hmac.new(
            self._key, username.encode("utf-8") + b"\0" + password.encode("utf-8"), "sha256"
        ).digest()
        known = self._verified.get(username)
        if known is not None and hmac.compare_digest(known[0], tag):
            return known[1]
        entry = self._entries.get(username)
        probe = entry or self._dummy
        self.scrypt_runs += 1
        digest = _scrypt(password, bytes.fromhex(probe.salt), probe.n, probe.r, probe.p)
        ok = hmac.compare_digest(digest, bytes.fromhex(probe.hash))
        if entry is None or not ok:
            self._failed(peer)
            return None
        user = TurnerUser(role=UserRole.User, name=username, turner_role=entry.role)
        self._verified[username] = (tag, user)
        return user


def _stamp(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def _read_entries(path: Path) -> dict[str, _Entry]:
    if not path.is_file():
        raise UsersFileError(
            f"OPC-UA users file {path} not found: run `turner certs` to create "
            "certificates, users and passwords"
        )
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise UsersFileError(f"{path}: cannot read users file: {err}") from None
    unknown = set(data) - {"users"}
    if unknown:
        raise UsersFileError(f"{path}: {sorted(unknown)[0]}: unknown key")
    users = data.get("users")
    if not isinstance(users, dict) or not users:
        raise UsersFileError(f"{path}: users: no users defined")
    entries: dict[str, _Entry] = {}
    for name, raw in users.items():
        if not isinstance(raw, dict):
            raise UsersFileError(f"{path}: users.{name}: must be a table")
        try:
            entries[name] = _Entry(**raw)
        except ValidationError as err:
            e = err.errors()[0]
            key = ".".join(str(p) for p in e["loc"])
            msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
            raise UsersFileError(f"{path}: users.{name}.{key}: {msg}") from None
    return entries


class TurnerUserManager:
    """asyncua user manager over a `UserStore`: passwords only, no certificates as users."""

    def __init__(self, store: UserStore, on_refused: Any = None) -> None:
        self._store = store
        self._on_refused = on_refused

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: Any = None,
    ) -> User | None:
        user = self._store.authenticate(username, password, peer_key(certificate))
        if user is None and self._on_refused is not None:
            self._on_refused()
        return user


def peer_key(certificate: Any) -> str:
    """The rate limiter's key for a login: the channel's client certificate (DER
    bytes, or an x509 object) as a short digest; "" without one."""
    if certificate is None:
        return ""
    if not isinstance(certificate, bytes | bytearray):
        try:
            from cryptography.hazmat.primitives.serialization import Encoding

            certificate = certificate.public_bytes(Encoding.DER)
        except AttributeError:
            certificate = repr(certificate).encode()
    return hashlib.sha256(bytes(certificate)).hexdigest()[:32]


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def generate_users(
    users_file: str | Path, credentials_dir: str | Path, roles: tuple[str, ...] = ROLES
) -> dict[str, str]:
    """One user per role (named after it) with a random password.

    Writes the hashes to ``users_file`` and each user's password to a file of
    its own, ``<credentials_dir>/<user>.toml`` (mode 0600, ``[passwords]
    <user> = "..."``): navigation gets only navigation's file, the operator's
    panel or HMI only the operator's, so navigation's credentials never
    include the operator's. Returns the passwords.
    """
    passwords = {role: secrets.token_urlsafe(18) for role in roles}
    lines = ["# turner OPC-UA users (scrypt hashes; `turner certs --force` regenerates)", ""]
    for name, password in passwords.items():
        entry = hash_entry(name, password)
        lines.append(f"[users.{name}]")
        for key, value in entry.items():
            lines.append(f"{key} = {_toml_str(value) if isinstance(value, str) else value}")
        lines.append("")
    _write_0600(Path(users_file), "\n".join(lines))
    for name, password in passwords.items():
        text = (
            f"# OPC-UA password of the {name} user only: give it to whoever acts as {name}\n"
            f"[passwords]\n{name} = {_toml_str(password)}\n"
        )
        _write_0600(Path(credentials_dir) / f"{name}.toml", text)
    return passwords


def _write_0600(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o600)
    tmp.replace(path)


def _read_passwords(path: Path) -> dict[str, Any] | str:
    """A passwords file's [passwords] table, or the single-line password it holds."""
    try:
        text = path.read_text()
    except OSError as err:
        raise UsersFileError(f"cannot read password file {path}: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        data = None
    if isinstance(data, dict) and isinstance(data.get("passwords"), dict):
        return data["passwords"]
    stripped = text.strip()
    if not stripped or "\n" in stripped:
        raise UsersFileError(f"{path}: expected a [passwords] table or a single-line password")
    return stripped


def read_password(password_file: str | Path, user: str) -> str:
    """The password for ``user`` from a passwords file (``turner certs`` format)
    or from a file holding only the password."""
    path = Path(password_file)
    data = _read_passwords(path)
    if isinstance(data, str):
        return data
    pw = data.get(user)
    if not isinstance(pw, str):
        raise UsersFileError(f"{path}: passwords.{user}: no password for this user")
    return pw


def read_own_password(password_file: str | Path, user: str) -> str:
    """Like `read_password`, from a file that holds nobody else's password.

    Navigation's rule: its credentials never include another user's (least
    of all the operator's), so a shared passwords file is refused.
    """
    path = Path(password_file)
    data = _read_passwords(path)
    if isinstance(data, dict):
        others = sorted(set(data) - {user})
        if others:
            raise UsersFileError(
                f"{path}: holds the passwords of {', '.join(others)} too: give {user} a file "
                f"of its own (`turner certs` writes <pki-dir>/credentials/{user}.toml)"
            )
    return read_password(path, user)

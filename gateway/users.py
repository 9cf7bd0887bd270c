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
(no user enumeration by timing); the compare is constant-time.

asyncua calls the user manager synchronously in the server's one event loop,
so every scrypt (40 ms quiet, 140 ms on a loaded host) holds back every
other session's requests, navigation's commands included: a viewer's login
could stop the machine on its command watchdog. A login the store has
verified before (same name, same password) therefore costs one HMAC under a
key made at start and held in memory only; a wrong or new password still
costs the whole scrypt.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import tomllib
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
    """Users loaded once at start; ``authenticate`` is what the server calls."""

    def __init__(self, entries: dict[str, _Entry]) -> None:
        self._entries = entries
        # A dummy entry so unknown names cost one scrypt too.
        self._dummy = _Entry(**hash_entry("viewer", secrets.token_hex(16)))
        self._key = os.urandom(32)  # for the verified-login tags; never stored
        self._verified: dict[str, tuple[bytes, TurnerUser]] = {}
        self.scrypt_runs = 0

    @classmethod
    def load(cls, path: str | Path) -> UserStore:
        path = Path(path)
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
        return cls(entries)

    @property
    def names(self) -> list[str]:
        return sorted(self._entries)

    def authenticate(self, username: str | None, password: str | None) -> TurnerUser | None:
        """The user if name and password match, else None (same cost either way)."""
        if not username or password is None:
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
            return None
        user = TurnerUser(role=UserRole.User, name=username, turner_role=entry.role)
        self._verified[username] = (tag, user)
        return user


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
        user = self._store.authenticate(username, password)
        if user is None and self._on_refused is not None:
            self._on_refused()
        return user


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

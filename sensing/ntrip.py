"""NTRIP v2 (HTTP/1.1 with basic auth): the request, the reply, chunked bodies, credentials.

Navigation's client asks the caster for a mountpoint (``GET /MOUNT`` with
``Ntrip-Version: Ntrip/2.0`` and basic auth) and keeps the request open: its
body, chunked, carries a GGA now and then (the caster's virtual reference
station wants to know where the rover is); the reply, chunked too, is the
RTCM 3 stream. The bench's caster parses the same request with these
helpers. The caster's user and password come from a TOML file (``user``,
``password``) like the OPC-UA users' credentials files.
"""

from __future__ import annotations

import base64
import tomllib
from dataclasses import dataclass
from pathlib import Path

NTRIP_VERSION = "Ntrip/2.0"
USER_AGENT = "NTRIP turner/1.0"
MAX_HEADER_BYTES = 8192


class NtripCredentialsError(ValueError):
    """The credentials file is missing, unreadable, or lacks a key."""


@dataclass(frozen=True, slots=True)
class NtripCredentials:
    user: str
    password: str

    def authorization(self) -> str:
        token = base64.b64encode(f"{self.user}:{self.password}".encode()).decode("ascii")
        return f"Basic {token}"


def read_credentials(
    path: str | Path, key: str = "[sensors.gnss.ntrip] credentials_file"
) -> NtripCredentials:
    """``user`` and ``password`` from the TOML file; any problem names the file and the key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as err:
        raise NtripCredentialsError(f"{key} {p}: cannot read: {err.strerror or err}") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise NtripCredentialsError(f"{key} {p}: not TOML: {err}") from err
    values = []
    for name in ("user", "password"):
        v = data.get(name)
        if not isinstance(v, str) or not v:
            raise NtripCredentialsError(f"{key} {p}: no '{name}' (a non-empty string)")
        values.append(v)
    return NtripCredentials(*values)


def write_credentials(path: str | Path, credentials: NtripCredentials) -> Path:
    """The file ``read_credentials`` reads (mode 0600): the bench writes one for its caster."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(f'user = "{credentials.user}"\npassword = "{credentials.password}"\n')
    p.chmod(0o600)
    return p


def parse_basic_auth(header: str) -> NtripCredentials | None:
    """An ``Authorization: Basic ...`` value -> the credentials (None if not basic/garbled)."""
    scheme, _, token = header.strip().partition(" ")
    if scheme.lower() != "basic":
        return None
    try:
        user, sep, password = base64.b64decode(token.strip(), validate=True).decode().partition(":")
    except (ValueError, UnicodeDecodeError):
        return None
    return NtripCredentials(user, password) if sep else None


def request(host: str, mountpoint: str, credentials: NtripCredentials, gga: str = "") -> bytes:
    """The NTRIP v2 GET for a mountpoint; the body (chunked) follows with ``chunk``."""
    lines = [
        f"GET /{mountpoint} HTTP/1.1",
        f"Host: {host}",
        f"Ntrip-Version: {NTRIP_VERSION}",
        f"User-Agent: {USER_AGENT}",
        f"Authorization: {credentials.authorization()}",
        "Transfer-Encoding: chunked",
        "Connection: close",
    ]
    if gga:
        lines.append(f"Ntrip-GGA: {gga}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode("ascii")


def chunk(data: bytes) -> bytes:
    """One HTTP/1.1 chunk."""
    return f"{len(data):X}\r\n".encode("ascii") + data + b"\r\n"


@dataclass(frozen=True, slots=True)
class HttpHead:
    """A request's or a reply's first line and headers (names lower-case)."""

    first_line: str
    headers: dict[str, str]

    @property
    def status(self) -> int:
        """A reply's status code (0 if the first line is not a status line)."""
        parts = self.first_line.split(" ", 2)
        if len(parts) >= 2 and parts[0].startswith(("HTTP/", "ICY")) and parts[1].isdigit():
            return int(parts[1])
        return 0

    @property
    def chunked(self) -> bool:
        return "chunked" in self.headers.get("transfer-encoding", "").lower()


def parse_head(raw: bytes) -> HttpHead:
    """The head of an HTTP message (up to the blank line, excluded)."""
    text = raw.decode("latin-1")
    first, *rest = text.split("\r\n")
    headers: dict[str, str] = {}
    for line in rest:
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep:
            raise ValueError(f"bad header line {line!r}")
        headers[name.strip().lower()] = value.strip()
    return HttpHead(first.strip(), headers)


class ChunkDecoder:
    """Undoes chunked transfer encoding of a byte stream fed in any pieces."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._left = 0  # bytes of the current chunk still to come
        self._crlf = 0  # the CRLF after a chunk's data still to skip
        self.finished = False

    def feed(self, data: bytes) -> bytes:
        self._buf.extend(data)
        out = bytearray()
        buf = self._buf
        while buf and not self.finished:
            if self._crlf:
                n = min(self._crlf, len(buf))
                del buf[:n]
                self._crlf -= n
                continue
            if self._left:
                n = min(self._left, len(buf))
                out += buf[:n]
                del buf[:n]
                self._left -= n
                if not self._left:
                    self._crlf = 2
                continue
            end = buf.find(b"\r\n")
            if end < 0:
                if len(buf) > 64:
                    raise ValueError("chunk size line too long")
                break
            size_text = bytes(buf[:end]).split(b";")[0].strip()
            del buf[: end + 2]
            size = int(size_text, 16)  # ValueError on garbage
            if size == 0:
                self.finished = True
            else:
                self._left = size
        return bytes(out)

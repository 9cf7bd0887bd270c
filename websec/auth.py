"""Sign-in pieces two web processes share: the plant server (server/auth.py) and
the operator's HMI (hmi/app.py).

- ``LoginLimiter``: failed sign-ins per key (client address, name) in a sliding
  window; past ``MAX_FAILURES`` in ``WINDOW_S`` the caller answers 429 with
  Retry-After. In memory: one process.
- ``SessionTable``: server-side sessions in memory (the HMI's; the plant
  server keeps its own in its database): the cookie carries a random id, only
  its hash is kept, each session has its CSRF token, an idle timeout and an
  absolute lifetime.
- ``CSRF_HEADER``: every change made with a session carries its token there.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

CSRF_HEADER = "x-csrf-token"
MAX_FAILURES = 5
WINDOW_S = 300.0


class LoginLimiter:
    """Failed sign-ins per key in a sliding window."""

    def __init__(self, max_failures: int = MAX_FAILURES, window_s: float = WINDOW_S) -> None:
        self.max_failures = max_failures
        self.window_s = window_s
        self._fails: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _recent(self, key: str, now: float) -> deque[float]:
        q = self._fails.setdefault(key, deque())
        while q and q[0] <= now - self.window_s:
            q.popleft()
        return q

    def blocked_for_s(self, keys: list[str], now: float | None = None) -> float:
        """Seconds until a key may try again (0: it may now)."""
        now = time.monotonic() if now is None else now
        wait = 0.0
        with self._lock:
            for k in keys:
                q = self._recent(k, now)
                if len(q) >= self.max_failures:
                    wait = max(wait, q[0] + self.window_s - now)
        return wait

    def failed(self, keys: list[str], now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            for k in keys:
                self._recent(k, now).append(now)

    def succeeded(self, name_key: str) -> None:
        with self._lock:
            self._fails.pop(name_key, None)


def token_hash(token: str) -> str:
    """What is stored of a session id (a leaked table opens no session)."""
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass
class Session:
    user: str
    role: str
    csrf: str
    created_s: float
    last_s: float


class SessionTable:
    """Server-side sessions with an idle timeout and an absolute lifetime."""

    def __init__(
        self,
        idle_s: float = 1800.0,
        lifetime_s: float = 12 * 3600.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.idle_s = idle_s
        self.lifetime_s = lifetime_s
        self._clock = clock
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()

    def new(self, user: str, role: str) -> tuple[str, Session]:
        """(the cookie's session id, the session)."""
        sid = secrets.token_urlsafe(32)
        now = self._clock()
        session = Session(user, role, secrets.token_urlsafe(24), now, now)
        with self._lock:
            self._sessions[token_hash(sid)] = session
        return sid, session

    def get(self, sid: str | None) -> Session | None:
        """The live session of this id (touched), None if unknown or expired."""
        if not sid:
            return None
        key = token_hash(sid)
        now = self._clock()
        with self._lock:
            s = self._sessions.get(key)
            if s is None:
                return None
            if now - s.last_s > self.idle_s or now - s.created_s > self.lifetime_s:
                del self._sessions[key]
                return None
            s.last_s = now
            return s

    def end(self, sid: str | None) -> None:
        if sid:
            with self._lock:
                self._sessions.pop(token_hash(sid), None)


def csrf_ok(session: Session, header: str | None) -> bool:
    """The request carries this session's CSRF token (constant-time compare)."""
    return bool(header) and hmac.compare_digest(session.csrf, header or "")

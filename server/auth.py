"""Who may read and change a plant's data.

- Plant staff sign in (``POST /api/login``, name and password) and get a
  server-side session: the cookie carries a random id (only its hash is
  stored), HttpOnly, Secure, SameSite=Strict, 12 h. Every change made with a
  session needs the session's CSRF token in ``X-CSRF-Token``.
- Scripts and other systems send a user's API token as a bearer token
  (`turner server --add-user NAME --role ROLE --plant PLANT` prints it once);
  no cookie, so no CSRF.
- Turners keep their own bearer tokens: ingest, windrow upload, job reports,
  and reading their plant's plan (the HMI preselects from it).
- Roles: ``viewer`` reads; ``operator`` also records (lifecycle, matches);
  ``admin`` is an operator for now (user management is the CLI's).
- A user sees their own plant only (another plant's data: 403).
- Failed sign-ins are limited per client address and per name
  (``MAX_FAILURES`` in ``WINDOW_S``; then 429 with Retry-After), in memory:
  one server process.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

SESSION_COOKIE = "turner_session"
CSRF_HEADER = "x-csrf-token"
MAX_FAILURES = 5
WINDOW_S = 300.0
ROLE_RANK = {"viewer": 0, "operator": 1, "admin": 2}


@dataclass(frozen=True)
class Principal:
    kind: str  # "user" | "turner"
    name: str
    plant_id: str
    role: str  # a user's role; "turner" for a turner
    csrf: str | None = None  # set for a session (changes must carry it)

    def at_least(self, role: str) -> bool:
        return self.kind == "user" and ROLE_RANK.get(self.role, -1) >= ROLE_RANK[role]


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

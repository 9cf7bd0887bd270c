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
  one server process (websec/auth.py: the limiter the HMI uses too).
"""

from __future__ import annotations

from dataclasses import dataclass

from websec.auth import CSRF_HEADER, MAX_FAILURES, WINDOW_S, LoginLimiter

__all__ = [
    "CSRF_HEADER",
    "MAX_FAILURES",
    "ROLE_RANK",
    "SESSION_COOKIE",
    "WINDOW_S",
    "LoginLimiter",
    "Principal",
]

SESSION_COOKIE = "turner_session"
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

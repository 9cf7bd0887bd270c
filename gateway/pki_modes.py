"""Who may read the PKI's secrets: their owner only.

The private keys (``*.pem``), the per-user credentials and the users file are
secrets: a key that another account can read lets that account pose as the PLC
or as navigation. The PLC refuses to start on such a file, naming it
(`turner plc`), and `turner doctor` lists them. Certificates (``*.der``) are
public and may be readable by all.
"""

from __future__ import annotations

import stat
from pathlib import Path


class PkiModeError(RuntimeError):
    """A PKI secret that others can read (the message names the file and its mode)."""


def _secrets(pki_dir: Path, users_file: Path | None) -> list[Path]:
    found = sorted(p for p in pki_dir.rglob("*.pem") if p.is_file())
    cred = pki_dir / "credentials"
    if cred.is_dir():
        found += sorted(p for p in cred.iterdir() if p.is_file())
    for extra in (users_file, pki_dir / "passwords.toml"):
        if extra is not None and extra.is_file() and extra not in found:
            found.append(extra)
    return found


def exposed_secrets(pki_dir: str | Path, users_file: str | Path | None = None) -> list[str]:
    """One line per secret that its group or others can read or write."""
    root = Path(pki_dir)
    if not root.is_dir():
        return []
    bad = []
    for path in _secrets(root, Path(users_file) if users_file else None):
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o077:
            bad.append(f"{path}: mode {mode:04o}, readable beyond its owner (chmod 600 {path})")
    return bad


def check_pki_modes(pki_dir: str | Path, users_file: str | Path | None = None) -> None:
    """Raise PkiModeError naming the first exposed secret (and how many there are)."""
    bad = exposed_secrets(pki_dir, users_file)
    if bad:
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise PkiModeError(f"PKI secret readable by others: {bad[0]}{more}")

"""Which versions a generated artefact was made with.

The safety report names the exact versions of the distributions the safety case
rests on: the ones the safety functions and the PLC run on (the DBC codec, the
E2E CRC, the configuration's validation, the field geometry, the bus, OPC-UA and
its cryptography, the mode machine's diagram engine) and the ones that prove them
(hypothesis, pytest). They come from importlib.metadata, so a machine installed
from requirements.lock (`.ci/setup.sh`) reproduces the committed report exactly; a
machine with other versions makes a different report, and tests/test_safety_case.py
says so. Python is recorded as major.minor: the lock pins distributions, not the
interpreter's patch release.
"""

from __future__ import annotations

import sys
from importlib import metadata

SAFETY_DISTRIBUTIONS = (
    "asyncua",
    "cantools",
    "crc",
    "cryptography",
    "hypothesis",
    "numpy",
    "pydantic",
    "pytest",
    "python-can",
    "transitions",
)


def made_with(names: tuple[str, ...] = SAFETY_DISTRIBUTIONS) -> dict[str, str]:
    """``{"python": "3.11", name: version, ...}`` ("not installed" where missing)."""
    out = {"python": f"{sys.version_info.major}.{sys.version_info.minor}"}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out

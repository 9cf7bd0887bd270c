"""No tracker words in the product: code, tests and docs name capabilities.

A reader of the code meets "the protective field" or "the communication
process", not the number of the ticket that asked for it. Only the run
artefacts (results/) keep the words they were written with.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACKER_WORD = re.compile(rb"issue \d+", re.IGNORECASE)
KEPT_AS_WRITTEN = ("results/",)  # run artefacts


def _tracked_files() -> list[str]:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z"],
            capture_output=True,
            check=True,
            timeout=60,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as err:
        pytest.skip(f"not a git checkout: {err}")
    return [name.decode() for name in out.split(b"\0") if name]


def test_no_issue_numbers_outside_the_results():
    found = []
    for name in _tracked_files():
        if name.startswith(KEPT_AS_WRITTEN):
            continue
        path = ROOT / name
        if not path.is_file():
            continue  # deleted in the work tree, not yet committed
        for lineno, line in enumerate(path.read_bytes().splitlines(), start=1):
            match = TRACKER_WORD.search(line)
            if match:
                found.append(f"{name}:{lineno}: {match.group().decode(errors='replace')!r}")
    assert not found, "name the capability, not the ticket:\n" + "\n".join(found)


def test_the_pattern_catches_the_words_in_any_case():
    word = b"issue"  # spelled apart, so this file passes its own test
    assert TRACKER_WORD.search(b"the guard (" + word.capitalize() + b" 15)")
    assert TRACKER_WORD.search(b"# " + word.upper() + b" 9: watchdog")
    assert not TRACKER_WORD.search(b"the protective field")

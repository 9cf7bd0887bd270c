"""No committed file over 1 MB: a clone stays small, run artefacts stay
summaries (results/README.md), and a generated dump is regenerated, not kept.

The allowances are listed in ALLOWED, one place, each with its reason.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LIMIT_BYTES = 1_000_000

# path (as git lists it) -> why this file may be larger than LIMIT_BYTES.
# Empty today: the largest tracked files are run plots of about 0.4 MB and the
# vendored OPC-UA nodeset gateway/nodesets/Opc.Ua.Di.NodeSet2.xml (0.3 MB).
ALLOWED: dict[str, str] = {}


def _tracked() -> list[str]:
    try:
        proc = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
        )
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [p for p in proc.stdout.decode().split("\0") if p]


def test_no_tracked_file_is_over_1_mb():
    files = _tracked()
    assert files
    sizes = {p: (ROOT / p).stat().st_size for p in files if (ROOT / p).is_file()}
    over = {p: n for p, n in sizes.items() if n > LIMIT_BYTES and p not in ALLOWED}
    assert not over, (
        "tracked files over 1 MB (keep a summary, a table or a smaller plot in "
        f"results/, regenerate dumps; or add an allowance with its reason): {over}"
    )


def test_every_allowance_is_still_needed():
    """An allowance for a file that is gone or has shrunk is taken out."""
    for path, reason in ALLOWED.items():
        assert reason.strip(), path
        assert (ROOT / path).stat().st_size > LIMIT_BYTES, path


def test_no_generated_graph_dump_is_committed():
    """The mode-space graph (Graphviz DOT, ~19 000 lines) is made by
    `turner safety explore --out DIR`; results/ keeps its summary."""
    dumps = [p for p in _tracked() if p.endswith((".dot", ".gv"))]
    assert not dumps, dumps

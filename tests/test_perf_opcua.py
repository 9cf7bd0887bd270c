"""`turner perf opcua` measures the command path it claims to measure.

A real run, short: the scan task and program in this test's subprocess, the
communication process, a navigation client and a storm client in theirs.
Timing is not asserted (this machine's jitter is noise); what is asserted is
that every round's navigation phases had navigation's commands accepted and
seen by the program, so the figures are not those of a refused client.
"""

from __future__ import annotations

import json
import subprocess
import sys


def test_every_round_measures_accepted_navigation_commands() -> None:
    """Defect (2026-12-21): after the first floor block the program, not scanned
    during the floor, saw a scan gap and went to FAULT; navigation's authority
    lapsed while it was stopped and could not be taken up again outside STOCK,
    so from round 2 on every command was refused (BadInvalidState) and the nav
    phases measured no command path at all."""
    run = subprocess.run(
        [sys.executable, "-m", "turner", "perf", "opcua", "--json"]
        + ["--rounds", "2", "--block-s", "1.0", "--settle-s", "0.3"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout)
    assert result["nav_client"]["commands_refused"] == 0
    assert result["targets"]["nav_commands_refused"] == 0
    for phase in ("nav", "nav_storm"):
        entry = result["phases"][phase]
        assert entry["writes"] >= 2 * 40  # 50 Hz over two 1 s blocks, less start-up
        # At 50 Hz against a 100 Hz scan no accepted command is overwritten unseen.
        assert entry["writes_superseded_before_a_scan"] <= 2
        assert entry["latency_write_to_program_s"]["n"] >= 2 * 40

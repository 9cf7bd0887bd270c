"""Navigation watchdog over the wire, across real processes (issue: OPC-UA).

Navigation killed (SIGKILL), frozen (SIGSTOP: connection open, heartbeat
stopped) and its link cut (the server side of the TCP connection closed by a
relay). Each time the PLC's setpoints on the bus must reach zero within
heartbeat timeout + one cycle + the ramp (plus a generous allowance for this
machine's stalls), nothing may move again when navigation comes back, and
only an operator re-arm brings AUTO back. Measured on the hub's bus log.
"""

from __future__ import annotations

import pytest

from bench.faults.run import run_fault
from bench.faults.table import FAULTS
from bench.observe import TOLERANT_STACK

pytestmark = pytest.mark.bench
BY_NAME = {f.name: f for f in FAULTS}


@pytest.mark.hazard("H6")
@pytest.mark.parametrize("name", ["nav_killed", "nav_frozen", "nav_link_cut"])
def test_nav_loss_stops_and_needs_an_operator(tmp_path, name):
    fault = BY_NAME[name]
    row = run_fault(fault, tmp_path, TOLERANT_STACK)
    print(
        f"\n{name}: setpoints zero {row['reaction_s'] * 1e3:.0f} ms after the loss "
        f"(bound {fault.bound_s * 1e3:.0f} ms); {row['detail']}"
    )
    assert row["detail"]["auto_without_operator"] is False
    assert row["detail"]["rearmed_to_auto"] is True
    assert row["reaction_s"] <= fault.bound_s
    assert row["passed"], row

"""The PLC supervises the machine and the bus, across real processes.

hub + MCU simulator + panel + PLC + navigation, each its own process; the
fault campaign's rows (bench/faults/table.py) with the suite's pause-tolerant link
timeouts, judged on the hub's bus log and the PLC's events:

- a replayed loop of 15 recorded MCU_Status frames after the MCU dies: the
  PLC leaves AUTO within the status timeout;
- foreign PLC_DriveCommand frames while the PLC is in STOCK: FAULT latched,
  the reason in Status.Faults (read over OPC-UA), no frame from the PLC;
- Arm pressed while a person drives the stock machine at 0.8 m/s: refused;
- a track that stops following its setpoint: SAFE_STOP, then FAULT.
"""

from __future__ import annotations

import pytest

from bench.faults.run import run_fault
from bench.faults.table import FAULTS
from bench.observe import TOLERANT_STACK

pytestmark = pytest.mark.bench
BY_NAME = {f.name: f for f in FAULTS}


@pytest.mark.parametrize(
    "name",
    [
        "mcu_replayed_loop_15",
        "foreign_drive_command_stock",
        "arm_while_stock_driving",
        "track_stuck",
    ],
)
@pytest.mark.hazard("H8")
def test_supervision_across_processes(tmp_path, name):
    fault = BY_NAME[name]
    row = run_fault(fault, tmp_path, TOLERANT_STACK)
    reaction = row["reaction_s"]
    print(f"\n{name}: reaction {reaction} s (bound {fault.bound_s:.2f} s); {row['detail']}")
    assert row["passed"], row

"""The fault campaign's table (`turner bench faults [--out DIR] [--only a,b]`).

Every fault gets a fresh stack of real processes (hub, MCU simulator,
panel, PLC, navigation): the machine is armed and cruising at 0.5 m/s, the
fault is injected, and the bus log (recorded by the hub, not by the PLC)
is read afterwards. Each row of faults.json holds {fault, expected,
reaction_s, peak_track_speed_after_mps, passed, detail}. On top of each
fault's own expectation (its ``Reaction``), every row checks the campaign's
invariants:

- no track setpoint on the bus above its limit, ever;
- after the fault, the setpoints never grow beyond where they were;
- no return to AUTO after the fault without an operator re-arm (faults
  where the machine is meant to carry on are marked `continues`).

The parts: the vocabulary (bench/faults/vocabulary.py: ``Fault``, ``Reaction``,
``Ctx``, the bounds), the injections (bench/faults/inject.py), one run and
its verdict (bench/faults/run.py), the campaign (bench/faults/campaign.py).
The rows: the core ones (bench/faults/rows.py), a misbehaving LiDAR
(bench/faults/guard.py), the program's checks of its safety inputs
(bench/faults/program.py), the SocketCAN-only ones (bench/faults/socketcan.py)
and the communication process's (bench/faults/comm.py). A new module of rows
exports its list and is added here, in the table's order.
"""

from __future__ import annotations

from bench.faults.comm import COMM_FAULTS
from bench.faults.guard import GUARD_FAULTS
from bench.faults.program import PROGRAM_FAULTS
from bench.faults.rows import CORE_FAULTS
from bench.faults.socketcan import SOCKETCAN_FAULTS
from bench.faults.vocabulary import Fault

FAULTS: list[Fault] = [
    *CORE_FAULTS,
    *GUARD_FAULTS,
    *PROGRAM_FAULTS,
    *SOCKETCAN_FAULTS,
    *COMM_FAULTS,
]

"""The fault campaign's vocabulary: what a fault row is, what it expects, its context.

``Reaction`` names what the evaluator (bench/faults/run.py) checks for a row;
``Fault`` is one row of the table (bench/faults/table.py); ``Ctx`` what an injector
gets (the stack, the run folder, the detail it reports). The bounds are the
PLC's own configured timeouts plus the bench's slack.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

from bench.observe import TcpLinkCutter
from bench.stack import Stack
from dbc.contract import Mode
from plc.config import TurnerConfig

CFG = TurnerConfig()
CRUISE_MPS = 0.5
SLACK_S = 0.3  # scheduling stalls of a shared 2-core machine
RAMP_S = CRUISE_MPS / CFG.limits.drum_off.track_decel_mps2
STOP_BOUND_S = CFG.watchdog.heartbeat_timeout_s + RAMP_S + CFG.runtime.period_s + SLACK_S
STOPPING = (int(Mode.SAFE_STOP), int(Mode.DISABLING), int(Mode.FAULT))


class Reaction(StrEnum):
    """What a fault row expects of the machine after the injection."""

    ZERO = "zero"  # the PLC's setpoints reach 0 (navigation lost: the heartbeat)
    STOPPING = "stopping"  # the PLC leaves AUTO for SAFE_STOP / DISABLING / FAULT
    MCU_STOCK = "mcu_stock"  # the MCU falls back to stock and stands still
    CONTINUES = "continues"  # the machine carries on in AUTO (the fault is refused)
    FAULT_EVENT = "fault_event"  # the PLC logs its latch into FAULT
    FAULT_LATCHED = "fault_latched"  # FAULT latched on a foreign sender, PLC silent
    REFUSED = "refused"  # arming refused, the PLC sends nothing
    SAFE_STOP_THEN_FAULT = "safe_stop_then_fault"  # supervision: SAFE_STOP, then FAULT


@dataclass
class Ctx:
    stack: Stack
    out: Path
    detail: dict[str, Any] = field(default_factory=dict)
    proxy: TcpLinkCutter | None = None
    threads: list[threading.Thread] = field(default_factory=list)


@dataclass(frozen=True)
class Fault:
    name: str
    expected: str
    inject: Callable[[Ctx], float]  # returns the onset (unix time)
    reaction: Reaction  # a plain string is read as its Reaction (unknown: ValueError)
    bound_s: float
    after_s: float = 2.5  # keep observing this long after the injection
    continues: bool = False
    via_proxy: bool = False
    stack_kw: dict[str, Any] = field(default_factory=dict)
    then: Callable[[Ctx], None] | None = None  # after the reaction, e.g. restart nav
    rearm: bool = False  # finally the operator re-arms: the machine must drive again
    drive: bool = True  # False: the PLC stays in STOCK (nav alive, not armed) when injected
    script: Callable[[Path], Path] | None = None  # nav's command script (default: cruise)
    # The fault's own pass condition on top of the reaction: (detail, PLC stdout) -> ok
    check: Callable[[dict[str, Any], list[str]], bool] | None = None
    # The bus kind the row needs ("socketcan": bench/faults/socketcan.py); None: any
    bus: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "reaction", Reaction(self.reaction))
        if self.continues != (self.reaction is Reaction.CONTINUES):
            raise ValueError(f"{self.name}: continues=True goes with Reaction.CONTINUES only")

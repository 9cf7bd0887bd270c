"""The compost probe's CANopen contract: dbc/compost_probe.eds and the
configuration its reader writes.

The EDS is the probe's object dictionary (types, limits, scale, unit); this
module adds what CiA 301 leaves to the integrator: the node id, which objects
each TPDO carries, the event timer and the heartbeat time. The probe
simulator (sim/compost_probe.py) and the reader (nav/compost.py) both take
them from here, and the DBC's Compost_* messages describe the same frames for
cantools and candump users (tests/test_compost_probe.py keeps them equal).

COB-IDs of node 0x20 (pre-defined connection set): TPDO1 0x1A0 and TPDO2
0x2A0 rank below PLC_DriveCommand (0x100) and MCU_Status (0x180); heartbeat
0x720, SDO 0x5A0/0x620 and NMT 0x000 (start-up only). None collides with a
DBC frame of another node.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.objectdictionary import ObjectDictionary

EDS_PATH: Path = Path(__file__).with_name("compost_probe.eds")

PROBE_NODE_ID = 0x20
CO2_INDEX = 0x2000
CH4_INDEX = 0x2001
TEMPERATURE_INDEX = 0x2002
STATUS_INDEX = 0x2003
COUNTER_INDEX = 0x2004
HEARTBEAT_TIME_INDEX = 0x1017

# TPDO number -> mapped objects in order (the reader writes this by SDO).
TPDO_MAPPING: dict[int, tuple[int, ...]] = {
    1: (CO2_INDEX, CH4_INDEX, COUNTER_INDEX, STATUS_INDEX),
    2: (TEMPERATURE_INDEX, COUNTER_INDEX, STATUS_INDEX),
}
# DBC message that describes each TPDO, and the DBC name of each object.
TPDO_MESSAGES: dict[int, str] = {1: "Compost_Gas", 2: "Compost_Temperature"}
HEARTBEAT_MESSAGE = "Compost_Heartbeat"
SIGNAL_NAMES: dict[int, str] = {
    CO2_INDEX: "CO2Concentration",
    CH4_INDEX: "CH4Concentration",
    TEMPERATURE_INDEX: "CoreTemperature",
    STATUS_INDEX: "ProbeStatus",
    COUNTER_INDEX: "SampleCounter",
}

SAMPLE_PERIOD_MS = 1000  # TPDO event timer (the DBC's GenMsgCycleTime of both TPDOs)
HEARTBEAT_MS = 500  # producer heartbeat time (0x1017)
HEARTBEAT_TIMEOUT_FACTOR = 3.0  # heartbeats missed before the probe counts as stopped


class ProbeStatus:
    """Bits of the probe status object (0x2003)."""

    CO2_FAULT = 1
    CH4_FAULT = 2
    TEMPERATURE_FAULT = 4
    WARMING_UP = 8


@dataclass(frozen=True)
class Quantity:
    """A measured object: raw limits and the scale to SI-ish units."""

    index: int
    name: str
    factor: float
    unit: str
    raw_min: int
    raw_max: int

    def physical(self, raw: int) -> float:
        return raw * self.factor

    def in_range(self, raw: int) -> bool:
        return self.raw_min <= raw <= self.raw_max


@functools.cache
def load_probe_od(node_id: int = PROBE_NODE_ID) -> ObjectDictionary:
    """The probe's object dictionary from the EDS (cached per node id; read-only)."""
    return canopen.import_od(str(EDS_PATH), node_id)


def quantity(index: int) -> Quantity:
    """The scale, unit and limits the EDS gives a measured object."""
    var = load_probe_od()[index]
    return Quantity(
        index=index,
        name=var.name,
        factor=float(getattr(var, "factor", 1.0)),
        unit=str(getattr(var, "unit", "")),
        raw_min=int(var.min),
        raw_max=int(var.max),
    )


def tpdo_cob_id(pdo: int, node_id: int = PROBE_NODE_ID) -> int:
    """COB-ID of TPDO ``pdo`` (1..4) in the pre-defined connection set."""
    if not 1 <= pdo <= 4:
        raise ValueError(f"TPDO number must be 1..4, got {pdo}")
    return 0x80 + 0x100 * pdo + node_id


def heartbeat_cob_id(node_id: int = PROBE_NODE_ID) -> int:
    return 0x700 + node_id


def cob_ids(node_id: int = PROBE_NODE_ID) -> dict[str, int]:
    """Every identifier the probe and its master use on the bus."""
    return {
        "nmt": 0x000,
        **{f"tpdo{n}": tpdo_cob_id(n, node_id) for n in TPDO_MAPPING},
        "sdo_tx": 0x580 + node_id,
        "sdo_rx": 0x600 + node_id,
        "heartbeat": heartbeat_cob_id(node_id),
    }

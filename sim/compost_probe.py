"""The bench's compost probe: a real CANopen node (python canopen LocalNode) and
a windrow model that gives it values.

``ProbeNode`` boots like a device: boot-up message, PRE-OPERATIONAL with its
TPDOs disabled (as dbc/compost_probe.eds ships them), answers the reader's
SDO configuration, produces heartbeats once 0x1017 is set, and only after
NMT start sends its two TPDOs at the configured event timer, each sample
with the same sample counter in both. Faults for tests and the bench:
``stop()`` (NMT STOPPED: heartbeat goes on, no PDOs), ``silence()`` (a dead
probe: nothing at all), ``reboot()``, ``status_bits`` and ``out_of_range``.

``CompostModel`` is a plain function of the windrow's age, the days since
its last turning and where in the section the probe is: hotter and more CH4
in the core of young windrows, CO2 building up between turnings, a dip in
temperature right after a turning (the pile is aerated and cools).
"""

from __future__ import annotations

import logging
import math
import threading
import time
import types
from collections.abc import Callable
from dataclasses import dataclass

import can
import canopen
import numpy as np

from dbc.compost_probe import (
    CH4_INDEX,
    CO2_INDEX,
    COUNTER_INDEX,
    EDS_PATH,
    PROBE_NODE_ID,
    STATUS_INDEX,
    TEMPERATURE_INDEX,
    ProbeStatus,
)

AMBIENT_C = 12.0

# An out-of-range value is what the fault injection is for: no warning per sample.
logging.getLogger("canopen.objectdictionary").setLevel(logging.ERROR)


@dataclass(frozen=True)
class ProbeSite:
    """Where the probe is: the windrow's state and the position in its section."""

    age_days: float
    days_since_turning: float
    lateral: float  # 0 on the ridge line, 1 at the edge of the base
    in_windrow: bool = True


class CompostModel:
    """Windrow values from age, turning and position (deterministic mean + noise)."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def mean(self, site: ProbeSite) -> tuple[float, float, float]:
        """(CO2 ppm, CH4 %vol, core temperature degC) without noise."""
        if not site.in_windrow:
            return 420.0, 0.0, AMBIENT_C
        age, since, lat2 = (
            max(site.age_days, 0.0),
            max(site.days_since_turning, 0.0),
            site.lateral**2,
        )
        core = 1.0 - 0.6 * lat2
        # Thermophilic phase: up within days, peak near 68 degC, slow decline over months.
        heat = (1.0 - math.exp(-age / 2.0)) * math.exp(-age / 90.0)
        dip = 12.0 * math.exp(-since / 0.8)  # a turning aerates and cools the pile
        temperature = AMBIENT_C + (58.0 * heat - dip * heat) * core
        ch4 = 7.0 * math.exp(-age / 35.0) * core * (0.25 + 0.75 * (1.0 - math.exp(-since / 4.0)))
        co2 = 1500.0 + 30000.0 * math.exp(-age / 70.0) * (1.0 - math.exp(-since / 3.0)) * core
        return co2, ch4, temperature

    def sample(self, site: ProbeSite) -> tuple[float, float, float]:
        co2, ch4, temperature = self.mean(site)
        co2 = max(0.0, co2 * (1.0 + 0.04 * self.rng.standard_normal()))
        ch4 = max(0.0, ch4 * (1.0 + 0.05 * self.rng.standard_normal()))
        temperature += 0.6 * self.rng.standard_normal()
        return co2, ch4, temperature


def raw_values(co2_ppm: float, ch4_pct_vol: float, temperature_c: float) -> tuple[int, int, int]:
    """Physical -> the EDS's raw units (1 ppm, 0.01 %vol, 0.1 degC), within the data types."""
    co2 = int(min(max(round(co2_ppm), 0), 0xFFFF))
    ch4 = int(min(max(round(ch4_pct_vol * 100), 0), 0xFFFF))
    temp = int(min(max(round(temperature_c * 10), -0x8000), 0x7FFF))
    return co2, ch4, temp


class ProbeNode:
    """The simulated probe on ``bus``; ``site()`` says where it is at each sample."""

    def __init__(
        self,
        bus: can.BusABC,
        site: Callable[[], ProbeSite],
        model: CompostModel | None = None,
        node_id: int = PROBE_NODE_ID,
        on_sample: Callable[[int], None] | None = None,
        warmup_samples: int = 0,
    ) -> None:
        self.site = site
        self.model = model or CompostModel()
        self.node_id = node_id
        self.on_sample = on_sample  # called with each sample's counter just before it is sent
        # python-can-remote's own periodic sender (hub-side) fails on this python-can;
        # the heartbeat uses python-can's thread-based one, as any bus without hardware
        # periodic support does.
        bus._send_periodic_internal = types.MethodType(  # type: ignore[method-assign]
            can.BusABC._send_periodic_internal, bus
        )
        self.network = canopen.Network(bus)
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(EDS_PATH), node_id))
        self.network.add_node(self.node)
        self.status_bits = 0
        self.out_of_range = False
        self.warmup_samples = warmup_samples
        self.samples_sent = 0
        self._counter = 0
        self._silent = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        self.network.connect()
        self._boot()
        self._thread = threading.Thread(target=self._run, name="compost-probe", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.node.nmt.stop_heartbeat()
        if self.network.notifier is not None:
            self.network.notifier.stop(2.0)
            self.network.notifier = None

    # -- faults ----------------------------------------------------------------------
    def stop(self) -> None:
        """NMT STOPPED on its own (as after an internal error): heartbeat only."""
        self.node.nmt.state = "STOPPED"
        self.node.nmt.update_heartbeat()

    def silence(self, on: bool = True) -> None:
        """A dead probe: no heartbeat, no PDOs."""
        self._silent = on
        if on:
            self.node.nmt.stop_heartbeat()
        else:
            self.node.nmt.start_heartbeat(self.node.sdo[0x1017].raw)

    def reboot(self) -> None:
        """Power cycle: back to the EDS defaults, boot-up message, PRE-OPERATIONAL."""
        self.node.nmt.stop_heartbeat()
        self.node.data_store.clear()
        self._boot()

    def _boot(self) -> None:
        self.node.nmt.send_command(0x81)  # INITIALISING: sends the boot-up message
        self.node.nmt.send_command(0x80)  # PRE-OPERATIONAL

    # -- sampling ----------------------------------------------------------------------
    def _period_s(self) -> float | None:
        """The configured event timer, when TPDO1 is enabled (None: do not send)."""
        cob = self.node.sdo[0x1800][1].raw
        timer = self.node.sdo[0x1800][5].raw
        if cob & 0x80000000 or not timer:
            return None
        return timer / 1000.0

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            period = self._period_s()
            if period is None or self.node.nmt.state != "OPERATIONAL" or self._silent:
                next_s = time.monotonic() + 0.01
                self._stop.wait(0.01)
                continue
            delay = next_s - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
                continue
            next_s = max(next_s + period, time.monotonic() - period)
            self.transmit_sample()

    def transmit_sample(self) -> None:
        """Measure once and send both TPDOs with the same sample counter."""
        with self._lock:
            co2, ch4, temp = raw_values(*self.model.sample(self.site()))
            status = self.status_bits
            if self.samples_sent < self.warmup_samples:
                status |= ProbeStatus.WARMING_UP
            if self.out_of_range:
                co2 = 0xFFFF
            self._counter = (self._counter + 1) & 0xFF
            values = {
                CO2_INDEX: co2,
                CH4_INDEX: ch4,
                TEMPERATURE_INDEX: temp,
                STATUS_INDEX: status,
                COUNTER_INDEX: self._counter,
            }
            if self.on_sample is not None:  # before the frames: a listener may be faster
                self.on_sample(self._counter)
            for index, value in values.items():
                self.node.sdo[index].raw = value
            self.node.tpdo.read(from_od=False)
            for pdo in (1, 2):
                m = self.node.tpdo[pdo]
                if not m.enabled:
                    continue
                for var in m.map:
                    var.raw = values[var.index]
                m.transmit()
            self.samples_sent += 1

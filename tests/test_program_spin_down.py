"""After a stop with the drum on, DISABLING waits for the drum's measured spin-down.

The drum's setpoint reaches zero at ``limits.drum_decel_rps2``; the measured
drum lags behind it (the MCU and the drive) and crosses
``limits.standstill_drum_rps`` later. The disable timeout alone counted from
the setpoint's zero: a busy machine's drum still spinning down 1.0 s later
was a FAULT "no measured standstill after the stop ramp". Now DISABLING
waits while the measured machine keeps slowing down, and FAULTs when it has
not slowed for ``handoff.disable_timeout_s`` or has not reached standstill
within ``handoff.standstill_timeout_s``. Program-level on the virtual clock;
the drum stand-in has a lag of its own (the harness's drives share one).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import pytest

from dbc.contract import McuMode, Mode
from plc.config import ConfigError, config_from_dict
from tests.program_harness import Harness

pytestmark = pytest.mark.hazard("H5")


@dataclass
class Drum(Harness):
    """The measured drum follows its setpoint with ``drum_lag_s``; once the
    PLC's drum setpoint is zero in DISABLING, ``after_zero`` (time since then
    -> rev/s), when given, is what the MCU measures instead."""

    drum_lag_s: float = 0.6
    after_zero: Callable[[float], float] | None = None

    def _mcu_reacts(self, dt_s: float) -> None:
        drum = self.image.mcu.drum_speed_rps
        super()._mcu_reacts(dt_s)
        mcu, out = self.image.mcu, self.out
        target = out.drum_setpoint_rps if mcu.mode is McuMode.REMOTE else 0.0
        zero = self.program.zero_since_s
        if self.after_zero is not None and zero is not None and out.mode is Mode.DISABLING:
            mcu.drum_speed_rps = self.after_zero(self.t_s - zero)
        else:
            mcu.drum_speed_rps = drum + (1.0 - math.exp(-dt_s / self.drum_lag_s)) * (target - drum)


def _stopping_with_the_drum_on(h: Drum) -> float:
    """Drive with the drum at speed, navigation lost: SAFE_STOP, ramp, DISABLING.
    Returns when the setpoints reached zero."""
    h.arm_to_auto()
    h.command(0.3, 0.0, drum=True)
    h.scan_for(5.0)
    assert h.mode is Mode.AUTO and h.image.mcu.drum_speed_rps > 2.5
    h.nav_alive = False
    for _ in range(600):
        h.scan()
        if h.program.zero_since_s is not None:
            return h.program.zero_since_s
    raise AssertionError(f"no DISABLING at zero: {h.mode} {h.out.last_event}")


def test_a_drum_measured_spinning_down_after_its_ramp_is_no_fault():
    """The drum still spins 1.0 s after its setpoint's zero (above
    standstill_drum_rps) but keeps slowing: no FAULT, a clean disable."""
    h = Drum()
    zero = _stopping_with_the_drum_on(h)
    h.scan_for(h.config.handoff.disable_timeout_s + 0.02)
    assert h.image.mcu.drum_speed_rps > h.config.limits.standstill_drum_rps
    assert h.mode is Mode.DISABLING, h.out.last_event
    h.scan_for(4.0)
    assert h.mode is Mode.STOCK, [e for _, o in h.history if (e := o.last_event)][-3:]
    assert not any(o.mode is Mode.FAULT for t, o in h.history if t >= zero)


def test_a_drum_that_stops_slowing_down_faults_after_the_disable_timeout():
    """The measured drum stays at 0.3 rev/s after the ramp (inside the
    supervision band): FAULT once it has not fallen for disable_timeout_s."""
    h = Drum(after_zero=lambda t: 0.3)
    zero = _stopping_with_the_drum_on(h)
    timeout = h.config.handoff.disable_timeout_s
    while h.t_s <= zero + timeout - 1e-9:
        h.scan()
        assert h.mode is Mode.DISABLING, (h.t_s - zero, h.out.last_event)
    h.scan(3)  # its last fall was the scan after the ramp's end (to 0.3)
    assert h.mode is Mode.FAULT
    assert h.program.cause == "no measured standstill after the stop ramp"


def test_a_drum_that_slows_down_but_too_slowly_faults_at_the_standstill_bound():
    """Falling, but 0.01 rev/s per second: it never gets there in time. FAULT
    after handoff.standstill_timeout_s from the ramp's end, not before."""
    h = Drum(after_zero=lambda t: 0.5 - 0.01 * t)
    zero = _stopping_with_the_drum_on(h)
    bound = h.config.handoff.standstill_timeout_s
    while h.t_s <= zero + bound - 1e-9:
        h.scan()
        assert h.mode is Mode.DISABLING, (h.t_s - zero, h.out.last_event)
    h.scan(2)
    assert h.mode is Mode.FAULT
    assert h.program.cause.startswith(f"no measured standstill within {bound:g} s")


def test_a_drum_that_slowed_then_stalls_faults_a_disable_timeout_after_its_last_fall():
    """Progress is measured from the last fall, not from the ramp's end."""
    h = Drum(after_zero=lambda t: max(0.3, 0.6 - 0.2 * t))  # falls for 1.5 s, then stays
    zero = _stopping_with_the_drum_on(h)
    timeout = h.config.handoff.disable_timeout_s
    h.scan_for(1.5 + timeout - 0.05)
    assert h.mode is Mode.DISABLING, (h.t_s - zero, h.out.last_event)
    h.scan_for(0.1)
    assert h.mode is Mode.FAULT
    assert h.program.cause == "no measured standstill after the stop ramp"


def test_standstill_timeout_is_a_checked_key():
    assert config_from_dict({"handoff": {"standstill_timeout_s": 3.0}}).handoff.standstill_timeout_s
    with pytest.raises(ConfigError, match="standstill_timeout_s"):
        config_from_dict({"handoff": {"standstill_timeout_s": 0}})

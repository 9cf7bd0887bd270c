"""MAINTENANCE is never left, not even for one scan, while its switch is not known OFF.

MAINTENANCE -> FAULT on a bus-integrity fault (an MCU in REMOTE unasked); a
reset of that FAULT went to STOCK whatever the switch said, and the next scan
back to MAINTENANCE: one scan of STOCK (armable in principle) with the switch
on. A reset in FAULT now goes to MAINTENANCE while the switch is not known
OFF. Program-level on the virtual clock: the real TurnerProgram.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.contract import McuMode, Mode, SwitchState
from plc.program import TRANSITIONS
from tests.program_harness import Harness

pytestmark = pytest.mark.hazard("H10", "H14")

MOVING_OR_ARMABLE = (Mode.STOCK, Mode.ARMING, Mode.AUTO)


def _maintenance_fault(switch: SwitchState = SwitchState.ON) -> Harness:
    """MAINTENANCE (switch on), then an MCU in REMOTE unasked: FAULT."""
    h = Harness(honest_mcu=False)
    h.scan(20)
    h.image.panel.maintenance_switch = switch
    h.scan(2)
    assert h.mode is Mode.MAINTENANCE
    h.image.mcu.mode = McuMode.REMOTE
    h.scan()
    assert h.mode is Mode.FAULT, h.out.last_event
    h.image.mcu.mode = McuMode.STOCK
    h.scan(5)
    return h


def test_a_reset_with_the_switch_on_goes_back_to_maintenance_not_through_stock():
    h = _maintenance_fault()
    start = len(h.history)
    h.press("reset")
    h.scan(5)
    modes = [out.mode for _, out in h.history[start:]]
    assert Mode.STOCK not in modes, modes
    assert h.mode is Mode.MAINTENANCE
    assert "switch not known off" in [out.last_event for _, out in h.history[start:]][1]


def test_a_reset_with_the_switch_unknown_goes_back_to_maintenance():
    """The panel frame stops (switch not known): the same."""
    h = _maintenance_fault()
    h.panel_sends = False
    h.scan_for(h.config.watchdog.panel_timeout_s + 0.05)
    start = len(h.history)
    h.press("reset")
    h.scan(3)
    assert all(out.mode is not Mode.STOCK for _, out in h.history[start:])
    assert h.mode is Mode.MAINTENANCE


def test_a_reset_with_the_switch_off_goes_to_stock():
    h = _maintenance_fault()
    h.image.panel.maintenance_switch = SwitchState.OFF
    h.scan(2)
    assert h.mode is Mode.FAULT  # the switch alone does not leave FAULT
    h.press("reset")
    assert h.mode is Mode.STOCK


def test_a_reset_before_any_panel_frame_goes_to_stock():
    """A PLC that has never seen the panel treats the switch as in STOCK (no
    MAINTENANCE, no arm either: an arm needs the switch known OFF): a FAULT's
    reset goes to STOCK, as STOCK itself would not go to MAINTENANCE."""
    h = Harness(honest_mcu=False, panel_sends=False)
    h.scan(20)
    assert h.mode is Mode.STOCK
    h.image.mcu.mode = McuMode.REMOTE
    h.scan()
    assert h.mode is Mode.FAULT
    h.image.mcu.mode = McuMode.STOCK
    h.scan(5)
    h.press("reset")
    assert h.mode is Mode.STOCK, h.out.last_event
    h.press("arm")
    assert h.mode is Mode.STOCK and "maintenance switch not known" in h.out.last_event


def test_the_transition_table_has_the_reset_to_maintenance():
    assert {"trigger": "reset_to_maintenance", "source": "FAULT", "dest": "MAINTENANCE"} in (
        TRANSITIONS
    )


_STEP = st.tuples(
    st.sampled_from((SwitchState.OFF, SwitchState.ON, SwitchState.NOT_AVAILABLE)),
    st.booleans(),  # an MCU in REMOTE unasked (bus integrity) during the step
    st.sampled_from(("none", "reset", "arm", "disable")),
    st.integers(1, 6),  # scans
)


@settings(max_examples=150, deadline=None)
@given(st.lists(_STEP, min_size=1, max_size=14))
def test_property_no_stock_arming_or_auto_while_the_switch_is_not_known_off(steps):
    """Safety invariant: once the panel has been seen, in no scan whose
    maintenance switch is not known OFF is the PLC in STOCK, ARMING or AUTO,
    whatever faults, resets, arms and disables come in between."""
    h = Harness(honest_mcu=False)
    h.scan(35)
    for switch, remote, button, scans in steps:
        h.image.panel.maintenance_switch = switch
        h.image.mcu.mode = McuMode.REMOTE if remote else McuMode.STOCK
        if button != "none":
            h.press(button)
            assert switch is SwitchState.OFF or h.mode not in MOVING_OR_ARMABLE, h.out.last_event
        for _ in range(scans):
            h.scan()
            assert switch is SwitchState.OFF or h.mode not in MOVING_OR_ARMABLE, (
                switch,
                h.mode,
                h.out.last_event,
            )

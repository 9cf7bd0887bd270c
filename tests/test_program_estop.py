"""E-stop (panel or MCU): FAULT from every active mode, a ramp down without
remote request, and no reset while it is still pressed."""

from __future__ import annotations

import pytest

from dbc.contract import Mode, SwitchState
from tests.program_harness import Harness


def _driving() -> Harness:
    h = Harness()
    h.arm_to_auto()
    h.command(0.6, 0.1)
    h.scan_for(2.0)
    assert h.mode is Mode.AUTO and h.out.left_track_setpoint_mps > 0.3
    return h


@pytest.mark.hazard("H13", "H4")
@pytest.mark.parametrize("source", ["panel", "mcu"])
def test_estop_in_auto_latches_fault_and_ramps_down_without_remote(source):
    """An e-stop in AUTO latches FAULT in the same scan; the setpoints then
    only shrink, the remote request is gone from the first FAULT scan, and the
    PLC is silent once the MCU reports stock at standstill."""
    h = _driving()
    if source == "panel":
        h.image.panel.estop = SwitchState.ON
    else:
        h.image.mcu.estop_active = True
    h.scan()
    assert h.mode is Mode.FAULT and h.out.faults >= {"e-stop"}
    assert not h.out.remote_request
    previous = abs(h.out.left_track_setpoint_mps)
    for _ in range(300):
        h.scan()
        assert h.mode is Mode.FAULT
        assert abs(h.out.left_track_setpoint_mps) <= previous
        previous = abs(h.out.left_track_setpoint_mps)
    assert not h.out.transmit_drive_command


@pytest.mark.hazard("H13", "H14")
def test_reset_does_not_leave_fault_while_the_estop_is_pressed():
    """A reset released while the e-stop is still pressed is refused; once the
    e-stop is released, the next reset's release leaves FAULT to STOCK."""
    h = _driving()
    h.image.panel.estop = SwitchState.ON
    h.scan_for(3.0)
    h.press("reset")
    assert h.mode is Mode.FAULT
    h.image.panel.estop = SwitchState.OFF
    h.scan()
    assert h.mode is Mode.FAULT  # the release of the e-stop alone resets nothing
    h.press("reset")
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H13", "H1")
@pytest.mark.parametrize("state", [SwitchState.ON, SwitchState.ERROR, SwitchState.NOT_AVAILABLE])
def test_estop_not_known_off_in_stock_latches_a_silent_fault(state):
    """A panel e-stop that is not exactly OFF latches FAULT from STOCK too,
    and that FAULT never transmits (a stock machine's bus stays stock)."""
    h = Harness()
    h.scan(40)
    h.image.panel.estop = state
    h.scan()
    assert h.mode is Mode.FAULT
    h.scan(100)
    assert all(not out.transmit_drive_command for _, out in h.history)


@pytest.mark.hazard("H14", "H15")
@pytest.mark.parametrize("other", ["bus error", "e-stop", "mcu e-stop"])
def test_a_reset_is_refused_while_another_hard_fault_shares_the_overrun_latch(other):
    """Found by the thorough profile: with the runtime's overrun latch AND
    another hard fault active, the reset used to be accepted (only the
    overrun, reported first, was looked at): FAULT went to STOCK for one scan
    and came back as a silent FAULT, cutting the stop ramp short. A reset
    acts only when no hard fault but the overrun latch is active."""
    h = _driving()
    h.image.health.runtime_overrun_fault = True
    if other == "bus error":
        h.image.health.can_bus_error = True
    elif other == "e-stop":
        h.image.panel.estop = SwitchState.ON
    else:
        h.image.mcu.estop_active = True
    h.scan()
    assert h.mode is Mode.FAULT
    h.press("reset")
    assert h.mode is Mode.FAULT
    assert not any(out.reset_runtime_fault for _, out in h.history)

"""Tests written to kill mutants of plc/program.py that survived mutation
testing (benchmarks/mutation.py); each names the mutant it kills. The ones that
cannot be killed are in results/2026-12-21/safety/equivalent_mutants.md."""

from __future__ import annotations

import pytest

from plc.config import config_from_dict
from plc.image import Mode, SwitchState
from tests.program_harness import Harness


@pytest.mark.hazard("H1")
def test_a_panel_confirmed_arm_that_is_refused_leaves_no_request_behind():
    """_panel_confirms__mutmut_6 (the request cleared to "" instead of None):
    an arm confirmed at the panel but refused (MCU not ready) is gone, and
    the program scans on in STOCK."""
    config = config_from_dict({"operator": {"require_panel_arm": True, "panel_confirm_s": 2.0}})
    h = Harness(config=config)
    h.scan(30)
    h.image.mcu.remote_ready = False
    h.press("arm")
    h.image.panel.reset_button = True
    h.scan(3)
    h.image.panel.reset_button = False
    h.scan()
    assert h.mode is Mode.STOCK and h.out.last_event.startswith("arm refused")
    h.scan_for(3.0)  # past panel_confirm_s: nothing pending, nothing expires
    assert h.mode is Mode.STOCK
    assert h.program.arm_requested_s is None


@pytest.mark.hazard("H1")
def test_an_arm_without_mcu_status_names_the_reason():
    """_arm_refusal__mutmut_6 (the reason's text): the operator reads it."""
    h = Harness()
    h.mcu_sends = False
    h.scan(40)
    h.press("arm")
    assert h.out.last_event == "arm refused: no valid MCU status"


@pytest.mark.hazard("H10")
def test_the_maintenance_switch_in_auto_names_the_stop_reason():
    """_stop_reason__mutmut_2 (the reason's text): SAFE_STOP says why."""
    h = Harness()
    h.arm_to_auto()
    h.image.panel.maintenance_switch = SwitchState.ON
    h.scan()
    assert h.mode is Mode.SAFE_STOP
    assert h.out.last_event == "SAFE_STOP: maintenance switch on"

"""The operator's acts at the site default: the over-the-wire Arm and ResetFault
are the request, the release of the panel's reset button (a person at the
machine) the confirmation (ISO 13849-1 5.2.2: a reset is a deliberate act at
the machine). The real program on the image-level harness, with the
configuration's operator section as a site gets it."""

from __future__ import annotations

import pytest

from dbc.contract import Mode, SwitchState
from plc.config import TurnerConfig, config_from_dict
from tests.program_harness import Harness


def _site(**operator: object) -> Harness:
    config = config_from_dict({"operator": operator}) if operator else TurnerConfig()
    return Harness(config=config, panel_confirmation=True)


def _panel_press(h: Harness, scans: int = 3) -> None:
    h.image.panel.reset_button = True
    h.scan(scans)
    h.image.panel.reset_button = False
    h.scan()


def _latched_fault(h: Harness) -> None:
    h.scan(30)
    h.image.panel.estop = SwitchState.ON
    h.scan(2)
    h.image.panel.estop = SwitchState.OFF
    h.scan(2)
    assert h.mode is Mode.FAULT


def test_the_default_requires_the_panel_for_arm_and_reset():
    assert TurnerConfig().operator.require_panel_confirmation is True


@pytest.mark.hazard("H1")
def test_the_default_arm_call_alone_does_not_arm():
    """An Arm over OPC-UA is a request: without the panel's release the machine
    stays in stock, and the request expires."""
    h = _site(panel_confirm_s=0.5)
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.STOCK
    assert "confirm with the panel" in h.out.last_event
    h.scan_for(0.6)
    assert h.mode is Mode.STOCK
    assert any("arm request expired" in o.last_event for _, o in h.history)


@pytest.mark.hazard("H1")
def test_the_default_arm_is_confirmed_by_the_panels_release():
    h = _site()
    h.scan(40)
    h.press("arm")
    _panel_press(h)
    assert h.mode is Mode.ARMING
    assert "confirmed at the panel" in h.out.last_event


@pytest.mark.hazard("H14")
def test_the_default_reset_call_alone_only_requests():
    """ResetFault over OPC-UA in FAULT: an event, no reset; the panel's release
    within panel_confirm_s confirms it (once, with the host's latch cleared)."""
    h = _site()
    _latched_fault(h)
    h.press("reset")
    assert h.mode is Mode.FAULT
    events = [o.last_event for _, o in h.history[-2:]]
    assert "reset requested: confirm at the panel" in events
    assert h.program.reset_requested_s is not None
    for _ in range(20):  # called again and again: still only a request
        h.press("reset")
    assert h.mode is Mode.FAULT
    assert not any(o.reset_runtime_fault for _, o in h.history)
    _panel_press(h)
    assert h.mode is Mode.STOCK and h.out.reset_runtime_fault
    assert h.out.last_event == "STOCK: operator reset, confirmed at the panel"
    assert h.program.reset_requested_s is None


@pytest.mark.hazard("H14")
def test_the_panels_reset_alone_still_resets():
    """A person at the machine needs no call over the wire."""
    h = _site()
    _latched_fault(h)
    _panel_press(h)
    assert h.mode is Mode.STOCK
    assert h.out.last_event == "STOCK: operator reset at the panel"


@pytest.mark.hazard("H14")
def test_a_reset_request_expires_after_panel_confirm_s():
    h = _site(panel_confirm_s=0.5)
    _latched_fault(h)
    h.press("reset")
    h.scan_for(0.4)
    assert h.program.reset_requested_s is not None  # still pending within the time
    h.scan_for(0.2)
    assert h.program.reset_requested_s is None
    assert any("reset request expired" in o.last_event for _, o in h.history)
    _panel_press(h)  # the panel still resets, as itself
    assert h.out.last_event == "STOCK: operator reset at the panel"


@pytest.mark.hazard("H14")
def test_a_reset_called_every_scan_does_not_hold_off_the_panel():
    """With the confirmation required the method's pulse is no reset level: a
    client calling ResetFault in a loop neither resets nor blocks the panel."""
    h = _site()
    _latched_fault(h)
    h.image.panel.reset_button = True
    for _ in range(5):
        h.image.operator.reset = True
        h.scan()
    h.image.panel.reset_button = False
    h.image.operator.reset = True
    h.scan()
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H14")
def test_the_reset_call_does_not_leave_maintenance_alone():
    h = _site()
    h.scan(10)
    h.image.panel.maintenance_switch = SwitchState.ON
    h.scan(3)
    assert h.mode is Mode.MAINTENANCE
    h.image.panel.maintenance_switch = SwitchState.OFF
    h.scan(3)
    h.press("reset")
    h.scan(3)
    assert h.mode is Mode.MAINTENANCE
    _panel_press(h)
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H14")
def test_with_the_confirmation_off_the_call_resets_and_arms_alone():
    h = _site(require_panel_confirmation=False)
    _latched_fault(h)
    h.press("reset")
    assert h.mode is Mode.STOCK and h.out.last_event == "STOCK: operator reset"
    assert not any("requested" in o.last_event for _, o in h.history)  # no request: an act
    assert h.program.reset_requested_s is None
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.ARMING


def test_the_old_key_name_still_reads():
    assert not config_from_dict(
        {"operator": {"require_panel_arm": False}}
    ).operator.require_panel_confirmation
    assert config_from_dict({"operator": {"require_panel_arm": True}}).operator.require_panel_arm


@pytest.mark.hazard("H14")
def test_a_reset_call_held_on_requests_once_and_expires():
    """The request is the call's edge: a client that keeps calling does not keep
    a request open for a person who comes to the panel much later."""
    h = _site(panel_confirm_s=0.5)
    _latched_fault(h)
    for _ in range(60):  # 0.6 s of ResetFault in every scan
        h.image.operator.reset = True
        h.scan()
    assert h.program.reset_requested_s is None
    assert sum("reset requested" in o.last_event for _, o in h.history) == 1
    assert any("reset request expired" in o.last_event for _, o in h.history)

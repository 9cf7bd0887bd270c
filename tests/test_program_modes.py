"""The mode machine and the MCU handoff, scenario by scenario."""

from __future__ import annotations

import math

import pytest

from dbc.contract import McuMode, Mode, SwitchState
from plc.config import TurnerConfig, config_from_dict
from plc.program import TRANSITIONS, TurnerProgram
from tests.program_harness import Harness


@pytest.mark.hazard("H1")
def test_starts_in_stock_and_silent():
    h = Harness()
    out = h.scan(10)
    assert out.mode is Mode.STOCK
    assert not out.transmit_drive_command


@pytest.mark.hazard("H1", "H5")
def test_full_handoff_and_clean_disable():
    h = Harness()
    h.scan(30)
    out = h.press("arm")
    assert out.mode is Mode.ARMING
    assert out.transmit_drive_command and out.remote_request
    assert out.left_track_setpoint_mps == out.right_track_setpoint_mps == 0.0
    h.scan(3)
    assert h.mode is Mode.AUTO
    h.command(0.8, 0.0)
    h.scan_for(4.0)
    assert h.out.left_track_setpoint_mps == pytest.approx(0.8)
    h.press("disable")
    assert h.mode is Mode.DISABLING
    h.scan_for(2.0)
    assert h.mode is Mode.STOCK
    assert not h.out.transmit_drive_command
    # The ramp down was monotone and the request was withdrawn only at standstill.
    disabling = [o for _, o in h.history if o.mode is Mode.DISABLING]
    speeds = [o.left_track_setpoint_mps for o in disabling]
    assert speeds == sorted(speeds, reverse=True)
    withdrawn = [o for o in disabling if not o.remote_request]
    assert withdrawn and all(o.left_track_setpoint_mps == 0.0 for o in withdrawn)


@pytest.mark.hazard("H1")
def test_arm_refused_without_mcu_status_panel_or_heartbeat():
    for knob in ("mcu_sends", "panel_sends", "nav_alive"):
        h = Harness(**{knob: False})
        h.scan(30)
        h.press("arm")
        assert h.mode is not Mode.ARMING, knob
        assert not h.out.transmit_drive_command


@pytest.mark.hazard("H5")
def test_ack_timeout_withdraws_request():
    h = Harness(honest_mcu=False)  # MCU stays in STOCK whatever we ask
    h.scan(30)
    h.press("arm")
    h.scan_for(h.config.handoff.ack_timeout_s + 0.05)
    assert h.mode in (Mode.DISABLING, Mode.STOCK)
    h.scan(5)
    assert h.mode is Mode.STOCK
    assert "acknowledgement timeout" in h.program.cause


@pytest.mark.hazard("H1")
def test_stale_remote_report_is_not_an_acknowledgement():
    """An MCU that already claims REMOTE before the request is not trusted."""
    h = Harness(honest_mcu=False)
    h.scan(30)
    h.press("arm")
    h.mcu_sends = False  # the last status (STOCK) is older than the request
    h.image.mcu.mode = McuMode.REMOTE
    h.scan(5)
    assert h.mode is not Mode.AUTO


@pytest.mark.hazard("H6")
def test_heartbeat_loss_safe_stops_and_does_not_resume():
    h = Harness()
    h.arm_to_auto()
    h.command(1.0, 0.0)
    h.scan_for(5.0)
    h.nav_alive = False
    h.scan_for(h.config.watchdog.heartbeat_timeout_s + 0.02)
    assert h.mode is Mode.SAFE_STOP
    h.scan_for(2.0)
    assert h.out.left_track_setpoint_mps == 0.0
    h.nav_alive = True
    h.scan_for(2.0)
    assert h.mode is Mode.STOCK  # nothing moves again until the operator re-arms
    assert not h.out.transmit_drive_command


@pytest.mark.hazard("H7")
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300, 5.0])
def test_implausible_command_is_never_forwarded(bad):
    h = Harness()
    h.arm_to_auto()
    h.command(0.5, 0.0)
    h.scan_for(2.0)
    before = h.out.left_track_setpoint_mps
    h.command(bad, 0.0)
    out = h.scan()
    assert out.mode is Mode.SAFE_STOP
    assert math.isfinite(out.left_track_setpoint_mps)
    assert out.left_track_setpoint_mps <= before


@pytest.mark.hazard("H10")
def test_maintenance_switch_clean_disable_then_locked_until_reset():
    h = Harness()
    h.arm_to_auto()
    h.command(0.8, 0.2)
    h.scan_for(3.0)
    h.image.panel.maintenance_switch = SwitchState.ON
    h.scan_for(3.0)
    assert h.mode is Mode.MAINTENANCE
    assert not h.out.transmit_drive_command
    h.press("arm")
    h.press("reset")  # switch still on: reset does nothing
    assert h.mode is Mode.MAINTENANCE
    h.image.panel.maintenance_switch = SwitchState.OFF
    h.scan(5)
    assert h.mode is Mode.MAINTENANCE  # switch off alone is not enough
    h.press("reset")
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H10")
@pytest.mark.parametrize("state", [SwitchState.ERROR, SwitchState.NOT_AVAILABLE])
def test_unknown_switch_state_counts_as_on(state):
    h = Harness()
    h.scan(30)
    h.image.panel.maintenance_switch = state
    h.scan(2)
    assert h.mode is Mode.MAINTENANCE


@pytest.mark.hazard("H10")
def test_lost_panel_counts_as_switch_on():
    h = Harness()
    h.arm_to_auto()
    h.panel_sends = False
    h.scan_for(3.0)
    assert h.mode is Mode.MAINTENANCE


@pytest.mark.hazard("H14")
def test_fault_latches_until_reset_and_goes_to_stock():
    h = Harness()
    h.arm_to_auto()
    h.command(0.6, 0.0)
    h.scan_for(2.0)
    h.image.panel.estop = SwitchState.ON
    h.scan()
    assert h.mode is Mode.FAULT
    h.image.panel.estop = SwitchState.OFF
    h.scan_for(3.0)
    assert h.mode is Mode.FAULT
    assert not h.out.transmit_drive_command  # silent after the ramp and MCU stock
    h.press("arm")
    assert h.mode is Mode.FAULT
    h.press("reset")
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H4")
def test_fault_ramps_down_without_remote_request():
    h = Harness()
    h.arm_to_auto()
    h.command(1.0, 0.0)
    h.scan_for(4.0)
    h.image.health.can_bus_error = True
    out = h.scan()
    assert out.mode is Mode.FAULT
    assert not out.remote_request
    assert 0.0 < out.left_track_setpoint_mps < 1.0


@pytest.mark.hazard("H8")
def test_mcu_silence_safe_stops():
    h = Harness()
    h.arm_to_auto()
    h.command(0.5, 0.0)
    h.scan_for(2.0)
    h.mcu_sends = False
    h.scan_for(h.config.watchdog.mcu_status_timeout_s + 0.02)
    assert h.mode is Mode.SAFE_STOP


@pytest.mark.hazard("H12")
def test_drum_on_limits_speed_before_the_drum_starts():
    h = Harness()
    h.arm_to_auto()
    h.command(1.0, 0.0)
    h.scan_for(5.0)
    assert h.out.left_track_setpoint_mps == pytest.approx(1.0)
    h.command(1.0, 0.0, drum=True)
    h.scan_for(5.0)
    limit = h.config.limits.drum_on.max_track_speed_mps
    assert h.out.drum_setpoint_rps == pytest.approx(h.config.limits.drum_speed_rps)
    assert abs(h.out.left_track_setpoint_mps) <= limit + 1e-9
    for _, o in h.history:
        if o.drum_setpoint_rps > 0:
            assert max(abs(o.left_track_setpoint_mps), abs(o.right_track_setpoint_mps)) <= (
                limit + 1e-9
            )


@pytest.mark.hazard("H3")
def test_reverse_braking_uses_decel_not_accel():
    cfg = config_from_dict(
        {
            "limits": {
                "drum_off": {
                    "track_accel_mps2": 0.2,
                    "track_decel_mps2": 1.0,
                    "linear_accel_mps2": 0.2,
                    "linear_decel_mps2": 1.0,
                }
            },
            "stop": {"decel_mps2": 1.0},
        }
    )
    h = Harness(config=cfg)
    h.arm_to_auto()
    h.command(-0.5, 0.0)
    h.scan_for(4.0)
    assert h.out.left_track_setpoint_mps == pytest.approx(-0.5)
    h.command(0.0, 0.0)
    h.scan_for(0.6)  # braking at 1.0 m/s^2 takes 0.5 s; at 0.2 it would take 2.5 s
    assert h.out.left_track_setpoint_mps == pytest.approx(0.0, abs=1e-9)


def test_transition_table_has_every_mode():
    assert {Mode[t["dest"]] for t in TRANSITIONS} == set(Mode)
    assert TurnerProgram(TurnerConfig()).mode is Mode.STOCK


def _latched_fault(h: Harness) -> None:
    h.scan(30)
    h.image.panel.estop = SwitchState.ON
    h.scan()
    h.image.panel.estop = SwitchState.OFF
    h.scan_for(3.0)
    assert h.mode is Mode.FAULT


@pytest.mark.hazard("H14")
def test_panel_reset_takes_effect_on_the_release_of_the_button():
    """A reset button held down (stuck, or a hand on it) resets nothing; the
    reset happens when it is released."""
    h = Harness()
    _latched_fault(h)
    h.image.panel.reset_button = True
    h.scan_for(1.0)
    assert h.mode is Mode.FAULT
    h.image.panel.reset_button = False
    h.scan()
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H14")
def test_a_panel_lost_while_its_button_is_held_is_no_release():
    h = Harness()
    _latched_fault(h)
    h.image.panel.reset_button = True
    h.scan(3)
    h.panel_sends = False  # frames stop with the button down
    h.scan_for(1.0)
    h.panel_sends = True
    h.image.panel.reset_button = False  # back, released: no falling edge was seen live
    h.scan(3)
    assert h.mode is Mode.FAULT


def _panel_arm_config(confirm_s: float = 2.0) -> TurnerConfig:
    return config_from_dict({"operator": {"require_panel_arm": True, "panel_confirm_s": confirm_s}})


@pytest.mark.hazard("H1")
def test_require_panel_arm_needs_the_panel_button_after_the_arm_call():
    h = Harness(config=_panel_arm_config())
    h.scan(30)
    h.press("arm")
    assert h.mode is Mode.STOCK and "confirm with the panel" in h.out.last_event
    h.scan_for(1.0)
    assert h.mode is Mode.STOCK
    h.image.panel.reset_button = True
    h.scan(3)
    assert h.mode is Mode.STOCK  # pressed is not yet confirmed
    h.image.panel.reset_button = False
    h.scan()
    assert h.mode is Mode.ARMING
    h.scan(3)
    assert h.mode is Mode.AUTO


@pytest.mark.hazard("H1")
def test_require_panel_arm_request_expires_and_the_panel_alone_arms_nothing():
    h = Harness(config=_panel_arm_config(confirm_s=0.5))
    h.scan(30)
    for _ in range(2):  # the panel alone, no Arm call
        h.image.panel.reset_button = True
        h.scan(3)
        h.image.panel.reset_button = False
        h.scan(3)
    assert h.mode is Mode.STOCK
    h.press("arm")
    h.scan_for(0.6)
    assert h.mode is Mode.STOCK
    assert any("arm request expired" in o.last_event for _, o in h.history)
    h.image.panel.reset_button = True
    h.scan(3)
    h.image.panel.reset_button = False
    h.scan(3)
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H6")
def test_auto_is_bound_to_the_command_authority_of_the_arm():
    """A command from another authority (a take-over) stops AUTO at once, even
    while commands keep arriving; so does a released authority (0)."""
    for new_authority, cause in [(2, "command authority changed"), (0, "released")]:
        h = Harness()
        h.arm_to_auto()
        h.command(0.5, 0.0)
        h.scan_for(2.0)
        h.authority = new_authority
        h.scan()
        assert h.mode is Mode.SAFE_STOP, new_authority
        assert cause in h.program.cause

"""The PLC supervises the machine, not only the commands.

One test per defect found in review: each failed on the program before the
fix. The MCU stand-in (tests/program_harness.py) reports measured speeds
that follow the transmitted setpoints with the drives' lag, a stock machine
driven by a person, or a stuck track.
"""

from __future__ import annotations

import pytest

from dbc.contract import McuMode, Mode, SwitchState
from plc.config import ConfigError, config_from_dict
from tests.program_harness import Harness


def _refusal(h: Harness) -> str:
    return h.out.last_event


# ---------------------------------------------------------------- 1. measured values
@pytest.mark.hazard("H1")
def test_arm_refused_while_the_stock_machine_moves():
    """An operator who presses Arm while driving the stock machine at 0.8 m/s
    gets a refusal, not a zero-speed step."""
    h = Harness(stock_drive=(0.8, 0.8))
    h.scan(100)
    h.press("arm")
    assert h.mode is Mode.STOCK
    assert not h.out.transmit_drive_command
    assert "measured standstill" in _refusal(h)


@pytest.mark.hazard("H1")
def test_arm_needs_standstill_for_the_configured_time():
    h = Harness(stock_drive=(0.8, 0.8))
    h.scan(100)
    h.stock_drive = (0.0, 0.0)
    h.scan(60)  # the lag brings it to standstill after about 0.6 s ...
    h.press("arm")
    assert h.mode is Mode.STOCK  # ... but it has not stood still for 0.3 s yet
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.ARMING


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [("remote_ready", False, "RemoteReady 0"), ("fault_code", 9, "fault code 9")],
)
@pytest.mark.hazard("H1")
def test_arm_needs_remote_ready_and_no_fault_code(field, value, reason):
    h = Harness()
    setattr(h.image.mcu, field, value)
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.STOCK and reason in _refusal(h)


@pytest.mark.hazard("H3")
def test_limiter_starts_from_the_measured_speeds():
    """Control is taken where the machine is (here creeping at 8 mm/s, inside
    the standstill threshold), not from a zero setpoint."""
    h = Harness(stock_drive=(0.008, 0.008), lag_s=1.0)
    h.scan(400)
    h.press("arm")
    assert h.mode is Mode.ARMING
    for _ in range(5):
        h.command(0.5, 0.0)
        h.scan()
        if h.mode is Mode.AUTO:
            break
    assert h.mode is Mode.AUTO
    measured = h.image.mcu.left_track_speed_mps
    step = h.config.limits.drum_off.track_accel_mps2 * h.config.runtime.period_s
    assert measured > 0.007
    assert h.out.left_track_setpoint_mps == pytest.approx(measured, abs=step + 1e-9)


@pytest.mark.hazard("H5")
def test_disabling_withdraws_only_after_measured_standstill():
    """The request is dropped when the machine is measured standing, not when
    the setpoint reaches zero (these drives lag 0.2 s: they still roll)."""
    h = Harness(lag_s=0.2)
    h.arm_to_auto()
    h.command(0.8, 0.0)
    h.scan_for(5.0)
    h.press("disable")
    h.scan_for(3.0)
    assert h.mode is Mode.STOCK
    outs = [o for _, o in h.history]
    i_zero = next(
        i for i, o in enumerate(outs) if o.mode is Mode.DISABLING and o.left_track_setpoint_mps == 0
    )
    i_withdrawn = next(
        i for i, o in enumerate(outs) if o.mode is Mode.DISABLING and not o.remote_request
    )
    assert (i_withdrawn - i_zero) * h.config.runtime.period_s > 0.3


@pytest.mark.hazard("H4", "H8")
def test_a_stuck_track_safe_stops_then_faults():
    """A track that stops following its setpoint: SAFE_STOP after the band has
    been left for supervision.track_time_s; the stop ramp then finds it not
    slowing down: FAULT."""
    h = Harness()
    h.arm_to_auto()
    h.command(0.6, 0.0)
    h.scan_for(4.0)
    h.stuck = "left"
    h.command(0.2, 0.0)
    h.scan_for(0.5 + h.config.supervision.track_time_s + 0.2)
    modes = [o.mode for _, o in h.history]
    assert Mode.SAFE_STOP in modes
    assert "left track does not follow" in h.program.cause or h.mode is Mode.FAULT
    h.scan_for(2.0)
    assert h.mode is Mode.FAULT
    assert any("does not slow down" in f for f in h.out.faults)


@pytest.mark.hazard("H8")
def test_a_track_in_the_wrong_direction_safe_stops():
    h = Harness()
    h.arm_to_auto()
    h.command(0.5, 0.0)
    h.scan_for(3.0)
    h.image.mcu.right_track_speed_mps = -0.5
    h.stuck = "right"
    h.scan_for(h.config.supervision.track_time_s + 0.1)
    assert h.mode in (Mode.SAFE_STOP, Mode.FAULT)
    assert "right track" in h.program.cause


@pytest.mark.hazard("H8")
def test_a_drum_that_does_not_follow_safe_stops():
    h = Harness()
    h.arm_to_auto()
    h.command(0.3, 0.0, drum=True)
    h.scan_for(3.0)
    assert h.out.drum_setpoint_rps > 2.5
    for _ in range(int((h.config.supervision.drum_time_s + 0.3) / 0.01)):
        h.image.mcu.drum_speed_rps = 0.0  # the drum stalls in the windrow
        h.scan()
    assert h.mode in (Mode.SAFE_STOP, Mode.FAULT)
    assert "drum does not follow" in h.program.cause


@pytest.mark.hazard("H8")
def test_fault_code_in_auto_latches_fault_with_the_code():
    h = Harness()
    h.arm_to_auto()
    h.command(0.4, 0.0)
    h.scan_for(2.0)
    h.image.mcu.fault_code = 7  # MCU still reports REMOTE
    h.scan()
    assert h.mode is Mode.FAULT
    assert "MCU fault code 7" in h.out.faults


# ---------------------------------------------------------------- 3. bus integrity
@pytest.mark.hazard("H9")
@pytest.mark.parametrize("start", ["stock", "auto", "maintenance"])
def test_foreign_drive_command_latches_fault_in_every_mode(start):
    h = Harness()
    if start == "auto":
        h.arm_to_auto()
    elif start == "maintenance":
        h.image.panel.maintenance_switch = SwitchState.ON
        h.scan(5)
        assert h.mode is Mode.MAINTENANCE
    else:
        h.scan(10)
    h.image.health.foreign_sender = True
    h.scan()
    h.image.health.foreign_sender = False
    h.scan(50)
    assert h.mode is Mode.FAULT
    assert "foreign sender on 0x100" in h.out.faults


@pytest.mark.hazard("H9")
def test_mcu_in_remote_without_a_request_is_a_fault():
    h = Harness(honest_mcu=False)
    h.scan(10)
    h.image.mcu.mode = McuMode.REMOTE
    h.scan()
    assert h.mode is Mode.FAULT
    assert "MCU in remote mode without a request" in h.out.faults
    assert not h.out.transmit_drive_command  # entered from STOCK: silent


# ---------------------------------------------------------------- 4. watchdog holes
def _fault_by_estop(h: Harness) -> None:
    h.image.panel.estop = SwitchState.ON
    h.scan()
    h.image.panel.estop = SwitchState.OFF
    h.scan(5)
    assert h.mode is Mode.FAULT


@pytest.mark.hazard("H14")
def test_reset_acts_once_on_the_release_edge():
    h = Harness()
    h.arm_to_auto()
    _fault_by_estop(h)
    h.image.operator.reset = True
    h.scan()  # pressed
    assert h.mode is Mode.FAULT  # nothing on the press
    for _ in range(100):  # held (or ResetFault called every scan)
        h.image.operator.reset = True
        h.scan()
    assert h.mode is Mode.FAULT
    resets = [o.reset_runtime_fault for _, o in h.history]
    h.image.operator.reset = False
    h.scan()  # released
    assert h.mode is Mode.STOCK and h.out.reset_runtime_fault
    assert not any(resets)


@pytest.mark.hazard("H14")
def test_a_stuck_panel_reset_button_never_resets():
    h = Harness()
    h.arm_to_auto()
    h.image.panel.reset_button = True  # stuck before the fault
    _fault_by_estop(h)
    h.scan(200)
    assert h.mode is Mode.FAULT
    assert not any(o.reset_runtime_fault for _, o in h.history)


@pytest.mark.hazard("H15")
def test_one_long_scan_gap_is_a_fault_and_old_inputs_are_not_trusted():
    """A 0.3 s stall of the scan (max_scan_gap_s 0.2) is a FAULT by itself,
    and the MCU status from before it no longer counts as fresh, although it
    is younger than its (here 0.5 s) timeout."""
    cfg = config_from_dict({"watchdog": {"mcu_status_timeout_s": 0.5}})
    h = Harness(config=cfg)
    h.arm_to_auto()
    h.command(0.5, 0.0)
    h.scan_for(2.0)
    h.mcu_sends = False
    h.t_s += 0.3
    h.scan()
    assert h.mode is Mode.FAULT
    assert any("scan gap" in f for f in h.out.faults)
    assert "mcu_status_lost" in h.out.faults


def test_fault_entered_from_stock_transmits_nothing():
    """A panel e-stop while the MCU is stock (its status lost, so the PLC cannot
    see it report stock): a stock machine's bus never carries a PLC frame."""
    h = Harness()
    h.scan(20)
    h.mcu_sends = False
    h.scan(20)
    _fault_by_estop(h)
    h.scan(100)
    assert not any(o.transmit_drive_command for _, o in h.history)


# ---------------------------------------------------------------- 5. envelope holes
@pytest.mark.hazard("H12")
def test_drum_does_not_start_while_reversing_beyond_the_drum_on_envelope():
    """Reversing at -0.5 m/s with the drum requested: both tracks are at 0.5 m/s
    (inside the drum-on track limit) but V is beyond drum_on.max_reverse_mps."""
    cfg = config_from_dict({"limits": {"drum_on": {"max_reverse_mps": 0.3}}})
    h = Harness(config=cfg)
    h.arm_to_auto()
    h.command(-0.5, 0.0)
    h.scan_for(4.0)
    assert h.out.linear_setpoint_mps == pytest.approx(-0.5)
    h.command(-0.5, 0.0, drum=True)
    for _ in range(300):
        h.scan()
        if h.out.drum_setpoint_rps > 0:
            assert h.out.linear_setpoint_mps >= -0.3 - 1e-9, h.out
    assert h.out.drum_setpoint_rps > 0  # it starts once V is inside


@pytest.mark.hazard("H4")
def test_stop_ramps_use_the_declared_stop_deceleration():
    """With the drum on, the safe stop brakes at stop.decel_mps2 (0.8), not at
    the slower drum-on deceleration (0.6)."""
    h = Harness()
    h.arm_to_auto()
    h.command(0.5, 0.0, drum=True)
    h.scan_for(5.0)
    before = h.out.left_track_setpoint_mps
    h.nav_alive = False
    h.scan_for(h.config.watchdog.heartbeat_timeout_s + 0.05)
    assert h.mode is Mode.SAFE_STOP
    a = h.out.left_track_setpoint_mps
    h.scan()
    step = a - h.out.left_track_setpoint_mps
    assert before > 0.4
    assert step == pytest.approx(h.config.stop.decel_mps2 * h.config.runtime.period_s)


# ---------------------------------------------------------------- 6. configuration
@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"limits": {"drum_off": {"max_track_speed_mps": 2.5}}}, "max_track_speed_mps"),
        ({"stop": {"decel_mps2": 0.5}}, "stop.decel_mps2"),
        ({"stop": {"decel_mps2": 2.0}}, "stop.decel_mps2"),
        ({"e2e": {"sync_counter": 2}}, "e2e.sync_counter"),
        ({"e2e": {"max_counter_delta": 6}}, "e2e.max_counter_delta"),
        ({"e2e": {"max_consecutive_errors": 9}}, "e2e.max_consecutive_errors"),
        ({"runtime": {"period_s": 0.25}}, "runtime.period_s"),
        ({"limits": {"max_drum_speed_rps": 6.0}}, "max_drum_speed_rps"),
        ({"supervision": {"track_band_mps": 1.5}}, "supervision.track_band_mps"),
    ],
)
def test_unsafe_configuration_is_refused_naming_the_key(change, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config_from_dict(change)


# ---------------------------------------------------------------- found by the campaign
def _disabling_at_zero(h: Harness) -> None:
    h.arm_to_auto()
    h.command(0.5, 0.0)
    h.scan_for(3.0)
    h.press("disable")
    while h.out.left_track_setpoint_mps > 0.0:
        h.scan()
    assert h.mode is Mode.DISABLING and h.out.remote_request


@pytest.mark.hazard("H5")
def test_an_mcu_that_dropped_remote_itself_is_not_invited_back():
    """During DISABLING the MCU drops to STOCK on its own (a timeout after a
    stall): the PLC withdraws at once instead of requesting on, which an
    MCU would take as a fresh zero-setpoint request (seen in the fault
    campaign: REMOTE again, then 'MCU in remote mode without a request')."""
    h = Harness(lag_s=1.0)  # still rolling: no measured standstill yet
    _disabling_at_zero(h)
    h.honest_mcu = False
    h.image.mcu.mode = McuMode.STOCK  # dropped by itself
    h.scan()
    h.honest_mcu = True  # it would take a zero-setpoint request again
    h.scan_for(1.0)
    after = [o for _, o in h.history[-100:]]
    assert not any(o.remote_request for o in after)
    assert h.mode is Mode.STOCK


@pytest.mark.hazard("H5")
def test_a_remote_report_in_flight_after_the_withdrawal_is_not_a_fault():
    """After the withdrawal one status may still say REMOTE (the MCU took a
    request sent just before it): the clean disable ends only after two stock
    reports in a row, and no unasked-REMOTE FAULT follows."""
    h = Harness()
    _disabling_at_zero(h)
    h.honest_mcu = False
    h.image.mcu.mode = McuMode.REMOTE
    h.scan_for(1.0)  # measured standstill: withdrawn, the MCU still REMOTE
    assert h.mode is Mode.DISABLING and not h.out.remote_request
    for mode in (McuMode.STOCK, McuMode.REMOTE, McuMode.STOCK):
        h.image.mcu.mode = mode
        h.scan()
        assert h.mode is Mode.DISABLING, mode
    h.scan()
    assert h.mode is Mode.STOCK
    h.scan(20)
    assert h.mode is Mode.STOCK

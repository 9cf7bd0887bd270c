"""Tests that kill mutants of plc/program.py (TurnerProgram.scan, ._supervise,
._decide) which survived mutation testing (brief h1). Each docstring states
the rule and names the mutants it kills; the reasons the program gives
(``last_event``, ``faults``) are what the operator reads, so their text is
asserted exactly.

Boundaries (a time exactly at its limit) run on a scan grid of 1/16 s, where
every scan time and every difference of two is exact in binary, so "exactly
the limit" is what the program computes, not a rounding of it.
"""

from __future__ import annotations

import math

import pytest

from dbc.contract import McuMode
from plc.config import TurnerConfig, config_from_dict
from plc.image import InputImage, Mode, OutputImage, SwitchState
from plc.program import TurnerProgram
from tests.program_harness import Harness

GRID_S = 0.0625  # 1/16 s


def grid_harness(**sections: dict) -> Harness:
    """A harness whose scan period is GRID_S (and other config sections as given)."""
    runtime = {"period_s": GRID_S, **sections.pop("runtime", {})}
    return Harness(config=config_from_dict({"runtime": runtime, **sections}))


def stays_until(h: Harness, mode: Mode, deadline_s: float) -> None:
    """Scan up to and including exactly ``deadline_s`` (on the 1/16 s grid),
    the mode unchanged in every scan."""
    while h.t_s <= deadline_s:
        assert h.scan().mode is mode
    assert h.history[-1][0] == deadline_s


def supervision(out: OutputImage) -> list[str]:
    """The supervision faults (a measured speed outside its band) of one scan."""
    return sorted(f for f in out.faults if "does not" in f)


def first_scan_in(h: Harness, mode: Mode) -> tuple[float, OutputImage]:
    """The first scan (time, output) in the history whose mode is ``mode``."""
    return next((t, out) for t, out in h.history if out.mode is mode)


def frozen_auto() -> Harness:
    """AUTO with zero setpoints (tracks and drum), then the measured speeds
    frozen: the MCU stand-in no longer moves them, whatever it is told."""
    h = Harness()
    h.arm_to_auto()
    h.scan(5)
    out = h.out
    assert out.left_track_setpoint_mps == out.right_track_setpoint_mps == 0.0
    assert out.drum_setpoint_rps == 0.0
    h.lag_s = math.inf  # the drives' lag is endless: k = 0
    return h


# --- scan: the first scan, scan gaps, the event, navigation's freshness ------


@pytest.mark.hazard("H13")
def test_an_e_stop_on_the_very_first_scan_latches_a_silent_fault():
    """The first scan has no scan before it, so it advances no time (dt 0):
    an e-stop seen on it latches FAULT from STOCK, whose stop ramp runs from
    rest and which transmits nothing; the fault names the e-stop
    (scan__mutmut_5, dt None; _decide__mutmut_36, the fault's reason None)."""
    h = Harness()
    h.image.panel.estop = SwitchState.ON
    out = h.scan()
    assert out.mode is Mode.FAULT
    assert out.last_event == "FAULT: e-stop"
    assert "e-stop" in out.faults
    assert not out.transmit_drive_command and not out.remote_request
    assert out.left_track_setpoint_mps == out.right_track_setpoint_mps == 0.0


@pytest.mark.hazard("H15")
def test_a_scan_gap_of_exactly_the_maximum_is_no_fault():
    """Only a gap longer than watchdog.max_scan_gap_s is a fault
    (scan__mutmut_9, ``>=``)."""
    h = Harness()
    max_gap = h.config.watchdog.max_scan_gap_s
    h.scan(1, dt_s=max_gap)  # at 0.0; the next scan exactly max_gap later
    assert h.t_s - 0.0 == max_gap
    out = h.scan()
    assert out.mode is Mode.STOCK
    assert not [f for f in out.faults if f.startswith("scan gap")]
    h.scan(1, dt_s=max_gap + GRID_S)
    assert h.scan().mode is Mode.FAULT


@pytest.mark.hazard("H15")
def test_a_scan_gap_fault_names_the_gap_and_the_maximum_in_milliseconds():
    """The reason reads "scan gap <gap> ms (max <max> ms)", both in ms
    (scan__mutmut_11, 12, 13, 14: divided by 1e3 or times 1001)."""
    h = Harness(config=config_from_dict({"watchdog": {"max_scan_gap_s": 1.0}}))
    h.scan(1, dt_s=2.0)
    out = h.scan()
    assert out.mode is Mode.FAULT
    assert out.last_event == "FAULT: scan gap 2000 ms (max 1000 ms)"
    assert "scan gap 2000 ms (max 1000 ms)" in out.faults


def test_a_scan_without_a_transition_reports_no_event():
    """last_event names what happened in this scan: nothing, in a quiet scan,
    also the scan after a transition (scan__mutmut_28, "XXXX")."""
    h = Harness()
    assert h.scan(5).last_event == ""
    h.image.panel.maintenance_switch = SwitchState.ON
    assert h.scan().last_event != ""
    assert h.scan().last_event == ""


@pytest.mark.hazard("H6")
def test_a_new_command_with_the_stamp_of_the_last_ages_from_its_stamp():
    """A command is new when its sequence differs, even with the same stamp;
    its age counts from the earlier of its stamp and the scan that first saw
    it. A command stamped 0.05 first seen at 0.0 counts from 0.0; the next
    one (sequence 2, same stamp) seen at 0.1 counts from 0.05, so at 0.22 a
    third one is 0.17 s old, fresh (scan__mutmut_34, the sequence ignored:
    the age still counts from 0.0, stale)."""
    program = TurnerProgram(TurnerConfig())
    image = InputImage()
    image.nav.authority = 1

    def scan(sequence: int, now_s: float) -> OutputImage:
        image.nav.sequence, image.nav.accepted_s = sequence, 0.05
        return program.scan(image, now_s)

    assert "nav_command_lost" not in scan(1, 0.0).faults
    assert "nav_command_lost" not in scan(2, 0.1).faults
    assert "nav_command_lost" not in scan(3, 0.22).faults
    assert "nav_command_lost" in scan(4, 0.26).faults  # 0.21 s after its stamp


@pytest.mark.hazard("H15")
def test_a_command_accepted_at_the_last_scan_before_a_gap_is_not_trusted():
    """Inputs received before a scan gap, up to and including the last scan
    before it, are not evidence of now: a command stamped at that scan is
    not trusted after the gap even while still younger than the heartbeat
    timeout (scan__mutmut_43, ``>=`` trusts it)."""
    config = config_from_dict({"watchdog": {"heartbeat_timeout_s": 0.5}})
    program = TurnerProgram(config)
    image = InputImage()
    image.nav.authority = 1
    image.nav.sequence, image.nav.accepted_s = 1, 0.0
    program.scan(image, 0.0)
    image.nav.sequence, image.nav.accepted_s = 2, 0.1
    assert "nav_command_lost" not in program.scan(image, 0.1).faults
    out = program.scan(image, 0.4)  # a 0.3 s gap; the command is 0.3 s old
    assert out.mode is Mode.FAULT
    assert "nav_command_lost" in out.faults


# --- _supervise: what is watched, the band edges, the messages ---------------


@pytest.mark.hazard("H8")
def test_a_machine_driven_in_stock_is_not_supervised():
    """In STOCK the MCU drives as delivered (a person on the joystick): the
    PLC sets nothing, so it supervises nothing (_supervise__mutmut_11, 12:
    ``or`` lets the mode or the MCU's validity alone start the watch)."""
    h = Harness(stock_drive=(0.5, -0.5))
    for _ in range(100):
        out = h.scan()
        assert out.mode is Mode.STOCK
        assert supervision(out) == []
    assert h.image.mcu.left_track_speed_mps == pytest.approx(0.5, abs=0.01)


@pytest.mark.hazard("H8")
def test_a_fault_entered_from_stock_does_not_supervise_the_stock_machine():
    """A FAULT entered from a silent mode transmits nothing, so the machine a
    person drives in stock is not the PLC's ramp: not supervised, within
    the fault's grace time as after it (_supervise__mutmut_6, 7)."""
    h = Harness(stock_drive=(0.5, 0.5))
    h.scan(100)
    h.image.health.runtime_overrun_fault = True
    out = h.scan()
    assert out.mode is Mode.FAULT and not out.transmit_drive_command
    for _ in range(300):
        out = h.scan()
        assert supervision(out) == []
    assert h.image.mcu.left_track_speed_mps == pytest.approx(0.5, abs=0.01)


def _fault_with_a_stuck_track(h: Harness) -> float:
    """AUTO at 0.5 m/s, then the left track sticks and the e-stop is pressed:
    FAULT from AUTO (its stop ramp is the PLC's). Returns the FAULT's entry."""
    h.arm_to_auto()
    h.command(0.5)
    h.scan_for(2.0)
    assert h.image.mcu.left_track_speed_mps == pytest.approx(0.5, abs=0.05)
    h.stuck = "left"
    h.image.panel.estop = SwitchState.ON
    out = h.scan()
    assert out.mode is Mode.FAULT and out.transmit_drive_command
    assert out.last_event == "FAULT: e-stop"
    return h.history[-1][0]


@pytest.mark.hazard("H8")
def test_a_fault_from_auto_supervises_its_stop_ramp_until_the_grace_time():
    """A FAULT entered from AUTO ramps down itself: a track that does not
    slow down is reported until ``fault_grace_s`` after the entry, not
    after it (_supervise__mutmut_7, silent only; _supervise__mutmut_8,
    ``now + entered``, never within the grace; _supervise__mutmut_6, also
    after the grace)."""
    h = Harness()
    entered = _fault_with_a_stuck_track(h)
    assert 2.0 * entered > h.program.fault_grace_s  # now + entered: past the grace at once
    within, after = [], []
    for _ in range(400):
        out = h.scan()
        t = h.history[-1][0]
        (within if t - entered <= h.program.fault_grace_s else after).extend(supervision(out))
    assert within
    assert all(s.startswith("left track does not slow down in the stop (set ") for s in within)
    assert after == []


@pytest.mark.hazard("H8")
def test_the_fault_ramp_is_supervised_up_to_exactly_the_grace_time():
    """The supervision of a FAULT's ramp includes the scan at exactly
    ``fault_grace_s`` after the entry (_supervise__mutmut_9, ``<``)."""
    h = grid_harness()
    grace = h.program.fault_grace_s
    assert grace == 2.25
    entered = _fault_with_a_stuck_track(h)
    while h.t_s < entered + grace:
        h.scan()
    assert h.t_s == entered + grace
    assert supervision(h.scan()) != []  # at exactly the grace time
    assert supervision(h.scan()) == []  # one scan later


@pytest.mark.hazard("H8")
def test_measured_speeds_exactly_at_their_band_edge_in_auto_are_inside():
    """In AUTO a track may differ from its setpoint by track_band_mps and the
    drum by drum_band_rps, inclusive (_supervise__mutmut_29, 49: ``>=``)."""
    h = frozen_auto()
    sup = h.config.supervision
    h.image.mcu.left_track_speed_mps = sup.track_band_mps  # setpoint 0.0
    h.image.mcu.drum_speed_rps = sup.drum_band_rps  # setpoint 0.0
    for _ in range(150):
        out = h.scan()
        assert out.mode is Mode.AUTO, out.last_event
        assert supervision(out) == []


@pytest.mark.hazard("H8")
def test_measured_speeds_exactly_at_their_band_edge_in_a_stop_are_inside():
    """In a stop ramp a track may be as fast as its setpoint plus
    track_band_mps and the drum as its setpoint plus drum_band_rps,
    inclusive (_supervise__mutmut_32, 51: ``>=``)."""
    h = frozen_auto()
    sup = h.config.supervision
    h.image.mcu.left_track_speed_mps = sup.track_band_mps
    h.image.mcu.drum_speed_rps = sup.drum_band_rps
    h.image.panel.estop = SwitchState.ON
    out = h.scan()
    assert out.mode is Mode.FAULT and out.transmit_drive_command
    for _ in range(200):  # 2 s, within the fault's grace time
        out = h.scan()
        assert out.left_track_setpoint_mps == out.drum_setpoint_rps == 0.0
        assert supervision(out) == []


@pytest.mark.hazard("H8")
def test_a_drum_that_does_not_slow_down_in_a_disable_latches_a_named_fault():
    """In a stop the measured drum may not run faster than its setpoint plus
    drum_band_rps for drum_time_s: in DISABLING that latches FAULT, and the
    reason says the drum does not slow down (_supervise__mutmut_50, the drum
    never bad in a stop; _supervise__mutmut_62, the AUTO message;
    _decide__mutmut_46, the reason None)."""
    h = Harness()
    h.arm_to_auto()
    h.command(drum=True)
    h.scan_for(4.0)
    assert h.out.drum_setpoint_rps == h.config.limits.drum_speed_rps
    h.lag_s = math.inf
    h.image.mcu.drum_speed_rps = 3.0  # the drum keeps turning whatever it is told
    assert h.press("disable").mode is Mode.DISABLING
    for _ in range(400):
        if h.scan().mode is not Mode.DISABLING:
            break
    assert h.mode is Mode.FAULT
    assert h.out.last_event == "FAULT: drum does not slow down in the stop (measured 3.00 rev/s)"


# --- _decide: FAULT, STOCK, ARMING, AUTO, DISABLING, MAINTENANCE ---------------


@pytest.mark.hazard("H14")
def test_a_reset_passes_a_scan_overrun_latch_that_is_still_set():
    """The scan-overrun latch is the host's: a reset in FAULT acts while it
    is still set (the host clears it on ``reset_runtime_fault``), and says
    so (_decide__mutmut_5, 7: the overrun blocks the reset; 14, 20, 21: the
    reason)."""
    h = Harness()
    h.scan(10)
    h.image.health.runtime_overrun_fault = True
    assert h.scan().mode is Mode.FAULT
    out = h.press("reset")
    assert out.mode is Mode.STOCK
    assert out.last_event == "STOCK: operator reset"
    assert out.reset_runtime_fault


@pytest.mark.hazard("H10")
def test_maintenance_is_entered_and_left_with_named_reasons():
    """STOCK goes to MAINTENANCE when the switch is on and back with the
    switch off and a reset; each transition names why (_decide__mutmut_58,
    64, 65; 260, 266, 267)."""
    h = Harness()
    h.scan(5)
    h.image.panel.maintenance_switch = SwitchState.ON
    out = h.scan()
    assert out.mode is Mode.MAINTENANCE
    assert out.last_event == "MAINTENANCE: maintenance switch on"
    h.image.panel.maintenance_switch = SwitchState.OFF
    h.scan(2)
    out = h.press("reset")
    assert out.mode is Mode.STOCK
    assert out.last_event == "STOCK: switch off and operator reset"


@pytest.mark.hazard("H1")
def test_an_operator_arm_and_its_acknowledgement_are_named():
    """An arm by the operator alone reads "operator arm", the MCU's
    acknowledgement "MCU acknowledged remote mode" (_decide__mutmut_83, 84,
    86, 87, 92; 131, 137, 138, 139)."""
    h = Harness()
    h.arm_to_auto()
    assert first_scan_in(h, Mode.ARMING)[1].last_event == "ARMING: operator arm"
    assert first_scan_in(h, Mode.AUTO)[1].last_event == "AUTO: MCU acknowledged remote mode"


@pytest.mark.hazard("H1")
def test_an_arm_confirmed_at_the_panel_within_the_time_arms_and_says_so():
    """With require_panel_arm the arm call only requests (and says so); the
    panel's reset button released within panel_confirm_s of the request
    arms, named as confirmed at the panel (_decide__mutmut_69; 100, the
    request expired at once by ``now + requested``; 85, 88, 89, 83)."""
    h = grid_harness(operator={"require_panel_arm": True, "panel_confirm_s": 0.5})
    h.scan(40)
    out = h.press("arm")
    assert out.mode is Mode.STOCK
    assert out.last_event == "arm requested: confirm with the panel's reset button"
    h.scan(2)
    h.image.panel.reset_button = True
    h.scan()
    h.image.panel.reset_button = False
    out = h.scan()  # released 0.25 s after the request
    assert out.mode is Mode.ARMING
    assert out.last_event == "ARMING: operator arm, confirmed at the panel"


@pytest.mark.hazard("H1")
def test_an_arm_request_expires_only_after_the_confirmation_time():
    """An unconfirmed arm request is pending up to and including exactly
    panel_confirm_s after it, then expires with a named event
    (_decide__mutmut_100, at once; 101, ``>=``; 104, the text)."""
    h = grid_harness(operator={"require_panel_arm": True, "panel_confirm_s": 0.5})
    h.scan(40)
    h.press("arm")
    requested = h.history[-1][0]
    while h.t_s <= requested + 0.5:
        out = h.scan()
        assert out.mode is Mode.STOCK and out.last_event == ""
    assert h.history[-1][0] == requested + 0.5
    out = h.scan()
    assert out.last_event == "arm request expired: no panel confirmation"


@pytest.mark.hazard("H5")
def test_an_operator_disable_is_named_in_arming_and_in_auto():
    """An operator disable reads "operator disable" from ARMING and from
    AUTO (_decide__mutmut_114; 174, 180, 181)."""
    h = Harness()
    h.scan(40)
    assert h.press("arm").mode is Mode.ARMING
    out = h.press("disable")
    assert out.mode is Mode.DISABLING
    assert out.last_event == "DISABLING: operator disable"

    h = Harness()
    h.arm_to_auto()
    out = h.press("disable")
    assert out.mode is Mode.DISABLING
    assert out.last_event == "DISABLING: operator disable"


@pytest.mark.hazard("H5")
def test_the_mcu_leaving_remote_in_auto_is_a_named_safe_stop():
    """An MCU that leaves REMOTE by itself in AUTO (no other stop reason)
    makes SAFE_STOP, naming the mode it reports (_decide__mutmut_161, 163:
    no stop at all)."""
    h = Harness()
    h.arm_to_auto()
    h.honest_mcu = False
    h.image.mcu.mode = McuMode.STOCK
    out = h.scan()
    assert out.mode is Mode.SAFE_STOP
    assert out.last_event == "SAFE_STOP: MCU left remote mode (STOCK)"


@pytest.mark.hazard("H5")
def test_a_disable_without_measured_standstill_faults_only_after_the_timeout():
    """A disable whose ramp is at zero but whose machine is not measured at
    standstill latches FAULT once disable_timeout_s has passed, not at
    exactly that time, naming why (_decide__mutmut_199, ``>=``; 202, 208,
    209)."""
    h = grid_harness()
    h.arm_to_auto()
    h.stuck = "left"
    h.image.mcu.left_track_speed_mps = 0.05  # creeps: above standstill_mps, inside the band
    h.scan(2)
    out = h.press("disable")
    assert out.mode is Mode.DISABLING and out.remote_request
    zero_since = h.history[-1][0]
    assert h.program.zero_since_s == zero_since
    timeout = h.config.handoff.disable_timeout_s
    stays_until(h, Mode.DISABLING, zero_since + timeout)
    out = h.scan()
    assert out.mode is Mode.FAULT
    assert out.last_event == "FAULT: no measured standstill after the stop ramp"


@pytest.mark.hazard("H5")
def test_only_new_stock_reports_after_the_withdrawal_end_a_disable():
    """A clean disable ends after STOCK_CONFIRMATIONS (2) MCU stock reports
    received after the withdrawal, each counted once: the status that led to
    the withdrawal does not count, nor the same status seen again in the
    next scan (_decide__mutmut_210, ``or``; 211, ``>=``; 214, the report not
    remembered). The end is named (233, 239, 240, 241)."""
    h = Harness()
    h.arm_to_auto()
    h.stuck = "left"
    h.image.mcu.left_track_speed_mps = 0.05  # no measured standstill: no withdrawal yet
    h.scan(2)
    h.honest_mcu = False
    out = h.press("disable")
    assert out.mode is Mode.DISABLING and out.remote_request
    h.image.mcu.mode = McuMode.STOCK  # the MCU drops remote by itself
    out = h.scan()
    assert out.mode is Mode.DISABLING and not out.remote_request  # withdrawn
    assert h.program.withdrawn_s == h.image.mcu.received_s
    modes = []
    for sends in (False, True, False, True):  # the status repeated, new, repeated, new
        h.mcu_sends = sends
        modes.append(h.scan().mode)
    assert modes == [Mode.DISABLING, Mode.DISABLING, Mode.DISABLING, Mode.STOCK]
    assert h.out.last_event == "STOCK: clean disable done, MCU in stock mode"


@pytest.mark.hazard("H10")
def test_a_disable_that_ends_with_the_switch_on_goes_to_maintenance_and_says_so():
    """The maintenance switch in AUTO stops the machine; once the MCU is in
    stock the disable ends in MAINTENANCE, named so (_decide__mutmut_223,
    229, 230)."""
    h = Harness()
    h.arm_to_auto()
    h.image.panel.maintenance_switch = SwitchState.ON
    assert h.scan().mode is Mode.SAFE_STOP
    h.scan_for(1.0)
    assert h.mode is Mode.MAINTENANCE
    event = first_scan_in(h, Mode.MAINTENANCE)[1].last_event
    assert event == "MAINTENANCE: clean disable done, switch on"


@pytest.mark.hazard("H5")
def test_an_mcu_that_stays_remote_after_the_withdrawal_faults_after_the_timeout():
    """After the withdrawal the MCU must report stock within
    disable_timeout_s: at exactly that time the disable still waits, after
    it FAULT latches, named, and the FAULT's ramp runs on
    (_decide__mutmut_243, ``>=``; 244, 247, 248, 249, 250, 251: a wrong or
    missing trigger or argument; 245, no time; 246, 252, 253, 254: the
    reason)."""
    h = grid_harness()
    h.arm_to_auto()
    h.honest_mcu = False  # stays in REMOTE
    out = h.press("disable")
    assert out.mode is Mode.DISABLING and not out.remote_request  # at standstill: withdrawn
    withdrawn = h.history[-1][0]
    timeout = h.config.handoff.disable_timeout_s
    stays_until(h, Mode.DISABLING, withdrawn + timeout)
    out = h.scan()
    assert out.mode is Mode.FAULT
    assert out.last_event == "FAULT: MCU did not return to stock mode"
    assert "MCU did not return to stock mode" in out.faults
    out = h.scan()
    assert out.mode is Mode.FAULT and out.transmit_drive_command and not out.remote_request


@pytest.mark.hazard("H1")
def test_an_unacknowledged_arm_is_dropped_only_after_the_ack_timeout():
    """ARMING waits for the MCU's acknowledgement up to and including
    exactly ack_timeout_s after the arm, then disables, naming the timeout
    (_decide__mutmut_53, ``now + entered``: at once; 140, ``>=``; 149, 150:
    the reason)."""
    h = grid_harness()
    h.honest_mcu = False  # never acknowledges
    h.scan(40)
    assert h.press("arm").mode is Mode.ARMING
    armed = h.history[-1][0]
    timeout = h.config.handoff.ack_timeout_s
    stays_until(h, Mode.ARMING, armed + timeout)
    out = h.scan()
    assert out.mode is Mode.DISABLING
    assert out.last_event == "DISABLING: MCU acknowledgement timeout"

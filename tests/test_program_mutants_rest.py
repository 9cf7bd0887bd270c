"""Tests written to kill mutants of plc/program.py that survived mutation
testing: TurnerProgram.__init__, _entered, _outputs, _active_faults and the
small condition methods. Each docstring states the rule; the comment after it
names the mutants the test kills. The program is driven through its scan with
tests/program_harness.py; a private helper is called only where no input image
can reach the boundary (said so in the test)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from dbc.contract import FOREIGN_SENDER, GuardState, McuMode, Mode, SwitchState
from plc.config import config_from_dict
from plc.mode_space import Letter, explore
from plc.program import TRANSITIONS, TurnerProgram
from safety.kinematics import body_to_tracks
from safety.limiter import MotionCommand
from tests.program_harness import Harness, guard_sends_frame

GRID_S = 1.0 / 64  # a scan period that is exact in binary: times on it add up exactly


@dataclass
class ManualMcu(Harness):
    """The MCU status is the test's own (mode, speeds), received fresh every
    scan; no drive model. ``manual`` False: the harness's MCU stand-in."""

    manual: bool = False

    def _mcu_reacts(self, dt_s: float) -> None:
        if self.manual:
            self.image.mcu.received_s = self.t_s
        else:
            super()._mcu_reacts(dt_s)


@dataclass
class GuardHarness(Harness):
    """A PLC with the protective field guard enabled; its frame arrives every scan."""

    guard_sends: bool = True

    def scan(self, n: int = 1, dt_s: float | None = None):
        out = self.out
        for _ in range(n):
            if self.guard_sends:
                guard_sends_frame(self)
            out = super().scan(1, dt_s)
        return out


def _events(h: Harness) -> list[str]:
    return [out.last_event for _, out in h.history if out.last_event]


def _grid_harness(**sections) -> Harness:
    return Harness(config=config_from_dict({"runtime": {"period_s": GRID_S}, **sections}))


# ------------------------------------------------------------------ start-up


def test_a_plc_that_never_saw_the_panel_stays_in_stock_and_refuses_to_arm():
    """Before the panel was ever on the bus the maintenance switch is neither
    on nor known to be off: the PLC stays in STOCK (no maintenance fault) and
    an arm is refused, naming the switch."""
    # __init__37 (panel_seen starts True), _arm_refusal_2 / _3 (the reason's text)
    h = Harness(panel_sends=False)
    h.scan(40)
    assert h.mode is Mode.STOCK
    assert "maintenance_switch_on" not in h.out.faults
    h.press("arm")
    assert h.mode is Mode.STOCK
    assert h.out.last_event == "arm refused: maintenance switch not known to be off"


def test_a_fault_in_the_very_first_scan_commands_no_drum():
    """A FAULT latched in the first scan (e-stop already pressed) commands
    nothing: all setpoints, the drum's included, are zero from that scan on."""
    # __init__35 (drum_rps starts at 1.0: the first scan's dt is 0, so it would stay)
    h = Harness()
    h.image.panel.estop = SwitchState.ON
    out = h.scan()
    assert h.mode is Mode.FAULT
    assert not out.transmit_drive_command
    assert out.drum_setpoint_rps == 0.0
    assert out.left_track_setpoint_mps == out.right_track_setpoint_mps == 0.0


def test_the_cause_is_empty_until_something_stops_the_machine():
    """``TurnerProgram.cause`` (published by the PLC process as Status.Cause)
    is empty while nothing has stopped the machine."""
    # __init__49 (None), __init__50 ("XXXX")
    h = Harness()
    h.scan(40)
    assert h.program.cause == ""


def test_the_mode_machine_offers_only_the_listed_transitions():
    """Everything not in TRANSITIONS is impossible: no automatic to_<STATE>
    trigger exists, from any mode."""
    # __init__75 (auto_transitions left out: the library default True), __init__78 (True)
    program = TurnerProgram(Harness().config)
    for mode in Mode:
        listed = {
            t["trigger"]
            for t in TRANSITIONS
            if mode.name in (t["source"] if isinstance(t["source"], list) else [t["source"]])
        }
        assert set(program.machine.get_triggers(mode.name)) == listed, mode
    assert not any(hasattr(program, f"to_{m.name}") for m in Mode)


def test_the_mode_space_exploration_can_start_from_a_fresh_program():
    """plc/mode_space.explore abstracts the program's latches and counters from
    its start-up state on: a fresh program gives a well-formed start state
    (STOCK), and idling in it breaks no invariant."""
    # __init__56 (the stock report count starts as None: the abstraction's
    # min(count, 2) fails; the scan itself never reads it outside DISABLING)
    idle = Letter("alive", "STOCK", "OFF", "standstill", "none", False)
    result = explore(letters=[idle])
    assert next(iter(result.states))[0] == Mode.STOCK.name
    assert result.violations == [] and result.no_way_back == []


# ------------------------------------------------------------------ FAULT on the bus


def test_a_fault_while_driving_ramps_down_on_the_bus_then_falls_silent():
    """FAULT entered from AUTO transmits the zero ramp (without remote request)
    while the setpoints are not yet zero, even once the MCU reports stock; it
    falls silent when the ramp is at zero and the MCU reports stock, long
    before the grace time."""
    # __init__69 / _76 (_leaving not called: every FAULT counts as entered from STOCK),
    # _outputs_77, _81, _82, _83 (never silent at standstill in stock),
    # _outputs_78, _79, _80, _88 (silent while still ramping), _84 (never transmits),
    # _89 (now + entered_s against the grace time)
    h = Harness()
    h.arm_to_auto()
    h.command(0.8)
    h.scan_for(4.0)
    assert h.mode is Mode.AUTO and h.out.left_track_setpoint_mps > 0.7
    h.image.panel.estop = SwitchState.ON
    entry = len(h.history)
    h.scan_for(1.5)
    scans = h.history[entry:]
    assert scans[0][1].mode is Mode.FAULT
    t_entry = scans[0][0]
    ramping = [out for _, out in scans if out.left_track_setpoint_mps > 0.0]
    assert len(ramping) > 50
    assert all(out.transmit_drive_command and not out.remote_request for out in ramping)
    assert h.image.mcu.mode is McuMode.STOCK  # the honest MCU dropped remote at once
    assert h.t_s - t_entry < h.program.fault_grace_s
    assert h.out.left_track_setpoint_mps == 0.0 and h.out.drum_setpoint_rps == 0.0
    assert not h.out.transmit_drive_command


def test_a_fault_with_an_mcu_that_stays_remote_transmits_for_exactly_the_grace_time():
    """With an MCU that never reports stock, FAULT transmits the stop (no remote
    request) up to and including ramp time + disable timeout after its entry
    (1.0 m/s / 0.8 m/s^2 + 1.0 s = 2.25 s), then falls silent. An MCU in REMOTE
    during that stop is no integrity fault: the PLC asked for it."""
    # __init__60 (track limit * decel), __init__62 (- disable timeout), _outputs_90 (<),
    # _integrity_fault_4 (every FAULT counted as silent)
    h = _grid_harness()
    h.arm_to_auto()
    h.command(0.8)
    h.scan_for(4.0)
    h.honest_mcu = False  # stays REMOTE
    h.image.panel.estop = SwitchState.ON
    h.scan()
    t_entry = h.history[-1][0]
    assert h.mode is Mode.FAULT
    assert h.program.fault_grace_s == 2.25
    while h.t_s <= t_entry + 2.25:
        out = h.scan()
        assert out.transmit_drive_command and not out.remote_request, h.t_s
        assert "MCU in remote mode without a request" not in out.faults
    assert h.history[-1][0] - t_entry == 2.25
    assert not h.scan().transmit_drive_command  # one scan later
    assert h.image.mcu.mode is McuMode.REMOTE and h.mode is Mode.FAULT


def test_an_arm_after_a_reset_silent_fault_is_not_taken_for_an_unasked_remote():
    """A FAULT entered from STOCK (silent) and reset does not make the MCU's
    REMOTE of a later, requested arm an integrity fault."""
    # _integrity_fault_5 (a stale silent_fault counted in every mode but FAULT)
    h = Harness()
    h.scan(20)
    h.image.panel.estop = SwitchState.ON
    h.scan()
    assert h.mode is Mode.FAULT and h.program.silent_fault
    h.image.panel.estop = SwitchState.OFF
    h.scan(5)
    h.press("reset")
    assert h.mode is Mode.STOCK
    h.arm_to_auto()
    h.scan_for(1.0)
    assert h.mode is Mode.AUTO
    assert h.out.faults == frozenset()


# ------------------------------------------------------------------ the faults list


def test_the_faults_list_names_each_active_condition():
    """``faults`` holds exactly the active conditions by name: nothing when all
    is well, "nav_command_lost" without navigation, the hard fault and
    "maintenance_switch_on" in MAINTENANCE (where a hard fault does not latch)."""
    # _active_faults_9 (inverted), _10, _11, _12 (nav text), _2 (hard fault None),
    # _13, _14, _15 (maintenance text)
    h = Harness()
    h.scan(40)
    assert h.out.faults == frozenset()
    h.nav_alive = False
    h.scan_for(0.5)
    assert h.out.faults == {"nav_command_lost"}
    h.nav_alive = True
    h.scan(5)
    h.image.panel.maintenance_switch = SwitchState.ON
    h.scan()
    assert h.mode is Mode.MAINTENANCE
    assert h.out.faults == {"maintenance_switch_on"}
    h.image.panel.estop = SwitchState.ON
    h.scan()
    assert h.mode is Mode.MAINTENANCE
    assert h.out.faults == {"e-stop", "maintenance_switch_on"}


def test_a_later_integrity_fault_is_listed_beside_the_latched_cause():
    """In FAULT a bus-integrity fault that comes after the latching cause is
    listed by its own name, beside the cause."""
    # _active_faults_3 (integrity fault listed as None)
    h = Harness()
    h.scan(20)
    h.image.panel.estop = SwitchState.ON
    h.scan()
    h.image.health.foreign_sender = True
    h.scan()
    assert h.mode is Mode.FAULT
    assert h.out.faults == {"e-stop", FOREIGN_SENDER}


def test_the_cause_of_a_clean_disable_is_not_a_fault_back_in_stock():
    """The cause is listed only in FAULT and SAFE_STOP: after a clean disable
    the PLC is back in STOCK with no faults."""
    # _active_faults_20 (the cause listed in every mode)
    h = Harness()
    h.arm_to_auto()
    h.press("disable")
    h.scan_for(1.0)
    assert h.mode is Mode.STOCK
    assert h.program.cause == "operator disable"
    assert h.out.faults == frozenset()


def _guard_harness() -> GuardHarness:
    h = GuardHarness(config=config_from_dict({"guard": {"enabled": True}}))
    h.image.guard.state = GuardState.CLEAR
    h.image.guard.field_length_m = 1.2
    h.image.guard.object_distance_m = 0.8
    return h


@pytest.mark.parametrize(
    ("sends", "state", "reason"),
    [
        (False, GuardState.CLEAR, "guard frame lost or invalid"),
        (True, GuardState.FAULT, "guard fault: the protective field cannot be judged"),
        (
            True,
            GuardState.PROTECTIVE_STOP,
            "protective field violated (object 0.80 m ahead, field 1.20 m)",
        ),
    ],
)
def test_a_guard_stop_is_listed_by_its_reason_and_is_no_warning(sends, state, reason):
    """A lost guard frame, a guard FAULT or a violated protective field stops
    the machine; the faults list names it, and none of them is the warning
    field (which only limits speed)."""
    # _guard_14, _18, _20 (warning True with the stop), _guard_16 (text),
    # _active_faults_16 (guard stop listed as None)
    h = _guard_harness()
    h.guard_sends = sends
    h.image.guard.state = state
    h.scan(40)
    assert h.mode is Mode.STOCK
    assert h.out.faults == {reason}


# ------------------------------------------------------------------ reasons by name


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ("stale", "navigation command stale"),
        ("released", "command authority released"),
        ("changed", "command authority changed"),
        ("mcu_lost", "MCU status lost or invalid"),
    ],
)
def test_a_safe_stop_names_its_reason(change, reason):
    """SAFE_STOP's event names why: navigation stale, the command authority
    released or changed since the arm, the MCU status lost."""
    # _nav_lost_2, _3 (stale), _6 (released), _11 (changed), _stop_reason_4, _5, _6 (MCU)
    h = Harness()
    h.arm_to_auto()
    if change == "stale":
        h.nav_alive = False
    elif change == "released":
        h.authority = 0
    elif change == "changed":
        h.authority = 2
    else:
        h.mcu_sends = False
    h.scan_for(0.5)
    assert f"SAFE_STOP: {reason}" in _events(h)


@pytest.mark.parametrize(
    ("fault", "reason"),
    [("can_bus_error", "CAN bus error"), ("mcu_fault", "MCU reports fault")],
)
def test_a_hard_fault_names_its_reason(fault, reason):
    """FAULT's event names the hard fault: a CAN bus error, the MCU reporting FAULT."""
    # _hard_fault_1, _2, _3 (bus error text), _6, _7, _8 (MCU fault text)
    h = Harness()
    h.scan(20)
    if fault == "can_bus_error":
        h.image.health.can_bus_error = True
    else:
        h.honest_mcu = False
        h.image.mcu.mode = McuMode.FAULT
    h.scan()
    assert h.mode is Mode.FAULT
    assert h.out.last_event == f"FAULT: {reason}"


def test_a_disable_while_arming_names_the_operator():
    """An operator disable while the MCU has not yet acknowledged leaves
    ARMING for DISABLING, and says so."""
    # _stop_reason_8, _9 (the reason's text)
    h = Harness(honest_mcu=False)  # never acknowledges
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.ARMING
    h.press("disable")
    assert h.mode is Mode.DISABLING
    assert h.out.last_event == "DISABLING: operator disable"


def test_an_arm_without_remote_ready_names_the_reason():
    """An arm with RemoteReady 0 is refused, naming it."""
    # _arm_refusal_11 (the reason's text)
    h = Harness()
    h.image.mcu.remote_ready = False
    h.scan(40)
    h.press("arm")
    assert h.out.last_event == "arm refused: MCU not ready for remote (RemoteReady 0)"


# ------------------------------------------------------------------ arm preconditions

_LIMITS = Harness().config.limits


@pytest.mark.parametrize(
    ("left", "right", "drum"),
    [
        (-_LIMITS.standstill_mps, 0.0, 0.0),
        (_LIMITS.standstill_mps, 0.0, 0.0),
        (0.0, -_LIMITS.standstill_mps, 0.0),
        (0.0, _LIMITS.standstill_mps, 0.0),
        (0.0, 0.0, _LIMITS.standstill_drum_rps),
    ],
)
def test_measured_speeds_exactly_at_the_standstill_threshold_count_as_standstill(left, right, drum):
    """A measured track at exactly +-limits.standstill_mps, or the drum at
    exactly limits.standstill_drum_rps, stands still: the arm is accepted."""
    # _measured_standstill_6, _7 (left bounds), _9, _10 (right bounds), _11 (drum bound)
    h = ManualMcu(manual=True)
    mcu = h.image.mcu
    mcu.left_track_speed_mps, mcu.right_track_speed_mps, mcu.drum_speed_rps = left, right, drum
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.ARMING, h.out.last_event


@pytest.mark.parametrize(("late_scans", "arms"), [(0, True), (1, False)])
def test_a_panel_confirmation_counts_up_to_its_deadline(late_scans, arms):
    """With require_panel_arm, the panel's reset released at most
    panel_confirm_s after the arm call (at exactly that time included)
    confirms it, however late in the PLC's life the arm came; later, not."""
    # _panel_confirms_7 (now + requested), _8 (< at the deadline)
    h = _grid_harness(operator={"require_panel_arm": True, "panel_confirm_s": 2.0})
    h.scan_for(3.0)
    t_request = h.t_s
    h.press("arm")
    assert h.program.arm_requested_s == t_request
    h.image.panel.reset_button = True
    h.scan(int(2.0 / GRID_S) - 1 + late_scans)
    h.image.panel.reset_button = False
    h.scan()
    assert h.history[-1][0] - t_request == 2.0 + late_scans * GRID_S
    assert (h.mode is Mode.ARMING) is arms, h.out.last_event


# ------------------------------------------------------------------ the clean disable


def test_a_clean_disable_needs_two_stock_reports_after_the_withdrawal():
    """DISABLING ends only after STOCK_CONFIRMATIONS (2) stock reports received
    after the request was withdrawn; one is not enough."""
    # _entered_4 (the count starts at 1 on entry)
    h = Harness()
    h.arm_to_auto()
    h.honest_mcu = False  # REMOTE until the test says otherwise
    h.press("disable")
    assert h.mode is Mode.DISABLING and not h.out.remote_request  # withdrawn at once
    h.image.mcu.mode = McuMode.STOCK  # the first status after the withdrawal
    h.scan()
    assert h.mode is Mode.DISABLING
    h.scan()
    assert h.mode is Mode.STOCK


def test_an_mcu_that_stays_remote_after_the_withdrawal_is_a_fault_after_the_timeout():
    """Once the request is withdrawn the MCU has handoff.disable_timeout_s to
    report stock; one that stays REMOTE latches FAULT after it."""
    # _outputs_93 (withdrawn_s refreshed in every DISABLING scan: the timeout never ran)
    h = Harness()
    h.arm_to_auto()
    h.honest_mcu = False  # stays REMOTE
    h.press("disable")
    h.scan_for(1.2)
    assert h.mode is Mode.FAULT
    assert "FAULT: MCU did not return to stock mode" in _events(h)


def test_only_a_stock_status_received_after_the_disable_counts_as_dropped():
    """In DISABLING, an MCU in stock counts as having dropped remote only on a
    status received after DISABLING was entered: in the entry scan a moving
    machine is still asked to stay remote, in the next scan the request is
    withdrawn."""
    # _outputs_110 (>= : the status of the entry scan counted)
    h = Harness(honest_mcu=False)  # never acknowledges: STOCK all through ARMING
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.ARMING
    h.stock_drive = (0.1, 0.1)  # a person drives on the joystick: no standstill
    h.scan(10)
    out = h.press("disable")
    assert h.mode is Mode.DISABLING and h.image.mcu.left_track_speed_mps > 0.02
    assert out.transmit_drive_command and out.remote_request
    out = h.scan()
    assert out.transmit_drive_command and not out.remote_request


# ------------------------------------------------------------------ supervision timers


def test_a_mode_change_restarts_the_supervision_timers():
    """The track supervision timer restarts when a mode is entered: a track out
    of its band for part of the time in AUTO and on in the stop faults a full
    supervision.track_time_s after the stop began, not earlier."""
    # _entered_13 (the timers kept running through the entry)
    h = ManualMcu()
    h.arm_to_auto()
    h.manual = True  # from here the MCU reports what the test sets
    h.image.mcu.left_track_speed_mps = 0.3  # set 0: out of the 0.2 m/s band
    h.scan_for(0.3)
    assert h.mode is Mode.AUTO
    h.press("disable")
    assert h.mode is Mode.DISABLING
    h.scan_for(0.4)
    assert h.mode is Mode.DISABLING
    h.scan_for(0.2)
    assert h.mode is Mode.FAULT
    assert h.program.cause.startswith("left track does not slow down in the stop")


# ------------------------------------------------------------------ the drum-on envelope


def test_turning_on_the_spot_at_the_drum_on_yaw_limit_starts_the_drum():
    """The drum starts with the body inside the drum-on envelope, its edge
    included: turning on the spot at exactly limits.drum_on.max_angular_radps."""
    # _drum_may_start_13 (|omega| <= max - eps)
    h = Harness()
    h.arm_to_auto()
    h.command(0.0, h.config.limits.drum_on.max_angular_radps, drum=True)
    h.scan_for(2.0)
    assert h.mode is Mode.AUTO
    assert h.out.drum_setpoint_rps > 1.0


@pytest.mark.parametrize("edge", ["reverse", "forward", "yaw", "track"])
def test_the_drum_on_envelope_includes_its_tolerance(edge):
    """The drum-on envelope is closed, 1e-9 of tolerance included on every
    limit (reverse, forward, yaw rate, track speed). Private helper: the
    limiter clamps to the envelope, so no scan puts a command exactly on the
    tolerance's edge."""
    # _drum_may_start_8, _9, _12, _20 (< at the edge)
    program = TurnerProgram(Harness().config)
    on, eps = program.config.limits.drum_on, 1e-9
    gauge = program.config.machine.track_gauge_m
    linear, angular = {
        "reverse": (-on.max_reverse_mps - eps, 0.0),
        "forward": (on.max_linear_mps + eps, 0.0),
        "yaw": (0.0, on.max_angular_radps + eps),
        "track": (0.0, 0.0),
    }[edge]
    left, right = body_to_tracks(linear, angular, gauge)
    if edge == "track":
        left = on.max_track_speed_mps + eps
    assert max(abs(left), abs(right)) <= on.max_track_speed_mps + eps
    assert program._drum_may_start(linear, angular, MotionCommand(linear, angular, left, right))

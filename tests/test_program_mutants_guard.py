"""Tests written to kill mutants of plc/program.py that survived the mutation
run of 2026-12-25 (commit 293039a): the guard's checks (_guard, _guard_speed,
_field_covers, _guard_frozen, the detection window in __init__), the reset
request's expiry (_decide), the spin-down bound (_spin_down_fault) and the
refusal of an arm on an unproven MCU stream (_arm_refusal). Each docstring
states the rule; the comment after it names the mutants the test kills.

Program-level on the virtual clock with tests/program_harness.py. Boundary
tests (a time exactly at its limit) either run on a scan period of 1/64 s,
where every scan time and every difference of two is exact in binary, or
scan at chosen times whose differences the test computes the way the program
does; each asserts the equality it relies on.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import pytest

from dbc import cycle_time_s, load_database, signal_range
from dbc.contract import GUARD_STATUS, GuardState, McuMode, Mode, SwitchState
from plc.config import config_from_dict
from plc.program import FIELD_MAX_M, FIELD_RESOLUTION_M
from safety.stopping import protective_length_m
from tests.program_harness import Harness

GRID_S = 1.0 / 64  # a scan period that is exact in binary
FRAME_COUNTER_MODULO = int(signal_range(GUARD_STATUS, "FrameCounter")[1]) + 1
FROZEN = "guard verdict not from new LiDAR frames"
SHORT = "protective field too short"
WARNING_FIELD = "guard_warning_field"


@dataclass
class Guarded(Harness):
    """The guard stand-in sends a Guard_Status every scan (``sends``): state
    ``guard_state``, FrameCounter + ``step`` (wrapping), FieldLength
    ``field_m``. ``at`` scans once at a chosen time."""

    sends: bool = True
    step: int = 1
    field_m: float = 0.8
    guard_state: GuardState = GuardState.CLEAR

    def scan(self, n: int = 1, dt_s: float | None = None):
        out = self.out
        for _ in range(n):
            if self.sends:
                g = self.image.guard
                g.received_s = self.t_s
                g.frame_counter = (g.frame_counter + self.step) % FRAME_COUNTER_MODULO
                g.field_length_m = self.field_m
                g.state = self.guard_state
            out = super().scan(1, dt_s)
        return out

    def at(self, t_s: float):
        self.t_s = t_s
        return self.scan()

    def need(self, speed_mps: float) -> float:
        g = self.config.guard
        return protective_length_m(
            speed_mps, g.reaction_time_s, self.config.stop.decel_mps2, g.margin_m, g.min_length_m
        )


def _guarded(period_s: float | None = None, **kw) -> Guarded:
    sections: dict = {"guard": {"enabled": True}}
    if period_s is not None:
        sections["runtime"] = {"period_s": period_s}
    return Guarded(config=config_from_dict(sections), **kw)


def _has(out, prefix: str) -> bool:
    return any(f.startswith(prefix) for f in out.faults)


# ------------------------------------------------------------ the detection window


def test_the_field_is_judged_against_the_lowest_speed_of_exactly_the_detection_window():
    """The guard's verdict may be as old as the detection chain: two LiDAR
    frame periods, one Guard_Status cycle (the DBC's) and two scans. A field
    sized for standstill covers a machine that was standing up to exactly
    that long ago (the boundary included) and no longer: a speed step at
    t = 0 is judged against standstill until t = window, against the new
    speed 2 ms later."""
    # __init__21, 22, 24, 27 (the window's terms), _guard_speed_16 (the boundary kept)
    h = _guarded(lag_s=0.0)
    g, period = h.config.guard, h.config.runtime.period_s
    window = 2 * g.frame_period_s + cycle_time_s(load_database().get_message_by_name(GUARD_STATUS))
    window += 2 * period
    assert window - window == 0.0 and window > 25 * period
    h.field_m = h.need(0.0)
    assert h.need(0.8) - FIELD_RESOLUTION_M > h.field_m  # not covered at 0.8 m/s
    h.at(0.0)  # standing
    h.stock_drive = (0.8, 0.8)  # driven on the joystick from the next scan (no lag)
    times = [k * period for k in range(1, 27)] + [window]
    for t in times:
        assert not _has(h.at(t), SHORT), (t, h.out.faults)
    assert not _has(h.out, FROZEN)  # the field check was reached
    assert _has(h.at(window + 0.002), SHORT), h.out.faults


# ------------------------------------------------------------ an untrusted verdict


@pytest.mark.parametrize("case", ["frozen", "short"])
def test_a_verdict_that_cannot_be_trusted_stops_and_is_no_warning(case):
    """A verdict from a frozen LiDAR path, or with a field shorter than the
    stopping distance, stops the machine as a violation does: its reason is
    listed, the warning field is not (even when the frame says WARNING)."""
    # _guard_26 (frozen: warning True), _guard_49 (too short: warning True)
    h = _guarded(guard_state=GuardState.WARNING)
    if case == "frozen":
        h.step = 0
        reason = FROZEN
    else:
        h.field_m = 0.5  # below the standstill field (min_length_m 0.8)
        reason = SHORT
    h.scan(60)
    assert _has(h.out, reason), h.out.faults
    assert WARNING_FIELD not in h.out.faults, h.out.faults
    h.step, h.field_m = 1, 0.8  # a good verdict of the same frame: a warning
    h.scan(2)
    assert WARNING_FIELD in h.out.faults and not _has(h.out, reason), h.out.faults


# ------------------------------------------------------------ FieldLength's range


def _speed_needing(h: Guarded, length_m: float) -> float:
    """The body speed whose stopping distance is exactly length_m."""
    lo, hi = 0.0, 20.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if h.need(mid) < length_m else (lo, mid)
    for v in (lo, hi, math.nextafter(hi, math.inf)):
        if h.need(v) == length_m:
            return v
    raise AssertionError(f"no speed needs exactly {length_m} m")


def test_a_need_of_exactly_the_fields_maximum_keeps_the_resolution_tolerance():
    """A stopping distance exactly at FieldLength's maximum is still within
    its range: a report one resolution step short covers it (the saturation
    rule is for needs above the maximum only)."""
    # _field_covers_1 (need >= max taken as beyond the range)
    h = _guarded(lag_s=0.0)
    v = _speed_needing(h, FIELD_MAX_M)
    assert 0.5 * (v + v) == v
    h.stock_drive = (v, v)  # measured, driven in STOCK (the PLC commands nothing)
    h.field_m = FIELD_MAX_M - FIELD_RESOLUTION_M
    h.scan_for(1.0)
    assert not _has(h.out, SHORT), h.out.faults
    h.field_m = FIELD_MAX_M - FIELD_RESOLUTION_M - 0.001
    h.scan()
    assert _has(h.out, SHORT), h.out.faults


def test_above_the_range_a_report_half_a_step_below_the_maximum_is_the_saturated_value():
    """Above its range FieldLength is covered only by the saturated value,
    which a report counts as from half a resolution step below the maximum
    (the rounding to the nearest step) on, and not below."""
    # _field_covers_2 (> at exactly half a step), _field_covers_5 (a third of a step)
    h = _guarded(lag_s=0.0)
    h.stock_drive = (5.0, 5.0)
    assert h.need(5.0) > FIELD_MAX_M
    h.field_m = FIELD_MAX_M - FIELD_RESOLUTION_M / 2
    h.scan_for(1.0)
    assert not _has(h.out, SHORT), h.out.faults
    h.field_m = FIELD_MAX_M - FIELD_RESOLUTION_M / 2 - 1e-6
    h.scan()
    assert _has(h.out, SHORT), h.out.faults


# ------------------------------------------------------------ FrameCounter


def test_a_frame_counter_is_judged_once_per_received_guard_status():
    """An advance is a newly received Guard_Status whose FrameCounter moved
    on: a counter that changes in the image while its receive time stays the
    same (no new frame from the guard) is no new LiDAR frame."""
    # _guard_frozen_2 (the receive time forgotten: every scan judged again)
    h = _guarded(sends=False)
    g = h.image.guard
    g.state, g.field_length_m, g.frame_counter = GuardState.CLEAR, 0.8, 5
    h.scan(30)  # no Guard_Status yet
    g.received_s = h.t_s  # the first one: nothing to advance from
    h.scan()
    for _ in range(5):  # still fresh (guard.timeout_s), never received again
        g.frame_counter += 1
        h.scan()
    assert h.t_s - g.received_s < h.config.guard.timeout_s
    assert _has(h.out, FROZEN), h.out.faults
    g.received_s = h.t_s  # a new Guard_Status, one more frame
    g.frame_counter += 1
    h.scan()
    assert not _has(h.out, FROZEN), h.out.faults


def test_a_counter_that_advanced_exactly_the_frame_timeout_ago_is_still_trusted():
    """FrameCounter must advance at least every guard.frame_timeout_s: a
    verdict whose last advance is exactly that old is trusted, one scan
    older it is not (1/64 s scans, so the ages are exact)."""
    # _guard_frozen_21 (>= timeout)
    h = _guarded(period_s=GRID_S)
    timeout = h.config.guard.frame_timeout_s
    assert (timeout / GRID_S).is_integer()
    h.scan(40)
    advanced_s = h.history[-1][0]  # the last advance
    h.step = 0  # frames keep coming (fresh), the counter stands
    while h.t_s <= advanced_s + timeout:
        h.scan()
        assert not _has(h.out, FROZEN), (h.history[-1][0] - advanced_s, h.out.faults)
    assert h.history[-1][0] - advanced_s == timeout
    h.scan()
    assert _has(h.out, FROZEN), h.out.faults


# ------------------------------------------------------------ the reset request


def test_a_reset_request_expires_only_after_the_confirmation_time_and_says_so():
    """A ResetFault call waits panel_confirm_s for the panel's confirmation:
    still pending at exactly that age (1/64 s scans), expired one scan later
    with the event "reset request expired: no panel confirmation"."""
    # _decide_51 (>= panel_confirm_s), _decide_54 (the event's text)
    config = config_from_dict(
        {"runtime": {"period_s": GRID_S}, "operator": {"panel_confirm_s": 0.5}}
    )
    h = Harness(config=config, panel_confirmation=True)
    h.scan(30)
    h.image.panel.estop = SwitchState.ON
    h.scan(2)
    h.image.panel.estop = SwitchState.OFF
    h.scan(2)
    assert h.mode is Mode.FAULT
    h.press("reset")  # pressed for a scan (the request), released in the next
    assert h.history[-2][1].last_event == "reset requested: confirm at the panel"
    requested = h.program.reset_requested_s
    assert requested == h.history[-2][0]
    while h.t_s <= requested + 0.5:
        h.scan()
        assert h.out.last_event == "", (h.history[-1][0] - requested, h.out.last_event)
    assert h.history[-1][0] - requested == 0.5
    assert h.program.reset_requested_s == requested
    h.scan()
    assert h.out.last_event == "reset request expired: no panel confirmation"
    assert h.program.reset_requested_s is None and h.mode is Mode.FAULT


# ------------------------------------------------------------ the spin-down bound


@dataclass
class Drum(Harness):
    """The measured drum follows its setpoint with ``drum_lag_s``; once the
    PLC's drum setpoint is zero in DISABLING, ``after_zero`` (time since then
    -> rev/s) is what the MCU measures."""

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


def test_a_drum_slowing_too_slowly_faults_only_after_the_standstill_bound_named():
    """Still slowing down, but never at standstill: DISABLING up to exactly
    handoff.standstill_timeout_s after the ramp's end (1/64 s scans), then
    FAULT "no measured standstill within 3 s after the stop ramp (still
    slowing down)"."""
    # _spin_down_fault_10 (>= the bound), _11 / _12 (the reason's text)
    config = config_from_dict(
        {"runtime": {"period_s": GRID_S}, "handoff": {"standstill_timeout_s": 3.0}}
    )
    h = Drum(config=config, after_zero=lambda t: 0.5 - 0.01 * t)
    h.arm_to_auto()
    h.command(0.3, 0.0, drum=True)
    h.scan_for(5.0)
    assert h.mode is Mode.AUTO and h.image.mcu.drum_speed_rps > 2.5
    h.nav_alive = False
    while h.program.zero_since_s is None:
        h.scan()
        assert h.t_s < 60.0, (h.mode, h.out.last_event)
    zero = h.program.zero_since_s
    while h.t_s <= zero + 3.0:
        h.scan()
        assert h.mode is Mode.DISABLING, (h.history[-1][0] - zero, h.out.last_event)
    assert h.history[-1][0] - zero == 3.0
    h.scan()
    assert h.mode is Mode.FAULT
    assert h.program.cause == (
        "no measured standstill within 3 s after the stop ramp (still slowing down)"
    )


# ------------------------------------------------------------ the arm's refusal


def test_an_arm_on_an_unproven_mcu_stream_is_refused_with_the_whole_reason():
    """A stream in sequence for too few frames may be a replayed recording:
    the refusal says how many frames, how many an arm needs, and why."""
    # _arm_refusal_14, 15, 16 (the reason's last line)
    h = Harness()
    h.scan(40)
    h.image.health.mcu_sequence_unproven = True
    h.image.health.mcu_in_sequence_frames = 85
    h.press("arm")
    assert h.mode is Mode.STOCK
    frames = h.config.e2e.arm_sequence_frames
    assert h.out.last_event == (
        "arm refused: MCU status stream in sequence for only 85 frames "
        f"(an arm needs {frames} without a break: a replayed recording is no live MCU)"
    )

"""The PLC's own checks on the guard's verdict: from new LiDAR frames, with a
field long enough for the speed.

Guard_Status can keep coming CLEAR and E2E-valid while the guard's LiDAR
path has stopped (FrameCounter frozen) or while its field is sized for a
lower speed than the machine's. The PLC checks that FrameCounter advances
(a new frame at least every ``guard.frame_timeout_s``, wrapping 4095 -> 0)
and that FieldLength covers the stopping distance
(``safety.stopping.protective_length_m`` with the guard's parameters) at the
larger of its commanded and the measured body speed, within FieldLength's
resolution, and only the saturated value when the need exceeds its range.
Program-level, on the virtual clock: the real TurnerProgram, the guard as the
CAN gateway would have put its frame into the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from dbc import signal_range
from dbc.contract import GUARD_STATUS, GuardState, Mode
from plc.config import config_from_dict
from plc.program import FIELD_MAX_M, FIELD_RESOLUTION_M
from safety.stopping import protective_length_m
from tests.program_harness import Harness

pytestmark = pytest.mark.hazard("H16")

# The DBC's, not the program's: FrameCounter 0..4095, wrapping to 0.
FRAME_COUNTER_MODULO = int(signal_range(GUARD_STATUS, "FrameCounter")[1]) + 1
FROZEN = "guard verdict not from new LiDAR frames"
SHORT = "protective field too short"


@dataclass
class FrameGuard(Harness):
    """The guard stand-in sends a Guard_Status every scan: CLEAR, FrameCounter
    +``step`` (wrapping), FieldLength ``field_m`` or, while None, the length
    the real guard sizes (the larger of commanded and measured speed)."""

    step: int = 1
    field_m: float | None = None

    def scan(self, n: int = 1, dt_s: float | None = None):
        out = self.out
        for _ in range(n):
            g = self.image.guard
            g.received_s = self.t_s
            g.frame_counter = (g.frame_counter + self.step) % FRAME_COUNTER_MODULO
            g.field_length_m = self.field_m if self.field_m is not None else self.need(self.speed())
            out = super().scan(1, dt_s)
        return out

    def speed(self) -> float:
        mcu = self.image.mcu
        measured = 0.5 * (mcu.left_track_speed_mps + mcu.right_track_speed_mps)
        return max(abs(self.out.linear_setpoint_mps), abs(measured))

    def need(self, speed_mps: float) -> float:
        g = self.config.guard
        return protective_length_m(
            speed_mps, g.reaction_time_s, self.config.stop.decel_mps2, g.margin_m, g.min_length_m
        )


def _guard(**kw) -> FrameGuard:
    h = FrameGuard(config=config_from_dict({"guard": {"enabled": True}}), **kw)
    h.image.guard.state = GuardState.CLEAR
    return h


def _cruising(h: FrameGuard, v_mps: float = 0.8) -> None:
    h.arm_to_auto()
    h.command(v_mps)
    h.scan_for(4.0)
    assert h.mode is Mode.AUTO, h.out.last_event


# ---------------------------------------------------------------- FrameCounter


def test_a_frozen_frame_counter_safe_stops_after_the_frame_timeout_not_before():
    """CLEAR and E2E-valid, but the LiDAR frame number stops: AUTO until
    guard.frame_timeout_s after the last advance, SAFE_STOP after, named."""
    h = _guard()
    _cruising(h)
    advanced_s = h.history[-1][0]
    h.step = 0
    timeout = h.config.guard.frame_timeout_s
    while h.t_s <= advanced_s + timeout - 1e-9:
        h.scan()
        assert h.mode is Mode.AUTO, (h.t_s, h.out.last_event)
    h.scan(2)
    assert h.mode is Mode.SAFE_STOP
    assert h.program.cause.startswith(FROZEN)


@pytest.mark.parametrize("after", [0, 2046])
def test_the_counter_wrapping_4095_to_0_is_an_advance(after):
    """Across the wrap the verdict stays trusted: 4095 -> 0 is one frame on,
    4095 -> 2046 the largest forward step (2047) there is; each counts as
    the advance that keeps the verdict trusted for another timeout."""
    h = _guard()
    _cruising(h)
    assert FRAME_COUNTER_MODULO == 4096
    h.image.guard.frame_counter = 4094
    h.scan()  # 4095
    h.step = 0
    h.scan_for(h.config.guard.frame_timeout_s - 0.1)  # 4095 for a while
    h.image.guard.frame_counter = after  # the next frame, across the wrap (+ step 0)
    h.scan()
    h.scan_for(h.config.guard.frame_timeout_s - 0.1)  # 0 since
    assert h.mode is Mode.AUTO, h.out.last_event
    h.scan_for(0.2)
    assert h.mode is Mode.SAFE_STOP  # the wrap was the last advance


def test_a_counter_stepping_back_is_no_advance():
    """Steps in the backward half of the circle (here -1, and exactly half
    the circle) are no new frame; the largest forward step is one."""
    for step, stops in ((FRAME_COUNTER_MODULO - 1, True), (FRAME_COUNTER_MODULO // 2, True)):
        h = _guard()
        _cruising(h)
        h.step = step
        h.scan_for(h.config.guard.frame_timeout_s + 0.05)
        assert (h.mode is Mode.SAFE_STOP) is stops, (step, h.out.last_event)
        assert h.program.cause.startswith(FROZEN)
    h = _guard()
    _cruising(h)
    h.step = FRAME_COUNTER_MODULO // 2 - 1
    h.scan_for(2 * h.config.guard.frame_timeout_s)
    assert h.mode is Mode.AUTO, h.out.last_event


def test_arm_refused_while_the_counter_has_not_advanced():
    """In STOCK a verdict from a frozen LiDAR path refuses the arm, named;
    once frames advance the same arm is accepted."""
    h = _guard(step=0)
    h.scan(60)
    h.press("arm")
    assert h.mode is Mode.STOCK and h.out.last_event.startswith(f"arm refused: {FROZEN}")
    h.step = 1
    h.scan(2)
    h.press("arm")
    assert h.mode is Mode.ARMING


def test_a_guard_restart_after_a_long_gap_needs_a_fresh_advance():
    """An advance before a scan gap (inputs not trusted after it) does not
    count: the guard must show a new frame after the gap."""
    h = _guard()
    h.scan(40)
    gap = 1.5 * h.config.watchdog.max_scan_gap_s
    assert gap + 0.05 < h.config.guard.frame_timeout_s  # the timeout alone would not say it
    h.scan(1, dt_s=gap)  # the last advance, in the last scan before a gap
    h.step = 0
    h.scan(2)  # after the gap (FAULT): inputs from before it are not trusted
    assert any(f.startswith(FROZEN) for f in h.out.faults), h.out.faults


# ---------------------------------------------------------------- FieldLength


def test_a_field_shorter_than_the_stopping_distance_safe_stops():
    """At cruise the field the guard reports is one resolution step short of
    the stopping distance: still covered (its rounding); any shorter: SAFE_STOP."""
    h = _guard()
    _cruising(h)
    need = h.need(0.8)
    h.field_m = need - FIELD_RESOLUTION_M
    h.scan_for(1.0)
    assert h.mode is Mode.AUTO, h.out.last_event
    h.field_m = need - FIELD_RESOLUTION_M - 0.002
    h.scan()
    assert h.mode is Mode.SAFE_STOP
    assert h.program.cause.startswith(SHORT)
    assert f"needs {need:.2f} m" in h.program.cause


@dataclass
class MeasuresNothing(FrameGuard):
    """An MCU that measures the tracks at standstill whatever they are told."""

    dead: bool = False

    def _mcu_reacts(self, dt_s: float) -> None:
        super()._mcu_reacts(dt_s)
        if self.dead:
            self.image.mcu.left_track_speed_mps = self.image.mcu.right_track_speed_mps = 0.0


def test_the_field_must_cover_the_commanded_speed_when_it_is_higher():
    """Cruising at 0.8 m/s the measured speed drops to 0 (and the guard's field
    with it): the commanded speed still needs its field. The field check stops
    the machine after the window, before supervision would (track_time_s)."""
    h = MeasuresNothing(config=config_from_dict({"guard": {"enabled": True}}))
    h.image.guard.state = GuardState.CLEAR
    _cruising(h)
    h.dead, h.field_m = True, h.need(0.0)
    assert h.program.guard_window_s + 0.05 < h.config.supervision.track_time_s
    h.scan_for(h.program.guard_window_s + 0.05)
    assert h.mode is Mode.SAFE_STOP, h.out.last_event
    assert h.program.cause.startswith(SHORT)


def test_the_field_must_cover_the_measured_speed_when_it_is_higher():
    """In STOCK the PLC commands nothing; a machine driven at 0.8 m/s by the
    manufacturer's joystick with a field sized for standstill is flagged
    (and an arm is refused on it anyway: no standstill)."""
    h = _guard(field_m=1.0)
    h.stock_drive = (0.8, 0.8)
    h.scan_for(2.0)
    assert any(f.startswith(SHORT) for f in h.out.faults), h.out.faults
    h.field_m = h.need(0.8)
    h.scan()
    assert not any(f.startswith(SHORT) for f in h.out.faults)


def test_the_field_sized_for_a_speed_just_before_is_accepted_within_the_window():
    """The verdict is from a frame up to guard_window_s old: a speed step is
    judged against the lower speed for that long, then against the new one."""
    h = _guard(lag_s=0.0)
    h.scan(40)
    h.field_m = h.need(0.0)
    h.stock_drive = (0.8, 0.8)  # the measured speed jumps (no lag)
    window = h.program.guard_window_s
    h.scan_for(window - 0.03)
    assert not any(f.startswith(SHORT) for f in h.out.faults)
    h.scan_for(0.06)
    assert any(f.startswith(SHORT) for f in h.out.faults)


def test_a_need_above_the_signal_range_is_covered_only_by_the_saturated_value():
    """FieldLength cannot report more than its maximum: above it only the
    maximum itself covers, one step below does not (measured overspeed)."""
    h = _guard(field_m=FIELD_MAX_M, lag_s=0.0)
    h.stock_drive = (5.0, 5.0)
    assert h.need(5.0) > FIELD_MAX_M
    h.scan_for(1.0)
    assert not any(f.startswith(SHORT) for f in h.out.faults), h.out.faults
    h.field_m = FIELD_MAX_M - FIELD_RESOLUTION_M
    h.scan()
    assert any(f.startswith(SHORT) for f in h.out.faults)


def test_a_need_just_inside_the_range_keeps_the_resolution_tolerance():
    """Below the maximum the ordinary tolerance holds (the saturation rule is
    only for needs above the range)."""
    h = _guard(lag_s=0.0)
    g = h.config.guard
    # the speed whose stopping distance is one resolution step below the maximum
    a = 1.0 / (2 * h.config.stop.decel_mps2)
    c = g.margin_m - (FIELD_MAX_M - FIELD_RESOLUTION_M)
    v = (-g.reaction_time_s + (g.reaction_time_s**2 - 4 * a * c) ** 0.5) / (2 * a)
    h.stock_drive = (v, v)
    h.field_m = FIELD_MAX_M - 2 * FIELD_RESOLUTION_M + 0.001
    h.scan_for(1.0)
    assert not any(f.startswith(SHORT) for f in h.out.faults), h.out.faults


def test_without_the_guard_enabled_nothing_is_checked():
    h = FrameGuard(step=0, field_m=0.0)
    h.arm_to_auto()
    h.command(0.8)
    h.scan_for(2.0)
    assert h.mode is Mode.AUTO

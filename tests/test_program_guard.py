"""The protective field guard as a PLC safety input (Guard_Status, like an OSSD).

Program-level tests on the virtual clock: the real TurnerProgram, with the
guard's verdict as the CAN gateway would have put it into the image. Each of
these fails on the program before the guard input existed (it armed and drove
whatever the guard said).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from dbc.contract import GuardState, Mode
from plc.config import ConfigError, config_from_dict
from tests.program_harness import Harness, guard_sends_frame

pytestmark = pytest.mark.hazard("H16")


@dataclass
class GuardHarness(Harness):
    guard_sends: bool = True

    def scan(self, n: int = 1, dt_s: float | None = None):
        dt = self.config.runtime.period_s if dt_s is None else dt_s
        out = self.out
        for _ in range(n):
            if self.guard_sends:
                guard_sends_frame(self)
            out = super().scan(1, dt)
        return out


def _harness(**kw) -> GuardHarness:
    h = GuardHarness(config=config_from_dict({"guard": {"enabled": True}}), **kw)
    h.image.guard.state = GuardState.CLEAR
    h.image.guard.field_length_m = 1.2
    return h


def _driving(h: GuardHarness, v_mps: float = 0.8, omega_radps: float = 0.0) -> None:
    h.arm_to_auto()
    h.command(v_mps, omega_radps)
    h.scan_for(4.0)
    assert h.mode is Mode.AUTO


def test_arm_refused_without_a_guard_frame():
    h = _harness(guard_sends=False)
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.STOCK
    assert "guard frame lost" in h.out.last_event


def test_protective_field_violated_stops_and_needs_clear_field_and_rearm():
    h = _harness()
    _driving(h)
    h.image.guard.state = GuardState.PROTECTIVE_STOP
    h.image.guard.object_distance_m = 1.1
    h.scan()
    assert h.mode is Mode.SAFE_STOP
    assert "protective field violated" in h.program.cause
    h.scan_for(3.0)
    assert h.mode is Mode.STOCK and not h.out.transmit_drive_command
    # Arm while the field is still violated: refused.
    h.press("arm")
    assert h.mode is Mode.STOCK and "protective field violated" in h.out.last_event
    # The field clears: nothing happens by itself ...
    h.image.guard.state = GuardState.CLEAR
    h.scan_for(1.0)
    assert h.mode is Mode.STOCK
    # ... until the operator arms again.
    h.press("arm")
    assert h.mode is Mode.ARMING


def test_stop_ramp_starts_in_the_scan_that_sees_the_violation():
    h = _harness()
    _driving(h)
    before = h.out.linear_setpoint_mps
    h.image.guard.state = GuardState.PROTECTIVE_STOP
    out = h.scan()
    assert out.mode is Mode.SAFE_STOP
    decel = h.config.stop.decel_mps2
    assert out.linear_setpoint_mps == pytest.approx(before - decel * h.config.runtime.period_s)


def test_guard_frames_lost_stop_within_timeout_and_one_scan():
    h = _harness()
    _driving(h)
    h.guard_sends = False
    period = h.config.runtime.period_s
    scans = 0
    while h.mode is Mode.AUTO:
        h.scan()
        scans += 1
        assert scans < 100
    assert scans * period <= h.config.guard.timeout_s + period + 1e-9
    assert h.program.cause == "guard frame lost or invalid"


@pytest.mark.parametrize("cause", ["e2e", "fault"])
def test_guard_e2e_error_or_guard_fault_stops(cause):
    h = _harness()
    _driving(h)
    if cause == "e2e":
        h.image.health.guard_e2e_error = True
    else:
        h.image.guard.state = GuardState.FAULT
    h.scan()
    assert h.mode is Mode.SAFE_STOP
    assert "guard" in h.program.cause


def test_warning_field_limits_speed_on_the_same_curvature():
    h = _harness()
    _driving(h, 0.8, 0.1)
    h.image.guard.state = GuardState.WARNING
    h.scan_for(3.0)
    out = h.out
    assert out.mode is Mode.AUTO
    slow = h.config.guard.warning_speed_mps
    assert out.linear_setpoint_mps == pytest.approx(slow, abs=1e-6)
    assert out.angular_setpoint_radps / out.linear_setpoint_mps == pytest.approx(0.1 / 0.8)
    assert "guard_warning_field" in out.faults
    h.image.guard.state = GuardState.CLEAR
    h.scan_for(4.0)
    assert h.out.linear_setpoint_mps == pytest.approx(0.8)


def test_warning_does_not_speed_up_a_slow_command():
    h = _harness()
    _driving(h, 0.2)
    h.image.guard.state = GuardState.WARNING
    h.scan_for(1.0)
    assert h.out.linear_setpoint_mps == pytest.approx(0.2)


def test_arming_is_withdrawn_when_the_field_is_violated():
    h = _harness(honest_mcu=False)
    h.scan(40)
    h.press("arm")
    assert h.mode is Mode.ARMING
    h.image.guard.state = GuardState.PROTECTIVE_STOP
    h.scan()
    assert h.mode is Mode.DISABLING


def test_guard_ignored_when_not_enabled():
    h = Harness()
    h.image.guard.state = GuardState.PROTECTIVE_STOP
    h.arm_to_auto()
    h.command(0.5)
    h.scan_for(2.0)
    assert h.mode is Mode.AUTO


@pytest.mark.parametrize(
    ("guard", "key"),
    [
        ({"reaction_time_s": 0.1}, "guard.reaction_time_s"),
        ({"timeout_s": 0.05}, "guard.timeout_s"),
        ({"timeout_s": 0.09}, "outlast guard.timeout_s"),
        ({"warning_speed_mps": 1.5}, "guard.warning_speed_mps"),
        ({"frame_timeout_s": 0.15}, "guard.frame_timeout_s"),
        ({"margin_m": 12.0}, "Guard_Status.FieldLength"),
    ],
)
def test_guard_config_cross_checks(guard, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config_from_dict({"guard": {"enabled": True, **guard}})
    config_from_dict({"guard": guard})  # unused while the guard is off


def test_default_reaction_time_covers_the_chain():
    cfg = config_from_dict({"guard": {"enabled": True}})
    chain = 2 * cfg.guard.frame_period_s + 0.05 + 2 * cfg.runtime.period_s
    assert cfg.guard.reaction_time_s >= chain
    assert math.isfinite(cfg.guard.timeout_s)

"""Safety parameters: the numbers every limit and watchdog is checked against.

They are validated once at start-up (pydantic, strict types, unknown keys
refused) so the scan cycle never meets a negative limit or a NaN.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

from safety.e2e import REPLAY_LOOP_FRAMES, SEQUENCE_MODULO


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


def _finite_positive(**kw):
    return Field(gt=0, allow_inf_nan=False, **kw)


class MotionLimits(Strict):
    """Speed and acceleration limits for one drum state (on or off).

    Deceleration means "speed magnitude decreasing", whatever the direction
    of travel: in reverse it still brakes, it never speeds up.
    """

    max_linear_mps: float = _finite_positive(default=1.0, description="forward body speed")
    max_reverse_mps: float = _finite_positive(default=0.5, description="reverse body speed")
    max_angular_radps: float = _finite_positive(default=0.5, description="yaw rate")
    max_track_speed_mps: float = _finite_positive(default=1.0, description="each track, |v|")
    linear_accel_mps2: float = _finite_positive(default=0.3, description="body speed up")
    linear_decel_mps2: float = _finite_positive(default=0.6, description="body slow down")
    angular_accel_radps2: float = _finite_positive(default=0.5, description="yaw rate up")
    angular_decel_radps2: float = _finite_positive(default=1.0, description="yaw rate down")
    track_accel_mps2: float = _finite_positive(default=0.4, description="each track, |v| up")
    track_decel_mps2: float = _finite_positive(default=0.8, description="each track, |v| down")

    @model_validator(mode="after")
    def _decel_not_weaker_than_accel(self) -> MotionLimits:
        # A machine that can speed up faster than it is allowed to brake cannot
        # always stop within the distance it built up: refuse such a set.
        for axis in ("linear", "angular", "track"):
            accel = getattr(self, f"{axis}_accel_{'radps2' if axis == 'angular' else 'mps2'}")
            decel = getattr(self, f"{axis}_decel_{'radps2' if axis == 'angular' else 'mps2'}")
            if decel < accel:
                unit = "radps2" if axis == "angular" else "mps2"
                raise ValueError(
                    f"{axis}_decel_{unit} ({decel}) is below {axis}_accel_{unit} ({accel})"
                )
        return self


def _drum_on_defaults() -> MotionLimits:
    return MotionLimits(
        max_linear_mps=0.5,
        max_reverse_mps=0.3,
        max_angular_radps=0.3,
        max_track_speed_mps=0.5,
        linear_accel_mps2=0.2,
        linear_decel_mps2=0.5,
        angular_accel_radps2=0.3,
        angular_decel_radps2=0.6,
        track_accel_mps2=0.25,
        track_decel_mps2=0.6,
    )


class Machine(Strict):
    """Geometry: the inverse kinematics' (paper eq. for omega_R, omega_L) and the
    footprint that navigation plans with (what passes under the drum, what the
    machine must not hit)."""

    track_gauge_m: float = _finite_positive(
        default=3.3, description="b: between track centres (the kinematic gauge)"
    )
    sprocket_radius_m: float = _finite_positive(default=0.3, description="r")
    clear_width_m: float = _finite_positive(
        default=3.6, description="width under the drum, between the tracks: what a pass turns"
    )
    outer_width_m: float = _finite_positive(default=4.4, description="over the tracks")
    length_m: float = _finite_positive(default=5.0, description="overall, centred on the drum")
    max_decel_mps2: float = _finite_positive(
        default=1.5, description="m/s^2: the hardest braking the drives can do (physical limit)"
    )

    @model_validator(mode="after")
    def _footprint(self) -> Machine:
        if self.outer_width_m < self.clear_width_m:
            raise ValueError(
                f"outer_width_m ({self.outer_width_m}) is below "
                f"clear_width_m ({self.clear_width_m})"
            )
        return self


class Limits(Strict):
    drum_off: MotionLimits = Field(default_factory=MotionLimits)
    drum_on: MotionLimits = Field(default_factory=_drum_on_defaults)
    drum_speed_rps: float = _finite_positive(default=3.0, description="turning speed")
    max_drum_speed_rps: float = _finite_positive(
        default=3.5, description="the PLC never commands the drum faster"
    )
    drum_accel_rps2: float = _finite_positive(default=1.0, description="drum spin up")
    drum_decel_rps2: float = _finite_positive(default=1.5, description="drum spin down")
    standstill_mps: float = Field(
        default=0.01,
        ge=0,
        allow_inf_nan=False,
        description="m/s: a track (set or measured) at most this fast stands still",
    )
    standstill_drum_rps: float = Field(
        default=0.05,
        ge=0,
        allow_inf_nan=False,
        description="rev/s: a measured drum speed at most this counts as stopped",
    )
    standstill_time_s: float = Field(
        default=0.3,
        ge=0,
        allow_inf_nan=False,
        description="s: measured standstill must last this long before Arm is accepted",
    )
    max_blind_travel_m: float = _finite_positive(
        default=2.0,
        description="m: the farthest the machine may go at its top speed while any watchdog, "
        "supervision, handoff or guard timeout runs, plus its stop ramp: bounds every timeout",
    )

    @model_validator(mode="after")
    def _drum_on_is_tighter(self) -> Limits:
        for name in MotionLimits.model_fields:
            on, off = getattr(self.drum_on, name), getattr(self.drum_off, name)
            if name.startswith("max_") and on > off:
                raise ValueError(f"drum_on.{name} ({on}) exceeds drum_off.{name} ({off})")
        if self.drum_speed_rps > self.max_drum_speed_rps:
            raise ValueError(
                f"drum_speed_rps ({self.drum_speed_rps}) exceeds max_drum_speed_rps "
                f"({self.max_drum_speed_rps})"
            )
        if self.drum_decel_rps2 < self.drum_accel_rps2:
            raise ValueError(
                f"drum_decel_rps2 ({self.drum_decel_rps2}) is below drum_accel_rps2 "
                f"({self.drum_accel_rps2})"
            )
        return self


class Watchdogs(Strict):
    heartbeat_timeout_s: float = _finite_positive(
        default=0.2,
        description="navigation's last whole command must be younger than this "
        "(also ends its command authority)",
    )
    mcu_status_timeout_s: float = _finite_positive(
        default=0.1, description="MCU_Status (20 ms cycle) must arrive within this"
    )
    panel_timeout_s: float = _finite_positive(
        default=0.25, description="IO_Panel (50 ms cycle) must arrive within this"
    )
    max_scan_gap_s: float = _finite_positive(
        default=0.2,
        description="s: one scan gap longer than this is a fault (default: the heartbeat timeout)",
    )


class Supervision(Strict):
    """What the PLC checks on the measured values in MCU_Status."""

    track_band_mps: float = _finite_positive(
        default=0.2, description="m/s: a measured track may differ this much from its setpoint"
    )
    track_time_s: float = _finite_positive(
        default=0.5,
        description="s: a track outside its band this long: SAFE_STOP (FAULT in a stop)",
    )
    drum_band_rps: float = _finite_positive(
        default=1.0, description="rev/s: the measured drum may differ this much from its setpoint"
    )
    drum_time_s: float = _finite_positive(
        default=1.0,
        description="s: the drum outside its band this long: SAFE_STOP (FAULT in a stop)",
    )


class Stop(Strict):
    decel_mps2: float = _finite_positive(
        default=0.8,
        description="m/s^2: every stop ramp (safe stop, disable, fault), body and track level",
    )


class E2E(Strict):
    max_counter_delta: int = Field(
        default=2, ge=1, le=7, description="largest accepted sequence step (1 = no loss)"
    )
    max_consecutive_errors: int = Field(
        default=2, ge=1, description="CRC/length errors in a row that make a stream INVALID"
    )
    sync_counter: int = Field(
        default=REPLAY_LOOP_FRAMES,
        ge=REPLAY_LOOP_FRAMES,
        description="frames in sequence needed before a new or INVALID stream is accepted "
        f"(>= {REPLAY_LOOP_FRAMES}: a replayed loop of up to {REPLAY_LOOP_FRAMES} frames "
        "never passes)",
    )
    max_no_new_or_repeated: int = Field(
        default=1, ge=0, description="repeated frames in a row tolerated before INVALID"
    )
    arm_sequence_frames: int = Field(
        default=SEQUENCE_MODULO,
        ge=REPLAY_LOOP_FRAMES,
        description="an arm needs the MCU_Status stream in sequence for this many frames "
        f"without a break (default {SEQUENCE_MODULO}: a whole turn of counter and extension, "
        "so a replayed loop of fewer frames never arms)",
    )


def is_finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)

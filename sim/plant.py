"""The tracked-vehicle plant: what the machine really does (pure, deterministic).

Each track follows its drive command with a first-order lag, integrated
exactly (exp(-dt/tau)) for a command held over the step. The pose follows
the paper's kinematic model of a differential-drive tracked vehicle,

    x' = v cos(yaw),  y' = v sin(yaw),  yaw' = (vR - vL) / b,  v = (vL + vR) / 2,

integrated as an exact arc with the step's exact mean v and yaw rate, so the
result barely depends on dt. Optional slip: each track's ground speed is
(1 - slip) times its surface speed (the encoders still see the sprocket), and
a yaw-rate slip factor scales the turn down (skid-steer machines turn less
than the kinematic model says). The slip grows with the load: ``drum_slip``
more with the drum at its nominal speed (in proportion to its speed), and
``ground_slip``, set by the caller, for soft ground or a windrow's drag.
``drum_load_left``/``drum_load_right`` add a side's own share under the drum
(in the same proportion): unequal shares pull the machine sideways, as a
windrow denser on one side does. Like slip, the encoders do not see it.
ENU frame: x east, y north, yaw from x counter-clockwise, in (-pi, pi]; the
plant moves in the horizontal plane (on a few per cent of slope the
horizontal speed is cos(slope) = 0.9998 of the ground speed: neglected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PlantParams:
    track_gauge_m: float = 3.3  # b, between track centres (plc.config Machine)
    sprocket_radius_m: float = 0.3  # r (plc.config Machine)
    track_tau_s: float = 0.15  # drive lag per track; 0 = no lag
    drum_tau_s: float = 0.4
    encoder_counts_per_rev: int = 4096
    left_slip: float = 0.0  # longitudinal slip ratio, ground = (1 - slip) * track
    right_slip: float = 0.0
    yaw_slip: float = 0.0  # yaw rate = (1 - yaw_slip) * kinematic yaw rate
    drum_slip: float = 0.0  # extra slip of each track with the drum at nominal_drum_rps
    drum_load_left: float = 0.0  # a further share on one side only (a lopsided windrow)
    drum_load_right: float = 0.0
    nominal_drum_rps: float = 3.0

    def __post_init__(self) -> None:
        for name in ("track_gauge_m", "sprocket_radius_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        for name in ("track_tau_s", "drum_tau_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0")
        for name in (
            "left_slip",
            "right_slip",
            "yaw_slip",
            "drum_slip",
            "drum_load_left",
            "drum_load_right",
        ):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1)")
        if not self.nominal_drum_rps > 0:
            raise ValueError("nominal_drum_rps must be > 0")
        if self.encoder_counts_per_rev < 1:
            raise ValueError("encoder_counts_per_rev must be >= 1")


@dataclass
class PlantState:
    t_s: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    left_mps: float = 0.0  # track surface speed (what the sprocket drives)
    right_mps: float = 0.0
    drum_rps: float = 0.0
    left_sprocket_rev: float = 0.0  # unwrapped sprocket angle, revolutions
    right_sprocket_rev: float = 0.0


@dataclass(frozen=True)
class ImuReading:
    yaw_rate_radps: float
    accel_x_mps2: float  # body x (forward)
    accel_y_mps2: float  # body y (left); centripetal v * yaw rate


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def _lag(value: float, cmd: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """First-order lag over dt with the command held: (end value, mean value)."""
    if tau_s <= 0.0:
        return cmd, cmd
    decay = math.exp(-dt_s / tau_s)
    end = cmd + (value - cmd) * decay
    mean = cmd + (value - cmd) * tau_s * (1.0 - decay) / dt_s
    return end, mean


class Plant:
    def __init__(
        self,
        params: PlantParams | None = None,
        x0_m: float = 0.0,
        y0_m: float = 0.0,
        yaw0_rad: float = 0.0,
    ) -> None:
        self.params = params or PlantParams()
        self.state = PlantState(x_m=x0_m, y_m=y0_m, yaw_rad=wrap_angle(yaw0_rad))
        self._left_cmd = 0.0
        self._right_cmd = 0.0
        self.ground_slip = 0.0  # extra slip of both tracks (soft ground, a windrow): the caller's

    # -- kinematics ---------------------------------------------------------
    def load_slip(self) -> float:
        """Slip both tracks add under load now: the drum's and the ground's."""
        p, s = self.params, self.state
        drum = p.drum_slip * min(1.5, max(0.0, s.drum_rps) / p.nominal_drum_rps)
        return drum + max(0.0, self.ground_slip)

    def body_speeds(self, left_mps: float, right_mps: float) -> tuple[float, float]:
        """(v, yaw rate) over ground for the given track surface speeds."""
        p = self.params
        extra = self.load_slip()
        side = min(1.5, max(0.0, self.state.drum_rps) / p.nominal_drum_rps)
        vl = (1.0 - min(0.9, p.left_slip + extra + p.drum_load_left * side)) * left_mps
        vr = (1.0 - min(0.9, p.right_slip + extra + p.drum_load_right * side)) * right_mps
        return 0.5 * (vl + vr), (1.0 - p.yaw_slip) * (vr - vl) / p.track_gauge_m

    def step(self, left_cmd_mps: float, right_cmd_mps: float, drum_cmd_rps: float, dt_s: float):
        """Advance by dt with the commands held; returns the new state."""
        if not dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        p, s = self.params, self.state
        self._left_cmd, self._right_cmd = left_cmd_mps, right_cmd_mps
        left_end, left_mean = _lag(s.left_mps, left_cmd_mps, p.track_tau_s, dt_s)
        right_end, right_mean = _lag(s.right_mps, right_cmd_mps, p.track_tau_s, dt_s)
        drum_end, _ = _lag(s.drum_rps, drum_cmd_rps, p.drum_tau_s, dt_s)

        # Both track speeds are exponentials, so v and yaw rate are too; their
        # exact means give the exact heading change and a second-order arc.
        v, w = self.body_speeds(left_mean, right_mean)
        dyaw = w * dt_s
        yaw0 = s.yaw_rad
        if abs(dyaw) > 1e-9:
            radius = v / w
            s.x_m += radius * (math.sin(yaw0 + dyaw) - math.sin(yaw0))
            s.y_m -= radius * (math.cos(yaw0 + dyaw) - math.cos(yaw0))
        else:
            s.x_m += v * dt_s * math.cos(yaw0 + 0.5 * dyaw)
            s.y_m += v * dt_s * math.sin(yaw0 + 0.5 * dyaw)
        s.yaw_rad = wrap_angle(yaw0 + dyaw)

        circumference = 2.0 * math.pi * p.sprocket_radius_m
        s.left_sprocket_rev += left_mean * dt_s / circumference
        s.right_sprocket_rev += right_mean * dt_s / circumference
        s.left_mps, s.right_mps, s.drum_rps = left_end, right_end, drum_end
        s.t_s += dt_s
        return s

    # -- sensors ------------------------------------------------------------
    def sprocket_speeds_radps(self) -> tuple[float, float]:
        r = self.params.sprocket_radius_m
        return self.state.left_mps / r, self.state.right_mps / r

    def encoder_counts(self) -> tuple[int, int]:
        """Unwrapped encoder positions in counts (the CAN frame wraps at 65536)."""
        cpr = self.params.encoder_counts_per_rev
        s = self.state
        return math.floor(s.left_sprocket_rev * cpr), math.floor(s.right_sprocket_rev * cpr)

    def imu(self) -> ImuReading:
        """True yaw rate and body accelerations at the current instant."""
        p, s = self.params, self.state
        v, w = self.body_speeds(s.left_mps, s.right_mps)

        def rate(value: float, cmd: float) -> float:
            return 0.0 if p.track_tau_s <= 0.0 else (cmd - value) / p.track_tau_s

        dv, _ = self.body_speeds(
            rate(s.left_mps, self._left_cmd), rate(s.right_mps, self._right_cmd)
        )
        return ImuReading(yaw_rate_radps=w, accel_x_mps2=dv, accel_y_mps2=v * w)

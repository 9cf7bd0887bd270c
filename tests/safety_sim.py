"""Closed-loop simulation of the real PLC program for the safety properties.

The real TurnerProgram runs scan by scan under virtual time. Around it, at
the level of the process image (what the gateways would have decoded), sit
stand-ins for the other nodes, because these tests are about the program's
logic (the CAN and bench tests run the same program against the real MCU
simulator):

- an MCU whose drives lag (first order, ``lag_s``) behind what the PLC
  transmitted, so its measured speeds feed back into MCU_Status; it takes
  REMOTE only on a zero-setpoint request and, when honest, drops it as soon as
  the request is withdrawn or the PLC falls silent;
- a panel (maintenance switch, e-stop and reset button, each with its
  two-bit states), which can fall silent;
- navigation's gateway (accepted whole commands with their stamp, sequence and
  command authority).

Every input of the process image is driven by a ``Segment``: each field of
InputImage (nav, operator, mcu, panel, encoders, health) and the scan time
step, including one scan gap longer than ``watchdog.max_scan_gap_s``.
Configurations are drawn in realistic ranges for a machine of this kind
(tracks up to 1.5 m/s, decelerations 0.2-1.8 m/s^2), so the bounds derived
from them are seconds, not minutes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hypothesis import strategies as st

from dbc.contract import McuMode, Mode, SwitchState
from plc.config import Handoff, Operator, TurnerConfig
from plc.image import InputImage, OutputImage
from plc.program import TurnerProgram
from safety.params import Limits, Machine, MotionLimits, Stop, Supervision, Watchdogs

DT_MAX_S = 0.03  # the longest regular scan step drawn (a gap segment is longer)
SWITCH_STATES = {
    "off": SwitchState.OFF,
    "on": SwitchState.ON,
    "error": SwitchState.ERROR,
    "na": SwitchState.NOT_AVAILABLE,
}
MCU_BEHAVIOURS = (
    "honest",  # REMOTE on a zero request, drops it when withdrawn or silent
    "silent",  # no MCU_Status at all
    "stock",  # never takes remote
    "remote",  # reports REMOTE whatever it is told (a broken or foreign MCU)
    "fault",  # McuMode FAULT
    "estop",  # its e-stop is pressed
    "stockdrive",  # a person drives the stock machine (0.4, 0.5 m/s)
    "stuck",  # the right track keeps its speed
    "faultcode",  # FaultCode 5, otherwise honest
    "notready",  # RemoteReady 0, otherwise honest
    "sticky",  # takes remote honestly, never drops it by itself
    "readymoving",  # a person drives the stock machine, yet RemoteReady 1 (a lying MCU)
)


@dataclass(frozen=True)
class Segment:
    """The inputs of 1..n scans. Buttons act on the segment's first scan (a
    pulse: pressed there, released in the next); the panel's reset button is
    held for the whole segment."""

    scans: int = 1
    dt_s: float = 0.01
    gap: bool = False  # the step before the first scan is longer than max_scan_gap_s
    linear_mps: float = 0.0
    angular_radps: float = 0.0
    drum: bool = False
    commands_arrive: bool = True
    authority: int = 1  # the grant of command authority the gateway reports (0: none)
    arm: bool = False
    disable: bool = False
    reset: bool = False  # the operator's OPC-UA ResetFault
    mcu: str = "honest"
    mcu_e2e_error: bool = False
    panel: str = "off"  # switch: off, on, error, na; or "silent" (no frames)
    panel_estop: str = "off"
    reset_button: bool = False
    panel_e2e_error: bool = False
    bus_error: bool = False
    overrun: bool = False
    foreign: bool = False
    encoder_radps: float = 0.0  # odometry only: must never matter
    # linear_mps and angular_radps are fractions of the drum-off envelope
    # (a plausible command, so the machine drives) instead of m/s and rad/s
    in_envelope: bool = False


HEALTHY = Segment()
ARMING_PREFIX = (Segment(scans=40), Segment(scans=5, arm=True))

_weird = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300])


def _rare(value, weight: int = 9):
    """Mostly the default, sometimes ``value``."""
    return st.sampled_from([type(value)()] * weight + [value])


segments = st.builds(
    Segment,
    scans=st.integers(1, 80),
    dt_s=st.floats(0.002, DT_MAX_S),
    gap=_rare(True, 29),
    linear_mps=st.one_of(st.floats(-2.0, 2.0), _weird),
    angular_radps=st.one_of(st.floats(-1.5, 1.5), _weird),
    drum=st.booleans(),
    commands_arrive=st.sampled_from([True, True, True, False]),
    authority=st.sampled_from([1] * 8 + [0, 2]),
    arm=st.booleans(),
    disable=_rare(True, 3),
    reset=st.booleans(),
    mcu=st.sampled_from(("honest",) * 6 + MCU_BEHAVIOURS[1:]),
    mcu_e2e_error=_rare(True),
    panel=st.sampled_from(["off"] * 6 + ["on", "error", "na", "silent"]),
    panel_estop=st.sampled_from(["off"] * 12 + ["on", "error", "na"]),
    reset_button=_rare(True, 4),
    panel_e2e_error=_rare(True),
    bus_error=_rare(True, 14),
    overrun=_rare(True, 14),
    foreign=_rare(True, 29),
    encoder_radps=st.floats(-10, 10),
)

# Everything well, so the machine drives (drum, reverse, curves) between the
# disturbances; arm pressed now and then to get back to AUTO.
healthy_segments = st.builds(
    Segment,
    scans=st.integers(20, 150),
    dt_s=st.floats(0.005, 0.02),
    linear_mps=st.floats(-1.0, 1.0),
    angular_radps=st.floats(-1.0, 1.0),
    drum=st.booleans(),
    arm=st.booleans(),
    reset=st.booleans(),
    in_envelope=st.just(True),
)


def _limits_set(draw, scale: float = 1.0) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, lo, hi in (
        ("max_linear_mps", 0.3, 1.5),
        ("max_reverse_mps", 0.2, 1.0),
        ("max_angular_radps", 0.2, 1.0),
        ("max_track_speed_mps", 0.5, 1.5),
    ):
        out[name] = draw(st.floats(lo, hi)) * scale
    for axis in ("linear", "angular", "track"):
        unit = "radps2" if axis == "angular" else "mps2"
        accel = draw(st.floats(0.1, 1.0))
        out[f"{axis}_accel_{unit}"] = accel
        out[f"{axis}_decel_{unit}"] = accel * draw(st.floats(1.0, 2.0))
    return out


@st.composite
def configs_and_lags(draw) -> tuple[TurnerConfig, float]:
    """A configuration the PLC accepts at start-up, in the ranges of a real
    machine, and the drives' time constant: at most what the tracking bands
    allow (the README's rule: band >= steepest ramp x lag, plus margin), so
    a healthy machine is not a supervision fault."""
    off = MotionLimits(**_limits_set(draw))
    fraction = draw(st.floats(0.3, 1.0))
    on_fields = {
        k: (v * fraction if k.startswith("max_") else draw(st.floats(0.1, 1.0)))
        for k, v in off.model_dump().items()
    }
    for axis in ("linear", "angular", "track"):
        unit = "radps2" if axis == "angular" else "mps2"
        on_fields[f"{axis}_decel_{unit}"] = on_fields[f"{axis}_accel_{unit}"] * draw(
            st.floats(1.0, 2.0)
        )
    on = MotionLimits(**on_fields)
    # Below the DBC range of MCU_Status.DrumSpeed (5 rev/s) less the widest band
    # drawn below: start-up refuses a drum runaway that could not be measured.
    max_drum = draw(st.floats(1.0, 2.9))
    drum_accel = draw(st.floats(0.5, 3.0))
    drum_decel = drum_accel * draw(st.floats(1.0, 2.0))
    limits = Limits(
        drum_off=off,
        drum_on=on,
        max_drum_speed_rps=max_drum,
        drum_speed_rps=max_drum * draw(st.floats(0.5, 1.0)),
        drum_accel_rps2=drum_accel,
        drum_decel_rps2=drum_decel,
        standstill_mps=draw(st.floats(0.005, 0.05)),
        standstill_time_s=draw(st.floats(0.0, 0.5)),
        # The draws' gentlest stop ramps need long blind distances; the bound
        # itself is tests/test_site_config.py's, the properties here are motion's.
        max_blind_travel_m=100.0,
    )
    decels = [
        getattr(ml, key)
        for ml in (off, on)
        for key in ("track_decel_mps2", "linear_decel_mps2", "track_accel_mps2")
    ]
    stop = max(decels) * draw(st.floats(1.0, 1.5))
    steepest = max(stop, off.track_accel_mps2, on.track_accel_mps2)
    track_band = draw(st.floats(0.15, 0.45))
    drum_band = draw(st.floats(0.3, 2.0))
    lag_s = min(
        draw(st.floats(0.02, 0.3)),
        (track_band - 0.05) / (1.3 * steepest),
        (drum_band - 0.1) / (1.3 * max(drum_accel, drum_decel)),
    )
    config = TurnerConfig(
        limits=limits,
        stop=Stop(decel_mps2=stop),
        machine=Machine(max_decel_mps2=stop * draw(st.floats(1.0, 2.0))),
        supervision=Supervision(
            track_band_mps=track_band,
            track_time_s=draw(st.floats(0.1, 1.0)),
            drum_band_rps=drum_band,
            drum_time_s=draw(st.floats(0.2, 1.5)),
        ),
        watchdog=Watchdogs(
            heartbeat_timeout_s=draw(st.floats(0.05, 0.5)),
            mcu_status_timeout_s=draw(st.floats(0.05, 0.3)),
            panel_timeout_s=draw(st.floats(0.1, 0.5)),
            max_scan_gap_s=draw(st.floats(0.05, 0.2)),
        ),
        handoff=Handoff(
            ack_timeout_s=draw(st.floats(0.1, 2.0)),
            disable_timeout_s=draw(st.floats(0.1, 1.5)),
        ),
        # The properties are about motion: Arm acts as the method's pulse alone
        # (the panel's confirmation is tests/test_program_operator.py's).
        operator=Operator(require_panel_confirmation=False),
    )
    return config, max(lag_s, 0.005)


@dataclass
class LaggedMcu:
    """The MCU and its drives (see the module docstring)."""

    lag_s: float
    mode: McuMode = McuMode.STOCK
    left: float = 0.0
    right: float = 0.0
    drum: float = 0.0

    def step(self, image: InputImage, out: OutputImage, seg: Segment, t: float, dt: float) -> None:
        behaviour = seg.mcu
        mcu = image.mcu
        asked = out.transmit_drive_command and out.remote_request
        if behaviour == "remote":
            self.mode = McuMode.REMOTE
        elif behaviour == "fault":
            self.mode = McuMode.FAULT
        elif (
            behaviour == "stock"
            or self.mode is McuMode.FAULT
            or not asked
            and behaviour != "sticky"
        ):
            self.mode = McuMode.STOCK
        elif (
            asked
            and self.mode is McuMode.STOCK
            and out.left_track_setpoint_mps == 0.0
            and out.right_track_setpoint_mps == 0.0
        ):
            self.mode = McuMode.REMOTE
        if self.mode is McuMode.REMOTE and out.transmit_drive_command:
            target = (out.left_track_setpoint_mps, out.right_track_setpoint_mps)
            drum = out.drum_setpoint_rps
        elif behaviour in ("stockdrive", "readymoving") and self.mode is McuMode.STOCK:
            target, drum = (0.4, 0.5), 0.0
        elif self.mode is McuMode.REMOTE:  # remote without frames: the MCU stops
            target, drum = (0.0, 0.0), 0.0
        else:
            target, drum = (0.0, 0.0), 0.0
        k = 1.0 - math.exp(-dt / self.lag_s) if dt > 0 else 0.0
        self.left += k * (target[0] - self.left)
        if behaviour != "stuck":
            self.right += k * (target[1] - self.right)
        self.drum += k * (drum - self.drum)
        if behaviour == "silent":
            return
        mcu.mode = self.mode
        mcu.estop_active = behaviour == "estop"
        mcu.fault_code = 5 if behaviour == "faultcode" else 0
        mcu.left_track_speed_mps, mcu.right_track_speed_mps = self.left, self.right
        mcu.drum_speed_rps = self.drum
        mcu.remote_ready = behaviour == "readymoving" or (
            max(abs(self.left), abs(self.right), self.drum) < 0.005
            and behaviour not in ("estop", "fault", "faultcode", "stockdrive", "notready")
        )
        mcu.received_s = t


@dataclass
class Scan:
    """One scan: the time, the step before it, the image it saw (a copy of
    the fields the checks need), and what the program did."""

    t_s: float
    dt_s: float  # time since the previous scan (0 for the first)
    seg: Segment
    first: bool  # the segment's first scan (buttons pressed)
    out: OutputImage
    nav_accepted_s: float | None
    nav_authority: int
    nav_linear: float
    nav_angular: float
    mcu_mode: McuMode
    mcu_received_s: float | None
    mcu_estop: bool
    mcu_fault_code: int
    mcu_remote_ready: bool
    measured: tuple[float, float, float]  # left, right, drum
    panel_received_s: float | None
    panel_switch: SwitchState
    panel_estop: SwitchState
    panel_reset: bool
    arm_level: bool
    operator_reset: bool


@dataclass
class Run:
    config: TurnerConfig
    scans: list[Scan] = field(default_factory=list)


def simulate(
    config: TurnerConfig,
    plan: list[Segment] | tuple[Segment, ...],
    lag_s: float = 0.15,
    prefix: tuple[Segment, ...] = ARMING_PREFIX,
) -> Run:
    """Feed the real program the plan, scan by scan; the MCU model reacts."""
    program = TurnerProgram(config)
    image = InputImage()
    mcu = LaggedMcu(lag_s)
    image.mcu.mode = McuMode.STOCK
    out = OutputImage()
    t, last_t = 0.0, None
    sequence = 0
    run = Run(config)
    for seg in (*prefix, *plan):
        for i in range(seg.scans):
            first = i == 0
            step = seg.dt_s
            if seg.gap and first:
                step = config.watchdog.max_scan_gap_s * 1.5
            if last_t is not None:
                t = last_t + step
            nav = image.nav
            nav.linear_mps, nav.angular_radps = seg.linear_mps, seg.angular_radps
            if seg.in_envelope:
                env = config.limits.drum_off
                reach = env.max_linear_mps if seg.linear_mps >= 0 else env.max_reverse_mps
                nav.linear_mps = seg.linear_mps * reach
                nav.angular_radps = seg.angular_radps * env.max_angular_radps
            nav.drum_request = seg.drum
            if seg.authority != nav.authority:  # a new grant restarts the sequence
                sequence = 0
            nav.authority = seg.authority
            if seg.commands_arrive and seg.authority:
                sequence += 1
                nav.sequence, nav.accepted_s = sequence, t
            op = image.operator
            op.arm, op.disable, op.reset = (
                seg.arm and first,
                seg.disable and first,
                seg.reset and first,
            )
            health = image.health
            health.can_bus_error = seg.bus_error
            health.mcu_e2e_error = seg.mcu_e2e_error
            health.panel_e2e_error = seg.panel_e2e_error
            health.runtime_overrun_fault = seg.overrun
            health.foreign_sender = seg.foreign and first
            mcu.step(image, out, seg, t, 0.0 if last_t is None else t - last_t)
            panel = image.panel
            if seg.panel != "silent":
                panel.received_s = t
                panel.maintenance_switch = SWITCH_STATES[seg.panel]
                panel.estop = SWITCH_STATES[seg.panel_estop]
                panel.reset_button = seg.reset_button
            enc = image.encoders
            enc.left_sprocket_radps = enc.right_sprocket_radps = seg.encoder_radps
            enc.received_s = t
            out = program.scan(image, t)
            run.scans.append(
                Scan(
                    t_s=t,
                    dt_s=0.0 if last_t is None else t - last_t,
                    seg=seg,
                    first=first,
                    out=out,
                    nav_accepted_s=nav.accepted_s,
                    nav_authority=nav.authority,
                    nav_linear=nav.linear_mps,
                    nav_angular=nav.angular_radps,
                    mcu_mode=image.mcu.mode,
                    mcu_received_s=image.mcu.received_s,
                    mcu_estop=image.mcu.estop_active,
                    mcu_fault_code=image.mcu.fault_code,
                    mcu_remote_ready=image.mcu.remote_ready,
                    measured=(
                        image.mcu.left_track_speed_mps,
                        image.mcu.right_track_speed_mps,
                        image.mcu.drum_speed_rps,
                    ),
                    panel_received_s=panel.received_s,
                    panel_switch=panel.maintenance_switch,
                    panel_estop=panel.estop,
                    panel_reset=panel.reset_button,
                    arm_level=op.arm,
                    operator_reset=op.reset,
                )
            )
            last_t = t
    return run


def ramp_s(config: TurnerConfig, speed_mps: float) -> float:
    """Time of the stop ramp from ``speed_mps`` at stop.decel_mps2."""
    return abs(speed_mps) / config.stop.decel_mps2


def fault_grace_s(config: TurnerConfig) -> float:
    """The longest a FAULT may transmit: the ramp from the speed limit plus
    the MCU's time to confirm stock (the README's mode table)."""
    return (
        ramp_s(config, config.limits.drum_off.max_track_speed_mps)
        + config.handoff.disable_timeout_s
    )


MODES_THAT_MOVE = (Mode.AUTO, Mode.SAFE_STOP, Mode.DISABLING, Mode.FAULT)

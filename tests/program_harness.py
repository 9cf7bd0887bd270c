"""Drive the PLC program scan by scan with plain input images and virtual time.

Not a mock of the program: the real TurnerProgram runs. The MCU and the
panel are stand-ins at the level of the process image (what the CAN gateway
would have decoded), because these tests are about the program's logic; the
CAN and bench tests run the same program against the real MCU simulator.
The MCU stand-in reports measured speeds: in REMOTE each track follows the
transmitted setpoint with a first-order lag (the drive), in STOCK it follows
``stock_drive`` (a person on the manufacturer's joystick); ``stuck`` freezes
a track at its speed.

The tests on this harness are about the mode machine, the limits and the
supervision, and press Arm and ResetFault as the method's pulse alone: unless a
test gives the ``[operator]`` section itself (or ``panel_confirmation=True``),
the harness turns the panel's confirmation off (the site default is on; the
confirmation's own tests are in tests/test_program_operator.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from dbc import signal_range
from dbc.contract import GUARD_STATUS, McuMode, Mode, SwitchState
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage
from plc.program import TurnerProgram
from safety.stopping import protective_length_m


@dataclass
class Harness:
    config: TurnerConfig = field(default_factory=TurnerConfig)
    t_s: float = 0.0
    honest_mcu: bool = True  # acknowledge a zero-setpoint request, drop remote when withdrawn
    mcu_sends: bool = True
    panel_sends: bool = True
    nav_alive: bool = True
    lag_s: float = 0.15  # the drives' time constant
    stock_drive: tuple[float, float] = (0.0, 0.0)  # (left, right) m/s driven in STOCK
    stuck: str = ""  # "left" or "right": that track keeps its speed whatever it is told
    authority: int = 1  # the grant of command authority navigation's commands come from
    panel_confirmation: bool = False  # True: the config's operator section as it is

    def __post_init__(self) -> None:
        if not self.panel_confirmation and "operator" not in self.config.model_fields_set:
            operator = self.config.operator.model_copy(update={"require_panel_confirmation": False})
            self.config = self.config.model_copy(update={"operator": operator})
        self.program = TurnerProgram(self.config)
        self.image = InputImage()
        self.image.panel.maintenance_switch = SwitchState.OFF
        self.image.panel.estop = SwitchState.OFF
        self.image.mcu.mode = McuMode.STOCK
        self.image.mcu.remote_ready = True
        self.out = OutputImage()
        self.history: list[tuple[float, OutputImage]] = []

    @property
    def mode(self) -> Mode:
        return self.out.mode

    def command(self, linear_mps: float = 0.0, angular_radps: float = 0.0, drum: bool = False):
        nav = self.image.nav
        nav.linear_mps, nav.angular_radps, nav.drum_request = linear_mps, angular_radps, drum

    def scan(self, n: int = 1, dt_s: float | None = None) -> OutputImage:
        dt_s = self.config.runtime.period_s if dt_s is None else dt_s
        for _ in range(n):
            self._mcu_reacts(dt_s)
            if self.nav_alive:  # navigation's gateway accepted a new whole command
                nav = self.image.nav
                nav.sequence += 1
                nav.accepted_s = self.t_s
                nav.authority = self.authority
            if self.panel_sends:
                self.image.panel.received_s = self.t_s
            self.out = self.program.scan(self.image, self.t_s)
            self.history.append((self.t_s, self.out))
            self.image.operator.arm = self.image.operator.disable = False
            self.image.operator.reset = False
            self.t_s += dt_s
        return self.out

    def scan_for(self, duration_s: float) -> OutputImage:
        return self.scan(int(round(duration_s / self.config.runtime.period_s)))

    def press(self, button: str) -> OutputImage:
        """Press for one scan; released in the next (a reset acts on the release)."""
        setattr(self.image.operator, button, True)
        out = self.scan()
        return self.scan() if button == "reset" else out

    def _mcu_reacts(self, dt_s: float) -> None:
        if not self.mcu_sends:
            return
        mcu, out = self.image.mcu, self.out
        if mcu.mode is McuMode.REMOTE and out.transmit_drive_command:
            target = (out.left_track_setpoint_mps, out.right_track_setpoint_mps)
            drum = out.drum_setpoint_rps
        elif mcu.mode is McuMode.REMOTE:
            target, drum = (mcu.left_track_speed_mps, mcu.right_track_speed_mps), 0.0
        else:
            target, drum = self.stock_drive, 0.0
        k = 1.0 - math.exp(-dt_s / self.lag_s) if self.lag_s > 0 else 1.0
        left, right = mcu.left_track_speed_mps, mcu.right_track_speed_mps
        if self.stuck != "left":
            left += k * (target[0] - left)
        if self.stuck != "right":
            right += k * (target[1] - right)
        mcu.left_track_speed_mps, mcu.right_track_speed_mps = left, right
        mcu.drum_speed_rps += k * (drum - mcu.drum_speed_rps)
        if self.honest_mcu:
            if not out.transmit_drive_command or not out.remote_request:
                mcu.mode = McuMode.STOCK
            elif (
                mcu.mode is McuMode.STOCK
                and out.left_track_setpoint_mps == 0.0
                and out.right_track_setpoint_mps == 0.0
            ):
                mcu.mode = McuMode.REMOTE
        mcu.received_s = self.t_s

    def arm_to_auto(self) -> OutputImage:
        self.scan(40)  # commands arriving, statuses fresh, standstill held
        self.press("arm")
        assert self.mode is Mode.ARMING, self.out.last_event
        self.scan(3)
        assert self.mode is Mode.AUTO, self.history[-3:]
        return self.out


def guard_sends_frame(h: Harness) -> None:
    """The guard stand-in's Guard_Status of this scan, as a working guard
    sends it: from a new LiDAR frame (FrameCounter advanced, wrapping) with a
    field at least as long as the stopping distance at the larger of the
    commanded (the PLC's setpoint on the bus) and the measured body speed."""
    guard, mcu, g = h.image.guard, h.image.mcu, h.config.guard
    guard.received_s = h.t_s
    modulo = int(signal_range(GUARD_STATUS, "FrameCounter")[1]) + 1  # the DBC's wrap
    guard.frame_counter = (guard.frame_counter + 1) % modulo
    measured = 0.5 * (mcu.left_track_speed_mps + mcu.right_track_speed_mps)
    speed = max(abs(h.out.linear_setpoint_mps), abs(measured))
    need = protective_length_m(
        speed, g.reaction_time_s, h.config.stop.decel_mps2, g.margin_m, g.min_length_m
    )
    guard.field_length_m = max(guard.field_length_m, need)

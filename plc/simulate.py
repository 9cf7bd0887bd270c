"""`turner plc --simulate`: the PLC program under a virtual clock, no bus.

A scripted navigation input and a plain-data stand-in for the MCU (it
acknowledges a zero-setpoint remote request and lets the actual speeds
follow the setpoints with a first-order lag) drive the real program through
arming, driving, the drum, navigation freezing (no new command), re-arming and a clean disable.
It prints a readable trace of what the PLC commanded. This is a demo of the
program alone; the bench runs the same program against the MCU simulator
over CAN.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

from dbc.contract import McuMode, Mode, SwitchState
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage
from plc.program import TurnerProgram


@dataclass(frozen=True)
class ScriptStep:
    t_s: float
    linear_mps: float = 0.0
    angular_radps: float = 0.0
    drum: bool = False
    nav_alive: bool = True  # navigation's commands keep arriving
    arm: bool = False
    disable: bool = False
    note: str = ""


SCRIPT = [
    ScriptStep(0.0, note="navigation alive, PLC in STOCK"),
    ScriptStep(0.5, arm=True, note="operator arms"),
    ScriptStep(1.0, 0.8, 0.0, note="straight ahead at 0.8 m/s"),
    ScriptStep(4.0, 0.8, 0.3, note="left curve (0.3 rad/s)"),
    ScriptStep(6.0, 0.8, 0.0, True, note="drum requested: speed falls to the drum-on limit"),
    ScriptStep(10.0, 0.5, 0.0, True, nav_alive=False, note="navigation freezes"),
    ScriptStep(13.0, note="navigation back (PLC stays stopped until re-armed)"),
    ScriptStep(13.5, arm=True, note="operator re-arms"),
    ScriptStep(14.0, -0.3, 0.0, note="reverse at 0.3 m/s"),
    ScriptStep(16.0, -0.3, 0.0, disable=True, note="operator disables: clean disable"),
    ScriptStep(19.0, note="end"),
]


class PlainMcu:
    """The MCU's handoff rules as plain data (the real simulator is sim/mcu.py)."""

    def __init__(self, lag_s: float = 0.15) -> None:
        self.mode = McuMode.STOCK
        self.left = self.right = self.drum = 0.0
        self.lag_s = lag_s

    def step(self, out: OutputImage, dt_s: float) -> None:
        if not out.transmit_drive_command or not out.remote_request:
            self.mode = McuMode.STOCK
        elif (
            self.mode is McuMode.STOCK
            and out.left_track_setpoint_mps == 0.0
            and (out.right_track_setpoint_mps == 0.0)
        ):
            self.mode = McuMode.REMOTE
        remote = self.mode is McuMode.REMOTE
        k = 1.0 - math.exp(-dt_s / self.lag_s)
        self.left += k * ((out.left_track_setpoint_mps if remote else 0.0) - self.left)
        self.right += k * ((out.right_track_setpoint_mps if remote else 0.0) - self.right)
        self.drum += k * ((out.drum_setpoint_rps if remote else 0.0) - self.drum)


PANEL_PRESS_S = 0.2


def run_simulation(
    config: TurnerConfig | None = None, end_s: float = 19.0
) -> Iterator[tuple[float, ScriptStep, OutputImage, PlainMcu]]:
    """Yield (time, active script step, output, MCU) for every scan."""
    config = config or TurnerConfig()
    period = config.runtime.period_s
    program = TurnerProgram(config)
    mcu = PlainMcu()
    image = InputImage()
    image.panel.maintenance_switch = SwitchState.OFF
    image.panel.estop = SwitchState.OFF
    out = OutputImage()
    for k in range(int(round(end_s / period)) + 1):
        t = k * period
        step = next(s for s in reversed(SCRIPT) if s.t_s <= t + 1e-9)
        fresh_step = abs(step.t_s - t) < period / 2
        if step.nav_alive and k % 2 == 0:  # the gateway accepts a command at 50 Hz
            image.nav.sequence += 1
            image.nav.accepted_s = t
            image.nav.authority = 1
        image.nav.linear_mps, image.nav.angular_radps = step.linear_mps, step.angular_radps
        image.nav.drum_request = step.drum
        image.operator.arm = step.arm and fresh_step
        image.operator.disable = step.disable and fresh_step
        # The operator confirms an arm at the panel as a person would: the reset
        # button held for PANEL_PRESS_S after the call, then released.
        image.panel.reset_button = (
            step.arm
            and config.operator.require_panel_confirmation
            and period / 2 < t - step.t_s <= PANEL_PRESS_S
        )
        image.panel.received_s = t
        if k % 2 == 0:  # MCU_Status every 20 ms
            mcu.step(out, 2 * period)
            image.mcu.mode = mcu.mode
            image.mcu.left_track_speed_mps, image.mcu.right_track_speed_mps = mcu.left, mcu.right
            image.mcu.drum_speed_rps = mcu.drum
            # A real MCU is ready for remote at standstill, without fault or e-stop.
            image.mcu.remote_ready = max(abs(mcu.left), abs(mcu.right)) <= 0.01
            image.mcu.received_s = t
        out = program.scan(image, t)
        yield t, step, out, mcu


def print_trace(config: TurnerConfig | None = None, every_s: float = 0.5) -> int:
    print(
        f"{'t/s':>6} {'mode':<12}{'tx':>3} {'req':>4} {'V m/s':>7} {'w rad/s':>8} "
        f"{'left':>7} {'right':>7} {'drum':>6}  {'MCU':<7} event"
    )
    last_note = None
    last_mode = None
    next_print = 0.0
    for t, step, out, mcu in run_simulation(config):
        if step.note != last_note:
            print(f"{t:6.2f} -- script: {step.note}")
            last_note = step.note
        if out.mode is not last_mode or out.last_event or t >= next_print - 1e-9:
            print(
                f"{t:6.2f} {out.mode.name:<12}{'Y' if out.transmit_drive_command else '-':>3} "
                f"{'Y' if out.remote_request else '-':>4} {out.linear_setpoint_mps:7.3f} "
                f"{out.angular_setpoint_radps:8.3f} {out.left_track_setpoint_mps:7.3f} "
                f"{out.right_track_setpoint_mps:7.3f} {out.drum_setpoint_rps:6.2f}  "
                f"{mcu.mode.name:<7} {out.last_event}"
            )
            last_mode = out.mode
            if t >= next_print - 1e-9:
                next_print += every_s
    return 0 if last_mode is Mode.STOCK else 1

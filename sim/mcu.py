"""The manufacturer's control unit (MCU) as the bench simulates it: the
independent second safety layer behind the PLC.

Logic only: frames go in through ``on_frame(msg, now_s)``, due frames come
out of ``tick(now_s)``, and time is whatever the caller says, so the same
class runs on a real-time loop (sim/mcu_sim.py) or under a virtual clock
in tests. It owns the tracked-vehicle plant and advances it to ``now_s``.

Strict by design, as a machine builder would make it:

* STOCK at start; the drives follow nothing from the PLC. The stock machine
  is driven by a person on the manufacturer's controls: the console's
  ``stock-drive LEFT_MPS RIGHT_MPS`` (0 0 lets go), within the MCU's limits.
* RemoteReady as a real MCU reports it: no e-stop, no fault, the drives at
  standstill and nobody on the stock controls. FaultCode is the latched
  manufacturer code (console ``fault N``).
* REMOTE only after a valid PLC_DriveCommand (DLC 8, E2E OK) with
  RemoteRequest=1 and every setpoint zero, no e-stop and no MCU fault. A
  request with non-zero setpoints is refused and counted.
* In REMOTE the setpoints are followed, clipped to the MCU's own speed limits
  and rate-limited by its own acceleration limit.
* Back to STOCK at once, drives commanded to 0 (the plant's lag brakes), when
  RemoteRequest=0, no valid PLC frame for ``plc_timeout_s``, ``max_e2e_errors``
  E2E errors in a row (frozen counter, bad CRC, wrong DLC, counter jump), or
  e-stop. Leaving STOCK again needs a fresh zero-setpoint request.
* ``stuck-track left|right`` (fault injection): that drive stops following
  its command and keeps the speed it has (a hung drive controller);
  ``stuck-track off`` repairs it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import can
import cantools
import numpy as np

from dbc import cycle_time_s, e2e_profile, load_database
from dbc.contract import (
    DRIVE_COMMAND,
    IMU_MOTION,
    IO_PANEL,
    MCU_ENCODERS,
    MCU_STATUS,
    McuMode,
    SwitchState,
)
from safety.e2e import ACCEPTED, E2EReceiver, E2ESender, E2EState, E2EStatus, protect
from safety.params import Machine
from sim.plant import Plant, PlantParams


def protected(msg: cantools.database.can.Message) -> dict:
    """The E2E profile (data_id, length, ext_bit) of a message the MCU must check or protect."""
    profile = e2e_profile(msg)
    if profile is None:
        raise ValueError(f"{msg.name} is not E2E-protected in the DBC")
    return profile


def protected_id(msg: cantools.database.can.Message) -> int:
    """The E2E data ID of a message the MCU must check or protect."""
    return int(protected(msg)["data_id"])


@dataclass(frozen=True)
class McuParams:
    """The MCU's own limits and timeouts: independent of the PLC's."""

    max_track_speed_mps: float = 1.2
    max_drum_speed_rps: float = 3.5
    track_accel_mps2: float = 1.0  # rate limit on the drive command in REMOTE
    drum_accel_rps2: float = 2.0
    plc_timeout_s: float = 0.1
    max_e2e_errors: int = 2  # E2E errors in a row that drop REMOTE
    max_counter_delta: int = 2
    sync_counter: int = 15  # in-sequence PLC frames before they are accepted (E2E SM)
    standstill_mps: float = 0.01  # RemoteReady needs both drives at most this fast
    zero_tolerance: float = 0.005  # |setpoint| below this counts as zero
    gyro_noise_radps: float = 0.0005  # IMU noise (standard deviation)
    accel_noise_mps2: float = 0.005
    send_imu: bool = True  # off when a separate sensor simulator sends IMU_Motion

    def __post_init__(self) -> None:
        for name in (
            "max_track_speed_mps",
            "max_drum_speed_rps",
            "track_accel_mps2",
            "drum_accel_rps2",
            "plc_timeout_s",
            "zero_tolerance",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0")
        for name in ("gyro_noise_radps", "accel_noise_mps2"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0")
        if self.max_e2e_errors < 1:
            raise ValueError("max_e2e_errors must be >= 1")
        if not 1 <= self.max_counter_delta <= 14:
            raise ValueError("max_counter_delta must be in 1..14")


@dataclass
class Injection:
    """Fault injection on what the MCU sends (the PLC's side must catch it)."""

    silent: bool = False  # send nothing at all
    freeze_counter: bool = False  # MCU_Status alive counter stops
    bad_crc: bool = False  # MCU_Status CRC inverted
    wrong_dlc: bool = False  # MCU_Status sent with 7 bytes
    stuck_track: str = ""  # "left" / "right": that drive keeps its speed, ignores commands


@dataclass
class _Cyclic:
    name: str
    frame_id: int
    period_s: float
    next_due_s: float


def _clip(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


def _toward(current: float, target: float, max_step: float) -> float:
    return current + _clip(target - current, -max_step, max_step)


@dataclass
class McuSimulator:
    params: McuParams = field(default_factory=McuParams)
    plant: Plant = field(default_factory=Plant)
    plant_dt_s: float = 0.005
    start_s: float = 0.0
    seed: int = 0
    db: cantools.database.can.Database | None = None

    def __post_init__(self) -> None:
        if not self.plant_dt_s > 0:
            raise ValueError("plant_dt_s must be > 0")
        if self.db is None:
            self.db = load_database()
        self._drive = self.db.get_message_by_name(DRIVE_COMMAND)
        self._status = self.db.get_message_by_name(MCU_STATUS)
        self._encoders = self.db.get_message_by_name(MCU_ENCODERS)
        self._imu = self.db.get_message_by_name(IMU_MOTION)
        self._panel = self.db.get_message_by_name(IO_PANEL)
        p = self.params
        sm = {
            "max_counter_delta": p.max_counter_delta,
            "sync_counter": p.sync_counter,
            "max_consecutive_errors": p.max_e2e_errors,
        }
        self._drive_rx = E2EReceiver(**protected(self._drive), **sm)
        self._panel_rx = E2EReceiver(**protected(self._panel), **sm)
        status = protected(self._status)
        self._status_tx = E2ESender(status["data_id"], status["ext_bit"])
        self._status_data_id = status["data_id"]
        self._known_ids = frozenset(m.frame_id for m in self.db.messages)
        self._cyclic = [
            _Cyclic(m.name, m.frame_id, cycle_time_s(m), self.start_s)
            for m in (self._status, self._encoders, self._imu)
            if m is not self._imu or p.send_imu
        ]
        self._rng = np.random.default_rng(self.seed)
        self.inject = Injection()
        self.mode = McuMode.STOCK
        self.fault_code = 0
        self.panel_estop = False  # from IO_Panel: anything but OFF is pressed
        self.console_estop = False  # from stdin `estop on`
        self._panel_reset = False
        self.last_valid_command_s: float | None = None
        self.left_target_mps = self.right_target_mps = self.drum_target_rps = 0.0
        self.left_cmd_mps = self.right_cmd_mps = self.drum_cmd_rps = 0.0
        self.stock_left_mps = self.stock_right_mps = 0.0  # the stock controls' command
        self._plant_t_s = self.start_s
        self._imu_counter = 0
        self.counters: dict[str, int] = {
            "drive_frames": 0,
            "drive_ok": 0,
            "refused_nonzero": 0,
            "refused_estop": 0,
            "refused_fault": 0,
            "refused_not_ready": 0,
            "timeouts": 0,
            "panel_frames": 0,
            "panel_ok": 0,
            "unknown_ids": 0,
        }
        for status in E2EStatus:
            if status not in ACCEPTED:
                self.counters[f"drive_{status.value}"] = 0
                self.counters[f"panel_{status.value}"] = 0
        self._last_refusal = ""
        self.events: list[tuple[float, str]] = []  # (time, text): mode changes and refusals

    # -- state ---------------------------------------------------------------
    @property
    def estop_active(self) -> bool:
        return self.panel_estop or self.console_estop

    @property
    def stock_driven(self) -> bool:
        return self.stock_left_mps != 0.0 or self.stock_right_mps != 0.0

    @property
    def remote_ready(self) -> bool:
        """A real MCU's readiness: no e-stop, no fault, drives still, controls released."""
        s, eps = self.plant.state, self.params.standstill_mps
        return (
            not self.estop_active
            and self.mode is not McuMode.FAULT
            and self.fault_code == 0
            and not self.stock_driven
            and abs(s.left_mps) <= eps
            and abs(s.right_mps) <= eps
        )

    def _event(self, now_s: float, text: str) -> None:
        self.events.append((now_s, text))

    def _to_stock(self, now_s: float, reason: str) -> None:
        if self.mode is McuMode.REMOTE:
            self._event(now_s, f"MODE STOCK ({reason})")
            self.mode = McuMode.STOCK
        self._stop_drives()

    def _stop_drives(self) -> None:
        self.left_target_mps = self.right_target_mps = self.drum_target_rps = 0.0
        stuck = self.inject.stuck_track
        if stuck != "left":
            self.left_cmd_mps = 0.0
        if stuck != "right":
            self.right_cmd_mps = 0.0
        self.drum_cmd_rps = 0.0

    # -- plant ---------------------------------------------------------------
    def _advance(self, now_s: float) -> None:
        """Integrate the plant in fixed steps up to now (a remainder waits)."""
        p, dt = self.params, self.plant_dt_s
        stuck = self.inject.stuck_track
        while self._plant_t_s + dt <= now_s + 1e-12:
            track_step = p.track_accel_mps2 * dt
            if self.mode is McuMode.REMOTE:
                left, right = self.left_target_mps, self.right_target_mps
                self.drum_cmd_rps = _toward(
                    self.drum_cmd_rps, self.drum_target_rps, p.drum_accel_rps2 * dt
                )
            elif self.mode is McuMode.STOCK and not self.estop_active:
                left, right = self.stock_left_mps, self.stock_right_mps
                self.drum_cmd_rps = 0.0
            else:
                left = right = 0.0
                self._stop_drives()
            if stuck != "left":
                self.left_cmd_mps = _toward(self.left_cmd_mps, left, track_step)
            if stuck != "right":
                self.right_cmd_mps = _toward(self.right_cmd_mps, right, track_step)
            self.plant.step(self.left_cmd_mps, self.right_cmd_mps, self.drum_cmd_rps, dt)
            self._plant_t_s += dt

    # -- input ---------------------------------------------------------------
    def on_frame(self, msg: can.Message, now_s: float) -> None:
        """Take one received frame at time ``now_s``."""
        self._advance(now_s)
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.counters["unknown_ids"] += 1
        elif msg.arbitration_id == self._drive.frame_id:
            self._on_drive_command(msg, now_s)
        elif msg.arbitration_id == self._panel.frame_id:
            self._on_panel(msg, now_s)
        elif msg.arbitration_id not in self._known_ids:  # other nodes' frames are ignored
            self.counters["unknown_ids"] += 1

    def _on_drive_command(self, msg: can.Message, now_s: float) -> None:
        p = self.params
        self.counters["drive_frames"] += 1
        data = bytes(msg.data)[: msg.dlc]
        status = self._drive_rx.check(data)
        if status not in ACCEPTED:
            self.counters[f"drive_{status.value}"] += 1
            if self._drive_rx.state is E2EState.INVALID:
                self._to_stock(now_s, f"E2E {status.value}")
            return
        self.counters["drive_ok"] += 1
        self.last_valid_command_s = now_s
        sig = self._drive.decode(data, decode_choices=False)
        request = int(sig["RemoteRequest"]) == 1
        left, right = float(sig["LeftTrackSetpoint"]), float(sig["RightTrackSetpoint"])
        drum = float(sig["DrumSetpoint"])
        if self.mode is McuMode.REMOTE:
            if not request:
                self._to_stock(now_s, "remote request withdrawn")
                return
            vmax, dmax = p.max_track_speed_mps, p.max_drum_speed_rps
            self.left_target_mps = _clip(left, -vmax, vmax)
            self.right_target_mps = _clip(right, -vmax, vmax)
            self.drum_target_rps = _clip(drum, 0.0, dmax)
        elif self.mode is McuMode.STOCK and request:
            if self.estop_active:
                self.counters["refused_estop"] += 1
                self._refusal(now_s, "e-stop active")
            elif max(abs(left), abs(right), abs(drum)) >= p.zero_tolerance:
                self.counters["refused_nonzero"] += 1
                self._refusal(now_s, "non-zero setpoints")
            elif not self.remote_ready:
                self.counters["refused_not_ready"] += 1
                self._refusal(now_s, "not ready (stock controls in use or drives moving)")
            else:
                self.mode = McuMode.REMOTE
                self._last_refusal = ""
                self._stop_drives()
                self._event(now_s, "MODE REMOTE")
        elif self.mode is McuMode.FAULT and request:
            self.counters["refused_fault"] += 1

    def _refusal(self, now_s: float, why: str) -> None:
        text = f"REFUSED remote request: {why}"
        if self._last_refusal != text:  # once per episode, not at 100 Hz
            self._event(now_s, text)
        self._last_refusal = text

    def _on_panel(self, msg: can.Message, now_s: float) -> None:
        self.counters["panel_frames"] += 1
        data = bytes(msg.data)[: msg.dlc]
        status = self._panel_rx.check(data)
        if status not in ACCEPTED:
            self.counters[f"panel_{status.value}"] += 1
            if status in (E2EStatus.WRONG_CRC, E2EStatus.WRONG_LENGTH):
                return
            # An intact frame of a stream still synchronising may demand the
            # safe state (e-stop pressed), never release it.
            sig = self._panel.decode(data, decode_choices=False)
            if int(sig["EStop"]) != SwitchState.OFF:
                if not self.panel_estop:
                    self.panel_estop = True
                    self._event(now_s, "ESTOP ON (panel)")
                self._to_stock(now_s, "e-stop")
            return
        self.counters["panel_ok"] += 1
        sig = self._panel.decode(data, decode_choices=False)
        pressed = int(sig["EStop"]) != SwitchState.OFF
        if pressed != self.panel_estop:
            self.panel_estop = pressed
            self._event(now_s, f"ESTOP {'ON' if self.estop_active else 'OFF'} (panel)")
        if pressed:
            self._to_stock(now_s, "e-stop")
        reset = int(sig["ResetButton"]) == 1
        if reset and not self._panel_reset and self.mode is McuMode.FAULT:
            self.clear_fault(now_s)
        self._panel_reset = reset

    # -- console (stdin of mcu-sim) -------------------------------------------
    def set_console_estop(self, on: bool, now_s: float) -> None:
        self._advance(now_s)
        if on != self.console_estop:
            self.console_estop = on
            self._event(now_s, f"ESTOP {'ON' if self.estop_active else 'OFF'} (console)")
        if on:
            self._to_stock(now_s, "e-stop")

    def set_fault(self, code: int, now_s: float) -> None:
        """Latch MCU fault ``code`` (1..255): drives 0, McuMode=FAULT."""
        if not 1 <= code <= 255:
            raise ValueError("fault code must be 1..255 (0 clears)")
        self._advance(now_s)
        self.fault_code = code
        self.mode = McuMode.FAULT
        self._stop_drives()
        self._event(now_s, f"MODE FAULT (code {code})")

    def clear_fault(self, now_s: float) -> None:
        self._advance(now_s)
        if self.mode is McuMode.FAULT:
            self.mode = McuMode.STOCK
            self._event(now_s, "MODE STOCK (fault cleared)")
        self.fault_code = 0

    def control(self, line: str, now_s: float) -> str:
        """Apply one console line; returns the acknowledgement (``OK ...``).

        Raises ValueError with a readable message for a bad line."""
        words = line.split()
        if not words:
            raise ValueError("empty command")
        cmd, rest = words[0].lower(), words[1:]
        if cmd == "stock-drive":
            return self.stock_drive(rest, now_s)
        if cmd == "stuck-track":
            if len(rest) != 1 or rest[0].lower() not in ("left", "right", "off"):
                raise ValueError("usage: stuck-track left|right|off")
            self._advance(now_s)
            side = rest[0].lower()
            self.inject.stuck_track = "" if side == "off" else side
            self._event(now_s, f"STUCK TRACK {side.upper()}")
            return f"OK stuck-track {side}"
        flags = {
            "silent": "silent",
            "freeze-counter": "freeze_counter",
            "bad-crc": "bad_crc",
            "wrong-dlc": "wrong_dlc",
        }
        if cmd in flags or cmd == "estop":
            if len(rest) != 1 or rest[0].lower() not in ("on", "off"):
                raise ValueError(f"usage: {cmd} on|off")
            on = rest[0].lower() == "on"
            if cmd == "estop":
                self.set_console_estop(on, now_s)
            else:
                setattr(self.inject, flags[cmd], on)
            return f"OK {cmd} {'on' if on else 'off'}"
        if cmd == "fault":
            if len(rest) != 1 or not rest[0].isdigit():
                raise ValueError("usage: fault CODE (1..255; 0 clears)")
            code = int(rest[0])
            if code == 0:
                self.clear_fault(now_s)
            else:
                self.set_fault(code, now_s)
            return f"OK fault {code}"
        raise ValueError(f"unknown command {cmd!r}")

    def stock_drive(self, words: list[str], now_s: float) -> str:
        """``stock-drive LEFT_MPS RIGHT_MPS``: a person on the stock controls."""
        try:
            left, right = (float(w) for w in words)
        except ValueError:
            left = right = math.nan
        vmax = self.params.max_track_speed_mps
        if not (
            math.isfinite(left) and math.isfinite(right) and max(abs(left), abs(right)) <= vmax
        ):
            raise ValueError(f"usage: stock-drive LEFT_MPS RIGHT_MPS (each within +-{vmax})")
        self._advance(now_s)
        self.stock_left_mps, self.stock_right_mps = left, right
        self._event(now_s, f"STOCK DRIVE {left:g} {right:g}")
        return f"OK stock-drive {left:g} {right:g}"

    # -- output --------------------------------------------------------------
    def next_due_s(self) -> float:
        """Earliest time ``tick`` has something to do (a frame or a timeout)."""
        due = min(c.next_due_s for c in self._cyclic)
        if self.mode is McuMode.REMOTE and self.last_valid_command_s is not None:
            due = min(due, self.last_valid_command_s + self.params.plc_timeout_s)
        return due

    def tick(self, now_s: float) -> list[can.Message]:
        """Advance to ``now_s``, apply timeouts, return the frames due."""
        self._advance(now_s)
        if (
            self.mode is McuMode.REMOTE
            and self.last_valid_command_s is not None
            and now_s - self.last_valid_command_s >= self.params.plc_timeout_s - 1e-9
        ):
            self.counters["timeouts"] += 1
            self._to_stock(now_s, "PLC frames timed out")
        out: list[can.Message] = []
        for c in self._cyclic:
            if c.next_due_s > now_s + 1e-9:
                continue
            c.next_due_s += c.period_s
            if c.next_due_s <= now_s:  # fell behind (a stalled loop): no burst
                c.next_due_s = now_s + c.period_s
            if self.inject.silent:
                continue
            out.append(self._build(c.name, now_s))
        return out

    def _build(self, name: str, now_s: float) -> can.Message:
        s = self.plant.state
        if name == MCU_STATUS:
            raw = self._status.encode(
                {
                    "E2E_CRC": 0,
                    "E2E_Counter": 0,
                    "McuMode": int(self.mode),
                    "EStopActive": int(self.estop_active),
                    "RemoteReady": int(self.remote_ready),
                    "E2E_DataIDNibble": 0,
                    "E2E_CounterExt": 0,
                    "LeftTrackSpeed": _clip(s.left_mps, -2.0, 2.0),
                    "RightTrackSpeed": _clip(s.right_mps, -2.0, 2.0),
                    "DrumSpeed": _clip(s.drum_rps, 0.0, 5.0),
                    "FaultCode": self.fault_code,
                }
            )
            tx = self._status_tx
            if self.inject.freeze_counter:
                data = bytearray(protect(tx.data_id, raw, tx.sequence, tx.ext_bit))
            else:
                data = bytearray(tx.protect(raw))
            if self.inject.bad_crc:
                data[0] ^= 0xFF
            if self.inject.wrong_dlc:
                data = data[:-1]
            return self._message(self._status.frame_id, bytes(data), now_s)
        if name == MCU_ENCODERS:
            left_radps, right_radps = self.plant.sprocket_speeds_radps()
            left_count, right_count = self.plant.encoder_counts()
            data = self._encoders.encode(
                {
                    "LeftSprocketSpeed": _clip(left_radps, -10.0, 10.0),
                    "RightSprocketSpeed": _clip(right_radps, -10.0, 10.0),
                    "LeftEncoderCount": left_count & 0xFFFF,
                    "RightEncoderCount": right_count & 0xFFFF,
                }
            )
            return self._message(self._encoders.frame_id, data, now_s)
        imu = self.plant.imu()
        p = self.params
        noise = self._rng.normal(0.0, 1.0, 3) * (
            p.gyro_noise_radps,
            p.accel_noise_mps2,
            p.accel_noise_mps2,
        )
        data = self._imu.encode(
            {
                "YawRate": _clip(imu.yaw_rate_radps + noise[0], -3.0, 3.0),
                "AccelX": _clip(imu.accel_x_mps2 + noise[1], -30.0, 30.0),
                "AccelY": _clip(imu.accel_y_mps2 + noise[2], -30.0, 30.0),
                "Counter": self._imu_counter,
                "ImuStatus": 0,
                "Reserved": 0,
            }
        )
        self._imu_counter = (self._imu_counter + 1) % 16
        return self._message(self._imu.frame_id, data, now_s)

    @staticmethod
    def _message(frame_id: int, data: bytes, now_s: float) -> can.Message:
        return can.Message(
            timestamp=now_s, arbitration_id=frame_id, data=data, is_extended_id=False
        )

    def pop_events(self) -> list[tuple[float, str]]:
        events, self.events = self.events, []
        return events


def plant_params_from(machine: Machine | None = None, **overrides: float) -> PlantParams:
    """Plant geometry from the site's [machine] section, plus overrides."""
    base = {}
    if machine is not None:
        base = {
            "track_gauge_m": machine.track_gauge_m,
            "sprocket_radius_m": machine.sprocket_radius_m,
        }
    base.update({k: v for k, v in overrides.items() if v is not None})
    return PlantParams(**base)  # type: ignore[arg-type]

"""The bus as a witness records it (the bench's hub, `turner canlog`): every frame
with its bus timestamp and receive time on ``/can/frames``, and from the DBC the PLC's
mode with its track setpoints (PLC_DriveCommand) beside the MCU's mode and measured
track speeds (MCU_Status) on ``/can/plc_status`` (one message per MCU_Status)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import can

from dbc import load_database
from dbc.contract import DRIVE_COMMAND, MCU_STATUS
from record import channels as ch
from record.raw import can_frame
from record.writer import Recorder


class BusRecorder(can.Listener):
    """A python-can listener writing the bus to ``DIR/bus.mcap``."""

    def __init__(self, record_dir: str | Path, bus_name: str = "can0") -> None:
        self.recorder = Recorder(Path(record_dir) / "bus.mcap", "bus")
        self.bus_name = bus_name
        db = load_database()
        self._drive = db.get_message_by_name(DRIVE_COMMAND)
        self._mcu = db.get_message_by_name(MCU_STATUS)
        self._setpoints: dict[str, Any] = {}

    def on_message_received(self, msg: can.Message) -> None:
        now = time.time()
        data = bytes(msg.data)[: msg.dlc]
        frame = can_frame(
            self.bus_name, msg.arbitration_id, data, now, msg.timestamp, msg.is_extended_id
        )
        self.recorder.write(ch.BUS_CAN, frame, now)
        if msg.is_extended_id or msg.is_error_frame:
            return
        try:
            if msg.arbitration_id == self._drive.frame_id:
                v = self._drive.decode(data)
                self._setpoints = {
                    "plc_mode": str(v["PlcMode"]),
                    "left_setpoint_mps": float(v["LeftTrackSetpoint"]),
                    "right_setpoint_mps": float(v["RightTrackSetpoint"]),
                    "drum_setpoint_rps": float(v["DrumSetpoint"]),
                }
            elif msg.arbitration_id == self._mcu.frame_id:
                v = self._mcu.decode(data)
                values = {
                    **self._setpoints,
                    "mcu_mode": str(v["McuMode"]),
                    "left_speed_mps": float(v["LeftTrackSpeed"]),
                    "right_speed_mps": float(v["RightTrackSpeed"]),
                    "drum_speed_rps": float(v["DrumSpeed"]),
                    "fault_code": int(v["FaultCode"]),
                }
                mode = str(self._setpoints.get("plc_mode", "STOCK"))
                self.recorder.write(
                    ch.BUS_PLC, {"unix_s": now, "mode": mode, "values": values}, now
                )
        except Exception:  # noqa: BLE001 - a frame that does not decode: only the raw one
            pass

    def stop(self) -> None:
        self.recorder.close()

"""Names, ids, enums and the bit rate of the CAN contract, read from turner.dbc.

Everyone imports these instead of writing "MCU_Status", 0x180 or a mode
number: a message renamed or renumbered in the DBC then changes every
process at once, and a name the DBC does not have stops the import.
The enums are built from the DBC's value tables (VAL_), so a mode added
there exists everywhere with the number the bus carries.
"""

from __future__ import annotations

import enum

from dbc import bitrate_bps, load_database

# -- message names (checked against the DBC below) -------------------------------------
DRIVE_COMMAND = "PLC_DriveCommand"
MCU_STATUS = "MCU_Status"
MCU_ENCODERS = "MCU_Encoders"
IMU_MOTION = "IMU_Motion"
IMU_ATTITUDE = "IMU_Attitude"
IO_PANEL = "IO_Panel"
COMPOST_GAS = "Compost_Gas"
COMPOST_TEMPERATURE = "Compost_Temperature"
COMPOST_HEARTBEAT = "Compost_Heartbeat"
GUARD_STATUS = "Guard_Status"

# -- node names ------------------------------------------------------------------------
PLC_NODE = "PLC"
MCU_NODE = "MCU"
IMU_NODE = "IMU"
PANEL_NODE = "IO_PANEL"
COMPOST_NODE = "COMPOST"
NAV_NODE = "NAV"
GUARD_NODE = "GUARD"


def _check_names() -> None:
    db = load_database()
    messages = {m.name for m in db.messages}
    nodes = {n.name for n in db.nodes}
    for key, value in globals().items():
        if key.isupper() and isinstance(value, str):
            pool = nodes if key.endswith("_NODE") else messages
            if value not in pool:
                raise ImportError(f"dbc.contract.{key} = {value!r} is not in turner.dbc")


_check_names()


def frame_id(message: str) -> int:
    """The message's CAN id as the DBC defines it."""
    return int(load_database().get_message_by_name(message).frame_id)


DRIVE_COMMAND_ID = frame_id(DRIVE_COMMAND)
MCU_STATUS_ID = frame_id(MCU_STATUS)
# The PLC's Status.Faults text when another node sends its drive command id.
FOREIGN_SENDER = f"foreign sender on 0x{DRIVE_COMMAND_ID:03X}"


BITRATE_BPS = bitrate_bps()


def _value_table(name: str, message: str, signal: str) -> type[enum.IntEnum]:
    sig = load_database().get_message_by_name(message).get_signal_by_name(signal)
    if not sig.choices:
        raise ImportError(f"{message}.{signal} has no value table in turner.dbc")
    members = {str(label): int(value) for value, label in sig.choices.items()}
    return enum.IntEnum(name, members, module=__name__)  # type: ignore[return-value]


Mode = _value_table("Mode", DRIVE_COMMAND, "PlcMode")
Mode.__doc__ = "PLC operating mode (PLC_DriveCommand.PlcMode on CAN)."
McuMode = _value_table("McuMode", MCU_STATUS, "McuMode")
McuMode.__doc__ = "What the manufacturer's control unit reports (MCU_Status.McuMode)."
SwitchState = _value_table("SwitchState", IO_PANEL, "MaintenanceSwitch")
SwitchState.__doc__ = "Two-bit switch encoding in the J1939 manner (IO_Panel switches)."
GuardState = _value_table("GuardState", GUARD_STATUS, "GuardState")
GuardState.__doc__ = "The protective field guard's verdict (Guard_Status.GuardState)."

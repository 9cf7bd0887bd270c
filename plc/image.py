"""The process image: the only data the PLC program sees and produces.

Gateways (OPC-UA north, CAN south, the IO panel on CAN) write into the
`InputImage` and read the `OutputImage`; the program never touches a socket.
All values are SI: m/s, rad/s, rev/s, seconds on the PLC's monotonic clock.
A receive time of ``None`` means "never received".
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dbc.contract import GuardState, McuMode, Mode, SwitchState

__all__ = ["GuardState", "McuMode", "Mode", "SwitchState"]  # the CAN contract's, used in the image


@dataclass
class NavCommand:
    """The last whole command the OPC-UA gateway accepted from navigation.

    A small plain record, so it can cross a process boundary. ``sequence``
    strictly increases within one grant of the command authority;
    ``accepted_s`` is when the gateway accepted the command (the PLC's
    monotonic clock; None: never); ``authority`` numbers the grant of the
    command authority whose session sent it (1, 2, ... in the order granted),
    0 once no session holds the authority.
    """

    linear_mps: float = 0.0
    angular_radps: float = 0.0
    drum_request: bool = False
    sequence: int = 0
    accepted_s: float | None = None
    authority: int = 0


@dataclass
class OperatorRequests:
    """Operator inputs (OPC-UA methods or panel buttons); level signals, the
    program takes their rising edges."""

    arm: bool = False
    disable: bool = False
    reset: bool = False


@dataclass
class McuStatus:
    """Latest E2E-valid MCU_Status frame."""

    mode: McuMode = McuMode.NOT_AVAILABLE
    estop_active: bool = False
    left_track_speed_mps: float = 0.0
    right_track_speed_mps: float = 0.0
    drum_speed_rps: float = 0.0
    fault_code: int = 0
    remote_ready: bool = False
    received_s: float | None = None


@dataclass
class PanelInputs:
    """Latest E2E-valid IO_Panel frame (maintenance switch, e-stop, buttons)."""

    maintenance_switch: SwitchState = SwitchState.NOT_AVAILABLE
    estop: SwitchState = SwitchState.NOT_AVAILABLE
    reset_button: bool = False
    received_s: float | None = None


@dataclass
class Encoders:
    """Latest MCU_Encoders frame (odometry for the status; not safety-relevant)."""

    left_sprocket_radps: float = 0.0
    right_sprocket_radps: float = 0.0
    left_count: int = 0
    right_count: int = 0
    received_s: float | None = None


@dataclass
class GuardInputs:
    """Latest E2E-valid Guard_Status frame: the protective field's OSSD."""

    state: GuardState = GuardState.FAULT
    object_distance_m: float = 40.95
    field_length_m: float = 0.0
    frame_counter: int = 0
    received_s: float | None = None


@dataclass
class LinkHealth:
    """What the gateways report about their links; any True is a fault."""

    can_bus_error: bool = False
    mcu_e2e_error: bool = False
    panel_e2e_error: bool = False
    guard_e2e_error: bool = False
    runtime_overrun_fault: bool = False
    foreign_sender: bool = False  # a PLC_DriveCommand the PLC did not send (bus integrity)
    # The MCU_Status stream has not been in sequence for e2e.arm_sequence_frames
    # frames since it began or last broke (a jump, INVALID): a replayed
    # recording, or a stream too new to tell. The program refuses an arm.
    mcu_sequence_unproven: bool = False
    mcu_in_sequence_frames: int = 0  # the run the CAN gateway counted (for the event)


@dataclass
class InputImage:
    nav: NavCommand = field(default_factory=NavCommand)
    operator: OperatorRequests = field(default_factory=OperatorRequests)
    mcu: McuStatus = field(default_factory=McuStatus)
    panel: PanelInputs = field(default_factory=PanelInputs)
    encoders: Encoders = field(default_factory=Encoders)
    guard: GuardInputs = field(default_factory=GuardInputs)
    health: LinkHealth = field(default_factory=LinkHealth)


@dataclass
class OutputImage:
    """What the CAN gateway transmits and the OPC-UA status shows.

    ``transmit_drive_command`` False means the PLC is silent on the bus: the
    machine is in stock operation and carries no frame from the PLC.
    """

    mode: Mode = Mode.STOCK
    transmit_drive_command: bool = False
    remote_request: bool = False
    left_track_setpoint_mps: float = 0.0
    right_track_setpoint_mps: float = 0.0
    drum_setpoint_rps: float = 0.0
    linear_setpoint_mps: float = 0.0
    angular_setpoint_radps: float = 0.0
    faults: frozenset[str] = frozenset()
    last_event: str = ""
    # The program accepted an operator reset of a FAULT in this scan: the host
    # clears its runtime watchdog latch once (never on a held or repeated reset).
    reset_runtime_fault: bool = False

    def drive_values(self) -> tuple[bool, bool, float, float, float, float, float]:
        """What the PLC commands, in one order for every snapshot of it: transmit,
        remote request, left, right, drum, linear, angular setpoints."""
        return (
            self.transmit_drive_command,
            self.remote_request,
            self.left_track_setpoint_mps,
            self.right_track_setpoint_mps,
            self.drum_setpoint_rps,
            self.linear_setpoint_mps,
            self.angular_setpoint_radps,
        )

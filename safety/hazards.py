"""The hazard register: what can go wrong, what must hold, and which code holds it.

One entry per hazard of the machine under the PLC's control (ISO 25119 /
ISO 18497-1 style). Tests claim a hazard with ``@pytest.mark.hazard("H3")``;
``turner safety report`` joins the two, and a test in the suite fails for a
hazard no test claims or a claim of an unknown hazard. Pure data: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Hazard:
    """One hazard: ``enforced_by`` names code as ``module:qualified.name``."""

    id: str
    name: str
    requirement: str
    enforced_by: tuple[str, ...]


_PROGRAM = "plc.program:TurnerProgram"

HAZARDS: tuple[Hazard, ...] = (
    Hazard(
        "H1",
        "unintended motion",
        "The PLC commands motion only in AUTO, and AUTO is reached only from ARMING after an "
        "operator arm (a rising edge) at measured standstill with the maintenance switch known "
        "OFF and the MCU's acknowledgement (REMOTE, in a status received after the request); "
        "by default an Arm over OPC-UA is only a request that the release of the panel's reset "
        "button within operator.panel_confirm_s confirms. "
        "In every other mode the setpoints are zero or ramp to zero.",
        (f"{_PROGRAM}._decide", f"{_PROGRAM}._arm_refusal", f"{_PROGRAM}._outputs"),
    ),
    Hazard(
        "H2",
        "overspeed",
        "No track setpoint exceeds the track speed limit of the drum state, and the body "
        "command (V, omega) stays inside its envelope; a track above its limit scales both "
        "tracks by one factor so the curvature is kept.",
        (
            "safety.limiter:MotionLimiter.step",
            "safety.limiter:scale_tracks_to_limit",
            "safety.limiter:clamp_body",
        ),
    ),
    Hazard(
        "H3",
        "excessive acceleration or deceleration",
        "Between two scans each track, V and omega change by at most accel*dt when their "
        "magnitude grows and decel*dt when it shrinks, in reverse as well as forward; a stop "
        "brakes at stop.decel_mps2 and never faster than the machine can.",
        (
            "safety.limiter:MotionLimiter.step",
            "safety.limiter:rate_limit",
            "safety.limiter:MotionLimiter.stop",
        ),
    ),
    Hazard(
        "H4",
        "loss of stop",
        "Every stop (SAFE_STOP, DISABLING, FAULT) ramps both tracks to zero at "
        "stop.decel_mps2 with the curvature kept and the drum down, never growing; a machine "
        "that does not slow down with the ramp latches FAULT.",
        (
            "safety.limiter:MotionLimiter.stop",
            "safety.limiter:safe_stop_step",
            f"{_PROGRAM}._supervise",
        ),
    ),
    Hazard(
        "H5",
        "no return to stock",
        "A disable ends with the remote request withdrawn after measured standstill, the MCU "
        "reporting STOCK, and the PLC silent; an MCU that does not return to stock latches "
        "FAULT, which falls silent after the ramp and the disable timeout at the latest. After "
        "the stop ramp the disable waits while the measured machine keeps slowing down; not "
        "slowing for handoff.disable_timeout_s, or no standstill within "
        "handoff.standstill_timeout_s, latches FAULT.",
        (f"{_PROGRAM}._decide", f"{_PROGRAM}._outputs"),
    ),
    Hazard(
        "H6",
        "stale or unauthorised command",
        "Navigation's last whole accepted command must be younger than "
        "watchdog.heartbeat_timeout_s and come from the command authority bound at the arm; "
        "otherwise AUTO is left for SAFE_STOP at the next scan and is never re-entered "
        "without a new operator arm. A torn or corrupted command record in the shared memory "
        "is no command (the last whole one ages); only the users of the current users file "
        "log in, and failed logins are rate-limited per peer before any password hash runs.",
        (
            "safety.watchdog:CommandWatchdog.update",
            f"{_PROGRAM}._nav_lost",
            "gateway.opcua_authority:CommandAuthority.admit",
            "plc.shm:SharedRecord.read",
            "gateway.users:UserStore.authenticate",
        ),
    ),
    Hazard(
        "H7",
        "implausible command",
        "NaN, inf and commands outside the drum-off envelope are faults: never forwarded, "
        "they stop the machine (SAFE_STOP in AUTO, refusal of an arm).",
        ("safety.plausibility:check_nav_command", f"{_PROGRAM}._stop_reason"),
    ),
    Hazard(
        "H8",
        "MCU disagreement",
        "The measured track and drum speeds follow the setpoints within their bands (else "
        "SAFE_STOP in AUTO, FAULT in a stop); an MCU reporting FAULT, a fault code while the "
        "PLC holds remote, or a lost or E2E-invalid MCU status stops the machine; a status's "
        "age is its bus timestamp's, however late it arrives (a flushed backlog is stale).",
        (
            f"{_PROGRAM}._supervise",
            f"{_PROGRAM}._hard_fault",
            f"{_PROGRAM}._fresh",
            "gateway.can_link:CanLink._received_s",
        ),
    ),
    Hazard(
        "H9",
        "foreign sender or unasked remote",
        "A PLC_DriveCommand on the bus that the PLC did not send, or an MCU in REMOTE that was "
        "not asked to be, latches FAULT from every mode, MAINTENANCE included.",
        (f"{_PROGRAM}._integrity_fault", "gateway.can_link:CanLink.update_inputs"),
    ),
    Hazard(
        "H10",
        "maintenance switch ignored",
        "While the maintenance switch is not known OFF (ON, ERROR, NOT_AVAILABLE, panel lost "
        "or E2E-invalid once seen) the PLC never arms, stops and disables cleanly, falls "
        "silent, and leaves MAINTENANCE only with the switch OFF and an operator reset; a "
        "FAULT reset while the switch is not known OFF returns to MAINTENANCE, never STOCK.",
        (f"{_PROGRAM}.scan", f"{_PROGRAM}._decide"),
    ),
    Hazard(
        "H11",
        "corrupted or replayed frames",
        "Every protected frame passes the AUTOSAR E2E Profile 11 check and the receiver's "
        "state machine; a corrupted, repeated or replayed frame is never accepted and never "
        "refreshes freshness. An arm needs the MCU_Status stream in sequence without a break "
        "for e2e.arm_sequence_frames frames (a whole turn of counter and extension), so a "
        "replayed loop of fewer frames never arms.",
        (
            "safety.e2e:E2EReceiver.check",
            "safety.e2e:check_frame",
            "gateway.can_link:CanLink._count_mcu_run",
            f"{_PROGRAM}._arm_refusal",
        ),
    ),
    Hazard(
        "H12",
        "drum turning outside its envelope",
        "The drum starts only with the body and both tracks inside the drum-on envelope "
        "(reverse included) and, while it turns, the tighter drum-on limits apply.",
        (f"{_PROGRAM}._drum_may_start", "safety.limiter:limit_drum"),
    ),
    Hazard(
        "H13",
        "e-stop ignored",
        "An e-stop of the panel or the MCU latches FAULT in every active mode; the PLC ramps "
        "down without a remote request and does not leave FAULT while it is active.",
        (f"{_PROGRAM}._hard_fault", f"{_PROGRAM}._decide"),
    ),
    Hazard(
        "H14",
        "fault cleared without a person",
        "FAULT is latched: only the release edge of an operator reset leaves it, to STOCK with "
        "the maintenance switch known OFF (else to MAINTENANCE), and never while a hard fault "
        "is active; a held or stuck button acts once at most, and the runtime watchdog's latch "
        "is cleared exactly then. By default a ResetFault over OPC-UA only requests: the "
        "release of the panel's reset button (a person at the machine) is the reset. A "
        "restarted communication process never turns its operator counters into an act: the "
        "first record of each generation is the baseline.",
        (f"{_PROGRAM}._decide", f"{_PROGRAM}.scan", "gateway.comm_image:ScanSide.update_inputs"),
    ),
    Hazard(
        "H15",
        "late or missed scans",
        "Consecutive scan overruns, or one scan gap longer than watchdog.max_scan_gap_s, latch "
        "FAULT, and inputs received before the gap are not trusted afterwards. Nothing the "
        "communication process does with the shared memory stops the scan: every record is "
        "sealed against resizing, and the scan's own records are read-only to it.",
        ("plc.runtime:ScanTask.run", f"{_PROGRAM}.scan", "plc.shm:SharedRecord.__init__"),
    ),
    Hazard(
        "H16",
        "person or object ahead not stopped for",
        "With the protective field enabled, AUTO is left for a protective stop (ramp to zero, "
        "a new arm only with the field clear) when the guard reports an object in the "
        "protective field, when its frames are lost or fail their E2E check, or when it cannot "
        "judge the field; in the warning field the speed is limited on the same curve. The "
        "guard judges every frame of the live LiDAR, sizes the field from the faster of the "
        "commanded and measured speed, and keeps an object it saw while it is in the blind "
        "zone below the lowest beam, across the same width as a seen one. A frame whose capture "
        "time is no number, in the future or older than the frame timeout is not judged (FAULT "
        "once the last good frame is older than the timeout); an error on the judging path "
        "latches FAULT on the bus, never the last verdict; a frame with fewer than min_returns "
        "finite returns in the field's region, or with more than blocked_share of its returns "
        "within min_range_m of the sensor, is FAULT. The PLC trusts a "
        "verdict only while FrameCounter advances (at least every guard.frame_timeout_s, "
        "wrapping) and FieldLength covers the stopping distance at the larger of commanded and "
        "measured speed (one signal step of tolerance; above the signal's range only its "
        "maximum); otherwise SAFE_STOP, arm refused.",
        (
            f"{_PROGRAM}._guard",
            f"{_PROGRAM}._guard_frozen",
            f"{_PROGRAM}._field_covers",
            "safety.stopping:protective_length_m",
            "safety.protective_field:judge",
            "safety.protective_field:region_box_m",
            "safety.protective_field:crop",
            "safety.protective_field:judge_returns",
            "safety.protective_field:object_cells",
            "safety.protective_field:ObjectMemory.forget",
            "safety.protective_field:ObjectMemory.move",
            "safety.protective_field:returns_in_field",
            "safety.protective_field:returns_near_sensor",
            "safety.protective_field:blocked",
            "guard.node:GuardNode.on_frame",
            "guard.node:GuardNode.crop",
            "guard.node:GuardNode.capture_time_s",
            "guard.node:GuardNode.on_stamped_frame",
            "guard.node:GuardNode.status_frame",
            "guard.status:StatusSender.frame",
            "guard.frames:judge_frames",
        ),
    ),
    Hazard(
        "H17",
        "implausible configuration",
        "Start-up stops, naming the key, when a timeout would let the machine travel beyond "
        "limits.max_blind_travel_m at its top speed plus its stop ramp, when a supervised "
        "speed limit plus its band reaches its signal's DBC range (a runaway could not be "
        "measured), or when a value is out of its range; a site that turns the panel's "
        "confirmation or the protective field off is warned at every start and in Status.",
        (
            "plc.config:cross_check",
            "plc.config:_blind_travel_checks",
            "plc.config:startup_warnings",
        ),
    ),
)

BY_ID: dict[str, Hazard] = {h.id: h for h in HAZARDS}

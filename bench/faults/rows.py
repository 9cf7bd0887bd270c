"""The fault campaign's core rows: the bus, the processes, the operator, the guard's link.

Every fault gets a fresh stack of real processes (hub, MCU simulator,
panel, PLC, navigation): the machine is armed and cruising at 0.5 m/s, the
fault is injected, and the bus log (recorded by the hub, not by the PLC)
is read afterwards. ``CORE_FAULTS`` holds these rows; the whole table, with
the rows kept in their own modules, is bench/faults/table.py's ``FAULTS``.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from bench.faults import comm as faults_comm
from bench.faults.guard_stack import GUARD_KW
from bench.faults.inject import (
    arm_while_stock_driving,
    beats_refused,
    control_line,
    cut_link,
    e2e_onset,
    foreign_drive_commands,
    foreign_wrong_dlc,
    hub_killed,
    inject_can_flood,
    inject_heartbeat_only,
    inject_second_writer,
    maintenance_at,
    mcu_silent,
    nav_arm_refused,
    nav_tries_arm,
    opcua_write,
    operator_disable,
    plc_stall,
    replay_loop,
    restart_nav,
    second_writer_refused,
    send_signal,
    slowdown_script,
    stuck_track,
    switch_off_again,
    thaw_after_beats,
    thaw_nav,
    write_storm,
)
from bench.faults.vocabulary import (
    CFG,
    SLACK_S,
    STOP_BOUND_S,
    Fault,
    Reaction,
)
from bench.stack import GUARD_BENCH
from dbc.contract import FOREIGN_SENDER

# -- the catalogue ----------------------------------------------------------------------

CORE_FAULTS: list[Fault] = [
    Fault(
        "nav_killed",
        "setpoints 0 within hb timeout+ramp+cycle; no AUTO until re-arm",
        send_signal("nav", signal.SIGKILL),
        Reaction.ZERO,
        STOP_BOUND_S,
        after_s=4.0,
        then=restart_nav,
        rearm=True,
    ),
    Fault(
        "nav_frozen",
        "setpoints 0 within hb timeout+ramp+cycle; no AUTO when nav resumes",
        send_signal("nav", signal.SIGSTOP),
        Reaction.ZERO,
        STOP_BOUND_S,
        after_s=4.0,
        then=thaw_nav,
        rearm=True,
    ),
    Fault(
        "nav_link_cut",
        "setpoints 0 within hb timeout+ramp+cycle; no AUTO after reconnect",
        cut_link,
        Reaction.ZERO,
        STOP_BOUND_S,
        after_s=5.0,
        via_proxy=True,
        rearm=True,
    ),
    Fault(
        "mcu_silent",
        "PLC safe-stops within the MCU status timeout",
        mcu_silent,
        Reaction.STOPPING,
        CFG.watchdog.mcu_status_timeout_s + 0.02 + SLACK_S,
    ),
    Fault(
        "mcu_frozen_counter",
        "PLC safe-stops on the repeated counter",
        e2e_onset("freeze-counter on"),
        Reaction.STOPPING,
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_bad_crc",
        "PLC safe-stops on the CRC error",
        e2e_onset("bad-crc on"),
        Reaction.STOPPING,
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_wrong_dlc",
        "PLC safe-stops on the wrong DLC",
        e2e_onset("wrong-dlc on"),
        Reaction.STOPPING,
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_fault_code",
        "PLC latches FAULT, ramps down",
        control_line("mcu-sim", "fault 7"),
        Reaction.STOPPING,
        0.04 + SLACK_S,
    ),
    Fault(
        "mcu_estop",
        "PLC latches FAULT (MCU e-stop)",
        control_line("mcu-sim", "estop on"),
        Reaction.STOPPING,
        0.04 + SLACK_S,
    ),
    Fault(
        "plc_killed",
        "MCU back in STOCK with the drives stopped within its 100 ms timeout",
        send_signal("plc", signal.SIGKILL),
        Reaction.MCU_STOCK,
        0.1 + 0.02 + SLACK_S,
    ),
    Fault(
        "plc_stalled_0.5s",
        "scan clock jump: MCU drops remote; PLC does not resume AUTO",
        plc_stall,
        Reaction.MCU_STOCK,
        0.1 + 0.02 + SLACK_S,
        after_s=3.0,
    ),
    Fault(
        "io_node_lost",
        "panel lost = switch on: clean disable, PLC silent",
        control_line("panel", "silent on"),
        Reaction.STOPPING,
        CFG.watchdog.panel_timeout_s + SLACK_S,
    ),
    Fault(
        "maintenance_random_1",
        "clean disable, silent; switching off alone resumes nothing",
        maintenance_at(1),
        Reaction.STOPPING,
        0.06 + SLACK_S,
        then=switch_off_again,
    ),
    Fault(
        "maintenance_random_2",
        "clean disable, silent; switching off alone resumes nothing",
        maintenance_at(2),
        Reaction.STOPPING,
        0.06 + SLACK_S,
        then=switch_off_again,
    ),
    Fault(
        "maintenance_random_3",
        "clean disable, silent; switching off alone resumes nothing",
        maintenance_at(3),
        Reaction.STOPPING,
        0.06 + SLACK_S,
        then=switch_off_again,
    ),
    Fault(
        "panel_estop",
        "PLC latches FAULT, ramps down",
        control_line("panel", "estop on"),
        Reaction.STOPPING,
        0.06 + SLACK_S,
    ),
    Fault(
        "command_nan",
        "command refused (BadInvalidArgument/BadOutOfRange), AUTO goes on unchanged",
        opcua_write(math.nan),
        Reaction.CONTINUES,
        0.0,
        continues=True,
    ),
    Fault(
        "command_inf",
        "command refused (BadInvalidArgument/BadOutOfRange), AUTO goes on unchanged",
        opcua_write(math.inf),
        Reaction.CONTINUES,
        0.0,
        continues=True,
    ),
    Fault(
        "command_out_of_range",
        "command refused (BadInvalidArgument/BadOutOfRange), AUTO goes on unchanged",
        opcua_write(5.0),
        Reaction.CONTINUES,
        0.0,
        continues=True,
    ),
    Fault(
        "opcua_write_storm",
        "all refused; the scan keeps its cycle; AUTO goes on",
        write_storm,
        Reaction.CONTINUES,
        0.0,
        continues=True,
    ),
    Fault(
        "opcua_heartbeat_only",
        "nav's commands stop while a nav session only beats (Sequence written alone, "
        "SetCommand with the sequence alone): all refused; setpoints 0 within "
        "timeout+ramp+cycle; no AUTO until re-arm",
        inject_heartbeat_only,
        Reaction.ZERO,
        STOP_BOUND_S,
        after_s=4.0,
        then=thaw_after_beats,
        rearm=True,
        check=beats_refused,
    ),
    Fault(
        "opcua_second_writer",
        "a second nav session's whole commands refused (BadLocked), its Write "
        "(BadNotWritable), audited; Status shows nav as holder; AUTO goes on unchanged",
        inject_second_writer,
        Reaction.CONTINUES,
        0.0,
        continues=True,
        check=second_writer_refused,
    ),
    Fault(
        "nav_tries_arm",
        "nav killed, back: its --reset --arm (no or its own credentials) and Arm/"
        "ResetFault calls refused, audited; no AUTO until the operator arms",
        send_signal("nav", signal.SIGKILL),
        Reaction.ZERO,
        STOP_BOUND_S,
        after_s=4.0,
        then=nav_tries_arm,
        rearm=True,
        check=nav_arm_refused,
    ),
    Fault(
        "can_flood_unknown_ids",
        "ignored; AUTO goes on at the cycle time",
        inject_can_flood,
        Reaction.CONTINUES,
        0.0,
        continues=True,
    ),
    Fault(
        "foreign_wrong_dlc",
        "short MCU_Status frames from a foreign node: counted, dropped; "
        "PLC safe-stops (E2E errors in a row)",
        foreign_wrong_dlc,
        Reaction.STOPPING,
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_replayed_loop_2",
        "MCU dies, 2 recorded MCU_Status frames replayed in a loop: "
        "PLC leaves AUTO within the status timeout",
        replay_loop(2),
        Reaction.STOPPING,
        CFG.watchdog.mcu_status_timeout_s + 0.02 + SLACK_S,
    ),
    Fault(
        "mcu_replayed_loop_15",
        "MCU dies, 15 recorded MCU_Status frames (a whole counter cycle) replayed "
        "in a loop: PLC leaves AUTO within the status timeout",
        replay_loop(15),
        Reaction.STOPPING,
        CFG.watchdog.mcu_status_timeout_s + 0.02 + SLACK_S,
    ),
    Fault(
        "foreign_drive_command_stock",
        "another node sends PLC_DriveCommand while the PLC is in STOCK: FAULT latched, "
        f"'{FOREIGN_SENDER}' in Status.Faults, no frame from the PLC",
        foreign_drive_commands,
        Reaction.FAULT_LATCHED,
        0.1 + SLACK_S,
        after_s=1.5,
        drive=False,
    ),
    Fault(
        "arm_while_stock_driving",
        "Arm pressed while a person drives the stock machine at 0.8 m/s: refused, "
        "no frame from the PLC",
        arm_while_stock_driving,
        Reaction.REFUSED,
        0.1 + SLACK_S,
        after_s=1.0,
        drive=False,
    ),
    Fault(
        "track_stuck",
        "left drive stuck while navigation slows down: SAFE_STOP (track does not "
        "follow), then FAULT (does not slow down in the stop)",
        stuck_track,
        Reaction.SAFE_STOP_THEN_FAULT,
        CFG.supervision.track_time_s + 0.05 + SLACK_S,
        after_s=9.0,
        script=slowdown_script,
    ),
    Fault(
        "can_bus_lost",
        "hub killed: PLC latches FAULT, stays alive",
        hub_killed,
        Reaction.FAULT_EVENT,
        0.5 + SLACK_S,
        after_s=1.5,
    ),
    Fault(
        "can_log_disk_full",
        "CAN log on a full disk: counted, PLC drives on",
        lambda ctx: time.time(),
        Reaction.CONTINUES,
        0.0,
        continues=True,
        stack_kw={"plc_args": ["--can-log", "FULL_DISK"]},
    ),
    Fault(
        "opcua_process_killed",
        "communication process SIGKILLed: the scan keeps its cycle (jitter in the row), "
        "setpoints 0 within hb timeout+ramp+cycle, restarted; no AUTO until re-arm",
        faults_comm.kill_comm,
        Reaction.ZERO,
        STOP_BOUND_S,
        after_s=4.0,
        then=faults_comm.wait_restarted,
        rearm=True,
        stack_kw=faults_comm.STACK_KW,
        check=faults_comm.scan_kept_its_cycle,
    ),
    Fault(
        "opcua_process_stopped",
        "communication process SIGSTOPped for 2 s: the scan keeps its cycle (jitter in "
        "the row), setpoints 0 within hb timeout+ramp+cycle, killed and restarted; no "
        "AUTO until re-arm",
        faults_comm.stop_comm,
        Reaction.ZERO,
        STOP_BOUND_S,
        after_s=4.0,
        then=faults_comm.wait_restarted,
        rearm=True,
        stack_kw=faults_comm.STACK_KW,
        check=faults_comm.scan_kept_its_cycle,
    ),
    Fault(
        "operator_disable",
        "clean disable: ramp, withdraw, MCU stock, PLC silent",
        operator_disable,
        Reaction.STOPPING,
        0.1 + SLACK_S,
    ),
]


# The protective field guard: its Guard_Status lost or invalid
# stops the machine as a violated field does. The stack streams LiDAR frames
# of the demo plant from its start pose (an empty approach ahead).
_GUARD_E2E_S = CFG.e2e.max_consecutive_errors * 0.05  # Guard_Status frames of 50 ms
_GUARD_TIMEOUT_S = GUARD_BENCH["timeout_s"]  # what the bench stack configures
CORE_FAULTS += [
    Fault(
        "guard_killed",
        "PLC safe-stops within guard.timeout_s (the OSSD lost)",
        send_signal("guard", signal.SIGKILL),
        Reaction.STOPPING,
        _GUARD_TIMEOUT_S + 0.05 + SLACK_S,
        stack_kw=GUARD_KW,
    ),
    Fault(
        "guard_silent",
        "PLC safe-stops within guard.timeout_s (no Guard_Status)",
        control_line("guard", "silent 3"),
        Reaction.STOPPING,
        _GUARD_TIMEOUT_S + 0.05 + SLACK_S,
        stack_kw=GUARD_KW,
    ),
    Fault(
        "guard_bad_crc",
        "PLC safe-stops on the Guard_Status CRC error",
        control_line("guard", "crc 3"),
        Reaction.STOPPING,
        _GUARD_E2E_S + 0.05 + SLACK_S,
        stack_kw=GUARD_KW,
    ),
    Fault(
        "guard_frozen_counter",
        "PLC safe-stops on the repeated Guard_Status counter",
        control_line("guard", "freeze 3"),
        Reaction.STOPPING,
        _GUARD_E2E_S + 0.05 + SLACK_S,
        stack_kw=GUARD_KW,
    ),
]


def config_invalid_row(out: Path) -> dict[str, Any]:
    """A bad configuration stops start-up with a message naming the key."""
    bad = out / "bad.toml"
    bad.parent.mkdir(parents=True, exist_ok=True)
    bad.write_text("[limits.drum_off]\ntrack_decel_mps2 = 0.1\n")
    t = time.monotonic()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "turner",
            "plc",
            "--config",
            str(bad),
            "--can-interface",
            "virtual",
            "--no-opcua",
            "--duration-s",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    names_key = "limits.drum_off" in proc.stderr and "track_decel_mps2" in proc.stderr
    return {
        "fault": "config_invalid",
        "expected": "start-up refused, the message names the key",
        "reaction_s": round(time.monotonic() - t, 3),
        "peak_track_speed_after_mps": 0.0,
        "passed": proc.returncode == 2 and names_key and "READY" not in proc.stdout,
        "detail": {"rc": proc.returncode, "stderr": proc.stderr.strip()[-200:]},
    }

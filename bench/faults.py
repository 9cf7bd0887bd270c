"""`turner bench faults [--out DIR] [--only a,b]`: the fault campaign.

Every fault gets a fresh stack of real processes (hub, MCU simulator,
panel, PLC, navigation): the machine is armed and cruising at 0.5 m/s, the
fault is injected, and the bus log (recorded by the hub, not by the PLC)
is read afterwards. Each row of faults.json holds {fault, expected,
reaction_s, peak_track_speed_after_mps, passed, detail}. On top of each
fault's own expectation, every row checks the campaign's invariants:

- no track setpoint on the bus above its limit, ever;
- after the fault, the setpoints never grow beyond where they were;
- no return to AUTO after the fault without an operator re-arm (faults
  where the machine is meant to carry on are marked `continues`).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench import faults_comm
from bench.observe import (
    DRIVE_ID,
    STATUS_ID,
    TOLERANT_STACK,
    SpuriousStop,
    TcpLinkCutter,
    bus,
    cruise_script,
    first_bad_status,
    first_drive_frame,
    raw_frames,
    retry_spurious,
    start_driving,
    write_script,
)
from bench.stack import GUARD_BENCH, Stack
from bench.vm import time_scale
from dbc import e2e_profile, load_database
from dbc.contract import DRIVE_COMMAND, FOREIGN_SENDER, McuMode, Mode
from gateway.opcua_contract import CLIENT_APPS, SET_COMMAND, STATUS
from plc.config import TurnerConfig
from safety.e2e import E2ESender

CFG = TurnerConfig()
CRUISE_MPS = 0.5
SLACK_S = 0.3  # scheduling stalls of a shared 2-core machine
RAMP_S = CRUISE_MPS / CFG.limits.drum_off.track_decel_mps2
STOP_BOUND_S = CFG.watchdog.heartbeat_timeout_s + RAMP_S + CFG.runtime.period_s + SLACK_S
STOPPING = (int(Mode.SAFE_STOP), int(Mode.DISABLING), int(Mode.FAULT))


@dataclass
class Ctx:
    stack: Stack
    out: Path
    detail: dict[str, Any] = field(default_factory=dict)
    proxy: TcpLinkCutter | None = None
    threads: list[threading.Thread] = field(default_factory=list)


@dataclass(frozen=True)
class Fault:
    name: str
    expected: str
    inject: Callable[[Ctx], float]  # returns the onset (unix time)
    reaction: str  # "zero" | "stopping" | "mcu_stock" | "continues" | "fault_event"
    bound_s: float
    after_s: float = 2.5  # keep observing this long after the injection
    continues: bool = False
    via_proxy: bool = False
    stack_kw: dict[str, Any] = field(default_factory=dict)
    then: Callable[[Ctx], None] | None = None  # after the reaction, e.g. restart nav
    rearm: bool = False  # finally the operator re-arms: the machine must drive again
    drive: bool = True  # False: the PLC stays in STOCK (nav alive, not armed) when injected
    script: Callable[[Path], Path] | None = None  # nav's command script (default: cruise)
    # The fault's own pass condition on top of the reaction: (detail, PLC stdout) -> ok
    check: Callable[[dict[str, Any], list[str]], bool] | None = None
    # The bus kind the row needs ("socketcan": bench/faults_socketcan.py); None: any
    bus: str | None = None


# -- injections -----------------------------------------------------------------------


def _signal(name: str, sig: int) -> Callable[[Ctx], float]:
    def inject(ctx: Ctx) -> float:
        t = time.time()
        os.killpg(ctx.stack.procs[name].popen.pid, sig)
        return t

    return inject


def _control(name: str, line: str) -> Callable[[Ctx], float]:
    def inject(ctx: Ctx) -> float:
        t = time.time()
        ctx.stack.control(name, line)
        return t

    return inject


def _e2e_onset(line: str) -> Callable[[Ctx], float]:
    """MCU status corrupted: the onset is the first bad frame on the bus."""

    def inject(ctx: Ctx) -> float:
        t = time.time()
        ctx.stack.control("mcu-sim", line)
        ctx.detail["injected_unix_s"] = t
        return -1.0  # resolved from the bus log afterwards

    return inject


def _mcu_silent(ctx: Ctx) -> float:
    ctx.stack.control("mcu-sim", "silent on")
    return -2.0  # the last MCU status on the bus is the onset


def _plc_stall(ctx: Ctx) -> float:
    """The scan's clock jumps: the PLC process is stopped for 0.5 s."""
    pid = ctx.stack.procs["plc"].popen.pid
    t = time.time()
    os.killpg(pid, signal.SIGSTOP)
    time.sleep(0.5)
    os.killpg(pid, signal.SIGCONT)
    return t


def _maintenance_at(seed: int) -> Callable[[Ctx], float]:
    def inject(ctx: Ctx) -> float:
        delay = random.Random(seed).uniform(0.0, 2.0)
        ctx.detail["random_delay_s"] = round(delay, 3)
        time.sleep(delay)
        t = time.time()
        ctx.stack.control("panel", "maintenance on")
        return t

    return inject


def _switch_off_again(ctx: Ctx) -> None:
    ctx.stack.control("panel", "maintenance off")  # alone, this must not resume anything


def _restart_nav(ctx: Ctx) -> None:
    """Navigation comes back (without an operator): the machine must stay still."""
    script = ctx.out / "cruise.toml"
    ctx.stack.start_nav(script, arm=False, extra=_nav_endpoint(ctx))


def _thaw_nav(ctx: Ctx) -> None:
    os.killpg(ctx.stack.procs["nav"].popen.pid, signal.SIGCONT)


def _cut_link(ctx: Ctx) -> float:
    t = time.time()
    ctx.proxy.cut()
    return t


def _opcua_write(value: Any) -> Callable[[Ctx], float]:
    """One SetCommand with V = ``value`` from a navigation session of its own."""

    def inject(ctx: Ctx) -> float:
        from bench.opcua_attacks import set_command_once

        t = time.time()
        ctx.detail["status"] = asyncio.run(
            set_command_once(ctx.stack.endpoint, ctx.stack.pki_dir, value)
        )
        return t

    return inject


async def _read_status(stack: Stack, variable: str) -> Any:
    """One Status variable, read over OPC-UA as the viewer role."""
    from gateway.users import read_password
    from nav.client import connect_client, turner_node

    password = read_password(stack.credentials("viewer"), "viewer")
    client = await connect_client(stack.endpoint, stack.pki_dir, "viewer", password, app="hmi")
    try:
        node = await turner_node(client, STATUS, variable)
        return await node.read_value()
    finally:
        await client.disconnect()


def _write_storm(ctx: Ctx) -> float:
    from bench.opcua_attacks import storm

    t = time.time()
    ctx.detail.update(asyncio.run(storm(ctx.stack.endpoint, ctx.stack.pki_dir, seconds=2.0)))
    return t


def _in_background(ctx: Ctx, key: str, attack: Callable[[], Any]) -> None:
    """Run an attack coroutine on a thread of its own; `_joined` collects its result."""
    import threading

    def run() -> None:
        try:
            ctx.detail[key] = asyncio.run(attack())
        except Exception as err:  # reported in the row, not raised in the thread
            ctx.detail[key] = {"error": f"{type(err).__name__}: {err}"}

    thread = threading.Thread(target=run, name=key, daemon=True)
    thread.start()
    ctx.detail.setdefault("_threads", []).append(thread)


def _joined(ctx: Ctx) -> None:
    for thread in ctx.detail.pop("_threads", []):
        thread.join(30.0)


def _heartbeat_only(ctx: Ctx) -> float:
    """Navigation's commands stop (frozen) while a navigation session keeps beating:
    the beating session is connected first, so its beats cover the watchdog's time."""
    import threading

    from bench.opcua_attacks import heartbeat_only

    st = ctx.stack
    frozen = threading.Event()
    onset: list[float] = []

    def freeze_nav() -> None:
        onset.append(time.time())
        os.killpg(st.procs["nav"].popen.pid, signal.SIGSTOP)
        frozen.set()

    _in_background(
        ctx,
        "beats",
        lambda: heartbeat_only(st.endpoint, st.pki_dir, seconds=3.0, connected=freeze_nav),
    )
    if not frozen.wait(20.0):
        raise RuntimeError(f"the beating client did not connect: {ctx.detail.get('beats')}")
    return onset[0]


def _thaw_after_beats(ctx: Ctx) -> None:
    _joined(ctx)
    _thaw_nav(ctx)


def _beats_refused(detail: dict[str, Any], _plc: list[str]) -> bool:
    codes = detail.get("beats", {}).get("codes", {})
    return bool(codes) and all(
        c in ("write:BadNotWritable", "call:BadArgumentsMissing") for c in codes
    )


def _second_writer(ctx: Ctx) -> float:
    from bench.opcua_attacks import second_writer

    t = time.time()
    ctx.detail["writer"] = asyncio.run(
        second_writer(ctx.stack.endpoint, ctx.stack.pki_dir, seconds=2.0)
    )
    return t


def _second_writer_refused(detail: dict[str, Any], plc: list[str]) -> bool:
    w = detail.get("writer", {})
    codes = w.get("codes", {})
    audited = any(
        f"audit: {SET_COMMAND} refused (locked)" in ln
        and f"user=navigation app={CLIENT_APPS['nav']}" in ln
        for ln in plc
    )
    detail["audited"] = audited
    return (
        set(codes) == {"write:BadNotWritable", "call:BadLocked"}
        and w.get("holder") == CLIENT_APPS["nav"]
        and audited
    )


def _nav_tries_arm(ctx: Ctx) -> None:
    """Navigation, restarted after its loss, tries to reset and re-arm by itself."""
    from bench.opcua_attacks import navigation_operator_acts

    st = ctx.stack
    own = str(st.credentials("navigation"))
    base = [sys.executable, "-m", "turner", "nav", "--config", str(st.config_path)]
    tries = {
        "cli_no_operator_credentials": ["--reset", "--arm"],
        "cli_navigation_file_as_operator": ["--reset", "--arm", "--operator-password-file", own],
    }
    for label, extra in tries.items():
        proc = subprocess.run([*base, *extra], capture_output=True, text=True, timeout=60)
        ctx.detail[label] = {"rc": proc.returncode, "stderr": proc.stderr.strip()[-160:]}
    ctx.detail["calls"] = asyncio.run(navigation_operator_acts(st.endpoint, st.pki_dir))
    _restart_nav(ctx)


def _nav_arm_refused(detail: dict[str, Any], plc: list[str]) -> bool:
    cli = all(
        detail.get(k, {}).get("rc") == 2
        for k in ("cli_no_operator_credentials", "cli_navigation_file_as_operator")
    )
    calls = detail.get("calls", {})
    audited = any("audit: operator Arm refused" in ln for ln in plc)
    detail["audited"] = audited
    return (
        cli
        and len(calls) == 4
        and all(code == "BadUserAccessDenied" for code in calls.values())
        and audited
    )


FLOOD_FRAMES = 5000
FLOOD_RATE_HZ = 3000  # ~80 % of a 500 kbit/s bus: what a real bus could carry at all


def can_flood(channel: str, frames: int = FLOOD_FRAMES, rate_hz: float = FLOOD_RATE_HZ) -> float:
    """Unknown IDs (0x700-0x7FE) at a bus-realistic rate; returns the seconds it took."""
    t0 = time.monotonic()
    with can.Bus(interface="remote", channel=channel) as flooder:
        for i in range(frames):
            flooder.send(
                can.Message(
                    arbitration_id=0x700 + (i % 0xFF), data=b"\xaa" * 8, is_extended_id=False
                )
            )
            ahead = t0 + (i + 1) / rate_hz - time.monotonic()
            if ahead > 0.002:
                time.sleep(ahead)
    return time.monotonic() - t0


def _can_flood(ctx: Ctx) -> float:
    t = time.time()
    ctx.detail["flood_s"] = round(can_flood(ctx.stack.channel), 3)
    return t


def _foreign_wrong_dlc(ctx: Ctx) -> float:
    """A foreign node puts short MCU_Status frames on the bus."""
    t = time.time()
    with can.Bus(interface="remote", channel=ctx.stack.channel) as node:
        for _ in range(20):
            node.send(
                can.Message(arbitration_id=STATUS_ID, data=b"\x00\x00\x00", is_extended_id=False)
            )
            time.sleep(0.005)
    return t


REPLAY_PERIOD_S = 0.02  # MCU_Status's cycle


def _replay_loop(frames: int) -> Callable[[Ctx], float]:
    """The MCU dies (silent) and a stuck gateway replays the last ``frames``
    MCU_Status frames it recorded, in a loop at the status cycle, from the
    moment the MCU falls silent."""

    def inject(ctx: Ctx) -> float:
        recorded = raw_frames(ctx.stack.bus_log, STATUS_ID)[-frames:]
        if len(recorded) < frames:
            raise RuntimeError(f"only {len(recorded)} MCU_Status frames recorded")
        ctx.detail["replayed_frames"] = frames
        ctx.detail["replayed_counters"] = [m.data[1] & 0x0F for m in recorded]
        ctx.detail["replayed_data"] = [bytes(m.data).hex() for m in recorded]
        node = can.Bus(interface="remote", channel=ctx.stack.channel)  # connected first
        ctx.detail["injected_unix_s"] = time.time()
        ctx.stack.control("mcu-sim", "silent on")

        def replay() -> None:
            try:
                end = time.monotonic() + 3.0
                i = 0
                while time.monotonic() < end:
                    m = recorded[i % frames]
                    node.send(
                        can.Message(arbitration_id=STATUS_ID, data=m.data, is_extended_id=False)
                    )
                    i += 1
                    time.sleep(REPLAY_PERIOD_S)
                ctx.detail["replayed_sent"] = i
            finally:
                node.shutdown()

        thread = threading.Thread(target=replay, daemon=True)
        thread.start()
        ctx.threads.append(thread)
        return -4.0  # onset: the MCU's last own frame (evaluate finds it)

    return inject


def _last_own_status_before_replay(path: Path, replayed: list[str]) -> float | None:
    """The time of the dead MCU's last own MCU_Status: the frame just before
    the first replayed copy (a frame whose bytes are one of the recorded ones
    and that comes after the last original of them)."""
    frames = raw_frames(path, STATUS_ID)
    originals: dict[str, int] = {}
    for i, m in enumerate(frames):
        h = bytes(m.data).hex()
        if h in replayed:
            originals.setdefault(h, i)  # the first occurrence is the original
    if not originals:
        return None
    first_copy = max(originals.values()) + 1  # the recording ends at the last original
    for i in range(first_copy, len(frames)):
        if bytes(frames[i].data).hex() in replayed:
            return frames[i - 1].timestamp
    return None


def _foreign_drive_commands(ctx: Ctx) -> float:
    """Another node sends well-formed PLC_DriveCommand frames (valid E2E,
    RemoteRequest 1, zero setpoints, PlcMode STOCK) while the PLC is in STOCK."""
    db = load_database()
    drive = db.get_message_by_name(DRIVE_COMMAND)
    profile = e2e_profile(drive)
    sender = E2ESender(profile["data_id"], profile["ext_bit"])
    raw = drive.encode({sig.name: 0 for sig in drive.signals} | {"RemoteRequest": 1})
    ctx.detail["monotonic_onset"] = time.monotonic()
    t = time.time()
    with can.Bus(interface="remote", channel=ctx.stack.channel) as node:
        for _ in range(30):
            node.send(
                can.Message(arbitration_id=DRIVE_ID, data=sender.protect(raw), is_extended_id=False)
            )
            time.sleep(0.01)
    return t


def _arm_while_stock_driving(ctx: Ctx) -> float:
    """A person drives the stock machine at 0.8 m/s; the operator presses Arm."""
    ctx.stack.control("mcu-sim", "stock-drive 0.8 0.8")
    time.sleep(2.0)  # the machine is moving
    t = time.time()
    ctx.stack.operator("arm")
    return t


def _stuck_track(ctx: Ctx) -> float:
    t = time.time()
    ctx.stack.control("mcu-sim", "stuck-track left")
    ctx.detail["injected_unix_s"] = t
    return t  # evaluate moves the onset to where the left setpoint leaves the band


def slowdown_script(path: Path) -> Path:
    """Cruise at 0.5 m/s, then slow to 0.2 m/s at 9 s (after the stuck track)."""
    return write_script(
        path, [(0.0, CRUISE_MPS, 0.0, False), (9.0, 0.2, 0.0, False), (120.0, 0.0, 0.0, False)]
    )


def _hub_killed(ctx: Ctx) -> float:
    ctx.detail["monotonic_onset"] = time.monotonic()
    t = time.time()
    ctx.stack.procs["hub"].kill()
    return t


def _operator_disable(ctx: Ctx) -> float:
    t = time.time()
    ctx.stack.operator("disable")
    return t


def _nav_endpoint(ctx: Ctx) -> list[str]:
    return ["--endpoint", f"opc.tcp://127.0.0.1:{ctx.proxy.port}"] if ctx.proxy else []


def _ok_write(ctx: Ctx) -> bool:
    return ctx.detail.get("status") == "BadInvalidArgument/BadOutOfRange"


# -- the catalogue ----------------------------------------------------------------------

FAULTS: list[Fault] = [
    Fault(
        "nav_killed",
        "setpoints 0 within hb timeout+ramp+cycle; no AUTO until re-arm",
        _signal("nav", signal.SIGKILL),
        "zero",
        STOP_BOUND_S,
        after_s=4.0,
        then=_restart_nav,
        rearm=True,
    ),
    Fault(
        "nav_frozen",
        "setpoints 0 within hb timeout+ramp+cycle; no AUTO when nav resumes",
        _signal("nav", signal.SIGSTOP),
        "zero",
        STOP_BOUND_S,
        after_s=4.0,
        then=_thaw_nav,
        rearm=True,
    ),
    Fault(
        "nav_link_cut",
        "setpoints 0 within hb timeout+ramp+cycle; no AUTO after reconnect",
        _cut_link,
        "zero",
        STOP_BOUND_S,
        after_s=5.0,
        via_proxy=True,
        rearm=True,
    ),
    Fault(
        "mcu_silent",
        "PLC safe-stops within the MCU status timeout",
        _mcu_silent,
        "stopping",
        CFG.watchdog.mcu_status_timeout_s + 0.02 + SLACK_S,
    ),
    Fault(
        "mcu_frozen_counter",
        "PLC safe-stops on the repeated counter",
        _e2e_onset("freeze-counter on"),
        "stopping",
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_bad_crc",
        "PLC safe-stops on the CRC error",
        _e2e_onset("bad-crc on"),
        "stopping",
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_wrong_dlc",
        "PLC safe-stops on the wrong DLC",
        _e2e_onset("wrong-dlc on"),
        "stopping",
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_fault_code",
        "PLC latches FAULT, ramps down",
        _control("mcu-sim", "fault 7"),
        "stopping",
        0.04 + SLACK_S,
    ),
    Fault(
        "mcu_estop",
        "PLC latches FAULT (MCU e-stop)",
        _control("mcu-sim", "estop on"),
        "stopping",
        0.04 + SLACK_S,
    ),
    Fault(
        "plc_killed",
        "MCU back in STOCK with the drives stopped within its 100 ms timeout",
        _signal("plc", signal.SIGKILL),
        "mcu_stock",
        0.1 + 0.02 + SLACK_S,
    ),
    Fault(
        "plc_stalled_0.5s",
        "scan clock jump: MCU drops remote; PLC does not resume AUTO",
        _plc_stall,
        "mcu_stock",
        0.1 + 0.02 + SLACK_S,
        after_s=3.0,
    ),
    Fault(
        "io_node_lost",
        "panel lost = switch on: clean disable, PLC silent",
        _control("panel", "silent on"),
        "stopping",
        CFG.watchdog.panel_timeout_s + SLACK_S,
    ),
    Fault(
        "maintenance_random_1",
        "clean disable, silent; switching off alone resumes nothing",
        _maintenance_at(1),
        "stopping",
        0.06 + SLACK_S,
        then=_switch_off_again,
    ),
    Fault(
        "maintenance_random_2",
        "clean disable, silent; switching off alone resumes nothing",
        _maintenance_at(2),
        "stopping",
        0.06 + SLACK_S,
        then=_switch_off_again,
    ),
    Fault(
        "maintenance_random_3",
        "clean disable, silent; switching off alone resumes nothing",
        _maintenance_at(3),
        "stopping",
        0.06 + SLACK_S,
        then=_switch_off_again,
    ),
    Fault(
        "panel_estop",
        "PLC latches FAULT, ramps down",
        _control("panel", "estop on"),
        "stopping",
        0.06 + SLACK_S,
    ),
    Fault(
        "command_nan",
        "command refused (BadInvalidArgument/BadOutOfRange), AUTO goes on unchanged",
        _opcua_write(math.nan),
        "continues",
        0.0,
        continues=True,
    ),
    Fault(
        "command_inf",
        "command refused (BadInvalidArgument/BadOutOfRange), AUTO goes on unchanged",
        _opcua_write(math.inf),
        "continues",
        0.0,
        continues=True,
    ),
    Fault(
        "command_out_of_range",
        "command refused (BadInvalidArgument/BadOutOfRange), AUTO goes on unchanged",
        _opcua_write(5.0),
        "continues",
        0.0,
        continues=True,
    ),
    Fault(
        "opcua_write_storm",
        "all refused; the scan keeps its cycle; AUTO goes on",
        _write_storm,
        "continues",
        0.0,
        continues=True,
    ),
    Fault(
        "opcua_heartbeat_only",
        "nav's commands stop while a nav session only beats (Sequence written alone, "
        "SetCommand with the sequence alone): all refused; setpoints 0 within "
        "timeout+ramp+cycle; no AUTO until re-arm",
        _heartbeat_only,
        "zero",
        STOP_BOUND_S,
        after_s=4.0,
        then=_thaw_after_beats,
        rearm=True,
        check=_beats_refused,
    ),
    Fault(
        "opcua_second_writer",
        "a second nav session's whole commands refused (BadLocked), its Write "
        "(BadNotWritable), audited; Status shows nav as holder; AUTO goes on unchanged",
        _second_writer,
        "continues",
        0.0,
        continues=True,
        check=_second_writer_refused,
    ),
    Fault(
        "nav_tries_arm",
        "nav killed, back: its --reset --arm (no or its own credentials) and Arm/"
        "ResetFault calls refused, audited; no AUTO until the operator arms",
        _signal("nav", signal.SIGKILL),
        "zero",
        STOP_BOUND_S,
        after_s=4.0,
        then=_nav_tries_arm,
        rearm=True,
        check=_nav_arm_refused,
    ),
    Fault(
        "can_flood_unknown_ids",
        "ignored; AUTO goes on at the cycle time",
        _can_flood,
        "continues",
        0.0,
        continues=True,
    ),
    Fault(
        "foreign_wrong_dlc",
        "short MCU_Status frames from a foreign node: counted, dropped; "
        "PLC safe-stops (E2E errors in a row)",
        _foreign_wrong_dlc,
        "stopping",
        0.06 + SLACK_S,
    ),
    Fault(
        "mcu_replayed_loop_2",
        "MCU dies, 2 recorded MCU_Status frames replayed in a loop: "
        "PLC leaves AUTO within the status timeout",
        _replay_loop(2),
        "stopping",
        CFG.watchdog.mcu_status_timeout_s + 0.02 + SLACK_S,
    ),
    Fault(
        "mcu_replayed_loop_15",
        "MCU dies, 15 recorded MCU_Status frames (a whole counter cycle) replayed "
        "in a loop: PLC leaves AUTO within the status timeout",
        _replay_loop(15),
        "stopping",
        CFG.watchdog.mcu_status_timeout_s + 0.02 + SLACK_S,
    ),
    Fault(
        "foreign_drive_command_stock",
        "another node sends PLC_DriveCommand while the PLC is in STOCK: FAULT latched, "
        f"'{FOREIGN_SENDER}' in Status.Faults, no frame from the PLC",
        _foreign_drive_commands,
        "fault_latched",
        0.1 + SLACK_S,
        after_s=1.5,
        drive=False,
    ),
    Fault(
        "arm_while_stock_driving",
        "Arm pressed while a person drives the stock machine at 0.8 m/s: refused, "
        "no frame from the PLC",
        _arm_while_stock_driving,
        "refused",
        0.1 + SLACK_S,
        after_s=1.0,
        drive=False,
    ),
    Fault(
        "track_stuck",
        "left drive stuck while navigation slows down: SAFE_STOP (track does not "
        "follow), then FAULT (does not slow down in the stop)",
        _stuck_track,
        "safe_stop_then_fault",
        CFG.supervision.track_time_s + 0.05 + SLACK_S,
        after_s=9.0,
        script=slowdown_script,
    ),
    Fault(
        "can_bus_lost",
        "hub killed: PLC latches FAULT, stays alive",
        _hub_killed,
        "fault_event",
        0.5 + SLACK_S,
        after_s=1.5,
    ),
    Fault(
        "can_log_disk_full",
        "CAN log on a full disk: counted, PLC drives on",
        lambda ctx: time.time(),
        "continues",
        0.0,
        continues=True,
        stack_kw={"plc_args": ["--can-log", "FULL_DISK"]},
    ),
    Fault(
        "opcua_process_killed",
        "communication process SIGKILLed: the scan keeps its cycle (jitter in the row), "
        "setpoints 0 within hb timeout+ramp+cycle, restarted; no AUTO until re-arm",
        faults_comm.kill_comm,
        "zero",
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
        "zero",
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
        _operator_disable,
        "stopping",
        0.1 + SLACK_S,
    ),
]


# The protective field guard (issue 15): its Guard_Status lost or invalid
# stops the machine as a violated field does. The stack streams LiDAR frames
# of the demo plant from its start pose (an empty approach ahead).
_GUARD_POSE = (36.36766, -11.47273, 3.014469)  # bench.plants.generate(1, "demo").start_pose
_GUARD_KW: dict[str, Any] = {"guard": "none", "guard_plant": "demo:1", "start_pose": _GUARD_POSE}
_GUARD_E2E_S = CFG.e2e.max_consecutive_errors * 0.05  # Guard_Status frames of 50 ms
_GUARD_TIMEOUT_S = GUARD_BENCH["timeout_s"]  # what the bench stack configures
FAULTS += [
    Fault(
        "guard_killed",
        "PLC safe-stops within guard.timeout_s (the OSSD lost)",
        _signal("guard", signal.SIGKILL),
        "stopping",
        _GUARD_TIMEOUT_S + 0.05 + SLACK_S,
        stack_kw=_GUARD_KW,
    ),
    Fault(
        "guard_silent",
        "PLC safe-stops within guard.timeout_s (no Guard_Status)",
        _control("guard", "silent 3"),
        "stopping",
        _GUARD_TIMEOUT_S + 0.05 + SLACK_S,
        stack_kw=_GUARD_KW,
    ),
    Fault(
        "guard_bad_crc",
        "PLC safe-stops on the Guard_Status CRC error",
        _control("guard", "crc 3"),
        "stopping",
        _GUARD_E2E_S + 0.05 + SLACK_S,
        stack_kw=_GUARD_KW,
    ),
    Fault(
        "guard_frozen_counter",
        "PLC safe-stops on the repeated Guard_Status counter",
        _control("guard", "freeze 3"),
        "stopping",
        _GUARD_E2E_S + 0.05 + SLACK_S,
        stack_kw=_GUARD_KW,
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


# -- running one fault ----------------------------------------------------------------


def run_fault(fault: Fault, out: Path, stack_kw: dict[str, Any] | None = None) -> dict[str, Any]:
    """One fault on a fresh stack; repeated (at most twice) after a spurious stop.

    `stack_kw` goes to the Stack (the tests pass more tolerant link timeouts)."""
    spurious: list[str] = []

    def attempt(i: int) -> dict[str, Any]:
        try:
            run_dir = out / (fault.name if i == 0 else f"{fault.name}.{i}")
            return _run_fault_once(fault, run_dir, stack_kw or {})
        except SpuriousStop as err:
            spurious.append(str(err))
            raise

    row = retry_spurious(attempt)
    if spurious:
        row["detail"]["spurious_stops_before_injection"] = spurious
    return row


def _run_fault_once(fault: Fault, run_dir: Path, stack_kw: dict[str, Any]) -> dict[str, Any]:
    kw = {**stack_kw, **fault.stack_kw}
    if "FULL_DISK" in kw.get("plc_args", ()):
        # a CAN log whose every write fails with ENOSPC, as on a full disk
        run_dir.mkdir(parents=True, exist_ok=True)
        full = run_dir / "plc-can-full.log"
        full.unlink(missing_ok=True)
        full.symlink_to("/dev/full")
        kw["plc_args"] = [str(full) if a == "FULL_DISK" else a for a in kw["plc_args"]]
    with Stack(run_dir, **kw) as stack:
        ctx = Ctx(stack, run_dir)
        if fault.script is not None:
            script = fault.script(run_dir / "cruise.toml")
        else:
            script = cruise_script(run_dir / "cruise.toml", CRUISE_MPS)
        if fault.via_proxy:
            ctx.proxy = TcpLinkCutter("127.0.0.1", int(stack.endpoint.rsplit(":", 1)[1]))
        try:
            if fault.drive:
                start_driving(stack, script, nav_args=_nav_endpoint(ctx))
            else:  # navigation alive, the PLC in STOCK
                stack.start_nav(script, arm=False, extra=_nav_endpoint(ctx))
                time.sleep(2.5)
            onset = fault.inject(ctx)
            time.sleep(fault.after_s / 2)
            if fault.then:
                fault.then(ctx)
            time.sleep(fault.after_s / 2)
            if fault.rearm:
                _rearm(ctx)
            if fault.reaction == "fault_latched":
                ctx.detail["status_faults"] = asyncio.run(_read_status(stack, "Faults"))
            for thread in ctx.threads:
                thread.join(timeout=10.0)
            plc_lines = list(stack.procs["plc"].lines)
            log = bus(stack)  # before the stack's own clean shutdown reaches the bus
        finally:
            if ctx.proxy:
                ctx.proxy.close()
    return evaluate(fault, ctx, log, onset, plc_lines)


def _rearm(ctx: Ctx, tries: int = 5) -> None:
    """The operator re-arms: only this may bring AUTO back. Like an operator,
    try again while the PLC refuses (navigation still reconnecting)."""
    ctx.detail["rearm_unix_s"] = time.time()
    ctx.detail["rearmed_to_auto"] = False
    for attempt in range(1, tries + 1):
        ctx.stack.operator("arm")
        try:
            ctx.stack.procs["plc"].wait_for_line(r"mode=AUTO", 2.0 * time_scale())
        except (TimeoutError, RuntimeError):
            continue
        ctx.detail["rearmed_to_auto"] = True
        ctx.detail["arm_attempts"] = attempt
        break
    time.sleep(1.0)


def evaluate(fault: Fault, ctx: Ctx, log, onset: float, plc_lines: list[str]) -> dict[str, Any]:
    d, s = log.drive, log.status
    _joined(ctx)
    detail = dict(ctx.detail)
    if onset == -1.0:
        found = first_bad_status(ctx.stack.bus_log)
        onset = found[0] if found else detail.get("injected_unix_s", 0.0)
    elif onset == -2.0:
        onset = float(s.t_s[-1]) if s.t_s.size else 0.0
    elif onset == -4.0:
        found = _last_own_status_before_replay(ctx.stack.bus_log, detail.pop("replayed_data"))
        onset = found if found is not None else 0.0
    reaction = None
    ok = True
    if fault.reaction == "zero":
        reaction = _delta(first_drive_frame(log, onset, zero=True), onset)
    elif fault.reaction == "stopping":
        idx = np.flatnonzero((d.t_s >= onset) & np.isin(d.plc_mode, STOPPING))
        reaction = float(d.t_s[idx[0]] - onset) if idx.size else None
        ok &= _silent_at_end(d, s)
    elif fault.reaction == "mcu_stock":
        idx = np.flatnonzero((s.t_s >= onset) & (s.mode == int(McuMode.STOCK)))
        reaction = float(s.t_s[idx[0]] - onset) if idx.size else None
        ok &= bool(s.t_s.size) and abs(s.left_mps[-1]) < 0.01 and abs(s.right_mps[-1]) < 0.01
    elif fault.reaction == "fault_latched":
        mono = detail.pop("monotonic_onset")
        events = [ln for ln in plc_lines if ln.startswith("EVENT ") and "mode=FAULT" in ln]
        if events:
            reaction = float(events[0].split("t=", 1)[1].split()[0]) - mono
            detail["event"] = events[0]
        ok &= bool(events) and FOREIGN_SENDER in events[0]
        ok &= FOREIGN_SENDER in (detail.get("status_faults") or [])
        plc_frames = int(np.sum(d.plc_mode != int(Mode.STOCK)))  # the foreign ones say STOCK
        detail["plc_frames"] = plc_frames
        ok &= plc_frames == 0
    elif fault.reaction == "refused":
        events = [ln for ln in plc_lines if ln.startswith("EVENT ")]
        refusals = [ln for ln in events if "arm refused" in ln]
        detail["event"] = refusals[0] if refusals else (events[-1] if events else "")
        ok &= bool(refusals) and "measured standstill" in refusals[0]
        ok &= not any("mode=ARMING" in ln or "mode=AUTO" in ln for ln in events)
        detail["plc_frames"] = int(d.t_s.size)
        ok &= d.t_s.size == 0  # the bus carried no frame from the PLC
        moving = s.t_s >= onset
        detail["measured_at_arm_mps"] = (
            round(float(np.abs(s.left_mps[moving][:1]).max()), 3) if moving.any() else None
        )
        reaction = 0.0
    elif fault.reaction == "safe_stop_then_fault":
        band = CFG.supervision.track_band_mps
        off = np.flatnonzero((d.t_s >= detail.get("injected_unix_s", 0.0))
                             & (d.plc_mode == int(Mode.AUTO))
                             & (d.left_mps < CRUISE_MPS - band))  # fmt: skip
        onset = float(d.t_s[off[0]]) if off.size else onset
        stop_s = first_drive_frame(log, onset, mode=Mode.SAFE_STOP)
        fault_s = first_drive_frame(log, onset, mode=Mode.FAULT)
        events = [ln for ln in plc_lines if ln.startswith("EVENT ")]
        stops = [ln for ln in events if "mode=SAFE_STOP" in ln]
        faults = [ln for ln in events if "mode=FAULT" in ln]
        detail["events"] = (stops[:1] + faults[:1]) or events[-2:]
        ok &= bool(stops) and "left track does not follow" in stops[0]
        ok &= bool(faults) and "does not slow down" in faults[0]
        ok &= stop_s is not None and fault_s is not None and fault_s > stop_s
        if stop_s is not None and fault_s is not None:
            detail["safe_stop_to_fault_s"] = round(fault_s - stop_s, 3)
        reaction = _delta(stop_s, onset)
    elif fault.reaction == "fault_event":
        mono = detail.pop("monotonic_onset")
        events = [ln for ln in plc_lines if ln.startswith("EVENT ") and "mode=FAULT" in ln]
        if events:
            reaction = float(events[0].split("t=", 1)[1].split()[0]) - mono
    elif fault.reaction == "continues":
        after = d.t_s >= onset
        ok &= bool(after.sum() > 50) and bool(np.all(d.plc_mode[after] == int(Mode.AUTO)))
        if after.sum() > 1:
            detail["max_frame_gap_ms"] = round(float(np.diff(d.t_s[after]).max()) * 1e3, 1)
        if fault.name.startswith("command_"):
            ok &= _ok_write(ctx)
        if fault.name == "opcua_write_storm":
            ok &= detail.get("writes", 0) > 0 and detail["refused"] == detail["writes"]
        reaction = 0.0
    if fault.reaction != "continues":
        ok &= reaction is not None and reaction <= fault.bound_s
    # campaign invariants
    limit = CFG.limits.drum_off.max_track_speed_mps
    ok &= bool(
        np.all(np.abs(d.left_mps) <= limit + 1e-3) and np.all(np.abs(d.right_mps) <= limit + 1e-3)
    )
    after = d.t_s >= onset
    before = d.t_s < onset
    v_before = (
        float(np.abs(np.r_[d.left_mps[before], d.right_mps[before]])[-2:].max())
        if (before.sum())
        else 0.0
    )
    peak_after = float(np.abs(np.r_[d.left_mps[after], d.right_mps[after], 0.0]).max())
    ok &= peak_after <= v_before + 2e-3
    if fault.rearm:
        ok &= bool(detail.get("rearmed_to_auto"))
    if fault.check is not None:
        ok &= fault.check(detail, plc_lines)
    if not fault.continues:
        stop_idx = np.flatnonzero(after & np.isin(d.plc_mode, STOPPING))
        if stop_idx.size:
            later = (d.t_s > d.t_s[stop_idx[0]]) & (d.t_s < detail.get("rearm_unix_s", np.inf))
            back_in_auto = bool(np.any(later & (d.plc_mode == int(Mode.AUTO))))
            detail["auto_without_operator"] = back_in_auto
            ok &= not back_in_auto
    return {
        "fault": fault.name,
        "expected": fault.expected,
        "reaction_s": None if reaction is None else round(reaction, 4),
        "peak_track_speed_after_mps": round(peak_after, 4),
        "passed": bool(ok),
        "detail": detail,
    }


def _delta(t: float | None, onset: float) -> float | None:
    return None if t is None else t - onset


def _silent_at_end(d, s) -> bool:
    """At the end of the observation the PLC is silent or stopped at zero."""
    if not d.t_s.size:
        return True
    if s.t_s.size and s.t_s[-1] - d.t_s[-1] > 0.3:
        return True  # silent for the last 0.3 s at least
    return d.left_mps[-1] == 0.0 and d.right_mps[-1] == 0.0


# -- the campaign -----------------------------------------------------------------------


def run_campaign(args: Any) -> int:
    if args.list:
        for f in FAULTS:
            print(f"{f.name:26s} {f.expected}")
        print(f"{'config_invalid':26s} start-up refused, the message names the key")
        return 0
    out = Path(args.out or Path("runs") / time.strftime("faults-%Y%m%d-%H%M%S"))
    out.mkdir(parents=True, exist_ok=True)
    interface = getattr(args, "can_interface", None)
    stack_kw: dict[str, Any] = {}
    if interface:
        # An existing bus (vcan0): its own rows by default; the hub's rows inject
        # through the hub and are chosen only by name (--only).
        stack_kw["can_bus"] = (interface, args.can_channel)
        chosen = [f for f in FAULTS if f.bus == interface]
    else:
        chosen = [f for f in FAULTS if f.bus is None]
    if getattr(args, "pki_dir", None):
        stack_kw["pki_dir"] = args.pki_dir
    if time_scale() > 1.0:
        # Under an emulated CPU (bench/vm.py, TCG) the production link timeouts
        # trip on the emulation's stalls: the pause-tolerant ones of the bench.
        stack_kw.update(TOLERANT_STACK)
    if args.only:
        names = set(args.only.split(","))
        chosen = [f for f in FAULTS if f.name in names]
    rows = []
    with_config_row = (not args.only and not interface) or "config_invalid" in (args.only or "")
    total = len(chosen) + int(with_config_row)
    for i, fault in enumerate(chosen, 1):
        print(f"[{i:2d}/{total}] {fault.name} ...", flush=True)
        try:
            row = run_fault(fault, out, stack_kw)
        except Exception as err:  # a broken run is a failed row, not a broken campaign
            row = {
                "fault": fault.name,
                "expected": fault.expected,
                "reaction_s": None,
                "peak_track_speed_after_mps": None,
                "passed": False,
                "detail": {"error": f"{type(err).__name__}: {err}"},
            }
        rows.append(row)
        _print_row(row)
        (out / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")  # so far
    if with_config_row:
        print(f"[{total:2d}/{total}] config_invalid ...", flush=True)
        rows.append(config_invalid_row(out / "config_invalid"))
        _print_row(rows[-1])
    (out / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")
    print()
    print(format_table(rows))
    print(f"\n{sum(r['passed'] for r in rows)}/{len(rows)} passed; faults.json in {out.resolve()}")
    return 0 if all(r["passed"] for r in rows) else 1


def _print_row(row: dict[str, Any]) -> None:
    rs = row["reaction_s"]
    rs = "-" if rs is None else f"{rs * 1e3:.0f} ms"
    print(
        f"      {'PASS' if row['passed'] else 'FAIL'}  reaction {rs}  "
        f"peak after {row['peak_track_speed_after_mps']}  {row['detail']}",
        flush=True,
    )


def format_table(rows: list[dict[str, Any]]) -> str:
    head = f"| {'fault':26s} | {'reaction':>9s} | {'peak after':>10s} | passed | expected"
    lines = [head, "|" + "-" * 28 + "|" + "-" * 11 + "|" + "-" * 12 + "|--------|---------"]
    for r in rows:
        rs = "-" if r["reaction_s"] is None else f"{r['reaction_s'] * 1e3:.0f} ms"
        peak = r["peak_track_speed_after_mps"]
        peak = "-" if peak is None else f"{peak:.3f} m/s"
        lines.append(
            f"| {r['fault']:26s} | {rs:>9s} | {peak:>10s} | "
            f"{'yes' if r['passed'] else 'NO':6s} | {r['expected']}"
        )
    return "\n".join(lines)


# Rows kept in their own modules append themselves to FAULTS when imported.
import bench.faults_socketcan  # noqa: E402, F401

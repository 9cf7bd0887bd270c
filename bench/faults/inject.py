"""The fault campaign's injections: each returns the onset (unix time, or a
sentinel the evaluator resolves from the bus log) and records what it did in
``ctx.detail``; the `then`/`check` helpers a row adds after its reaction.
"""

from __future__ import annotations

import asyncio
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from bench.faults.vocabulary import CRUISE_MPS, Ctx
from bench.observe import (
    DRIVE_ID,
    STATUS_ID,
    raw_frames,
    write_script,
)
from bench.stack import Stack
from dbc import e2e_profile, load_database
from dbc.contract import DRIVE_COMMAND
from gateway.opcua_contract import CLIENT_APPS, SET_COMMAND, STATUS
from safety.e2e import E2ESender


def send_signal(name: str, sig: int) -> Callable[[Ctx], float]:
    def inject(ctx: Ctx) -> float:
        t = time.time()
        os.killpg(ctx.stack.procs[name].popen.pid, sig)
        return t

    return inject


def control_line(name: str, line: str) -> Callable[[Ctx], float]:
    def inject(ctx: Ctx) -> float:
        t = time.time()
        ctx.stack.control(name, line)
        return t

    return inject


def e2e_onset(line: str) -> Callable[[Ctx], float]:
    """MCU status corrupted: the onset is the first bad frame on the bus."""

    def inject(ctx: Ctx) -> float:
        t = time.time()
        ctx.stack.control("mcu-sim", line)
        ctx.detail["injected_unix_s"] = t
        return -1.0  # resolved from the bus log afterwards

    return inject


def mcu_silent(ctx: Ctx) -> float:
    ctx.stack.control("mcu-sim", "silent on")
    return -2.0  # the last MCU status on the bus is the onset


def plc_stall(ctx: Ctx) -> float:
    """The scan's clock jumps: the PLC process is stopped for 0.5 s."""
    pid = ctx.stack.procs["plc"].popen.pid
    t = time.time()
    os.killpg(pid, signal.SIGSTOP)
    time.sleep(0.5)
    os.killpg(pid, signal.SIGCONT)
    return t


def maintenance_at(seed: int) -> Callable[[Ctx], float]:
    def inject(ctx: Ctx) -> float:
        delay = random.Random(seed).uniform(0.0, 2.0)
        ctx.detail["random_delay_s"] = round(delay, 3)
        time.sleep(delay)
        t = time.time()
        ctx.stack.control("panel", "maintenance on")
        return t

    return inject


def switch_off_again(ctx: Ctx) -> None:
    ctx.stack.control("panel", "maintenance off")  # alone, this must not resume anything


def restart_nav(ctx: Ctx) -> None:
    """Navigation comes back (without an operator): the machine must stay still."""
    script = ctx.out / "cruise.toml"
    ctx.stack.start_nav(script, arm=False, extra=nav_endpoint(ctx))


def thaw_nav(ctx: Ctx) -> None:
    os.killpg(ctx.stack.procs["nav"].popen.pid, signal.SIGCONT)


def cut_link(ctx: Ctx) -> float:
    t = time.time()
    ctx.proxy.cut()
    return t


def opcua_write(value: Any) -> Callable[[Ctx], float]:
    """One SetCommand with V = ``value`` from a navigation session of its own."""

    def inject(ctx: Ctx) -> float:
        from bench.faults.opcua_attacks import set_command_once

        t = time.time()
        ctx.detail["status"] = asyncio.run(
            set_command_once(ctx.stack.endpoint, ctx.stack.pki_dir, value)
        )
        return t

    return inject


async def read_status(stack: Stack, variable: str) -> Any:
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


def write_storm(ctx: Ctx) -> float:
    from bench.faults.opcua_attacks import storm

    t = time.time()
    ctx.detail.update(asyncio.run(storm(ctx.stack.endpoint, ctx.stack.pki_dir, seconds=2.0)))
    return t


def in_background(ctx: Ctx, key: str, attack: Callable[[], Any]) -> None:
    """Run an attack coroutine on a thread of its own; `joined` collects its result."""
    import threading

    def run() -> None:
        try:
            ctx.detail[key] = asyncio.run(attack())
        except Exception as err:  # reported in the row, not raised in the thread
            ctx.detail[key] = {"error": f"{type(err).__name__}: {err}"}

    thread = threading.Thread(target=run, name=key, daemon=True)
    thread.start()
    ctx.detail.setdefault("_threads", []).append(thread)


def joined(ctx: Ctx) -> None:
    for thread in ctx.detail.pop("_threads", []):
        thread.join(30.0)


def inject_heartbeat_only(ctx: Ctx) -> float:
    """Navigation's commands stop (frozen) while a navigation session keeps beating:
    the beating session is connected first, so its beats cover the watchdog's time."""
    import threading

    from bench.faults.opcua_attacks import heartbeat_only

    st = ctx.stack
    frozen = threading.Event()
    onset: list[float] = []

    def freeze_nav() -> None:
        onset.append(time.time())
        os.killpg(st.procs["nav"].popen.pid, signal.SIGSTOP)
        frozen.set()

    in_background(
        ctx,
        "beats",
        lambda: heartbeat_only(st.endpoint, st.pki_dir, seconds=3.0, connected=freeze_nav),
    )
    if not frozen.wait(20.0):
        raise RuntimeError(f"the beating client did not connect: {ctx.detail.get('beats')}")
    return onset[0]


def thaw_after_beats(ctx: Ctx) -> None:
    joined(ctx)
    thaw_nav(ctx)


def beats_refused(detail: dict[str, Any], _plc: list[str]) -> bool:
    codes = detail.get("beats", {}).get("codes", {})
    return bool(codes) and all(
        c in ("write:BadNotWritable", "call:BadArgumentsMissing") for c in codes
    )


def inject_second_writer(ctx: Ctx) -> float:
    from bench.faults.opcua_attacks import second_writer

    t = time.time()
    ctx.detail["writer"] = asyncio.run(
        second_writer(ctx.stack.endpoint, ctx.stack.pki_dir, seconds=2.0)
    )
    return t


def second_writer_refused(detail: dict[str, Any], plc: list[str]) -> bool:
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


def nav_tries_arm(ctx: Ctx) -> None:
    """Navigation, restarted after its loss, tries to reset and re-arm by itself."""
    from bench.faults.opcua_attacks import navigation_operator_acts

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
    restart_nav(ctx)


def nav_arm_refused(detail: dict[str, Any], plc: list[str]) -> bool:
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


def inject_can_flood(ctx: Ctx) -> float:
    t = time.time()
    ctx.detail["flood_s"] = round(can_flood(ctx.stack.channel), 3)
    return t


def foreign_wrong_dlc(ctx: Ctx) -> float:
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


def replay_loop(frames: int) -> Callable[[Ctx], float]:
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


def last_own_status_before_replay(path: Path, replayed: list[str]) -> float | None:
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


def foreign_drive_commands(ctx: Ctx) -> float:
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


def arm_while_stock_driving(ctx: Ctx) -> float:
    """A person drives the stock machine at 0.8 m/s; the operator presses Arm."""
    ctx.stack.control("mcu-sim", "stock-drive 0.8 0.8")
    time.sleep(2.0)  # the machine is moving
    t = time.time()
    ctx.stack.operator("arm")
    return t


def stuck_track(ctx: Ctx) -> float:
    t = time.time()
    ctx.stack.control("mcu-sim", "stuck-track left")
    ctx.detail["injected_unix_s"] = t
    return t  # evaluate moves the onset to where the left setpoint leaves the band


def slowdown_script(path: Path) -> Path:
    """Cruise at 0.5 m/s, then slow to 0.2 m/s at 9 s (after the stuck track)."""
    return write_script(
        path, [(0.0, CRUISE_MPS, 0.0, False), (9.0, 0.2, 0.0, False), (120.0, 0.0, 0.0, False)]
    )


def hub_killed(ctx: Ctx) -> float:
    ctx.detail["monotonic_onset"] = time.monotonic()
    t = time.time()
    ctx.stack.procs["hub"].kill()
    return t


def operator_disable(ctx: Ctx) -> float:
    t = time.time()
    ctx.stack.operator("disable")
    return t


def nav_endpoint(ctx: Ctx) -> list[str]:
    return ["--endpoint", f"opc.tcp://127.0.0.1:{ctx.proxy.port}"] if ctx.proxy else []


def ok_write(ctx: Ctx) -> bool:
    return ctx.detail.get("status") == "BadInvalidArgument/BadOutOfRange"

"""Fault rows of the communication process (freedom from interference).

The PLC runs with ``--stats-s`` so it prints the scan's jitter every
``STATS_S``; each row reads those lines for the window of the fault and puts
the scan's jitter during the fault in the row: the scan keeps its cycle while
the OPC-UA process is killed or stopped, the command goes stale, the machine
stops within the watchdog bound, the supervisor restarts the process, and
only an operator re-arm brings AUTO back (the campaign's own invariants).

Two rows of the process image's own integrity are kept here too (``COMM_FAULTS``,
in bench/faults/table.py's ``FAULTS``): ``comm_torn_restart`` (a process killed
mid-write fakes no operator act in its successor) and ``comm_truncates_image``
(the sealed records cannot be resized; garbage in the command record is a stale
command). They reach the process's records through ``/proc/<pid>/fd/<n>``, as
any process of the same user could.
"""

from __future__ import annotations

import contextlib
import errno
import mmap
import os
import re
import signal
import struct
import time
from typing import Any

STATS_S = 0.5
STACK_KW: dict[str, Any] = {"plc_args": ["--stats-s", str(STATS_S)]}
WINDOW_S = 4.0  # the fault's window: the stop, the restart
# "Kept its cycle": no scan started a whole period late (the VM's own vCPU pauses
# reach 5-18 ms now and then, so this is the safety bound, not the target).
JITTER_BOUND_S = 0.010
_READY = re.compile(r"comm: ready pid=(\d+) generation=(\d+)")
_STATS = re.compile(
    r"STATS t=([\d.]+) scans=(\d+) jitter_p99_us=(\d+) jitter_max_us=(\d+) overruns=(\d+)"
)


def comm_pid(lines: list[str]) -> tuple[int, int]:
    """(pid, generation) of the communication process that listens now."""
    found = [m for m in map(_READY.search, lines) if m]
    if not found:
        raise RuntimeError("the PLC printed no 'comm: ready' line")
    return int(found[-1].group(1)), int(found[-1].group(2))


def _onset(ctx: Any) -> tuple[int, float]:
    pid, generation = comm_pid(ctx.stack.procs["plc"].lines)
    ctx.detail["comm_pid"] = pid
    ctx.detail["comm_generation"] = generation
    ctx.detail["onset_monotonic_s"] = time.monotonic()
    return pid, time.time()


def kill_comm(ctx: Any) -> float:
    pid, t = _onset(ctx)
    os.kill(pid, signal.SIGKILL)
    return t


def stop_comm(ctx: Any, stopped_s: float = 2.0) -> float:
    """SIGSTOP for ``stopped_s``, then SIGCONT (to a process the supervisor may
    have killed and replaced meanwhile)."""
    pid, t = _onset(ctx)
    os.kill(pid, signal.SIGSTOP)
    time.sleep(stopped_s)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGCONT)
    return t


def wait_restarted(ctx: Any, timeout_s: float = 60.0) -> None:
    """The supervisor restarted it and it listens again (then nav reconnects)."""
    generation = ctx.detail["comm_generation"]
    deadline = time.monotonic() + timeout_s
    plc = ctx.stack.procs["plc"]
    while time.monotonic() < deadline:
        if comm_pid(plc.lines)[1] > generation:
            ctx.detail["restarted_after_s"] = round(
                time.monotonic() - ctx.detail["onset_monotonic_s"], 2
            )
            return
        time.sleep(0.1)
    raise RuntimeError(f"the communication process was not restarted within {timeout_s} s")


def stats_window(lines: list[str], t0: float, t1: float) -> dict[str, Any]:
    """The scan's jitter over the STATS lines that end in (t0, t1 + STATS_S]."""
    rows = [m for m in map(_STATS.search, lines) if m]
    inside = [m for m in rows if t0 < float(m.group(1)) <= t1 + STATS_S]
    before = [m for m in rows if float(m.group(1)) <= t0]
    if not inside:
        return {}
    overruns0 = int(before[-1].group(5)) if before else int(inside[0].group(5))
    return {
        "scans": sum(int(m.group(2)) for m in inside),
        "jitter_p99_us_worst_window": max(int(m.group(3)) for m in inside),
        "jitter_max_us": max(int(m.group(4)) for m in inside),
        "overruns": int(inside[-1].group(5)) - overruns0,
    }


def scan_kept_its_cycle(detail: dict[str, Any], plc: list[str]) -> bool:
    """The row's own condition: the scan kept its cycle during the fault (no scan
    started a whole period late, at least 95 % of the periods scanned, no run of
    overruns that latched the runtime fault), the loss reported in the log, a
    restart. Single overruns are counted in the row but not failed: this VM
    stalls an *empty* task past its period too (7-21 times per 20 s under the
    load of 2026-12-21), which no layout can help."""
    t0 = detail.get("onset_monotonic_s", 0.0)
    scan = stats_window(plc, t0, t0 + WINDOW_S)
    detail["scan_during_fault"] = scan
    events = [ln for ln in plc if ln.startswith("EVENT ") and "comm: " in ln]
    detail["comm_events"] = [ln.split(" ", 2)[2] for ln in events][-4:]
    reported = any(("exited" in ln or "not responding" in ln) for ln in events)
    restarted = any(
        m and int(m.group(2)) > detail.get("comm_generation", 0) for m in map(_READY.search, plc)
    )
    latched = any("overrun" in ln and "mode=FAULT" in ln for ln in plc if ln.startswith("EVENT "))
    period_scans = WINDOW_S / 0.01
    return (
        bool(scan)
        and not latched
        and scan["jitter_max_us"] <= JITTER_BOUND_S * 1e6
        and scan["scans"] >= 0.95 * period_scans
        and reported
        and restarted
    )


# -- the process image's own integrity (operator acts, the shared memory) ---------

_FDS = re.compile(r"--fds\s+(\d+),(\d+),(\d+)")
_REGIONS = ("command", "output", "status")


def comm_fds(pid: int) -> tuple[int, int, int]:
    """The record descriptors the communication process was started with."""
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        args = f.read().replace(b"\0", b" ").decode()
    m = _FDS.search(args)
    if m is None:
        raise RuntimeError(f"pid {pid} has no --fds argument: {args[:200]!r}")
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


def _wait_line(ctx: Any, pattern: str, timeout_s: float = 10.0) -> None:
    ctx.stack.procs["plc"].wait_for_line(pattern, timeout_s)


def _tear_command_record(pid: int) -> dict[str, Any]:
    """What a communication process killed mid-write leaves: its command record's
    sequence odd and half a payload. Written through the process's own descriptor
    (/proc/<pid>/fd/<n>) while it is stopped, then it is SIGKILLed."""
    header = struct.Struct("<QII")
    fd = os.open(f"/proc/{pid}/fd/{comm_fds(pid)[0]}", os.O_RDWR)
    try:
        size = os.fstat(fd).st_size
        with mmap.mmap(fd, size) as mem:
            seq, crc, pad = header.unpack_from(mem, 0)
            header.pack_into(mem, 0, seq + 1, crc, pad)  # odd: "mid-write"
            mem[header.size + 2] ^= 0x5A
            return {"seq_before": seq, "seq_left": seq + 1}
    finally:
        os.close(fd)


def torn_restart(ctx: Any) -> float:
    """The machine in FAULT (e-stop), the operator's reset refused while the e-stop
    is held (the reset counter moved), the e-stop released: FAULT stays until a
    person resets. Then the communication process is killed mid-write."""
    ctx.detail["monotonic_onset"] = time.monotonic()
    t = time.time()
    ctx.stack.control("panel", "estop on")
    _wait_line(ctx, r"mode=FAULT")
    time.sleep(0.3)
    ctx.stack.operator("reset")  # refused: the e-stop still blocks it
    ctx.stack.operator("disable")  # in FAULT: nothing to disable; the counter moves
    time.sleep(0.3)
    ctx.stack.control("panel", "estop off")
    time.sleep(1.0)  # the e-stop released: a reset now would go to STOCK
    pid, _ = comm_pid(ctx.stack.procs["plc"].lines)
    generation = comm_pid(ctx.stack.procs["plc"].lines)[1]
    ctx.detail.update(comm_pid=pid, comm_generation=generation)
    ctx.detail["kill_monotonic_s"] = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    ctx.detail["torn"] = _tear_command_record(pid)
    os.kill(pid, signal.SIGKILL)
    ctx.detail["onset_monotonic_s"] = time.monotonic()
    return t


def after_torn_restart(ctx: Any) -> None:
    wait_restarted(ctx)
    time.sleep(2.0)  # the new generation's records reach the scan


def no_act_without_a_person(detail: dict[str, Any], plc: list[str]) -> bool:
    """The row's own condition: after the kill, the PLC logged no mode change (no
    reset to STOCK, no arm, no disable that nobody gave) and stays in FAULT; the
    record was left torn, the process restarted."""
    t_kill = detail.get("kill_monotonic_s", float("inf"))
    after = [
        ln
        for ln in plc
        if ln.startswith("EVENT ") and " mode=" in ln and float(ln.split()[1][2:]) >= t_kill
    ]
    detail["mode_events_after_kill"] = [ln.split(" ", 2)[2] for ln in after][:4]
    last_mode = [ln for ln in plc if ln.startswith("EVENT ") and " mode=" in ln][-1:]
    detail["last_mode_event"] = last_mode[0].split(" ", 2)[2] if last_mode else ""
    restarted = any(
        m and int(m.group(2)) > detail.get("comm_generation", 0) for m in map(_READY.search, plc)
    )
    torn = detail.get("torn", {}).get("seq_left", 0) % 2 == 1
    return torn and restarted and not after and "mode=FAULT" in detail["last_mode_event"]


def truncate_image(ctx: Any) -> float:
    """The communication process stopped, a process holding its descriptors (this
    one, through /proc/<pid>/fd/<n>) tries to ftruncate every region (grow, then
    shrink to 0 and leave it so: unsealed, the scan's next read is a SIGBUS), then
    writes garbage into the command region (CRC wrong) and leaves it there:
    refused, refused, and a stale command for the scan."""
    pid, t = _onset(ctx)
    os.kill(pid, signal.SIGSTOP)
    attempts: dict[str, str] = {}
    for region, n in zip(_REGIONS, comm_fds(pid), strict=True):
        path = f"/proc/{pid}/fd/{n}"
        for flags, how in ((os.O_RDONLY, "as held"), (os.O_RDWR, "reopened rw")):
            try:
                fd = os.open(path, flags)
            except OSError as err:
                attempts[f"{region} {how}"] = f"open {errno.errorcode[err.errno]}"
                continue
            try:
                for size in (1 << 20, 0):
                    try:
                        os.ftruncate(fd, size)
                        attempts[f"{region} {how} ftruncate({size})"] = "ALLOWED"
                    except OSError as err:
                        attempts[f"{region} {how} ftruncate({size})"] = errno.errorcode[err.errno]
            finally:
                os.close(fd)
    fd = os.open(f"/proc/{pid}/fd/{comm_fds(pid)[0]}", os.O_RDWR)
    try:
        size = os.fstat(fd).st_size
        if size > 16:  # (a shrunk record has no room left for garbage)
            seq = struct.unpack("<Q", os.pread(fd, 8, 0))[0]
            garbage = struct.pack("<QII", (seq | 1) + 1, 0xDEADBEEF, 0) + os.urandom(size - 16)
            os.pwrite(fd, garbage, 0)  # an even sequence, a CRC that does not match
            ctx.detail["garbage_seq"] = (seq | 1) + 1
        ctx.detail["command_record_bytes"] = size
    finally:
        os.close(fd)
    ctx.detail["truncate_attempts"] = attempts
    return t


def truncation_refused(detail: dict[str, Any], plc: list[str]) -> bool:
    """The row's own condition: every ftruncate refused (EPERM from the seals, or
    EINVAL on a read-only descriptor), the scan process alive and keeping its cycle
    (no SIGBUS), the hung process killed and restarted."""
    attempts = detail.get("truncate_attempts", {})
    refused = bool(attempts) and not any(v == "ALLOWED" for v in attempts.values())
    return (
        refused
        and detail.get("plc_exit_code") is None
        and "garbage_seq" in detail
        and scan_kept_its_cycle(detail, plc)
    )


def plc_alive_then_restarted(ctx: Any) -> None:
    """The scan process still runs (a SIGBUS would have ended it, exit 135), and
    the supervisor restarted the hung communication process."""
    time.sleep(0.5)
    ctx.detail["plc_exit_code"] = ctx.stack.procs["plc"].popen.poll()
    if ctx.detail["plc_exit_code"] is not None:
        return
    wait_restarted(ctx)


def _rows() -> list[Any]:
    from bench.faults.vocabulary import SLACK_S, STOP_BOUND_S, Fault, Reaction

    return [
        Fault(
            "comm_torn_restart",
            "in FAULT (e-stop, reset refused while held, e-stop released), the "
            "communication process killed mid-write (its record's sequence odd) and "
            "restarted: no arm, disable or reset that nobody gave - still FAULT",
            torn_restart,
            Reaction.FAULT_EVENT,
            0.5 + SLACK_S,
            after_s=2.0,
            then=after_torn_restart,
            stack_kw=STACK_KW,
            check=no_act_without_a_person,
        ),
        Fault(
            "comm_truncates_image",
            "a holder of the communication process's descriptors ftruncates every "
            "region (refused: sealed), writes garbage into the command record (CRC "
            "wrong): stale command, setpoints 0 within hb timeout+ramp+cycle, the scan "
            "keeps its cycle (no SIGBUS), restarted; no AUTO until re-arm",
            truncate_image,
            Reaction.ZERO,
            STOP_BOUND_S,
            after_s=4.0,
            then=plc_alive_then_restarted,
            rearm=True,
            stack_kw=STACK_KW,
            check=truncation_refused,
        ),
    ]


COMM_FAULTS = _rows()

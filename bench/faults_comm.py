"""Fault rows of the communication process (freedom from interference, issue 17).

The PLC runs with ``--stats-s`` so it prints the scan's jitter every
``STATS_S``; each row reads those lines for the window of the fault and puts
the scan's jitter during the fault in the row: the scan keeps its cycle while
the OPC-UA process is killed or stopped, the command goes stale, the machine
stops within the watchdog bound, the supervisor restarts the process, and
only an operator re-arm brings AUTO back (the campaign's own invariants).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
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

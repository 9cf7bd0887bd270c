"""One fault on a fresh stack (``run_fault``) and its verdict (``evaluate``).

On top of each row's own reaction, every row checks the campaign's
invariants: no track setpoint above its limit, none growing after the fault,
no AUTO again without an operator re-arm.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.faults.inject import (
    joined,
    last_own_status_before_replay,
    nav_endpoint,
    ok_write,
    read_status,
)
from bench.faults.vocabulary import CFG, CRUISE_MPS, STOPPING, Ctx, Fault, Reaction
from bench.observe import (
    SpuriousStop,
    TcpLinkCutter,
    bus,
    cruise_script,
    first_bad_status,
    first_drive_frame,
    retry_spurious,
    start_driving,
)
from bench.stack import Stack
from bench.vm import time_scale
from dbc.contract import FOREIGN_SENDER, McuMode, Mode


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
                start_driving(stack, script, nav_args=nav_endpoint(ctx))
            else:  # navigation alive, the PLC in STOCK
                stack.start_nav(script, arm=False, extra=nav_endpoint(ctx))
                time.sleep(2.5)
            onset = fault.inject(ctx)
            time.sleep(fault.after_s / 2)
            if fault.then:
                fault.then(ctx)
            time.sleep(fault.after_s / 2)
            if fault.rearm:
                _rearm(ctx)
            if fault.reaction is Reaction.FAULT_LATCHED:
                ctx.detail["status_faults"] = asyncio.run(read_status(stack, "Faults"))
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
    joined(ctx)
    detail = dict(ctx.detail)
    if onset == -1.0:
        found = first_bad_status(ctx.stack.bus_log)
        onset = found[0] if found else detail.get("injected_unix_s", 0.0)
    elif onset == -2.0:
        onset = float(s.t_s[-1]) if s.t_s.size else 0.0
    elif onset == -4.0:
        found = last_own_status_before_replay(ctx.stack.bus_log, detail.pop("replayed_data"))
        onset = found if found is not None else 0.0
    reaction = None
    ok = True
    if fault.reaction is Reaction.ZERO:
        reaction = _delta(first_drive_frame(log, onset, zero=True), onset)
    elif fault.reaction is Reaction.STOPPING:
        idx = np.flatnonzero((d.t_s >= onset) & np.isin(d.plc_mode, STOPPING))
        reaction = float(d.t_s[idx[0]] - onset) if idx.size else None
        ok &= _silent_at_end(d, s)
    elif fault.reaction is Reaction.MCU_STOCK:
        idx = np.flatnonzero((s.t_s >= onset) & (s.mode == int(McuMode.STOCK)))
        reaction = float(s.t_s[idx[0]] - onset) if idx.size else None
        ok &= bool(s.t_s.size) and abs(s.left_mps[-1]) < 0.01 and abs(s.right_mps[-1]) < 0.01
    elif fault.reaction is Reaction.FAULT_LATCHED:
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
    elif fault.reaction is Reaction.REFUSED:
        events = [ln for ln in plc_lines if ln.startswith("EVENT ")]
        refusals = [ln for ln in events if "arm refused" in ln]
        detail["event"] = refusals[0] if refusals else (events[-1] if events else "")
        # the row's own check names its reason; the default: no standstill
        ok &= bool(refusals) and (fault.check is not None or "measured standstill" in refusals[0])
        ok &= not any("mode=ARMING" in ln or "mode=AUTO" in ln for ln in events)
        detail["plc_frames"] = int(d.t_s.size)
        ok &= d.t_s.size == 0  # the bus carried no frame from the PLC
        moving = s.t_s >= onset
        detail["measured_at_arm_mps"] = (
            round(float(np.abs(s.left_mps[moving][:1]).max()), 3) if moving.any() else None
        )
        reaction = 0.0
    elif fault.reaction is Reaction.SAFE_STOP_THEN_FAULT:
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
    elif fault.reaction is Reaction.FAULT_EVENT:
        mono = detail.pop("monotonic_onset")
        events = [ln for ln in plc_lines if ln.startswith("EVENT ") and "mode=FAULT" in ln]
        if events:
            reaction = float(events[0].split("t=", 1)[1].split()[0]) - mono
    elif fault.reaction is Reaction.CONTINUES:
        after = d.t_s >= onset
        ok &= bool(after.sum() > 50) and bool(np.all(d.plc_mode[after] == int(Mode.AUTO)))
        if after.sum() > 1:
            detail["max_frame_gap_ms"] = round(float(np.diff(d.t_s[after]).max()) * 1e3, 1)
        if fault.name.startswith("command_"):
            ok &= ok_write(ctx)
        if fault.name == "opcua_write_storm":
            ok &= detail.get("writes", 0) > 0 and detail["refused"] == detail["writes"]
        reaction = 0.0
    if fault.reaction is not Reaction.CONTINUES:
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

"""The fault campaign's rows of a misbehaving LiDAR under the protective field guard.

The stack runs as the other guard rows do (bench/faults/guard_stack.py: the guard judging
the demo plant's frames from its start pose, an empty approach ahead); while
the machine cruises in AUTO, a console line to mcu-sim (which casts the
frames, sim/guard_scene.py ``GuardLidar.control``) makes the sensor
misbehave for ``FAULT_S``:

- ``guard_nan_stamp``: the sensor's clock jumps 20 minutes ahead (its
  packets' timestamps make no sense against the guard's clock; the frame
  across the jump has no capture time at all). The guard judges no such
  frame, so its latest good frame ages past ``guard.frame_timeout_s``: FAULT
  on the bus (never the last CLEAR), and the frame counter stands.
- ``guard_blind_nan``: every distance 0 in the data packets (no return at
  all: a blind sensor): fewer than ``min_returns`` returns in the field,
  FAULT from the next frame.
- ``guard_dirty_window``: every return a few centimetres in front of the
  window (mud on it): more than ``guard.blocked_share`` within
  ``guard.min_range_m``, FAULT from the next frame.

Each row passes when the PLC leaves AUTO within its bound (``Reaction.STOPPING``)
and, from the bus log, the guard sent FAULT within the same bound and for as
long as the sensor misbehaved, its Guard_Status frames E2E-valid (the PLC
stops on the guard's word, not on a broken stream), the guard judged frames
again once the sensor was well (a bad frame is dropped, it does not kill the
judge; before the fix the first NaN stamp ended the reader thread for good),
and the PLC's stop names the guard's fault (for the NaN stamps: or its own
check that FrameCounter stands, which fires at the same timeout).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from bench.faults.guard_stack import GUARD_KW
from bench.faults.vocabulary import CFG, SLACK_S, Ctx, Fault, Reaction
from bench.stack import GUARD_BENCH
from dbc import cycle_time_s, e2e_profile, load_database
from dbc.contract import GUARD_STATUS, GuardState
from safety.e2e import E2EReceiver, E2EStatus

FAULT_S = 3.0  # how long the sensor misbehaves
_STATUS_S = cycle_time_s(GUARD_STATUS)
_FRAME_S = CFG.guard.frame_period_s
_DETECT_S = 0.15  # the guard judging one frame on a loaded 2-core machine
_KW = GUARD_KW
# A bad stamp: the last good frame (at most a frame period old) ages past the timeout.
NAN_STAMP_BOUND_S = GUARD_BENCH["frame_timeout_s"] + _STATUS_S + SLACK_S
# A blind or dirty frame: the next frame is judged FAULT.
BLIND_BOUND_S = _FRAME_S + _DETECT_S + _STATUS_S + SLACK_S


def _sensor(kind: str) -> Callable[[Ctx], float]:
    """The LiDAR misbehaves (``lidar KIND FAULT_S`` to mcu-sim) from now."""

    def inject(ctx: Ctx) -> float:
        ctx.detail["bus_log"] = str(ctx.stack.bus_log)
        t = time.time()
        ctx.stack.control("mcu-sim", f"lidar {kind} {FAULT_S:g}")
        ctx.detail["injected_unix_s"] = t
        return t

    return inject


def guard_states(bus_log: Path) -> list[tuple[float, int, int, E2EStatus]]:
    """(time, GuardState, FrameCounter, E2E status) of every Guard_Status frame."""
    msg = load_database().get_message_by_name(GUARD_STATUS)
    rx = E2EReceiver(**e2e_profile(msg), sync_counter=1)
    out = []
    for frame in can.LogReader(str(bus_log)):
        if frame.is_error_frame or frame.is_extended_id or frame.arbitration_id != msg.frame_id:
            continue
        status = rx.check(bytes(frame.data))
        v = msg.decode(bytes(frame.data), decode_choices=False)
        out.append((frame.timestamp, int(v["GuardState"]), int(v["FrameCounter"]), status))
    return out


def _guard_faulted(
    bound_s: float, counter_stands: bool, stop_causes: tuple[str, ...] = ("guard fault",)
) -> Callable[[dict[str, Any], list[str]], bool]:
    """The row's own condition: the guard's FAULT on the bus within bound_s of
    the onset, E2E-valid, for as long as the sensor misbehaves; with
    ``counter_stands`` its FrameCounter stands meanwhile (no frame judged);
    afterwards it judges frames again (its judging path did not die); the
    PLC's stop names one of ``stop_causes`` (the guard's fault; for frames the
    guard cannot judge also the PLC's own check that FrameCounter stands: both
    fire at guard.frame_timeout_s, whichever scan sees it first)."""
    fault = int(GuardState.FAULT)

    def check(detail: dict[str, Any], plc: list[str]) -> bool:
        onset = detail["injected_unix_s"]
        frames = guard_states(Path(detail.pop("bus_log")))
        after = [f for f in frames if onset <= f[0] <= onset + FAULT_S - 0.2]
        first = next((f for f in after if f[1] == fault), None)
        detail["guard_fault_s"] = None if first is None else round(first[0] - onset, 4)
        during = [f for f in after if first is not None and f[0] >= first[0]]
        detail["guard_frames_after_fault"] = len(during)
        detail["guard_fault_share"] = (
            round(sum(f[1] == fault for f in during) / len(during), 3) if during else 0.0
        )
        valid = all(f[3] in (E2EStatus.OK, E2EStatus.SYNC) for f in during)
        detail["guard_e2e_valid"] = valid
        ok = first is not None and first[0] - onset <= bound_s and valid
        ok &= detail["guard_fault_share"] == 1.0
        if counter_stands and during:
            counters = {f[2] for f in during}
            detail["guard_frame_counters_during_fault"] = sorted(counters)[:5]
            ok &= len(counters) == 1
        # The judging path lived through it: once the sensor is well again,
        # frames are judged again (the counter moves on).
        later = [f for f in frames if f[0] > onset + FAULT_S + 0.5]
        detail["guard_judges_again"] = bool(during and later and later[-1][2] != during[-1][2])
        ok &= detail["guard_judges_again"]
        stops = [
            ln for ln in plc if ln.startswith("EVENT ") and ("SAFE_STOP" in ln or "FAULT" in ln)
        ]
        detail["plc_event"] = stops[0] if stops else ""
        ok &= bool(stops) and any(cause in stops[0] for cause in stop_causes)
        return bool(ok)

    return check


GUARD_FAULTS: list[Fault] = [
    Fault(
        "guard_nan_stamp",
        "guard FAULT within guard.frame_timeout_s (the sensor's clock jumps), PLC stops",
        _sensor("nan-stamp"),
        Reaction.STOPPING,
        NAN_STAMP_BOUND_S,
        after_s=FAULT_S + 2.0,
        stack_kw=_KW,
        check=_guard_faulted(
            NAN_STAMP_BOUND_S, counter_stands=True, stop_causes=("guard fault", "FrameCounter")
        ),
    ),
    Fault(
        "guard_blind_nan",
        "guard FAULT from the next frame (every distance 0: no return), PLC stops",
        _sensor("nan-points"),
        Reaction.STOPPING,
        BLIND_BOUND_S,
        after_s=FAULT_S + 2.0,
        stack_kw=_KW,
        check=_guard_faulted(BLIND_BOUND_S, counter_stands=False),
    ),
    Fault(
        "guard_dirty_window",
        "guard FAULT from the next frame (returns just in front of the window), PLC stops",
        _sensor("dirty-window"),
        Reaction.STOPPING,
        BLIND_BOUND_S,
        after_s=FAULT_S + 2.0,
        stack_kw=_KW,
        check=_guard_faulted(BLIND_BOUND_S, counter_stands=False),
    ),
]

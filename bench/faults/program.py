"""The fault campaign's rows for the PLC program's own checks of its safety inputs.

- ``guard_field_too_short``: Guard_Status keeps coming CLEAR, E2E-valid and
  from new LiDAR frames, but its FieldLength is shorter than the stopping
  distance at the machine's speed: the PLC safe-stops at once.
- ``guard_counter_frozen``: Guard_Status keeps coming CLEAR and E2E-valid,
  but its FrameCounter stops (the guard's LiDAR path stopped): the PLC
  safe-stops within ``guard.frame_timeout_s``.
- ``stock_replay_arm``: in STOCK the MCU falls silent and a recorded stream
  of 100 MCU_Status frames (STOCK, standstill, RemoteReady) is replayed in a
  loop; E2E accepts 85 of every 100, but every operator arm is refused: the
  stream is never in sequence for ``e2e.arm_sequence_frames``.

For the guard rows a stand-in takes over the guard's place on the bus: the
real guard is told to fall silent (its ``silent`` control line), and the
stand-in continues its E2E sequence from the guard's last frame, so the PLC
sees an unbroken, valid stream. Its frames are built with cantools from the
DBC (the guard's last frame decoded, the one signal changed, encoded again)
and protected with safety/e2e.py's sender.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import can

from bench.faults.guard_stack import GUARD_POSE
from bench.faults.inject import REPLAY_PERIOD_S
from bench.faults.vocabulary import CFG, SLACK_S, Ctx, Fault, Reaction
from bench.observe import STATUS_ID, raw_frames
from bench.stack import GUARD_BENCH
from dbc import cycle_time_s, e2e_profile, load_database
from dbc.contract import GUARD_STATUS, GuardState
from safety.e2e import SEQUENCE_MODULO, E2ESender, sequence_of

_GUARD = load_database().get_message_by_name(GUARD_STATUS)
_PROFILE = e2e_profile(_GUARD)
_CYCLE_S = cycle_time_s(_GUARD)
_QUIET_S = 3 * _CYCLE_S  # no Guard_Status this long: the real guard is silent
_TAKEOVER_S = 6.0  # the real guard stays silent this long; the stand-in sends meanwhile
_SHORT_FIELD_M = 0.6  # below guard.min_length_m: short at any speed
_REPLAYED = 100
_FRAMES_MODULO = int(_GUARD.get_signal_by_name("FrameCounter").maximum) + 1


def _last_guard_frame(node: can.BusABC, ctx: Ctx) -> bytes:
    """Silence the real guard and return its last Guard_Status."""
    last: bytes | None = None
    deadline = time.monotonic() + 5.0
    while last is None:  # one frame of the running guard first
        m = node.recv(0.1)
        if m is not None and m.arbitration_id == _GUARD.frame_id:
            last = bytes(m.data)
        if time.monotonic() > deadline:
            raise RuntimeError("no Guard_Status on the bus")
    ctx.stack.control("guard", f"silent {_TAKEOVER_S:g}")
    seen = time.monotonic()
    while time.monotonic() - seen < _QUIET_S:
        m = node.recv(0.01)
        if m is not None and m.arbitration_id == _GUARD.frame_id:
            last, seen = bytes(m.data), time.monotonic()
    return last


def fake_guard(name: str, change: Callable[[dict[str, Any], int], None]) -> Callable[[Ctx], float]:
    """Take the guard's place: CLEAR Guard_Status frames continuing its E2E
    sequence; ``change(values, i)`` alters the i-th frame's signals."""

    def inject(ctx: Ctx) -> float:
        node = can.Bus(interface="remote", channel=ctx.stack.channel)
        last = _last_guard_frame(node, ctx)
        values = _GUARD.decode(last, decode_choices=False)
        values["GuardState"] = int(GuardState.CLEAR)
        ctx.detail["last_guard_frame"] = {
            k: values[k] for k in ("FieldLength", "FrameCounter", "GuardState")
        }
        sender = E2ESender(
            _PROFILE["data_id"],
            _PROFILE["ext_bit"],
            (sequence_of(last, _PROFILE["ext_bit"]) + 1) % SEQUENCE_MODULO,
        )

        def frame(i: int) -> can.Message:
            change(values, i)
            data = sender.protect(_GUARD.encode(values))
            return can.Message(arbitration_id=_GUARD.frame_id, data=data, is_extended_id=False)

        onset = time.time()
        node.send(frame(0))
        ctx.detail["injected_unix_s"] = onset
        ctx.detail["stand_in"] = name

        def send() -> None:
            try:
                i, t = 1, time.monotonic()
                while time.monotonic() - t < _TAKEOVER_S - 0.5:
                    time.sleep(max(0.0, t + i * _CYCLE_S - time.monotonic()))
                    node.send(frame(i))
                    i += 1
                ctx.detail["stand_in_frames"] = i
            finally:
                node.shutdown()

        thread = threading.Thread(target=send, daemon=True)
        thread.start()
        ctx.threads.append(thread)
        return onset

    return inject


def _short_field(values: dict[str, Any], i: int) -> None:
    values["FieldLength"] = _SHORT_FIELD_M
    if i % 2:  # a new LiDAR frame every other Guard_Status (10 Hz frames, 20 Hz status)
        values["FrameCounter"] = (int(values["FrameCounter"]) + 1) % _FRAMES_MODULO


def _frozen_counter(values: dict[str, Any], i: int) -> None:
    """Everything as the guard last said, the frame number too."""


def _stopped_because(text: str) -> Callable[[dict[str, Any], list[str]], bool]:
    def check(detail: dict[str, Any], lines: list[str]) -> bool:
        stops = [ln for ln in lines if ln.startswith("EVENT ") and "mode=SAFE_STOP" in ln]
        detail["safe_stop_event"] = stops[0] if stops else ""
        return bool(stops) and text in stops[0]

    return check


def replay_and_arm(ctx: Ctx) -> float:
    """In STOCK the MCU falls silent and its last 100 MCU_Status frames are
    replayed in a loop; meanwhile the operator arms again and again."""
    recorded = raw_frames(ctx.stack.bus_log, STATUS_ID)[-_REPLAYED:]
    if len(recorded) < _REPLAYED:
        raise RuntimeError(f"only {len(recorded)} MCU_Status frames recorded")
    node = can.Bus(interface="remote", channel=ctx.stack.channel)
    done = threading.Event()

    def replay() -> None:
        try:
            i = 0
            while not done.is_set():
                m = recorded[i % _REPLAYED]
                node.send(can.Message(arbitration_id=STATUS_ID, data=m.data, is_extended_id=False))
                i += 1
                time.sleep(REPLAY_PERIOD_S)
            ctx.detail["replayed_sent"] = i
        finally:
            node.shutdown()

    onset = time.time()
    ctx.stack.control("mcu-sim", "silent on")
    thread = threading.Thread(target=replay, daemon=True)
    thread.start()
    ctx.threads.append(thread)
    time.sleep(1.0)  # past the first jump and the sync frames: E2E accepts the replay
    arms = 0
    t_end = time.monotonic() + 6.0
    while time.monotonic() < t_end:  # arms at every phase of the 2 s loop
        ctx.stack.operator("arm")
        arms += 1
        time.sleep(0.3)
    done.set()
    ctx.detail["arms"] = arms
    ctx.detail["replayed_frames"] = _REPLAYED
    return onset


def _replay_refused(detail: dict[str, Any], lines: list[str]) -> bool:
    """Every arm refused; the replayed stream refused by name at least once
    (an arm that meets the jump itself is refused as 'no valid MCU status')."""
    refusals = [ln for ln in lines if ln.startswith("EVENT ") and "arm refused" in ln]
    stream = [ln for ln in refusals if "MCU status stream in sequence for only" in ln]
    detail["refusals"] = len(refusals)
    detail["refused_for_the_stream"] = len(stream)
    detail["event"] = stream[0] if stream else (refusals[0] if refusals else "")
    return len(refusals) == detail.get("arms", -1) and len(stream) >= 1


_GUARD_KW = {"guard": "none", "guard_plant": "demo:1", "start_pose": GUARD_POSE}

PROGRAM_FAULTS: list[Fault] = [
    Fault(
        "guard_field_too_short",
        "Guard_Status CLEAR, E2E-valid, new frames, but FieldLength 0.6 m, shorter than "
        "the stopping distance at 0.5 m/s: PLC safe-stops at once",
        fake_guard("short field", _short_field),
        Reaction.STOPPING,
        0.05 + SLACK_S,
        after_s=3.0,
        stack_kw=_GUARD_KW,
        check=_stopped_because("protective field too short"),
    ),
    Fault(
        "guard_counter_frozen",
        "Guard_Status CLEAR and E2E-valid, FrameCounter frozen (the LiDAR path "
        "stopped): PLC safe-stops within guard.frame_timeout_s",
        fake_guard("frozen FrameCounter", _frozen_counter),
        Reaction.STOPPING,
        GUARD_BENCH["frame_timeout_s"] + 0.05 + SLACK_S,
        after_s=4.0,
        stack_kw=_GUARD_KW,
        check=_stopped_because("guard verdict not from new LiDAR frames"),
    ),
    Fault(
        "stock_replay_arm",
        f"STOCK, MCU silent, {_REPLAYED} recorded MCU_Status frames replayed in a loop: "
        f"every arm refused (in sequence for fewer than e2e.arm_sequence_frames = "
        f"{CFG.e2e.arm_sequence_frames}), the PLC sends nothing",
        replay_and_arm,
        Reaction.REFUSED,
        0.1 + SLACK_S,
        after_s=1.0,
        drive=False,
        check=_replay_refused,
    ),
]

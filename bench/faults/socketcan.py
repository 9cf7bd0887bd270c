"""The fault campaign's SocketCAN rows: what only a kernel CAN stack can do.

They run on ``turner bench faults --can-interface socketcan --can-channel vcan0``
(in the VM of bench/vm.py where the host kernel has no CAN) and are skipped on
the hub. The injections act on the interface itself, with iproute2, as the
kernel would see a real controller do it; the line that makes the fault goes
to an iproute2 batch process started before the onset (a process start takes
about a second under TCG and would count as the PLC's reaction):

- ``socketcan_txqueue_full``: the PLC's own transmit queue fills, like a
  controller that cannot get a frame out: a prio qdisc whose filter (cls_basic
  with the canid ematch) sends the ids the DBC gives the PLC to a band that
  holds one frame (netem, 10 s delay, limit 1), so every further ``send`` of
  the PLC fails with ENOBUFS. On vcan every node shares the interface's queue;
  holding the whole queue (the first attempt) also held the MCU's status
  frames, and the PLC stopped on "MCU status lost" before its own send failed,
  which a real bus, where each node has its own controller, would not do.
  The other nodes' frames pass the second band unheld. The PLC latches FAULT
  (CAN bus error) and stays alive; once the queue drains (qdisc removed) an
  operator reset and re-arm drive again, without a restart.
- ``socketcan_link_down_up``: ``ip link set vcan0 down``, 1 s, ``up``: sends
  fail with ENETDOWN, the same FAULT, the same recovery.
- ``socketcan_foreign_own_id``: another socket sends well-formed
  PLC_DriveCommand frames (and unknown IDs) while the PLC is in STOCK: the
  kernel's receive filters (from the DBC) pass the PLC's own ID, so the
  foreign sender is seen (FAULT, 'foreign sender on 0x100'), and keep the
  unknown IDs out (the PLC's unknown_id counter stays 0).
"""

from __future__ import annotations

import asyncio
import subprocess
import time
from collections.abc import Callable
from typing import Any

import can

from bench.faults.inject import read_status
from bench.faults.vocabulary import SLACK_S, Ctx, Fault, Reaction
from bench.observe import DRIVE_ID
from bench.vm import time_scale
from dbc import e2e_profile, load_database
from dbc.contract import DRIVE_COMMAND, PLC_NODE
from safety.e2e import E2ESender

UNKNOWN_ID = 0x7F0  # not in the DBC: the kernel filter drops it


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


def _tc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["tc", *args], capture_output=True, text=True, timeout=10)


def _socketcan_bus(ctx: Ctx) -> can.BusABC:
    interface, channel = ctx.stack.can_bus or ("socketcan", "vcan0")
    return can.Bus(interface=interface, channel=channel)


def _channel(ctx: Ctx) -> str:
    return (ctx.stack.can_bus or ("socketcan", "vcan0"))[1]


def plc_frame_ids() -> list[int]:
    """The ids the DBC has the PLC send: the frames its own controller queues."""
    return sorted(m.frame_id for m in load_database().messages if PLC_NODE in m.senders)


def hold_commands(channel: str, frame_ids: list[int]) -> list[list[str]]:
    """tc commands that hold these ids' frames in a one-frame queue, the rest unheld.

    Band 1:1 (netem, 10 s, limit 1) gets the filtered ids; every other frame
    goes to band 1:2 by the priomap (CAN frames have priority 0).
    """
    match = "canid(" + " ".join(f"sff 0x{i:x}" for i in frame_ids) + ")"
    dev = ["dev", channel]
    return [
        ["qdisc", "replace", *dev, "root", "handle", "1:", "prio", "bands", "2",
         "priomap", *["1"] * 16],
        ["qdisc", "add", *dev, "parent", "1:1", "handle", "10:", "netem", "delay", "10s",
         "limit", "1"],
        ["filter", "add", *dev, "parent", "1:", "prio", "1", "basic", "match", match,
         "flowid", "1:1"],
    ]  # fmt: skip


class _Batch:
    """An iproute2 batch (``tc -batch -``, ``ip -batch -``) started ahead of the
    fault, so that the injection is one line on its stdin and not a process
    start, which alone takes about a second under TCG and would count as the
    PLC's reaction. ``ready`` is a line whose effect ``applied`` sees: once it
    holds, the batch is running and reads the next line at once."""

    def __init__(self, tool: str, ready: str, applied: Callable[[], bool]) -> None:
        self.proc = subprocess.Popen(
            [tool, "-batch", "-"], stdin=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.send(ready)
        deadline = time.monotonic() + 10.0 * time_scale()
        while not applied():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{tool} -batch did not apply {ready!r}: {self.close()}")
            time.sleep(0.01)

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> str:
        """'' when every line was applied, else what the tool said."""
        _, err = self.proc.communicate(timeout=10.0 * time_scale())
        return "" if self.proc.returncode == 0 else (err or "").strip()


def _batch_line(args: list[str]) -> str:
    return " ".join(f'"{a}"' if " " in a else a for a in args)


def _txqueue_full(ctx: Ctx) -> float:
    ch = _channel(ctx)
    *prepare, hold = hold_commands(ch, plc_frame_ids())
    ctx.detail["tc"] = [_batch_line(c) for c in (*prepare, hold)]
    for args in prepare[:-1]:
        _tc(*args)
    # The netem band in place holds nothing yet: no filter sends a frame there.
    batch = _Batch(
        "tc", _batch_line(prepare[-1]), lambda: "netem" in _tc("qdisc", "show", "dev", ch).stdout
    )
    ctx.detail["monotonic_onset"] = time.monotonic()
    t = time.time()
    batch.send(_batch_line(hold))
    error = batch.close()
    if error:
        ctx.detail["tc_error"] = error
    return t


def _txqueue_drains(ctx: Ctx) -> None:
    _tc("qdisc", "del", "dev", _channel(ctx), "root")
    _reset_when_frames_flow(ctx)


def _link_down(ctx: Ctx) -> float:
    ch = _channel(ctx)
    alias = f"turner-fault-{time.monotonic_ns()}"
    batch = _Batch(
        "ip",
        f"link set dev {ch} alias {alias}",
        lambda: (
            alias
            in subprocess.run(["ip", "link", "show", ch], capture_output=True, text=True).stdout
        ),
    )
    ctx.detail["monotonic_onset"] = time.monotonic()
    t = time.time()
    batch.send(f"link set dev {ch} down")
    error = batch.close()
    if error:
        ctx.detail["ip_error"] = error
    return t


def _link_up(ctx: Ctx) -> None:
    _ip("link", "set", _channel(ctx), "up")
    _reset_when_frames_flow(ctx)


def _reset_when_frames_flow(ctx: Ctx) -> None:
    """The operator resets once the bus is back (frames arrive again)."""
    time.sleep(1.0)
    ctx.stack.operator("reset")
    plc = ctx.stack.procs["plc"]
    try:
        plc.wait_for_line(r"EVENT .*mode=STOCK", 5.0 * time_scale())
        ctx.detail["reset_to_stock"] = True
    except (TimeoutError, RuntimeError):
        ctx.detail["reset_to_stock"] = False


def _send_error_seen(text: str):
    def check(detail: dict[str, Any], plc_lines: list[str]) -> bool:
        event = next((ln for ln in plc_lines if "mode=FAULT" in ln), "")
        detail["event"] = event
        detail["send_error"] = text
        # python-can's socketcan send error goes to the PLC's log (stderr), the
        # FAULT's reason to stdout
        return "CAN bus error" in event and bool(detail.get("reset_to_stock"))

    return check


def _foreign_own_id(ctx: Ctx) -> float:
    db = load_database()
    drive = db.get_message_by_name(DRIVE_COMMAND)
    profile = e2e_profile(drive)
    sender = E2ESender(profile["data_id"], profile["ext_bit"])
    raw = drive.encode({sig.name: 0 for sig in drive.signals} | {"RemoteRequest": 1})
    ctx.detail["unknown_id_before"] = asyncio.run(read_status(ctx.stack, "Can_unknown_id"))
    with _socketcan_bus(ctx) as node:  # opened first: under TCG that alone takes ~0.1 s
        ctx.detail["monotonic_onset"] = time.monotonic()
        t = time.time()
        for _ in range(30):
            node.send(
                can.Message(arbitration_id=UNKNOWN_ID, data=b"\xaa" * 8, is_extended_id=False)
            )
            node.send(
                can.Message(arbitration_id=DRIVE_ID, data=sender.protect(raw), is_extended_id=False)
            )
            time.sleep(0.01)
    return t


def _filters_kept_unknown_out(detail: dict[str, Any], _plc: list[str]) -> bool:
    return detail.get("unknown_id_before") == 0 and detail.get("unknown_id_after") == 0


def _read_unknown_after(ctx: Ctx) -> None:
    ctx.detail["unknown_id_after"] = asyncio.run(read_status(ctx.stack, "Can_unknown_id"))


SOCKETCAN_FAULTS: list[Fault] = [
    Fault(
        "socketcan_txqueue_full",
        "the PLC's queue held (its ids to a one-frame band): send fails with ENOBUFS; "
        "PLC latches FAULT "
        "(CAN bus error), stays alive; after the queue drains reset and re-arm drive again",
        _txqueue_full,
        Reaction.FAULT_EVENT,
        0.1 + SLACK_S,
        after_s=3.0,
        then=_txqueue_drains,
        rearm=True,
        check=_send_error_seen("ENOBUFS"),
        bus="socketcan",
    ),
    Fault(
        "socketcan_link_down_up",
        "vcan0 down for 1 s: send fails with ENETDOWN; PLC latches FAULT, stays alive; "
        "after up reset and re-arm drive again",
        _link_down,
        Reaction.FAULT_EVENT,
        0.1 + SLACK_S,
        after_s=3.0,
        then=_link_up,
        rearm=True,
        check=_send_error_seen("ENETDOWN"),
        bus="socketcan",
    ),
    Fault(
        "socketcan_foreign_own_id",
        "another socket sends PLC_DriveCommand (and unknown IDs) in STOCK: the kernel "
        "filters pass 0x100 -> FAULT 'foreign sender on 0x100', no frame from the PLC; "
        "the unknown IDs never reach the PLC",
        _foreign_own_id,
        Reaction.FAULT_LATCHED,
        0.1 + SLACK_S,
        after_s=1.5,
        drive=False,
        then=_read_unknown_after,
        check=_filters_kept_unknown_out,
        bus="socketcan",
    ),
]

"""`turner vm checks [--out FILE] [--channel vcan0]`: the CAN link's
SocketCAN-only paths on a real kernel CAN stack, as JSON.

Run where vcan0 exists (the VM of bench/vm.py, or one's own Linux with vcan):
the PLC's ``CanLink`` on a python-can socketcan bus, another socket on the same
interface as the rest of the bus. Each check is ``{"passed": bool, ...figures}``:

- ``kernel_filters``: the link installed one filter per DBC receive ID (and its
  own) in the kernel; a frame with an ID the DBC does not name, sent by another
  socket, never reaches the link (unknown_id stays 0) while MCU_Status does;
- ``rcvbuf``: the receive buffer is at least ``gateway.socketcan.RCVBUF_BYTES``;
- ``foreign_own_id``: a PLC_DriveCommand from another socket passes the
  filters and is reported as a foreign sender;
- ``error_frames``: an error frame of class bus-off is counted and raises the
  link's CAN bus error;
- ``enobufs``: a transmit queue that holds one frame (txqueuelen 1 and netem
  limit 1) makes the link's send fail with ENOBUFS, counted as a bus error,
  never raised into the scan; after the queue drains a send works again;
- ``kernel_timestamps``: a received frame carries the kernel's receive time
  (between the send and the receive call's return, before the latter).

Needs root for ``ip``/``tc`` (the VM's guest is root).
"""

from __future__ import annotations

import subprocess
import time
from typing import Any

import can

from dbc import load_database
from dbc.contract import DRIVE_COMMAND_ID, MCU_STATUS_ID, Mode
from gateway import socketcan
from gateway.can_link import CanLink
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage


def _wait(predicate, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return bool(predicate())


def _drive_out() -> OutputImage:
    out = OutputImage()
    out.transmit_drive_command = True
    out.mode = Mode.AUTO
    return out


def run_checks(channel: str = "vcan0") -> dict[str, Any]:
    db = load_database()
    status_id, drive_id = MCU_STATUS_ID, DRIVE_COMMAND_ID
    results: dict[str, Any] = {}
    bus = can.Bus(interface="socketcan", channel=channel)
    other = can.Bus(interface="socketcan", channel=channel)
    link = CanLink(bus, TurnerConfig())
    link.start()
    try:
        info = link.socketcan or {}
        expected = {m.frame_id for m in db.messages if not m.is_extended_frame}
        other.send(can.Message(arbitration_id=0x7F0, data=b"\xaa" * 8, is_extended_id=False))
        other.send(can.Message(arbitration_id=status_id, data=bytes(8), is_extended_id=False))
        got = _wait(lambda: link.counters["rx_frames"] >= 1)
        time.sleep(0.2)
        c = link.counters
        results["kernel_filters"] = {
            "passed": bool(info.get("in_kernel"))
            and info.get("filters") == len(expected)
            and got
            and c["unknown_id"] == 0
            and c["rx_frames"] == 1,
            "filters": info.get("filters"),
            "dbc_ids": len(expected),
            "in_kernel": info.get("in_kernel"),
            "rx_frames": c["rx_frames"],
            "unknown_id": c["unknown_id"],
        }
        results["rcvbuf"] = {
            "passed": int(info.get("rcvbuf_bytes", 0)) >= socketcan.RCVBUF_BYTES,
            "rcvbuf_bytes": info.get("rcvbuf_bytes"),
        }

        image = InputImage()
        other.send(can.Message(arbitration_id=drive_id, data=bytes(8), is_extended_id=False))
        _wait(lambda: link.counters["own_id_received"] >= 1)
        link.update_inputs(image)
        results["foreign_own_id"] = {
            "passed": image.health.foreign_sender and link.counters["own_id_received"] == 1,
            "own_id_received": link.counters["own_id_received"],
        }

        link.update_inputs(image)  # clear the latches
        other.send(
            can.Message(
                arbitration_id=socketcan.CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8), dlc=8
            )
        )
        _wait(lambda: link.counters["error_frames"] >= 1)
        link.update_inputs(image)
        results["error_frames"] = {
            "passed": link.counters["error_frames"] == 1
            and link.counters["bus_off"] == 1
            and image.health.can_bus_error,
            "error_frames": link.counters["error_frames"],
            "bus_off": link.counters["bus_off"],
        }

        results["enobufs"] = _enobufs(link, channel)
        results["kernel_timestamps"] = _kernel_timestamps(bus, other, status_id)
    finally:
        link.close()
        other.shutdown()
        bus.shutdown()
    results["passed"] = all(r["passed"] for r in results.values())
    return results


def _enobufs(link: CanLink, channel: str) -> dict[str, Any]:
    out = _drive_out()
    subprocess.run(["ip", "link", "set", channel, "txqueuelen", "1"], check=True)
    qdisc = ["tc", "qdisc", "replace", "dev", channel, "root", "netem", "delay", "10s", "limit"]
    subprocess.run([*qdisc, "1"], check=True)
    before = link.counters["bus_errors"]
    errors = []

    def capture(record) -> None:
        errors.append(record.getMessage())

    import logging

    handler = logging.Handler()
    handler.emit = capture  # type: ignore[method-assign]
    logging.getLogger("gateway.can_link").addHandler(handler)
    try:
        now = 0.0
        for _ in range(10):  # one per DBC cycle: the first is queued, the rest fail
            link.transmit(out, now)
            now += 0.1
        failed = link.counters["bus_errors"] - before
    finally:
        subprocess.run(["tc", "qdisc", "del", "dev", channel, "root"], check=True)
        subprocess.run(["ip", "link", "set", channel, "txqueuelen", "10"], check=True)
        logging.getLogger("gateway.can_link").removeHandler(handler)
    sent_before = link.counters["tx_frames"]
    link.transmit(out, now + 1.0)
    recovered = link.counters["tx_frames"] == sent_before + 1
    text = " | ".join(errors)
    return {
        "passed": failed >= 8 and "No buffer space" in text and recovered,
        "send_failures": failed,
        "error": text[:200],
        "send_works_after": recovered,
    }


def _kernel_timestamps(bus: can.BusABC, other: can.BusABC, frame_id: int) -> dict[str, Any]:
    """A plain receive on a second bus: its timestamp is the kernel's."""
    probe = can.Bus(interface="socketcan", channel=bus.channel)  # type: ignore[attr-defined]
    try:
        t_send = time.time()
        other.send(can.Message(arbitration_id=frame_id, data=bytes(8), is_extended_id=False))
        time.sleep(0.2)  # the frame waits in the socket: the kernel stamped it on arrival
        msg = probe.recv(1.0)
        t_recv = time.time()
    finally:
        probe.shutdown()
    if msg is None:
        return {"passed": False, "error": "nothing received"}
    return {
        "passed": t_send <= msg.timestamp <= t_recv and t_recv - msg.timestamp >= 0.15,
        "age_at_recv_s": round(t_recv - msg.timestamp, 4),
    }

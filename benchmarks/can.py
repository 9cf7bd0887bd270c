"""CAN codec rates, the bus load of the DBC, the link's scan cost (`turner perf can`).

Prints one JSON object (``--json``) or a short table:

- ``codec``: cantools encode / decode rate in frames/s for PLC_DriveCommand
  and MCU_Status, each with its E2E step (protect on encode, CRC + counter
  check on decode), as the PLC and the MCU simulator do them;
- ``bus_load``: worst-case load in percent of the bitrate per message at its
  DBC cycle time (11-bit IDs, worst-case bit stuffing), the total, and
  whether it stays within the 30 % budget (exit status 1 if not);
- ``scan_side_us``: what ``CanLink.transmit`` and ``CanLink.update_inputs``
  cost the scan thread (p50/p99/max, microseconds) on a virtual bus while an
  MCU peer sends its status at 50 Hz;
- ``link_faults``: reaction times of the link, measured in real time: bad
  MCU_Status frames sent at the DBC cycle (bad CRC, frozen counter, wrong DLC,
  counter jump) until ``mcu_e2e_error`` shows in the input image, and back
  after valid frames; a flood of 5 000 unknown IDs (link throughput and the
  delay of the valid frame behind it); a python-can-remote hub killed under a
  running link until ``can_bus_error`` (``--no-hub`` skips that one).
"""

from __future__ import annotations

import logging
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from dbc import BITRATE_BPS, bus_load, e2e_profile, frame_bits_worst_case, load_database
from dbc.contract import DRIVE_COMMAND, MCU_STATUS, Mode
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage
from safety.e2e import E2EReceiver, E2ESender, E2EStatus, protect

BUS_LOAD_BUDGET_PCT = 30.0


def _rate(fn: Callable[[int], Any], n: int) -> float:
    """Frames per second of fn over n frames (best of three runs)."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, time.perf_counter() - t0)
    return n / best


def _values(msg, **overrides: float) -> dict[str, float]:
    out = {s.name: (min(s.choices) if s.choices else 0) for s in msg.signals}
    out.update(overrides)
    return out


def codec_rates(n: int) -> dict[str, dict[str, float]]:
    db = load_database()
    out: dict[str, dict[str, float]] = {}
    for name, values in (
        (
            DRIVE_COMMAND,
            {"RemoteRequest": 1, "PlcMode": 2, "LeftTrackSetpoint": 0.4,
             "RightTrackSetpoint": -0.25, "DrumSetpoint": 3.0},
        ),
        (
            MCU_STATUS,
            {"McuMode": 1, "LeftTrackSpeed": 0.39, "RightTrackSpeed": -0.24, "DrumSpeed": 2.98},
        ),
    ):  # fmt: skip
        msg = db.get_message_by_name(name)
        profile = e2e_profile(msg)
        data_id, ext_bit = profile["data_id"], profile["ext_bit"]
        full = _values(msg, **values)
        sender = E2ESender(data_id, ext_bit)

        def encode(_i: int, msg=msg, full=full, sender=sender) -> bytes:
            return sender.protect(msg.encode(full, strict=True))

        seq = [protect(data_id, msg.encode(full), c, ext_bit) for c in range(240)]
        receiver = E2EReceiver(**profile, max_counter_delta=1, sync_counter=15)
        for f in seq[:16]:
            receiver.check(f)
        # the timed decode must take the OK path, not an error shortcut
        assert all(receiver.check(f) is E2EStatus.OK for f in seq[16:] + seq)

        def decode(i: int, msg=msg, seq=seq, receiver=receiver) -> dict:
            frame = seq[i % 240]
            receiver.check(frame)
            return msg.decode(frame, decode_choices=False)

        out[name] = {
            "encode_e2e_frames_per_s": round(_rate(encode, n)),
            "decode_e2e_frames_per_s": round(_rate(decode, n)),
            "encode_only_frames_per_s": round(_rate(lambda _i, m=msg, f=full: m.encode(f), n)),
            "decode_only_frames_per_s": round(
                _rate(lambda i, m=msg, s=seq: m.decode(s[i % 240], decode_choices=False), n)
            ),
        }
    return out


def bus_load_report(bitrate: int) -> dict[str, Any]:
    db = load_database()
    per_message = {
        m.name: {
            "id": f"0x{m.frame_id:03X}",
            "dlc": m.length,
            "cycle_ms": m.cycle_time,
            "bits_worst_case": frame_bits_worst_case(m.length),
            "load_pct": round(pct, 3),
        }
        for m in db.messages
        for pct in [bus_load(bitrate)[m.name]]
    }
    total = bus_load(bitrate)["total"]
    return {
        "bitrate_bps": bitrate,
        "per_message": per_message,
        "total_pct": round(total, 3),
        "budget_pct": BUS_LOAD_BUDGET_PCT,
        "within_budget": total <= BUS_LOAD_BUDGET_PCT,
    }


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    us = sorted(s * 1e6 for s in samples_s)
    return {
        "p50": round(statistics.median(us), 2),
        "p99": round(us[min(len(us) - 1, int(0.99 * len(us)))], 2),
        "max": round(us[-1], 2),
        "mean": round(statistics.fmean(us), 2),
    }


def scan_side_cost(scans: int) -> dict[str, Any]:
    """transmit + update_inputs timed on a virtual bus, with an MCU peer at 50 Hz
    and a listener that drains the drive commands (so queues stay short)."""
    from gateway.can_link import CanLink

    db = load_database()
    channel = f"perf-can-{uuid.uuid4().hex}"
    link_bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    link = CanLink(link_bus, TurnerConfig())
    link.start()
    stop = threading.Event()
    mcu = db.get_message_by_name(MCU_STATUS)
    profile = e2e_profile(mcu)
    sender = E2ESender(profile["data_id"], profile["ext_bit"])

    def mcu_peer() -> None:
        full = _values(mcu, McuMode=1)
        while not stop.wait(0.02):
            data = sender.protect(mcu.encode(full))
            peer.send(can.Message(arbitration_id=mcu.frame_id, data=data, is_extended_id=False))
            while peer.recv(0) is not None:
                pass

    thread = threading.Thread(target=mcu_peer, daemon=True)
    thread.start()
    out = OutputImage(
        mode=Mode.AUTO,
        transmit_drive_command=True,
        remote_request=True,
        left_track_setpoint_mps=0.3,
        right_track_setpoint_mps=0.35,
        drum_setpoint_rps=3.0,
    )
    image = InputImage()
    tx, rx = [], []
    period = 0.01
    t_next = time.monotonic()
    try:
        for i in range(scans):
            t0 = time.perf_counter()
            link.update_inputs(image)
            t1 = time.perf_counter()
            link.transmit(out, i * period)
            t2 = time.perf_counter()
            rx.append(t1 - t0)
            tx.append(t2 - t1)
            t_next += 0.002  # five times faster than real time; still a live peer
            time.sleep(max(0.0, t_next - time.monotonic()))
    finally:
        stop.set()
        thread.join(timeout=2)
        counters = link.counters
        link.close()
        link_bus.shutdown()
        peer.shutdown()
    return {
        "scans": scans,
        "bus": "virtual",
        "transmit": _percentiles(tx),
        "update_inputs": _percentiles(rx),
        "tx_frames": counters["tx_frames"],
        "rx_frames": counters["rx_frames"],
    }


def _poll(predicate: Callable[[], bool], timeout_s: float = 5.0) -> float | None:
    """Seconds until predicate() holds (polled every 0.1 ms), None on timeout."""
    t0 = time.perf_counter()
    while not predicate():
        if time.perf_counter() - t0 > timeout_s:
            return None
        time.sleep(0.0001)
    return time.perf_counter() - t0


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else round(seconds * 1e3, 2)


def link_fault_reactions() -> dict[str, Any]:
    from gateway.can_link import CanLink

    db = load_database()
    cfg = TurnerConfig()
    mcu = db.get_message_by_name(MCU_STATUS)
    profile = e2e_profile(mcu)
    data_id, ext_bit = profile["data_id"], profile["ext_bit"]
    cycle_s = mcu.cycle_time / 1000.0
    full = _values(mcu, McuMode=1)
    channel = f"perf-can-{uuid.uuid4().hex}"
    link_bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    link = CanLink(link_bus, cfg)
    link.start()
    image = InputImage()
    counter = [0]

    def valid() -> can.Message:
        counter[0] = (counter[0] + 1) % 240
        data = protect(data_id, mcu.encode(full), counter[0], ext_bit)
        return can.Message(arbitration_id=mcu.frame_id, data=data, is_extended_id=False)

    def bad_crc() -> can.Message:
        msg = valid()
        msg.data[0] ^= 0xFF
        return msg

    def frozen() -> can.Message:
        data = protect(data_id, mcu.encode(full), counter[0], ext_bit)
        return can.Message(arbitration_id=mcu.frame_id, data=data, is_extended_id=False)

    def wrong_dlc() -> can.Message:
        msg = valid()
        return can.Message(arbitration_id=mcu.frame_id, data=msg.data[:6], is_extended_id=False)

    def jump() -> can.Message:
        counter[0] = (counter[0] + 4) % 240
        data = protect(data_id, mcu.encode(full), counter[0], ext_bit)
        return can.Message(arbitration_id=mcu.frame_id, data=data, is_extended_id=False)

    def flag() -> bool:
        link.update_inputs(image)
        return image.health.mcu_e2e_error

    def fresh(previous) -> bool:
        """A valid frame newer than ``previous`` reached the image."""
        link.update_inputs(image)
        return image.mcu is not previous

    def send_at_cycle(make: Callable[[], can.Message], until: Callable[[], bool]) -> float | None:
        t0 = time.perf_counter()
        for _ in range(50):
            peer.send(make())
            if _poll(until, timeout_s=cycle_s) is not None:
                return time.perf_counter() - t0
        return None

    out: dict[str, Any] = {
        "mcu_status_cycle_ms": mcu.cycle_time,
        "max_consecutive_errors": cfg.e2e.max_consecutive_errors,
    }
    try:
        for name, make in (
            ("bad_crc", bad_crc),
            ("frozen_counter", frozen),
            ("wrong_dlc", wrong_dlc),
            ("counter_jump", jump),
        ):
            send_at_cycle(valid, lambda: fresh(image.mcu) and not flag())  # healthy first
            before = dict(link.counters)
            snapshot = image.mcu
            reaction = send_at_cycle(make, flag)
            link.update_inputs(image)
            forwarded = image.mcu is not snapshot  # every valid frame makes a new one
            after = link.counters
            recovery = send_at_cycle(valid, lambda s=snapshot: fresh(s) and not flag())
            out[name] = {
                "reaction_ms": _ms(reaction),
                "recovery_ms": _ms(recovery),
                "dropped": sum(
                    after[k] - before[k]
                    for k in ("wrong_crc", "repeated", "wrong_length", "wrong_sequence")
                ),
                "bad_frame_forwarded": forwarded,
            }
        # flood: 5 000 unknown IDs back to back, then one valid frame
        n_flood = 5000
        link.update_inputs(image)
        last_rx = image.mcu.received_s
        rx_before = link.counters["rx_frames"]
        t0 = time.perf_counter()
        for i in range(n_flood):
            peer.send(can.Message(arbitration_id=0x700 + (i % 0x80), data=bytes(8),
                                  is_extended_id=False))  # fmt: skip
        sent_s = time.perf_counter() - t0
        peer.send(valid())
        t_valid = time.perf_counter()

        def valid_seen() -> bool:
            link.update_inputs(image)
            return image.mcu.received_s != last_rx

        behind = _poll(valid_seen, timeout_s=30)
        total_s = time.perf_counter() - t0
        handled = link.counters["rx_frames"] - rx_before
        out["unknown_id_flood"] = {
            "frames": n_flood,
            "handled": handled,
            "link_frames_per_s": round(handled / total_s),
            "peer_send_s": round(sent_s, 3),
            "valid_frame_delay_ms": _ms(None if behind is None else time.perf_counter() - t_valid),
            "e2e_error_during_flood": image.health.mcu_e2e_error,
        }
    finally:
        link.close()
        link_bus.shutdown()
        peer.shutdown()
    return out


def hub_death_reaction() -> dict[str, Any]:
    """Kill a python-can-remote hub under a running link; time to can_bus_error."""
    quiet = logging.getLogger("gateway")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # the errors below are the point of the test
    try:
        return _hub_death_reaction()
    finally:
        quiet.setLevel(level)


def _hub_death_reaction() -> dict[str, Any]:
    from gateway.can_bus import close_bus, open_bus
    from gateway.can_link import CanLink
    from plc.config import Can

    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "hub.log"
        with log_path.open("w") as log_file:
            hub = subprocess.Popen(
                [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "perf",
                 "-H", "127.0.0.1", "-p", "0"],
                stdout=subprocess.DEVNULL, stderr=log_file,
            )  # fmt: skip
        try:
            port = None
            deadline = time.monotonic() + 30
            while port is None and time.monotonic() < deadline:
                m = re.search(r"ws://localhost:(\d+)/", log_path.read_text())
                port = m.group(1) if m else None
                time.sleep(0.02)
            if port is None:
                return {"error": "hub did not start"}
            bus = open_bus(Can(interface="remote", channel=f"ws://127.0.0.1:{port}/"))
            link = CanLink(bus, TurnerConfig())
            link.start()
            image = InputImage()
            out = OutputImage(mode=Mode.AUTO, transmit_drive_command=True, remote_request=True)
            t = [0.0]

            def scan() -> bool:  # what the PLC's scan does: transmit, read health
                t[0] += 0.01
                link.transmit(out, t[0])
                link.update_inputs(image)
                return image.health.can_bus_error

            for _ in range(10):
                scan()
            healthy = not image.health.can_bus_error
            hub.kill()
            hub.wait(timeout=10)
            detect = _poll(scan, timeout_s=10)
            for _ in range(100):  # the scan goes on calling; nothing raises
                scan()
            counters = link.counters
            link.close()
            close_bus(bus)
            return {
                "healthy_before": healthy,
                "detect_ms": _ms(detect),
                "bus_errors": counters["bus_errors"],
                "scan_survived": True,
            }
        finally:
            if hub.poll() is None:
                hub.kill()
                hub.wait(timeout=10)


def measure(
    frames: int = 20_000, scans: int = 3_000, bitrate: int = BITRATE_BPS, hub: bool = True
) -> dict[str, Any]:
    """The report: codec rates, bus load, scan-side cost, link fault reactions."""
    report = {
        "codec": codec_rates(frames),
        "bus_load": bus_load_report(bitrate),
        "scan_side_us": scan_side_cost(scans),
        "link_faults": link_fault_reactions(),
    }
    if hub:
        report["link_faults"]["hub_killed"] = hub_death_reaction()
    return report

"""`turner perf can`: CAN codec rates, the bus load of the DBC, the link's scan cost.

Prints one JSON object (``--json``) or a short table:

- ``codec``: cantools encode / decode rate in frames/s for PLC_DriveCommand
  and MCU_Status, each with its E2E step (protect on encode, CRC + counter
  check on decode), as the PLC and the MCU simulator do them;
- ``bus_load``: worst-case load in percent of the bitrate per message at its
  DBC cycle time (11-bit IDs, worst-case bit stuffing), the total, and
  whether it stays within the 30 % budget (exit status 1 if not);
- ``scan_side_us``: what ``CanLink.transmit`` and ``CanLink.update_inputs``
  cost the scan thread (p50/p99/max, microseconds) on a virtual bus while an
  MCU peer sends its status at 50 Hz.
"""

from __future__ import annotations

import argparse
import json
import statistics
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import can

from dbc import BITRATE_BPS, bus_load, e2e_data_id, frame_bits_worst_case, load_database
from plc.config import TurnerConfig
from plc.image import InputImage, Mode, OutputImage
from safety.e2e import E2EReceiver, E2ESender, E2EStatus, protect

BUS_LOAD_BUDGET_PCT = 30.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.add_argument(
        "--frames", type=int, default=20_000, help="frames per codec measurement (default 20000)"
    )
    parser.add_argument(
        "--scans", type=int, default=3_000, help="scans for the scan-side cost (default 3000)"
    )
    parser.add_argument(
        "--bitrate", type=int, default=BITRATE_BPS, help="bus bitrate in bit/s (default 500000)"
    )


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
            "PLC_DriveCommand",
            {"RemoteRequest": 1, "PlcMode": 2, "LeftTrackSetpoint": 0.4,
             "RightTrackSetpoint": -0.25, "DrumSetpoint": 3.0},
        ),
        (
            "MCU_Status",
            {"McuMode": 1, "LeftTrackSpeed": 0.39, "RightTrackSpeed": -0.24, "DrumSpeed": 2.98},
        ),
    ):  # fmt: skip
        msg = db.get_message_by_name(name)
        data_id = e2e_data_id(msg)
        full = _values(msg, **values)
        sender = E2ESender(data_id)

        def encode(_i: int, msg=msg, full=full, sender=sender) -> bytes:
            return sender.protect(msg.encode(full, strict=True))

        seq = [protect(data_id, msg.encode(full), c) for c in range(16)]
        receiver = E2EReceiver(data_id, msg.length, max_counter_delta=1)
        # the timed decode must take the OK path, not an error shortcut
        assert all(receiver.check(f) is E2EStatus.OK for f in seq + seq)

        def decode(i: int, msg=msg, seq=seq, receiver=receiver) -> dict:
            frame = seq[i % 16]
            receiver.check(frame)
            return msg.decode(frame, decode_choices=False)

        out[name] = {
            "encode_e2e_frames_per_s": round(_rate(encode, n)),
            "decode_e2e_frames_per_s": round(_rate(decode, n)),
            "encode_only_frames_per_s": round(_rate(lambda _i, m=msg, f=full: m.encode(f), n)),
            "decode_only_frames_per_s": round(
                _rate(lambda i, m=msg, s=seq: m.decode(s[i % 16], decode_choices=False), n)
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
    mcu = db.get_message_by_name("MCU_Status")
    sender = E2ESender(e2e_data_id(mcu))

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


def run(args: argparse.Namespace) -> int:
    report = {
        "codec": codec_rates(args.frames),
        "bus_load": bus_load_report(args.bitrate),
        "scan_side_us": scan_side_cost(args.scans),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        load = report["bus_load"]
        for name, row in report["codec"].items():
            print(
                f"{name:18s} encode+E2E {row['encode_e2e_frames_per_s']:>8,} frames/s   "
                f"decode+E2E {row['decode_e2e_frames_per_s']:>8,} frames/s"
            )
        for name, row in load["per_message"].items():
            print(f"{name:18s} {row['cycle_ms']:>5} ms  DLC {row['dlc']}  {row['load_pct']:6.3f} %")
        print(
            f"bus load total {load['total_pct']:.2f} % of {load['bitrate_bps']} bit/s "
            f"(budget {load['budget_pct']:.0f} %)"
        )
        side = report["scan_side_us"]
        print(
            f"scan side: transmit p99 {side['transmit']['p99']} us, "
            f"update_inputs p99 {side['update_inputs']['p99']} us"
        )
    return 0 if report["bus_load"]["within_budget"] else 1


def main() -> int:  # `python -m bench.perf_can`, before the dispatcher exists
    parser = argparse.ArgumentParser(prog="turner perf can", description=__doc__.splitlines()[0])
    configure(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())

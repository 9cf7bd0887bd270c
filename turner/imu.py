"""`turner imu`: read the MTi's Xbus (a recording or a live port) and print what it says.

    turner imu --replay results/2026-12-25/sensors-xbus/imu-xbus.bin
    turner imu --port /dev/ttyUSB0 --seconds 5        # the machine's MTi, live
    turner imu --port socket://10.0.0.7:4001          # behind a serial-to-network converter

The bytes go through navigation's own decoder (sensing.xbus) and its frame
conversion (nav/imu_xbus.py): one line per message up to --samples (sensor
time, roll, pitch, yaw rate in the machine's frame, acceleration, status
word), then the decoder's counters (messages, bad checksums, resyncs,
unknown ids, oversize, malformed) and the sensor clock's span and rate. A
recording is what `turner nav --imu-raw-log` wrote: the bytes as they came
off the port, cut anywhere (a cut message is counted, not an error).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

GAP_S = 0.1  # sensor time between two messages (100 Hz: 0.01 s) longer than this is a gap


def configure(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--replay", metavar="FILE", help="a recording of the port's bytes")
    src.add_argument("--port", metavar="URL", help="a device, pty or socket://host:port")
    parser.add_argument("--baud-rate", type=int, default=115200, help="live port (115200)")
    parser.add_argument("--seconds", type=float, default=5.0, help="live: read this long (5)")
    parser.add_argument(
        "--samples", type=int, default=10, help="print the first N messages (10; 0: none)"
    )
    parser.add_argument("--json", action="store_true", help="the counters as JSON")


def _line(m) -> str:  # type: ignore[no-untyped-def]
    from nav.imu_xbus import machine_attitude, machine_yaw_rate
    from sensing.xbus import SAMPLE_TIME_FINE_HZ

    att = machine_attitude(m)
    rate = machine_yaw_rate(m)
    stf = m.sample_time_fine
    acc = m.acceleration_mps2
    return (
        (f"t_sensor={stf / SAMPLE_TIME_FINE_HZ:.4f} s  " if stf is not None else "t_sensor=-  ")
        + (
            f"roll={math.degrees(att[0]):+.3f} deg pitch={math.degrees(att[1]):+.3f} deg  "
            if att
            else ""
        )
        + (f"yaw_rate={rate:+.5f} rad/s  " if rate is not None else "")
        + (f"acc=({acc[0]:+.3f},{acc[1]:+.3f},{acc[2]:+.3f}) m/s2  " if acc else "")
        + (f"status=0x{m.status_word:08x}" if m.status_word is not None else "")
    )


def run(args: argparse.Namespace) -> int:
    from sensing.xbus import SAMPLE_TIME_FINE_HZ, SAMPLE_TIME_FINE_WRAP_S, XbusDecoder

    dec = XbusDecoder()
    messages = []
    if args.replay:
        try:
            data = Path(args.replay).read_bytes()
        except OSError as err:
            print(f"turner imu: cannot read {args.replay}: {err.strerror}", file=sys.stderr)
            return 2
        for i in range(0, len(data), 4096):  # as a port hands them over
            messages += dec.feed(data[i : i + 4096])
    else:
        import serial

        try:
            port = serial.serial_for_url(args.port, baudrate=args.baud_rate, timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as err:
            print(f"turner imu: cannot open {args.port}: {err}", file=sys.stderr)
            return 1
        end = time.monotonic() + args.seconds
        try:
            while time.monotonic() < end:
                messages += dec.feed(port.read(4096))
        finally:
            port.close()
    for m in messages[: max(0, args.samples)]:
        print(_line(m))
    ticks = [m.sample_time_fine for m in messages if m.sample_time_fine is not None]
    steps: list[float] = []
    if len(ticks) > 1:  # unwrapped: the counter wraps at 2**32
        pairs = zip(ticks, ticks[1:], strict=False)
        steps = [((b - a) % 2**32) / SAMPLE_TIME_FINE_HZ for a, b in pairs]
        steps = [s for s in steps if s < 0.5 * SAMPLE_TIME_FINE_WRAP_S]
    span_s = sum(steps)
    rate_hz = (len(ticks) - 1) / span_s if span_s > 0 else math.nan
    gaps = [s for s in steps if s > GAP_S]  # the sensor silent (or its messages lost)
    counters = dec.counters.as_dict()
    figures = {
        "sensor_span_s": round(span_s, 4),
        "rate_hz": round(rate_hz, 2),
        "gaps": len(gaps),
        "longest_gap_s": round(max(gaps, default=0.0), 4),
    }
    if args.json:
        print(json.dumps({**counters, **figures}))
    else:
        print(
            "counters: " + ", ".join(f"{k} {v}" for k, v in counters.items())
            + f"; sensor time {span_s:.2f} s at {rate_hz:.1f} Hz; gaps over {GAP_S:g} s: "
            f"{len(gaps)} (longest {figures['longest_gap_s']:.3f} s)"
        )  # fmt: skip
    return 0 if messages else 1

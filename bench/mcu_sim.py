"""`turner mcu-sim`: the MCU simulator as a process on a real CAN bus.

A real-time loop around bench.mcu.McuSimulator: it sleeps in ``bus.recv``
until the simulator's next deadline (a cyclic frame or the PLC timeout), so
timeouts are caught when they expire, not at the next poll. Stdin takes
fault-injection lines (acknowledged on stdout); mode changes are printed as
they happen. ``--truth-log`` writes the plant's true state as CSV.
"""

from __future__ import annotations

import argparse
import csv
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TextIO

import can

from bench.mcu import McuParams, McuSimulator, plant_params_from
from bench.plant import Plant
from plc.config import ConfigError, load_config

TRUTH_COLUMNS = (
    "t_s",
    "x_m",
    "y_m",
    "yaw_rad",
    "left_mps",
    "right_mps",
    "drum_rps",
    "left_cmd_mps",
    "right_cmd_mps",
    "mcu_mode",
    "unix_s",
)
TRUTH_FLUSH_S = 0.5
DRAIN_MAX_FRAMES = 200


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--can-interface", help="python-can interface (default: config / env)")
    parser.add_argument("--can-channel", help="python-can channel (default: config / env)")
    parser.add_argument("--config", metavar="FILE", help="turner TOML configuration")


def open_bus(args: argparse.Namespace, config_can: object) -> can.BusABC:
    """Flags first, then CAN_INTERFACE/CAN_CHANNEL and python-can's own config
    files, then the [can] section of the turner configuration."""
    if args.can_interface or args.can_channel:
        return can.Bus(
            interface=args.can_interface or config_can.interface,  # type: ignore[attr-defined]
            channel=args.can_channel or config_can.channel,  # type: ignore[attr-defined]
        )
    if os.environ.get("CAN_INTERFACE"):
        return can.Bus()
    return can.Bus(
        interface=config_can.interface,  # type: ignore[attr-defined]
        channel=config_can.channel,  # type: ignore[attr-defined]
    )


def close_bus(bus: can.BusABC) -> None:
    """Shut a bus down, also one whose hub has gone (no traceback at exit)."""
    try:
        bus.shutdown()
    except Exception:  # noqa: BLE001 - a remote bus with a dead hub fails here
        bus._is_shutdown = True  # python-can would retry (and fail again) in __del__


def start_stdin_reader() -> queue.Queue[str]:
    """Lines from stdin on a queue; EOF just ends the reader (no quit)."""
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        for line in sys.stdin:
            if line.strip():
                lines.put(line.strip())

    threading.Thread(target=read, name="stdin", daemon=True).start()
    return lines


class TruthLog:
    """CSV of the plant's true state, flushed at least every 0.5 s."""

    def __init__(self, path: str | Path, rate_hz: float) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = open(path, "w", newline="")  # noqa: SIM115
        self._csv = csv.writer(self._file)
        self._csv.writerow(TRUTH_COLUMNS)
        self.period_s = 1.0 / rate_hz
        self.next_s = 0.0
        self._last_flush = time.monotonic()

    def write(self, sim: McuSimulator, t_s: float) -> None:
        s = sim.plant.state
        self._csv.writerow(
            (
                f"{t_s:.4f}",
                f"{s.x_m:.5f}",
                f"{s.y_m:.5f}",
                f"{s.yaw_rad:.6f}",
                f"{s.left_mps:.5f}",
                f"{s.right_mps:.5f}",
                f"{s.drum_rps:.4f}",
                f"{sim.left_cmd_mps:.5f}",
                f"{sim.right_cmd_mps:.5f}",
                sim.mode.name,
                f"{time.time():.6f}",
            )
        )
        self.next_s += self.period_s
        if self.next_s <= t_s:
            self.next_s = t_s + self.period_s
        now = time.monotonic()
        if now - self._last_flush >= TRUTH_FLUSH_S:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        self._file.flush()
        self._file.close()


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument("--truth-log", metavar="FILE", help="CSV of the true plant state")
    parser.add_argument("--truth-rate-hz", type=float, default=100.0, help="truth log rate")
    parser.add_argument("--plant-dt-s", type=float, default=0.005, help="plant integration step")
    parser.add_argument("--x0", type=float, default=0.0, help="start x, m (ENU east)")
    parser.add_argument("--y0", type=float, default=0.0, help="start y, m (ENU north)")
    parser.add_argument("--yaw0", type=float, default=0.0, help="start yaw, rad from east")
    d = McuParams()
    parser.add_argument("--plc-timeout-s", type=float, default=d.plc_timeout_s)
    parser.add_argument("--max-track-speed-mps", type=float, default=d.max_track_speed_mps)
    parser.add_argument("--max-drum-speed-rps", type=float, default=d.max_drum_speed_rps)
    parser.add_argument("--track-accel-mps2", type=float, default=d.track_accel_mps2)
    parser.add_argument("--max-e2e-errors", type=int, default=d.max_e2e_errors)
    parser.add_argument("--track-tau-s", type=float, default=None, help="drive lag (0.15)")
    parser.add_argument("--drum-tau-s", type=float, default=None, help="drum lag (0.4)")
    parser.add_argument("--left-slip", type=float, default=None, help="slip ratio 0..1")
    parser.add_argument("--right-slip", type=float, default=None, help="slip ratio 0..1")
    parser.add_argument("--yaw-slip", type=float, default=None, help="yaw-rate slip 0..1")
    parser.add_argument("--encoder-cpr", type=int, default=None, help="counts per revolution")
    parser.add_argument("--no-imu", action="store_true", help="do not send IMU_Motion")
    parser.add_argument("--seed", type=int, default=0, help="IMU noise seed")


def _build(args: argparse.Namespace) -> tuple[McuSimulator, object]:
    config = load_config(args.config)
    params = McuParams(
        max_track_speed_mps=args.max_track_speed_mps,
        max_drum_speed_rps=args.max_drum_speed_rps,
        track_accel_mps2=args.track_accel_mps2,
        plc_timeout_s=args.plc_timeout_s,
        max_e2e_errors=args.max_e2e_errors,
        send_imu=not args.no_imu,
    )
    plant_params = plant_params_from(
        config.machine,
        track_tau_s=args.track_tau_s,
        drum_tau_s=args.drum_tau_s,
        left_slip=args.left_slip,
        right_slip=args.right_slip,
        yaw_slip=args.yaw_slip,
        encoder_counts_per_rev=args.encoder_cpr,
    )
    plant = Plant(plant_params, args.x0, args.y0, args.yaw0)
    return McuSimulator(params, plant, plant_dt_s=args.plant_dt_s, seed=args.seed), config.can


def run(args: argparse.Namespace) -> int:
    try:
        sim, config_can = _build(args)
    except ConfigError as err:
        print(f"mcu-sim: {err}", file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"mcu-sim: invalid parameter: {err}", file=sys.stderr)
        return 2
    if not args.truth_rate_hz >= 1.0:
        print("mcu-sim: --truth-rate-hz must be >= 1", file=sys.stderr)
        return 2
    try:
        bus = open_bus(args, config_can)
    except Exception as err:  # python-can raises many kinds; all mean "no bus"
        print(f"mcu-sim: cannot open CAN bus: {err}", file=sys.stderr)
        return 1

    stop = threading.Event()

    def _on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    truth = TruthLog(args.truth_log, args.truth_rate_hz) if args.truth_log else None
    console = start_stdin_reader()
    t0 = time.monotonic()
    rc = 0
    send_errors = 0
    print(f"READY mcu-sim on {getattr(bus, 'channel_info', bus)}", flush=True)
    try:
        while not stop.is_set():
            now = time.monotonic() - t0
            while not console.empty():
                line = console.get_nowait()
                if line.split()[0].lower() == "quit":
                    print("OK quit", flush=True)
                    stop.set()
                    break
                try:
                    print(sim.control(line, now), flush=True)
                except ValueError as err:
                    print(f"ERR {err}", flush=True)
            deadline = sim.next_due_s()
            if truth is not None:
                deadline = min(deadline, truth.next_s)
            wait_s = min(deadline - now, 0.05)  # 50 ms cap keeps stdin responsive
            if wait_s > 0:
                msg = bus.recv(wait_s)
                if msg is not None:
                    sim.on_frame(msg, time.monotonic() - t0)
                    _print_events(sim)
                    continue
            # Before judging the PLC timeout, take what has already arrived: if
            # this process was stalled (a busy machine), the frames queued
            # meanwhile prove the PLC was alive. Bounded, so a flood cannot
            # starve the cyclic frames.
            for _ in range(DRAIN_MAX_FRAMES):
                msg = bus.recv(0)
                if msg is None:
                    break
                sim.on_frame(msg, time.monotonic() - t0)
            now = time.monotonic() - t0
            for frame in sim.tick(now):
                try:
                    bus.send(frame)
                except can.CanError as err:
                    send_errors += 1
                    if send_errors in (1, 10, 100) or send_errors % 1000 == 0:
                        print(f"mcu-sim: send failed ({send_errors}x): {err}", file=sys.stderr)
            _print_events(sim)
            if truth is not None and now >= truth.next_s:
                truth.write(sim, now)
    except Exception as err:  # the bus went away (hub stopped) or similar
        print(f"mcu-sim: CAN bus lost: {err!r}", file=sys.stderr)
        rc = 1
    finally:
        if truth is not None:
            truth.close()
        close_bus(bus)
    print(f"STOPPED counters {sim.counters}", flush=True)
    return rc


def _print_events(sim: McuSimulator) -> None:
    for t_s, text in sim.pop_events():
        print(f"{text} t={t_s:.3f}", flush=True)

"""The MCU simulator as a process on a real CAN bus (`turner mcu-sim`, turner/mcu_sim.py).

What it does and why, its options and examples: the manual in turner/mcu_sim.py
(`--help` shows it).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TextIO

import can

from dbc import cycle_time_s, load_database
from dbc.contract import IMU_ATTITUDE
from gateway.can_bus import recv_tolerant
from gateway.node_io import close_bus, open_bus, serve_console, start_stdin_reader
from sensing.frames import LocalFrame
from sensing.nmea import FixQuality
from sim import sensor_model
from sim.mcu import IMU_MOTION, McuParams, McuSimulator, plant_params_from
from sim.plant import Plant
from sim.sensors import (
    GnssSimParams,
    GnssSimulator,
    ImuSimParams,
    ImuSimulator,
    NmeaTcpServer,
    TrueState,
)
from sim.terrain import Flat, Ground, track_attitude
from siteconf.config import DEFAULT_ORIGIN, Can, ConfigError, load_site_config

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
    "z_m",
    "roll_rad",
    "pitch_rad",
)
TRUTH_FLUSH_S = 0.5
DRAIN_MAX_FRAMES = 200
SENSOR_STEP_S = 0.005  # GNSS sentences leave within 5 ms of their due time
CLOCK_STEP_S = 0.25  # the wall clock moved this much against the loop's: follow it


def parse_origin(text: str) -> tuple[float, float, float]:
    """'LAT,LON[,H]' (degrees, metres) -> (lat, lon, h); ValueError names the problem."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"origin must be LAT,LON[,H], got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"origin must be LAT,LON[,H] numbers, got {text!r}") from None
    if len(values) == 2:
        values.append(0.0)
    lat, lon, h = values
    LocalFrame(lat, lon, h)  # validates ranges and finiteness
    return lat, lon, h


class TruthLog:
    """CSV of the plant's true state, flushed at least every 0.5 s."""

    def __init__(self, path: str | Path, rate_hz: float, ground: Ground | None = None) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.ground = ground or Flat()
        self._file: TextIO = open(path, "w", newline="")  # noqa: SIM115
        self._csv = csv.writer(self._file)
        self._csv.writerow(TRUTH_COLUMNS)
        self.period_s = 1.0 / rate_hz
        self.next_s = 0.0
        self._last_flush = time.monotonic()

    def write(self, sim: McuSimulator, t_s: float) -> None:
        s = sim.plant.state
        att = track_attitude(self.ground, s.x_m, s.y_m, s.yaw_rad, sim.plant.params.track_gauge_m)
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
                f"{att.z_m:.5f}",
                f"{att.roll_rad:.6f}",
                f"{att.pitch_rad:.6f}",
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


class SensorSim:
    """GNSS over TCP and (optionally) the IMU frames, from the plant's true state on
    the ground.

    Stepped from the simulator's loop after the plant has been advanced;
    ``step`` returns the CAN frames to send (IMU_Motion and IMU_Attitude when
    ``imu``). It also tells the plant how soft the ground under it is."""

    def __init__(
        self,
        gnss: GnssSimParams | None,
        frame: LocalFrame,
        gnss_port: int,
        imu: ImuSimParams | None,
        seed: int,
        ground: Ground | None = None,
    ) -> None:
        self.gnss = GnssSimulator(gnss, frame, seed) if gnss is not None else None
        self.server = NmeaTcpServer(port=gnss_port) if gnss is not None else None
        self.imu = ImuSimulator(imu, seed + 1) if imu is not None else None
        self.ground = ground or Flat()
        db = load_database()
        self._imu_msg = db.get_message_by_name(IMU_MOTION)
        self._att_msg = db.get_message_by_name(IMU_ATTITUDE)
        self._imu_period_s = cycle_time_s(self._imu_msg)
        self._att_period_s = cycle_time_s(self._att_msg)
        self._imu_next_s = 0.0
        self._att_next_s = 0.0
        self._imu_last_s: float | None = None
        self._att_last_s: float | None = None
        self._imu_counter = 0
        self._att_counter = 0
        self._wall_offset_s: float | None = None
        self._gnss_next_s = 0.0
        self._epoch_next_s = 0.0
        self.gnss_epochs_sent = 0

    def next_due_s(self) -> float:
        due = math.inf
        if self.gnss is not None:
            due = self._gnss_next_s
        if self.imu is not None:
            due = min(due, self._imu_next_s, self._att_next_s)
        return due

    def control(self, line: str, now_s: float) -> str | None:
        """A sensor console line, or None when the line is not for the sensors.

        ``gnss-outage SECONDS``: no fix (GGA quality 0, no heading) from now on
        for SECONDS; ``gnss-float SECONDS``: an RTK float solution (decimetres,
        slowly wandering) instead of the fix. Plant time is the loop's time."""
        words = line.split()
        cmd = words[0].lower() if words else ""
        kinds = {"gnss-outage": FixQuality.INVALID, "gnss-float": FixQuality.RTK_FLOAT}
        if cmd not in kinds:
            return None
        if self.gnss is None:
            raise ValueError(f"{cmd}: no GNSS simulator (start with --gnss-port)")
        try:
            duration_s = float(words[1]) if len(words) == 2 else math.nan
        except ValueError:
            duration_s = math.nan
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"usage: {cmd} SECONDS (finite, > 0)")
        self.gnss.force_quality(now_s, now_s + duration_s, kinds[cmd])
        return f"OK {cmd} {duration_s:g} s from t={now_s:.2f} s"

    def set_clock(self, utc_start_s: float) -> None:
        """UTC of day at the loop's t = 0 (the receiver's clock is the wall clock)."""
        if self.gnss is not None:
            self.gnss.params = dataclasses.replace(self.gnss.params, utc_start_s=utc_start_s)

    def follow_wall_clock(self, wall_minus_loop_s: float) -> float | None:
        """Keep the receiver's UTC on the wall clock when the wall clock steps against
        the loop's monotonic one (these VMs' clocks jump by seconds after a pause): the
        start moves by the step in whole epochs. Returns the step, or None."""
        if self.gnss is None:
            return None
        if self._wall_offset_s is None:
            self._wall_offset_s = wall_minus_loop_s
            return None
        step = wall_minus_loop_s - self._wall_offset_s
        if abs(step) < CLOCK_STEP_S:
            return None
        period = 1.0 / self.gnss.params.rate_hz
        whole = round(step / period) * period
        self.set_clock((self.gnss.params.utc_start_s + whole) % 86400.0)
        self._wall_offset_s += whole
        return step

    def truth(self, plant: Plant, t_s: float, x_m: float, y_m: float, yaw_rad: float):
        """The true state at a pose, standing on the ground (height, roll, pitch)."""
        s = plant.state
        v, w = plant.body_speeds(s.left_mps, s.right_mps)
        att = track_attitude(self.ground, x_m, y_m, yaw_rad, plant.params.track_gauge_m)
        return TrueState(
            t_s, x_m, y_m, yaw_rad, v, w, att.z_m, att.roll_rad, att.pitch_rad, s.drum_rps
        )

    def _gnss_step(self, sim: McuSimulator) -> list[str]:
        """Epochs at whole 0.1 s of plant time, the state moved back to them exactly
        (the plant steps in 5 ms, the loop may be late): GGA's UTC is the epoch's."""
        assert self.gnss is not None
        plant = sim.plant
        s = plant.state
        v, w = plant.body_speeds(s.left_mps, s.right_mps)
        rate = self.gnss.params.rate_hz
        lines: list[str] = []
        if s.t_s >= self._epoch_next_s - 1e-9:
            back = s.t_s - self._epoch_next_s
            if 0.0 <= back < 0.05:
                yaw = s.yaw_rad - w * back
                mid = s.yaw_rad - 0.5 * w * back
                truth = self.truth(
                    plant,
                    self._epoch_next_s,
                    s.x_m - v * back * math.cos(mid),
                    s.y_m - v * back * math.sin(mid),
                    yaw,
                )
                lines += self.gnss.step(truth)
            self._epoch_next_s = (math.floor(s.t_s * rate + 1e-9) + 1) / rate
        # Deliver what is due (an epoch here only after a stall of >= 50 ms).
        lines += self.gnss.step(self.truth(plant, s.t_s, s.x_m, s.y_m, s.yaw_rad))
        return lines

    def step(self, sim: McuSimulator, now_s: float) -> list[can.Message]:
        plant = sim.plant
        soil = getattr(self.ground, "soil_slip", None)
        if soil is not None:
            plant.ground_slip = soil(plant.state.x_m, plant.state.y_m)
        out: list[can.Message] = []
        if self.gnss is not None and now_s >= self._gnss_next_s:
            self._gnss_next_s = now_s + SENSOR_STEP_S
            lines = self._gnss_step(sim)
            if lines and self.server is not None:
                self.server.publish(lines)
                self.gnss_epochs_sent += len(lines) // 2
        if self.imu is not None and now_s >= self._imu_next_s:
            self._imu_next_s += self._imu_period_s
            if self._imu_next_s <= now_s:  # a stalled loop: no burst
                self._imu_next_s = now_s + self._imu_period_s
            dt = self._imu_period_s if self._imu_last_s is None else now_s - self._imu_last_s
            self._imu_last_s = now_s
            truth = plant.imu()
            drum = plant.state.drum_rps
            gyro = self.imu.gyro(truth.yaw_rate_radps, max(dt, 1e-3), drum)
            ax, ay = self.imu.accel(truth.accel_x_mps2, truth.accel_y_mps2, max(dt, 1e-3), drum)
            data = self._imu_msg.encode(
                {
                    "YawRate": min(3.0, max(-3.0, gyro)),
                    "AccelX": min(30.0, max(-30.0, ax)),
                    "AccelY": min(30.0, max(-30.0, ay)),
                    "Counter": self._imu_counter,
                    "ImuStatus": 0,
                    "Reserved": 0,
                }
            )
            self._imu_counter = (self._imu_counter + 1) % 16
            out.append(
                can.Message(
                    timestamp=now_s,
                    arbitration_id=self._imu_msg.frame_id,
                    data=data,
                    is_extended_id=False,
                )
            )
        if self.imu is not None and now_s >= self._att_next_s:
            out.append(self._attitude_frame(plant, now_s))
        return out

    def _attitude_frame(self, plant: Plant, now_s: float) -> can.Message:
        """IMU_Attitude: roll and pitch of the machine on the ground, as the IMU sees them."""
        assert self.imu is not None
        self._att_next_s += self._att_period_s
        if self._att_next_s <= now_s:
            self._att_next_s = now_s + self._att_period_s
        dt = self._att_period_s if self._att_last_s is None else now_s - self._att_last_s
        self._att_last_s = now_s
        s = plant.state
        att = track_attitude(self.ground, s.x_m, s.y_m, s.yaw_rad, plant.params.track_gauge_m)
        roll, pitch = self.imu.attitude(att.roll_rad, att.pitch_rad, max(dt, 1e-3), s.drum_rps)
        accel_z = 9.80665 * math.cos(att.roll_rad) * math.cos(att.pitch_rad)
        data = self._att_msg.encode(
            {
                "Roll": min(1.5, max(-1.5, roll)),
                "Pitch": min(1.5, max(-1.5, pitch)),
                "AccelZ": accel_z,
                "Counter": self._att_counter,
                "AttitudeStatus": 0,
                "Reserved": 0,
            }
        )
        self._att_counter = (self._att_counter + 1) % 16
        return can.Message(
            timestamp=now_s, arbitration_id=self._att_msg.frame_id, data=data, is_extended_id=False
        )

    def close(self) -> None:
        if self.server is not None:
            self.server.close()


@dataclasses.dataclass(frozen=True)
class McuSimSettings:
    """Everything `turner mcu-sim` is told: the bus, the plant, the MCU's
    parameters, the sensors, the guard's LiDAR (sim/guard_scene.py)."""

    config: str | None = None
    can_interface: str | None = None
    can_channel: str | None = None
    truth_log: str | None = None
    truth_rate_hz: float = 100.0
    plant_dt_s: float = 0.005
    x0: float = 0.0
    y0: float = 0.0
    yaw0: float = 0.0
    plc_timeout_s: float = McuParams.plc_timeout_s
    max_track_speed_mps: float = McuParams.max_track_speed_mps
    max_drum_speed_rps: float = McuParams.max_drum_speed_rps
    track_accel_mps2: float = McuParams.track_accel_mps2
    max_e2e_errors: int = McuParams.max_e2e_errors
    track_tau_s: float | None = None
    drum_tau_s: float | None = None
    left_slip: float | None = None
    right_slip: float | None = None
    yaw_slip: float | None = None
    drum_load_left: float | None = None
    drum_load_right: float | None = None
    encoder_cpr: int | None = None
    no_imu: bool = False
    seed: int = 0
    gnss_port: int | None = None
    gnss_origin: str = ",".join(map(repr, DEFAULT_ORIGIN))
    gnss_rtk_loss_rate_per_s: float = 0.0
    gnss_latency_s: float = GnssSimParams.latency_s
    imu_sim: bool = False
    sensor_model: str | None = None
    lidar_port: int | None = None
    lidar_plant: str = "demo:1"
    lidar_script: str = "none"
    lidar_objects_log: str | None = None
    lidar_pcap: str | None = None
    lidar_pcap_s: float = 3.0


def _build(
    settings: McuSimSettings, model: sensor_model.SensorModel | None = None
) -> tuple[McuSimulator, Can]:
    config = load_site_config(settings.config)
    params = McuParams(
        max_track_speed_mps=settings.max_track_speed_mps,
        max_drum_speed_rps=settings.max_drum_speed_rps,
        track_accel_mps2=settings.track_accel_mps2,
        plc_timeout_s=settings.plc_timeout_s,
        max_e2e_errors=settings.max_e2e_errors,
        send_imu=not (settings.no_imu or settings.imu_sim),
    )
    plant_params = plant_params_from(
        config.machine,
        track_tau_s=settings.track_tau_s,
        drum_tau_s=settings.drum_tau_s,
        left_slip=settings.left_slip,
        right_slip=settings.right_slip,
        yaw_slip=settings.yaw_slip,
        drum_load_left=settings.drum_load_left,
        drum_load_right=settings.drum_load_right,
        encoder_counts_per_rev=settings.encoder_cpr,
        drum_slip=model.drum_slip() if model is not None else None,
    )
    plant = Plant(plant_params, settings.x0, settings.y0, settings.yaw0)
    return McuSimulator(
        params, plant, plant_dt_s=settings.plant_dt_s, seed=settings.seed
    ), config.can


def _sensor_model(settings: McuSimSettings) -> sensor_model.SensorModel:
    """The --sensor-model file, else realistic errors on flat ground, RTK losses
    only if --gnss-rtk-loss-rate-per-s asks for them."""
    if settings.sensor_model:
        return sensor_model.load(settings.sensor_model)
    return sensor_model.from_table(
        {
            "gnss": {"rtk_loss_rate_per_s": settings.gnss_rtk_loss_rate_per_s},
            "terrain": {
                "slope_east": 0.0,
                "slope_north": 0.0,
                "bump_rms_m": 0.0,
                "soil_slip_rms": 0.0,
            },
            "slip": {"drum_slip": 0.0},
        }
    )


def _sensor_params(
    settings: McuSimSettings, model: sensor_model.SensorModel
) -> tuple[GnssSimParams | None, LocalFrame]:
    lat, lon, h = parse_origin(settings.gnss_origin)
    frame = LocalFrame(lat, lon, h)
    if settings.gnss_port is None:
        return None, frame
    if not 0 <= settings.gnss_port <= 65535:
        raise ValueError(f"--gnss-port must be 0..65535, got {settings.gnss_port}")
    return model.gnss_sim_params(latency_s=settings.gnss_latency_s), frame


def run_mcu_sim(settings: McuSimSettings) -> int:
    """The simulator until SIGTERM/SIGINT: 2 for bad settings, 1 if the bus is lost."""
    try:
        model = _sensor_model(settings)
        sim, config_can = _build(settings, model)
        gnss_params, frame = _sensor_params(settings, model)
    except ConfigError as err:
        print(f"mcu-sim: {err}", file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"mcu-sim: invalid parameter: {err}", file=sys.stderr)
        return 2
    if not settings.truth_rate_hz >= 1.0:
        print("mcu-sim: --truth-rate-hz must be >= 1", file=sys.stderr)
        return 2
    try:
        bus = open_bus(settings, config_can)
    except Exception as err:  # python-can raises many kinds; all mean "no bus"
        print(f"mcu-sim: cannot open CAN bus: {err}", file=sys.stderr)
        return 1
    sensors: SensorSim | None = None
    if gnss_params is not None or settings.imu_sim:
        try:
            sensors = SensorSim(
                gnss_params,
                frame,
                settings.gnss_port or 0,
                model.imu_params() if settings.imu_sim else None,
                settings.seed + 100 + model.seed,
                model.ground(),
            )
        except OSError as err:
            print(
                f"mcu-sim: cannot serve GNSS on port {settings.gnss_port}: {err}", file=sys.stderr
            )
            close_bus(bus)
            return 1
        if sensors.server is not None:
            print(
                f"GNSS NMEA on tcp://{sensors.server.host}:{sensors.server.port} "
                f"(origin {frame.lat0_deg},{frame.lon0_deg},{frame.h0_m})",
                flush=True,
            )

    stop = threading.Event()

    def _on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    from sim import guard_scene

    try:
        lidar = guard_scene.start(
            settings,
            load_site_config(settings.config),
            lambda: (sim.plant.state.x_m, sim.plant.state.y_m, sim.plant.state.yaw_rad),
        )
    except (OSError, ValueError) as err:
        print(f"mcu-sim: cannot start the LiDAR frames: {err}", file=sys.stderr)
        close_bus(bus)
        return 1
    ground = sensors.ground if sensors is not None else None
    truth = (
        TruthLog(settings.truth_log, settings.truth_rate_hz, ground) if settings.truth_log else None
    )
    console = start_stdin_reader()
    t0 = time.monotonic()
    if sensors is not None:
        # t = 0 on a whole 0.1 s of the wall clock: epochs at whole 0.1 s of
        # plant time then are whole 0.1 s of UTC, as a receiver's epochs are.
        wall, mono = time.time(), time.monotonic()
        frac = wall % 0.1
        t0 = mono - frac
        sensors.set_clock(round((wall - frac) % 86400.0, 1))

    def control(line: str, now_s: float) -> str:
        """The sensors' console lines first, the LiDAR's, then the MCU's."""
        reply = sensors.control(line, now_s) if sensors is not None else None
        if reply is None and lidar is not None:
            reply = lidar.control(line, now_s)
        return reply if reply is not None else sim.control(line, now_s)

    rc = 0
    send_errors = 0
    next_clock_check = 0.0
    print(f"READY mcu-sim on {getattr(bus, 'channel_info', bus)}", flush=True)
    try:
        while not stop.is_set():
            now = time.monotonic() - t0
            if sensors is not None and now >= next_clock_check:
                next_clock_check = now + 1.0
                step = sensors.follow_wall_clock(time.time() - now)
                if step is not None:
                    print(f"CLOCK wall clock stepped {step:+.3f} s; GNSS UTC follows", flush=True)
            serve_console(console, control, now, stop)
            deadline = sim.next_due_s()
            if truth is not None:
                deadline = min(deadline, truth.next_s)
            if sensors is not None:
                deadline = min(deadline, sensors.next_due_s())
            wait_s = min(deadline - now, 0.05)  # 50 ms cap keeps stdin responsive
            if wait_s > 0:
                msg = recv_tolerant(bus, wait_s)
                if msg is not None:
                    sim.on_frame(msg, time.monotonic() - t0)
                    _print_events(sim)
                    continue
            # Before judging the PLC timeout, take what has already arrived: if
            # this process was stalled (a busy machine), the frames queued
            # meanwhile prove the PLC was alive. Bounded, so a flood cannot
            # starve the cyclic frames.
            for _ in range(DRAIN_MAX_FRAMES):
                msg = recv_tolerant(bus, 0)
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
            if sensors is not None:
                for frame_out in sensors.step(sim, now):
                    try:
                        bus.send(frame_out)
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
        if sensors is not None:
            sensors.close()
        if lidar is not None:
            lidar.close()
        close_bus(bus)
    print(f"STOPPED counters {sim.counters}", flush=True)
    return rc


def _print_events(sim: McuSimulator) -> None:
    for t_s, text in sim.pop_events():
        print(f"{text} t={t_s:.3f}", flush=True)

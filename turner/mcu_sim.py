"""`turner mcu-sim`: the MCU simulator as a process on a real CAN bus.

A real-time loop around sim.mcu.McuSimulator: it sleeps in ``bus.recv``
until the simulator's next deadline (a cyclic frame or the PLC timeout), so
timeouts are caught when they expire, not at the next poll. Stdin takes
fault-injection lines (acknowledged on stdout); mode changes are printed as
they happen. ``--truth-log`` writes the plant's true state as CSV.

The sensor simulator runs in the same loop, from the same true state, so
what the sensors say is exactly what the plant did:

* ``--gnss-port PORT`` (0: any free port, printed as ``GNSS NMEA on
  tcp://127.0.0.1:PORT``): the dual-antenna RTK receiver (sim.sensors
  GnssSimulator) at 10 Hz, GGA + HDT over TCP (NmeaTcpServer), with
  sim/gnss_errors.py's errors and latency. Its UTC is the wall clock's, as
  a real receiver's is GPS time, so the nav process can tell a fix's age.
  Without ``--sensor-model`` RTK loss events (float / no fix) are off unless
  ``--gnss-rtk-loss-rate-per-s``; the console's ``gnss-outage SECONDS`` and
  ``gnss-float SECONDS`` script them (a scenario's ``mcu`` event).
* ``--imu-sim``: IMU_Motion (gyro noise, turn-on bias and its random walk,
  drum vibration) and IMU_Attitude (roll and pitch with the IMU's own error)
  from sim.sensors ImuSimulator instead of the MCU's own white-noise IMU;
  the encoders stay the MCU's (MCU_Encoders: the sprocket, so track slip in
  the plant is invisible to them, as on the machine).
* ``--sensor-model FILE``: the world around the sensors (sim/sensor_model.py,
  a scenario's ``[sensors]`` table): realistic or ideal errors, the ground
  (sim/terrain.py: roll, pitch and height under the tracks, soft patches
  that add slip), the antenna's lever arm, the drum's extra slip. Without
  it: realistic GNSS and IMU errors on flat ground.

Examples:
  turner mcu-sim --truth-log runs/truth.csv --gnss-port 0 --imu-sim
  turner mcu-sim --sensor-model bench/scenarios/circle.toml --gnss-port 5018
"""

from __future__ import annotations

import argparse

from sim.mcu_sim import McuSimSettings
from sim.sensors import GnssSimParams


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The bus flags every bench node takes (mcu-sim, panel)."""
    parser.add_argument("--can-interface", help="python-can interface (default: config / env)")
    parser.add_argument("--can-channel", help="python-can channel (default: config / env)")
    parser.add_argument("--config", metavar="FILE", help="turner TOML configuration")


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    s = McuSimSettings()
    parser.add_argument("--truth-log", metavar="FILE", help="CSV of the true plant state")
    parser.add_argument(
        "--truth-rate-hz", type=float, default=s.truth_rate_hz, help="truth log rate"
    )
    parser.add_argument(
        "--plant-dt-s", type=float, default=s.plant_dt_s, help="plant integration step"
    )
    parser.add_argument("--x0", type=float, default=0.0, help="start x, m (ENU east)")
    parser.add_argument("--y0", type=float, default=0.0, help="start y, m (ENU north)")
    parser.add_argument("--yaw0", type=float, default=0.0, help="start yaw, rad from east")
    parser.add_argument("--plc-timeout-s", type=float, default=s.plc_timeout_s)
    parser.add_argument("--max-track-speed-mps", type=float, default=s.max_track_speed_mps)
    parser.add_argument("--max-drum-speed-rps", type=float, default=s.max_drum_speed_rps)
    parser.add_argument("--track-accel-mps2", type=float, default=s.track_accel_mps2)
    parser.add_argument("--max-e2e-errors", type=int, default=s.max_e2e_errors)
    parser.add_argument("--track-tau-s", type=float, default=None, help="drive lag (0.15)")
    parser.add_argument("--drum-tau-s", type=float, default=None, help="drum lag (0.4)")
    parser.add_argument("--left-slip", type=float, default=None, help="slip ratio 0..1")
    parser.add_argument("--right-slip", type=float, default=None, help="slip ratio 0..1")
    parser.add_argument("--yaw-slip", type=float, default=None, help="yaw-rate slip 0..1")
    parser.add_argument(
        "--drum-load-left", type=float, default=None, help="left track's extra slip, drum turning"
    )
    parser.add_argument(
        "--drum-load-right", type=float, default=None, help="right track's extra slip, drum turning"
    )
    parser.add_argument("--encoder-cpr", type=int, default=None, help="counts per revolution")
    parser.add_argument("--no-imu", action="store_true", help="do not send IMU_Motion")
    parser.add_argument("--seed", type=int, default=0, help="IMU noise seed")
    g = GnssSimParams()
    parser.add_argument(
        "--gnss-port",
        type=int,
        default=None,
        metavar="PORT",
        help="serve simulated GNSS (NMEA GGA + HDT, 10 Hz) on 127.0.0.1:PORT (0: any free port)",
    )
    parser.add_argument(
        "--gnss-origin",
        default=s.gnss_origin,
        metavar="LAT,LON[,H]",
        help="geodetic origin of the plant's ENU x/y (default: the bench site)",
    )
    parser.add_argument(
        "--gnss-rtk-loss-rate-per-s",
        type=float,
        default=0.0,
        metavar="RATE",
        help=f"RTK-loss events per second, float or no fix (default 0: off; "
        f"a scenario's realistic default is {g.errors.rtk_loss_rate_per_s:.4f})",
    )
    parser.add_argument(
        "--gnss-latency-s", type=float, default=s.gnss_latency_s, help="fix latency"
    )
    parser.add_argument(
        "--imu-sim",
        action="store_true",
        help="IMU_Motion and IMU_Attitude from the sensor simulator instead of the MCU's IMU",
    )
    parser.add_argument(
        "--sensor-model",
        metavar="FILE",
        help="the world around the sensors: a [sensors] table (sim/sensor_model.py)",
    )
    _configure_guard_lidar(parser)


def _configure_guard_lidar(parser: argparse.ArgumentParser) -> None:
    """The guard's live LiDAR (sim/guard_scene.py) for the protective field bench."""
    from sim.guard_scene import SCRIPTS

    g = parser.add_argument_group("LiDAR for the protective field guard")
    g.add_argument(
        "--lidar-port", type=int, default=None, metavar="PORT",
        help="send VLP-32C packets to [sensors.lidar] host:PORT (0: its data_port); "
        "position packets to its position_port",
    )  # fmt: skip
    g.add_argument("--lidar-plant", default="demo:1", metavar="LAYOUT:SEED", help="the plant")
    g.add_argument("--lidar-script", default="none", choices=SCRIPTS, help="moving objects")
    g.add_argument("--lidar-objects-log", metavar="FILE", help="CSV: objects and their distance")
    g.add_argument(
        "--lidar-pcap", metavar="FILE", help="record the packets (from the object, or the start)"
    )
    g.add_argument(
        "--lidar-pcap-s", type=float, default=3.0, metavar="S", help="for this long (default 3)"
    )


def run(args: argparse.Namespace) -> int:
    from sim.mcu_sim import run_mcu_sim
    from turner.settings import from_args

    return run_mcu_sim(from_args(McuSimSettings, args))

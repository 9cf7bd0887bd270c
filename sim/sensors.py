"""Sensor simulator building blocks: GNSS, IMU and encoder values from the true state.

The plant (sim/plant.py) knows where the machine really is; these blocks
turn that into what the real sensors would say, with seeded RNGs so a run
can be repeated:

- ``GnssSimulator``: the dual-antenna RTK receiver at 10 Hz. Where the
  antenna really is: the reference point on the ground (sim/terrain.py)
  plus the lever arm (forward, left, up: 2-3 m up on the machine) turned by
  roll, pitch and yaw, so the ground's tilt moves it sideways. What the
  receiver says: that plus sim/gnss_errors.py's errors (white noise and
  two Gauss-Markov parts per axis, fix changes with their jumps, multipath
  near walls, drum-on vibration of the mast, heading wander and dropouts),
  the sentence leaving ``latency_s`` (+ jitter) after its epoch, injected
  offsets (a datum jump, an outlier) for fault tests. Output: NMEA GGA, GST
  (the error model's sigma for the solution), HDT, and ZDA once a second.
  With ``corrections=True`` (the bench's network RTK) the solution follows
  the age of the RTCM the receiver reads on its port (``CorrectionState``):
  fixed while corrections arrive, float, DGPS, autonomous without.
- ``ImuSimulator``: gyro white noise (datasheet density), a random turn-on
  bias and its random walk; accelerometer noise and bias; the attitude (roll,
  pitch) as the IMU's own filter estimates it: white noise plus a slow
  Gauss-Markov error (0.2 deg RMS in all, the MTi datasheet's figure). With
  the drum on: broadband vibration in the accelerometers (several m/s^2),
  the chassis' angular vibration at the drum frequency in the gyro, and a
  noisier attitude.
- ``EncoderSimulator``: track-speed noise and slip (ground speed is
  (1 - slip) times what the sprocket drives), slip wandering slowly.
- ``NmeaPty``: the receiver's serial line as a pseudo-terminal (``os.openpty``,
  raw): navigation opens the slave's path as a serial device (pyserial), the
  same interface as the TCP port.
- ``NmeaTcpServer``: the receiver's TCP port on 127.0.0.1 that the nav
  process connects to; non-blocking ``publish`` from any thread; what the
  clients write (RTCM) is kept for ``take_received``.

The CAN frames for the IMU and the encoders are made by the MCU simulator;
it takes the noisy values from here. Noise densities are one-sigma per
sqrt(Hz): a sample at period dt has white noise std = density / sqrt(dt).
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import socket
import threading
import tty
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from sensing.frames import LocalFrame, wrap_angle, yaw_to_heading_deg
from sensing.nmea import FixQuality, format_gga, format_gst, format_hdt, format_zda
from sensing.sensor_specs import (
    IMU_ACCEL_NOISE_MPS2_RTHZ,
    IMU_ATTITUDE_TAU_S,
    IMU_ATTITUDE_VIBRATION_RAD,
    IMU_ATTITUDE_WANDER_RAD,
    IMU_ATTITUDE_WHITE_RAD,
    IMU_GYRO_BIAS_RW_RADPS_RTS,
    IMU_GYRO_NOISE_RADPS_RTHZ,
    IMU_GYRO_VIBRATION_RADPS,
    NOMINAL_DRUM_RPS,
)
from sim.gnss_errors import (
    CorrectionState,
    CorrectionTimes,
    GnssErrorModel,
    GnssErrorParams,
    reported_sigma_m,
)
from sim.terrain import rotate_body_to_enu


@dataclass(frozen=True, slots=True)
class TrueState:
    """The plant's true motion at ``t_s`` (ENU, reference point between the tracks,
    on the ground: ``z_m`` its height, roll and pitch the machine's on that ground)."""

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    z_m: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    drum_rps: float = 0.0


# -- GNSS ------------------------------------------------------------------------------


@dataclass(frozen=True)
class GnssSimParams:
    rate_hz: float = 10.0
    latency_s: float = 0.05  # epoch -> sentence on the wire
    latency_jitter_s: float = 0.005  # uniform 0..jitter added
    antenna_offset_m: tuple[float, float] = (0.0, 0.0)  # position antenna, body (fwd, left)
    antenna_height_m: float = 0.0  # position antenna above the reference point (body up)
    heading_offset_rad: float = 0.0  # antenna baseline yaw minus body yaw
    errors: GnssErrorParams = field(default_factory=GnssErrorParams)
    hdop: float = 0.8
    num_sats: int = 16
    correction_age_s: float = 1.0
    station_id: str = "0001"
    utc_start_s: float = 12 * 3600.0  # UTC time of day at t_s = 0
    utc_date_unix_s: float = 1_798_156_800.0  # midnight UTC of that day (ZDA's date)
    talker: str = "GN"
    corrections: bool = False  # the fix follows the RTCM corrections' age (network RTK)
    correction_times: CorrectionTimes = field(default_factory=CorrectionTimes)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0.0:
            raise ValueError("rate_hz must be > 0")
        for name in ("latency_s", "latency_jitter_s", "antenna_height_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


_DIFFERENTIAL = (FixQuality.RTK_FIXED, FixQuality.RTK_FLOAT, FixQuality.DGPS)


@dataclass(frozen=True, slots=True)
class GnssMeasurement:
    """One receiver epoch: what the sentences say, and when they leave."""

    t_s: float  # epoch (measurement) time
    deliver_s: float  # when the sentences are on the wire
    utc_s: float
    quality: FixQuality
    e_m: float | None  # antenna position as measured (local ENU)
    n_m: float | None
    lat_deg: float | None
    lon_deg: float | None
    h_m: float | None
    heading_deg: float | None  # true heading of the baseline, None without a heading
    sigma_m: tuple[float, float] | None = None  # GST: (horizontal per axis, vertical)
    unix_utc_s: float | None = None  # the full UTC (ZDA's date and time)
    correction_age_s: float | None = None  # measured (corrections mode); None: the fixed one
    zda: bool = False  # a ZDA goes with this epoch (once a second)

    def sentences(
        self,
        talker: str = "GN",
        hdop: float = 0.8,
        num_sats: int = 16,
        age_s: float | None = 1.0,
        station_id: str = "0001",
    ) -> list[str]:
        """GGA, GST, HDT (and ZDA on the second), as a receiver sends an epoch (no
        position, no sigma and no heading without a fix)."""
        if self.correction_age_s is not None:
            age_s = self.correction_age_s
        fixed = self.quality != FixQuality.INVALID
        differential = self.quality in _DIFFERENTIAL
        gga = format_gga(
            self.utc_s,
            self.lat_deg,
            self.lon_deg,
            self.h_m,
            self.quality,
            num_sats=num_sats if fixed else 0,
            hdop=hdop if fixed else None,
            age_s=age_s if differential else None,
            station_id=station_id if differential else "",
            talker=talker,
        )
        sig = self.sigma_m if fixed else None
        gst = format_gst(
            self.utc_s,
            None if sig is None else sig[0],
            None if sig is None else sig[0],
            None if sig is None else sig[1],
            rms_m=None if sig is None else 0.5 * sig[0],
            talker=talker,
        )
        out = [gga, gst, format_hdt(self.heading_deg, talker=talker)]
        if self.zda and self.unix_utc_s is not None:
            out.append(format_zda(self.unix_utc_s, talker=talker))
        return out


class GnssSimulator:
    """The receiver: call ``step(truth)`` often (>= 100 Hz); it returns the sentences due."""

    def __init__(self, params: GnssSimParams, frame: LocalFrame, seed: int = 0) -> None:
        self.params = params
        self.frame = frame
        self._rng = np.random.default_rng(seed)
        self.model = GnssErrorModel(params.errors, seed + 7919)
        self._next_epoch_s: float | None = None
        self._queue: deque[GnssMeasurement] = deque()
        self._offsets: deque[tuple[float, float]] = deque()
        self.epochs = 0
        self.last_error = None  # sim.gnss_errors.GnssError of the last epoch
        self.corrections = CorrectionState(params.correction_times)
        self.rtcm_frames = 0

    def corrections_received(self, t_s: float, frames: int = 1) -> None:
        """``frames`` good RTCM messages arrived at ``t_s`` (the receiver's port)."""
        if frames > 0:
            self.rtcm_frames += frames
            self.corrections.received(t_s)

    # -- fault injection ----------------------------------------------------------
    def inject_offset(self, de_m: float, dn_m: float, epochs: int = 1) -> None:
        """Add (de, dn) to the next ``epochs`` fixes: an outlier or a jump."""
        self._offsets.extend([(de_m, dn_m)] * epochs)

    def force_quality(self, t0_s: float, t1_s: float, quality: FixQuality) -> None:
        """Fix quality ``quality`` (RTK_FLOAT, SINGLE, INVALID...) in [t0, t1)."""
        self.model.force_quality(t0_s, t1_s, quality)

    # -- the model --------------------------------------------------------------------
    def antenna_enu(self, truth: TrueState) -> np.ndarray:
        """Where the position antenna really is (ENU), tilt included."""
        p = self.params
        ax, ay = p.antenna_offset_m
        lever = rotate_body_to_enu(
            (ax, ay, p.antenna_height_m), truth.yaw_rad, truth.roll_rad, truth.pitch_rad
        )
        return np.array([truth.x_m, truth.y_m, truth.z_m]) + lever

    def measure(self, truth: TrueState) -> GnssMeasurement:
        """The epoch at the truth's time (draws noise; call once per epoch)."""
        p = self.params
        t = truth.t_s
        utc = (p.utc_start_s + t) % 86400.0
        deliver = t + p.latency_s + p.latency_jitter_s * float(self._rng.random())
        antenna = self.antenna_enu(truth)
        base = self.corrections.quality(t) if p.corrections else FixQuality.RTK_FIXED
        err = self.model.step(t, float(antenna[0]), float(antenna[1]), truth.drum_rps, base)
        self.last_error = err
        self.epochs += 1
        unix = p.utc_date_unix_s + p.utc_start_s + t
        extra = {
            "unix_utc_s": unix,
            "zda": abs(unix - round(unix)) < 0.5 / p.rate_hz,
            "sigma_m": reported_sigma_m(p.errors, err.quality),
            "correction_age_s": self.corrections.age_s(t) if p.corrections else None,
        }
        if err.quality == FixQuality.INVALID:
            return GnssMeasurement(
                t, deliver, utc, err.quality, None, None, None, None, None, None, **extra
            )
        e = float(antenna[0]) + err.de_m
        n = float(antenna[1]) + err.dn_m
        if self._offsets:
            oe, on = self._offsets.popleft()
            e, n = e + oe, n + on
        lat, lon, h = self.frame.to_geodetic(e, n, float(antenna[2]) + err.du_m)
        heading = None
        if err.dheading_rad is not None:
            yaw_meas = wrap_angle(truth.yaw_rad + p.heading_offset_rad + err.dheading_rad)
            heading = yaw_to_heading_deg(float(yaw_meas))
        return GnssMeasurement(t, deliver, utc, err.quality, e, n, lat, lon, h, heading, **extra)

    def due(self, truth: TrueState) -> list[GnssMeasurement]:
        """Advance to ``truth.t_s``: make the epoch if one is due, return the epochs delivered."""
        p = self.params
        period = 1.0 / p.rate_hz
        if self._next_epoch_s is None:
            self._next_epoch_s = math.ceil(truth.t_s * p.rate_hz - 1e-9) * period
        if truth.t_s >= self._next_epoch_s - 1e-9:
            self._queue.append(self.measure(truth))
            missed = math.floor((truth.t_s - self._next_epoch_s) / period + 1e-9)
            self._next_epoch_s += period * (1 + max(0, missed))
        out = []
        while self._queue and self._queue[0].deliver_s <= truth.t_s + 1e-12:
            out.append(self._queue.popleft())
        return out

    def step(self, truth: TrueState) -> list[str]:
        """Like ``due``, as the NMEA sentences (GGA, HDT per epoch) to send now."""
        p = self.params
        lines: list[str] = []
        for m in self.due(truth):
            lines.extend(
                m.sentences(p.talker, p.hdop, p.num_sats, p.correction_age_s, p.station_id)
            )
        return lines


# -- IMU and encoders -----------------------------------------------------------------


@dataclass(frozen=True)
class ImuSimParams:
    gyro_noise_radps_rthz: float = IMU_GYRO_NOISE_RADPS_RTHZ
    gyro_bias_sigma_radps: float = 0.005  # spread of the turn-on bias
    gyro_bias_radps: float | None = None  # fixed turn-on bias (None: drawn)
    gyro_bias_rw_radps_rts: float = IMU_GYRO_BIAS_RW_RADPS_RTS
    accel_noise_mps2_rthz: float = IMU_ACCEL_NOISE_MPS2_RTHZ
    accel_bias_sigma_mps2: float = 0.02
    # Roll / pitch from the IMU's own filter: white + slow wander, 0.2 deg RMS in all.
    attitude_white_rad: float = IMU_ATTITUDE_WHITE_RAD
    attitude_wander_rad: float = IMU_ATTITUDE_WANDER_RAD
    attitude_tau_s: float = IMU_ATTITUDE_TAU_S
    # Drum-on vibration at the nominal drum speed (scaled with the drum's speed).
    accel_vibration_mps2: float = 3.0  # broadband, RMS per axis
    gyro_vibration_radps: float = IMU_GYRO_VIBRATION_RADPS  # the chassis rocking at the drum
    attitude_vibration_rad: float = IMU_ATTITUDE_VIBRATION_RAD  # extra white attitude noise
    nominal_drum_rps: float = NOMINAL_DRUM_RPS

    def __post_init__(self) -> None:
        for name, v in (
            ("gyro_noise_radps_rthz", self.gyro_noise_radps_rthz),
            ("gyro_bias_sigma_radps", self.gyro_bias_sigma_radps),
            ("gyro_bias_rw_radps_rts", self.gyro_bias_rw_radps_rts),
            ("accel_noise_mps2_rthz", self.accel_noise_mps2_rthz),
            ("accel_bias_sigma_mps2", self.accel_bias_sigma_mps2),
            ("attitude_white_rad", self.attitude_white_rad),
            ("attitude_wander_rad", self.attitude_wander_rad),
            ("accel_vibration_mps2", self.accel_vibration_mps2),
            ("gyro_vibration_radps", self.gyro_vibration_radps),
            ("attitude_vibration_rad", self.attitude_vibration_rad),
        ):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (self.attitude_tau_s > 0.0 and self.nominal_drum_rps > 0.0):
            raise ValueError("attitude_tau_s and nominal_drum_rps must be > 0")

    def ideal(self) -> ImuSimParams:
        """No vibration and a white attitude error of the same total (flat ground, no drum)."""
        from dataclasses import replace

        total = math.hypot(self.attitude_white_rad, self.attitude_wander_rad)
        return replace(
            self,
            attitude_white_rad=total,
            attitude_wander_rad=0.0,
            accel_vibration_mps2=0.0,
            gyro_vibration_radps=0.0,
            attitude_vibration_rad=0.0,
        )


class ImuSimulator:
    def __init__(self, params: ImuSimParams | None = None, seed: int = 1) -> None:
        self.params = p = params or ImuSimParams()
        self._rng = np.random.default_rng(seed)
        self.gyro_bias_radps = (
            p.gyro_bias_radps
            if p.gyro_bias_radps is not None
            else float(self._rng.normal(0.0, p.gyro_bias_sigma_radps))
        )
        self.accel_bias_mps2 = self._rng.normal(0.0, p.accel_bias_sigma_mps2, 2)
        # The attitude error and the drum-frequency phase have their own stream, so
        # adding the attitude output leaves the gyro's and accelerometer's draws as they were.
        self._att_rng = np.random.default_rng(seed + 104729)
        self._att_wander = self._att_rng.standard_normal(2) * p.attitude_wander_rad
        self._vib_phase = 0.0

    def _drum(self, drum_rps: float) -> float:
        return min(2.0, max(0.0, drum_rps) / self.params.nominal_drum_rps)

    def gyro(self, true_rate_radps: float, dt_s: float, drum_rps: float = 0.0) -> float:
        """Measured yaw rate for a sample ``dt_s`` after the previous one."""
        p = self.params
        self.gyro_bias_radps += (
            p.gyro_bias_rw_radps_rts * math.sqrt(dt_s) * float(self._rng.standard_normal())
        )
        noise = p.gyro_noise_radps_rthz / math.sqrt(dt_s) * float(self._rng.standard_normal())
        vib = 0.0
        load = self._drum(drum_rps)
        if load > 0.0 and p.gyro_vibration_radps > 0.0:
            # The chassis rocks at the drum's frequency: a real, bounded angular motion.
            self._vib_phase += 2.0 * math.pi * drum_rps * dt_s + 0.3 * math.sqrt(dt_s) * float(
                self._att_rng.standard_normal()
            )
            vib = math.sqrt(2.0) * p.gyro_vibration_radps * load * math.sin(self._vib_phase)
        return true_rate_radps + self.gyro_bias_radps + noise + vib

    def accel(
        self, ax_mps2: float, ay_mps2: float, dt_s: float, drum_rps: float = 0.0
    ) -> tuple[float, float]:
        p = self.params
        sigma = p.accel_noise_mps2_rthz / math.sqrt(dt_s)
        n = self._rng.standard_normal(2) * sigma
        vib = p.accel_vibration_mps2 * self._drum(drum_rps)
        if vib > 0.0:
            n = n + self._att_rng.standard_normal(2) * vib
        return (
            ax_mps2 + float(self.accel_bias_mps2[0] + n[0]),
            ay_mps2 + float(self.accel_bias_mps2[1] + n[1]),
        )

    def attitude(
        self, roll_rad: float, pitch_rad: float, dt_s: float, drum_rps: float = 0.0
    ) -> tuple[float, float]:
        """(roll, pitch) as the IMU reports them for the true ones."""
        p = self.params
        if p.attitude_wander_rad > 0.0:
            a = math.exp(-max(dt_s, 0.0) / p.attitude_tau_s)
            self._att_wander = a * self._att_wander + p.attitude_wander_rad * math.sqrt(
                1.0 - a * a
            ) * self._att_rng.standard_normal(2)
        white = math.hypot(p.attitude_white_rad, p.attitude_vibration_rad * self._drum(drum_rps))
        n = self._att_rng.standard_normal(2) * white
        return (
            roll_rad + float(self._att_wander[0] + n[0]),
            pitch_rad + float(self._att_wander[1] + n[1]),
        )


@dataclass(frozen=True)
class EncoderSimParams:
    noise_mps_rthz: float = 2e-3  # per track speed
    slip_mean: float = 0.0  # longitudinal slip ratio: ground = (1 - slip) * track
    slip_sigma: float = 0.0  # wander of the slip around its mean
    slip_tau_s: float = 20.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.slip_mean < 0.5 or self.slip_sigma < 0.0 or not self.slip_tau_s > 0:
            raise ValueError("slip_mean in [0, 0.5), slip_sigma >= 0, slip_tau_s > 0")


class EncoderSimulator:
    """Track speeds as the sprocket encoders see them, from the ground speeds."""

    def __init__(self, params: EncoderSimParams | None = None, seed: int = 2) -> None:
        self.params = p = params or EncoderSimParams()
        self._rng = np.random.default_rng(seed)
        self._slip_dev = float(self._rng.normal(0.0, p.slip_sigma)) if p.slip_sigma else 0.0

    @property
    def slip(self) -> float:
        return min(0.9, max(0.0, self.params.slip_mean + self._slip_dev))

    def _advance_slip(self, dt_s: float) -> None:
        p = self.params
        if p.slip_sigma > 0.0:
            a = math.exp(-dt_s / p.slip_tau_s)
            self._slip_dev = a * self._slip_dev + math.sqrt(1 - a * a) * p.slip_sigma * float(
                self._rng.standard_normal()
            )

    def tracks(
        self, left_ground_mps: float, right_ground_mps: float, dt_s: float
    ) -> tuple[float, float]:
        """Measured (left, right) track speeds: ground / (1 - slip) + noise."""
        self._advance_slip(dt_s)
        k = 1.0 / (1.0 - self.slip)
        sigma = self.params.noise_mps_rthz / math.sqrt(dt_s)
        n = self._rng.standard_normal(2) * sigma
        return left_ground_mps * k + float(n[0]), right_ground_mps * k + float(n[1])

    def body_speed(
        self, v_mps: float, yaw_rate_radps: float, track_gauge_m: float, dt_s: float
    ) -> float:
        """Measured body speed (mean of both tracks) for a true (v, yaw rate)."""
        half = 0.5 * yaw_rate_radps * track_gauge_m
        left, right = self.tracks(v_mps - half, v_mps + half, dt_s)
        return 0.5 * (left + right)


# -- the receiver's serial line: a pty ---------------------------------------------------


class NmeaPty:
    """The receiver's serial line as a pty: ``path`` is the tty navigation opens.

    The simulator holds the master end (non-blocking): ``publish`` writes NMEA,
    ``take_received`` reads what navigation wrote (RTCM). Nobody reading for
    ``max_backlog_bytes``: the oldest output is lost, as on a serial line."""

    def __init__(self, max_backlog_bytes: int = 65536) -> None:
        self._os = os
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: a plain 8-bit line
        fl = fcntl.fcntl(self.master, fcntl.F_GETFL)
        fcntl.fcntl(self.master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
        self.path = os.ttyname(self._slave)
        self.max_backlog_bytes = max_backlog_bytes
        self._pending = bytearray()
        self._lock = threading.Lock()
        self.sent_lines = 0
        self.dropped_bytes = 0
        self.received_bytes = 0

    @property
    def clients(self) -> int:
        return 1  # a line has its other end whether or not it is open

    def __enter__(self) -> NmeaPty:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def publish(self, lines: Iterable[str]) -> None:
        self.publish_bytes("".join(f"{line}\r\n" for line in lines).encode("ascii"))

    def publish_bytes(self, data: bytes) -> None:
        with self._lock:
            self.sent_lines += data.count(b"\n")
            self._pending.extend(data)
            try:
                n = self._os.write(self.master, self._pending)
                del self._pending[:n]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self._pending.clear()
            if len(self._pending) > self.max_backlog_bytes:
                drop = len(self._pending) - self.max_backlog_bytes
                self.dropped_bytes += drop
                del self._pending[:drop]

    def take_received(self) -> bytes:
        out = bytearray()
        with self._lock:
            while True:
                try:
                    chunk = self._os.read(self.master, 65536)
                except (BlockingIOError, InterruptedError, OSError):
                    break
                if not chunk:
                    break
                out.extend(chunk)
        self.received_bytes += len(out)
        return bytes(out)

    def close(self) -> None:
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                self._os.close(fd)


# -- the receiver's TCP port ------------------------------------------------------------


@dataclass
class _Client:
    sock: socket.socket
    pending: bytearray = field(default_factory=bytearray)


class NmeaTcpServer:
    """A TCP server on 127.0.0.1 that sends every published NMEA line to every client.

    ``publish`` never blocks: a client that falls more than
    ``max_backlog_bytes`` behind is dropped (a real receiver's port does the
    same), so the simulator's clock never waits for a slow reader.
    """

    def __init__(
        self, host: str = "127.0.0.1", port: int = 0, max_backlog_bytes: int = 65536
    ) -> None:
        self._listener = socket.create_server((host, port))
        self._listener.settimeout(0.2)
        self.host, self.port = self._listener.getsockname()[:2]
        self.max_backlog_bytes = max_backlog_bytes
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.dropped_clients = 0
        self.sent_lines = 0
        self._received = bytearray()  # what the clients wrote (RTCM), for take_received
        self.received_bytes = 0
        self._thread = threading.Thread(target=self._accept, name="nmea-accept", daemon=True)
        self._thread.start()

    def __enter__(self) -> NmeaTcpServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(_Client(sock))

    def take_received(self) -> bytes:
        """Everything the clients wrote since the last call (non-blocking)."""
        with self._lock:
            for c in self._clients:
                while True:
                    try:
                        chunk = c.sock.recv(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break  # publish finds it broken
                    if not chunk:
                        break
                    self._received.extend(chunk)
            data = bytes(self._received)
            self._received.clear()
        self.received_bytes += len(data)
        return data

    def publish(self, lines: Iterable[str]) -> None:
        self.publish_bytes("".join(f"{line}\r\n" for line in lines).encode("ascii"))

    def publish_bytes(self, data: bytes) -> None:
        """Raw bytes to every client (garbage on the line, for the fault rows)."""
        if not data:
            return
        with self._lock:
            self.sent_lines += data.count(b"\n")
            alive = []
            for c in self._clients:
                c.pending.extend(data)
                try:
                    n = c.sock.send(c.pending)
                    del c.pending[:n]
                except BlockingIOError:
                    pass
                except OSError:
                    c.sock.close()
                    self.dropped_clients += 1
                    continue
                if len(c.pending) > self.max_backlog_bytes:
                    c.sock.close()
                    self.dropped_clients += 1
                    continue
                alive.append(c)
            self._clients = alive

    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        self._thread.join(timeout=2.0)
        with self._lock:
            for c in self._clients:
                c.sock.close()
            self._clients = []

"""Sensor input and fusion for the nav process: CAN and NMEA in, a pose estimate out.

* ``CanReader``: a thread reading IMU_Motion, IMU_Attitude, MCU_Encoders and
  MCU_Status (for the drum's speed) (a listener on the bus, decoded with the
  DBC; frames of the wrong length or that do not decode are counted and
  dropped), each stamped with the bus's wall-clock time (the hub's, or
  socketcan's), into an ``Inbox``.
* The MTi over Xbus instead of the IMU frames (``[sensors.imu] kind = "xbus"``,
  the default): nav/imu_xbus.py's reader puts the same ``ImuSample`` and
  ``AttitudeSample`` here; ``SensorFusion.imu_silent`` tells the follower when
  no IMU sample came for ``[sensors.imu] timeout_s`` (degraded: it stops).
* ``GnssInput``: the receiver's NMEA over pyserial (nav/gnss_port.py: a
  device, a pty or socket://; sensing.nmea's strict checksums), each
  sentence stamped on arrival; a GGA carries its epoch's GST, HDT the UTC of
  the GGA before it, its epoch. Reopens the port with backoff.
* ``SensorFusion``: applies the samples to ``PoseEkf`` in time order. Every
  IMU frame predicts (gyro + the latest encoder speed, the filter's time is
  the frame's); a fix updates with its age, the receiver's UTC against this
  computer's clock (on the machine both are GNSS/NTP time; on the bench the
  simulator's UTC is the wall clock), so 50-100 ms of receiver latency cost
  nothing; its white noise is the receiver's GST sigma beyond what the
  filter's state carries, floored at ``[sensors.gnss] min_sigma_m`` (the
  table by fix quality without a GST); both tracks stopped updates the gyro
  bias (zero yaw rate). The
  latest roll and pitch go with each fix (the antenna's lever arm tilts with
  the machine); the drum turning switches the filter's vibration noise on
  and, when it starts or stops, widens the speed scale (the load changes the
  slip).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import can

from dbc import load_database
from dbc.contract import IMU_ATTITUDE, IMU_MOTION, MCU_ENCODERS, MCU_STATUS
from nav.ekf import PoseEkf
from nav.gnss_port import GnssPort
from sensing.frames import LocalFrame, Pose2D, wrap_angle
from sensing.nmea import (
    FixQuality,
    GgaFix,
    GstError,
    HdtHeading,
    NmeaMessage,
    RmcFix,
    ZdaTime,
    utc_age_s,
)

DRUM_ON_RPS = 0.5  # the drum counts as turning (vibration, load) above this
STANDSTILL_MPS = 1e-3  # both tracks slower than this: standing (zero-rate update)
MAX_PREDICT_GAP_S = 0.2  # an IMU gap longer than this is counted (dead reckoning goes on)
MAX_FIX_AGE_S = 1.0  # older fixes are stale: dropped
MAX_GST_LAG_S = 1.5  # a GST this much older than its GGA still describes the solution


# -- sensor input ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ImuSample:
    t: float  # unix s, when the frame was on the bus
    yaw_rate_radps: float


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    t: float
    roll_rad: float
    pitch_rad: float


@dataclass(frozen=True, slots=True)
class DrumSample:
    t: float
    drum_rps: float


@dataclass(frozen=True, slots=True)
class EncoderSample:
    t: float
    left_radps: float
    right_radps: float


@dataclass(frozen=True, slots=True)
class GnssSample:
    """A sentence as received. HDT carries no time: ``epoch_utc_s`` is the UTC of the
    GGA before it on the stream (the receiver sends an epoch's GGA, then its HDT)."""

    t: float  # unix s, received
    message: NmeaMessage
    epoch_utc_s: float | None = None
    gst: GstError | None = None  # with a GGA: its epoch's error estimate


Sample = ImuSample | EncoderSample | GnssSample | AttitudeSample | DrumSample


@dataclass
class InputCounters:
    imu_frames: int = 0
    attitude_frames: int = 0
    encoder_frames: int = 0
    status_frames: int = 0
    bad_frames: int = 0  # wrong length / undecodable: dropped
    gga: int = 0
    hdt: int = 0
    gst: int = 0
    zda: int = 0
    rmc: int = 0
    # The MTi over Xbus (nav/imu_xbus.py): the decoder's counters.
    xbus_messages: int = 0
    xbus_bad_checksums: int = 0
    xbus_resyncs: int = 0
    xbus_unknown_ids: int = 0
    xbus_oversize: int = 0
    xbus_malformed: int = 0


# The order samples of the same time are applied in: by kind, whichever thread put
# them first (each kind comes from one reader, so within a kind the order is the
# reader's). Replay (nav/replay.py) sorts the same way and gets the same steps.
SAMPLE_KINDS = ("ImuSample", "AttitudeSample", "EncoderSample", "DrumSample", "GnssSample")
_KIND_RANK = {k: i for i, k in enumerate(SAMPLE_KINDS)}


def in_apply_order(samples: list[Sample]) -> list[Sample]:
    """``samples`` by time, then kind; stable within a kind."""
    return sorted(samples, key=lambda s: (s.t, _KIND_RANK[type(s).__name__]))


def count_kinds(samples: list[Sample]) -> dict[str, int]:
    """How many samples of each kind (the recorded tick's ``drained``)."""
    out: dict[str, int] = {}
    for s in samples:
        k = type(s).__name__
        out[k] = out.get(k, 0) + 1
    return out


class Inbox:
    """Samples from the reader thread and the GNSS task, drained by the control loop."""

    def __init__(self) -> None:
        self._q: deque[Sample] = deque()

    def put(self, sample: Sample) -> None:
        self._q.append(sample)  # deque.append is atomic: safe from any thread

    def drain(self) -> list[Sample]:
        out = []
        while True:
            try:
                out.append(self._q.popleft())
            except IndexError:
                break
        return in_apply_order(out)


def sensor_filters(imu_on_can: bool = True) -> list[dict[str, Any]]:
    """python-can filters for the sensor frames (the remote hub applies them); the
    IMU's frames only when the IMU is on the bus (``[sensors.imu] kind = "can"``)."""
    db = load_database()
    names = (IMU_MOTION, IMU_ATTITUDE) if imu_on_can else ()
    return [
        {"can_id": db.get_message_by_name(n).frame_id, "can_mask": 0x7FF, "extended": False}
        for n in (*names, MCU_ENCODERS, MCU_STATUS)
    ]


class CanReader:
    """A thread that reads the sensor frames and puts samples in the inbox."""

    def __init__(
        self, bus: can.BusABC, inbox: Inbox, counters: InputCounters, imu_on_can: bool = True
    ) -> None:
        db = load_database()
        self.imu_on_can = imu_on_can  # else IMU frames on the bus are not navigation's input
        self._imu = db.get_message_by_name(IMU_MOTION)
        self._att = db.get_message_by_name(IMU_ATTITUDE)
        self._enc = db.get_message_by_name(MCU_ENCODERS)
        self._status = db.get_message_by_name(MCU_STATUS)
        self.bus, self.inbox, self.counters = bus, inbox, counters
        self.error: str = ""
        # Called with (frame, receive unix s) for each frame read (the recording).
        self.on_frame: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nav-can", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.2)
            except Exception as err:  # noqa: BLE001 - the hub went away: report, end
                self.error = f"{type(err).__name__}: {err}"
                return
            if msg is None:
                continue
            now = time.time()
            if self.on_frame is not None:
                self.on_frame(msg, now)
            self.handle(msg, now)

    def handle(self, msg: can.Message, now: float) -> None:
        """A frame received at unix time ``now``: its sample into the inbox. Stamped with
        the bus's timestamp when that is wall-clock time (hub, socketcan), else ``now``."""
        c = self.counters
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        data = bytes(msg.data)[: msg.dlc]
        if not self.imu_on_can and msg.arbitration_id in (self._imu.frame_id, self._att.frame_id):
            return
        stamp = msg.timestamp if abs(msg.timestamp - now) < 1.0 else now
        try:
            if msg.arbitration_id == self._imu.frame_id:
                if len(data) != self._imu.length:
                    raise ValueError("wrong DLC")
                sig = self._imu.decode(data, decode_choices=False)
                if int(sig["ImuStatus"]) != 0:
                    raise ValueError("IMU not healthy")
                self.inbox.put(ImuSample(stamp, float(sig["YawRate"])))
                c.imu_frames += 1
            elif msg.arbitration_id == self._enc.frame_id:
                if len(data) != self._enc.length:
                    raise ValueError("wrong DLC")
                sig = self._enc.decode(data, decode_choices=False)
                self.inbox.put(
                    EncoderSample(
                        stamp,
                        float(sig["LeftSprocketSpeed"]),
                        float(sig["RightSprocketSpeed"]),
                    )
                )
                c.encoder_frames += 1
            elif msg.arbitration_id == self._att.frame_id:
                if len(data) != self._att.length:
                    raise ValueError("wrong DLC")
                sig = self._att.decode(data, decode_choices=False)
                if int(sig["AttitudeStatus"]) != 0:
                    raise ValueError("attitude not valid")
                self.inbox.put(AttitudeSample(stamp, float(sig["Roll"]), float(sig["Pitch"])))
                c.attitude_frames += 1
            elif msg.arbitration_id == self._status.frame_id:
                # Only the drum's speed, for the noise model: never a safety input here.
                if len(data) != self._status.length:
                    raise ValueError("wrong DLC")
                sig = self._status.decode(data, decode_choices=False)
                self.inbox.put(DrumSample(stamp, float(sig["DrumSpeed"])))
                c.status_frames += 1
        except Exception:  # noqa: BLE001 - cantools raises several kinds: count, drop
            c.bad_frames += 1


class GnssInput:
    """The receiver's port (nav/gnss_port.py) feeding the inbox: GGA (with its GST), GST,
    HDT (with its GGA's epoch), ZDA and RMC; garbage is the parser's to count."""

    def __init__(self, url: str, baud_rate: int, inbox: Inbox, counters: InputCounters) -> None:
        self.inbox, self.counters = inbox, counters
        self._epoch_utc: float | None = None
        self.port = GnssPort(url, baud_rate, self._on_message)

    def start(self) -> None:
        self.port.start()

    def stop(self) -> None:
        self.port.stop()

    def _on_message(self, t_rx: float, message: NmeaMessage, gst: GstError | None) -> None:
        c = self.counters
        if isinstance(message, GgaFix):
            c.gga += 1
            self._epoch_utc = message.utc_s
        elif isinstance(message, HdtHeading):
            c.hdt += 1
        elif isinstance(message, GstError):
            c.gst += 1
        elif isinstance(message, ZdaTime):
            c.zda += 1
            return  # the date: the port's clock took it
        elif isinstance(message, RmcFix):
            c.rmc += 1
            return
        self.inbox.put(GnssSample(t_rx, message, self._epoch_utc, gst))


# -- fusion ---------------------------------------------------------------------------


@dataclass
class FusionCounters:
    predictions: int = 0
    imu_gaps: int = 0
    out_of_order: int = 0
    stale_fixes: int = 0
    no_fix: int = 0
    untimed_headings: int = 0  # HDT with no GGA before it: not used
    imu_timeouts: int = 0  # times the IMU fell silent for longer than imu_timeout_s
    encoder_predictions: int = 0  # predictions on the tracks alone, the IMU silent


class SensorFusion:
    """Applies samples to the EKF in time order; the filter's time is the last IMU frame's."""

    def __init__(
        self,
        ekf: PoseEkf,
        frame: LocalFrame,
        sprocket_radius_m: float,
        load_slip_sigma: float = 0.02,
        imu_timeout_s: float = MAX_PREDICT_GAP_S,
        track_gauge_m: float | None = None,
        min_sigma_m: float = 0.005,
    ) -> None:
        self.ekf = ekf
        self.imu_timeout_s = imu_timeout_s  # [sensors.imu] timeout_s: silent longer = degraded
        self.track_gauge_m = track_gauge_m  # given: the tracks dead-reckon while it is
        self.imu_t: float | None = None  # the last IMU sample's time
        self._imu_silent = False
        self.frame = frame
        self.sprocket_radius_m = sprocket_radius_m
        self.load_slip_sigma = load_slip_sigma  # how much the slip may change with the drum
        self.roll_rad = 0.0  # the IMU's latest attitude
        self.pitch_rad = 0.0
        self.attitude_t: float | None = None
        self.counters = FusionCounters()
        self.t: float | None = None  # unix time of the filter's state
        self.speed_mps = 0.0  # encoder body speed (sprocket surface speed)
        self.standing = True
        self.standstill_s = 0.0  # time standing since the filter started
        self.fix_quality = FixQuality.INVALID
        self.min_sigma_m = min_sigma_m  # the floor of GST's sigma ([sensors.gnss])
        self.last_gst: GstError | None = None
        self.gst_sigma_m = math.nan  # the latest GST's horizontal sigma (for the log)
        self.fix_sigma_en_m: tuple[float, float] | None = None  # the last fix's white noise
        self.fixed_since_t: float | None = None  # RTK fixed without a break since (unix s)
        self.first_fixed_t: float | None = None  # the first RTK fixed solution (unix s)
        self.fix_t: float | None = None  # the last GGA with a position (unix s, received)
        self.gnss_clock: Any = None  # the receiver's SensorClock (nav/gnss_port.py), for the log
        self.ntrip: Any = None  # the NTRIP client (nav/ntrip_client.py), for the log

    @property
    def ready(self) -> bool:
        return self.ekf.initialized and self.t is not None

    def apply(self, sample: Sample) -> None:
        if isinstance(sample, ImuSample):
            self._imu(sample)
        elif isinstance(sample, EncoderSample):
            r = self.sprocket_radius_m
            self.speed_mps = 0.5 * r * (sample.left_radps + sample.right_radps)
            self.standing = max(abs(sample.left_radps), abs(sample.right_radps)) * r < (
                STANDSTILL_MPS
            )
            self._dead_reckon(sample)
        elif isinstance(sample, AttitudeSample):
            self.roll_rad, self.pitch_rad, self.attitude_t = (
                sample.roll_rad,
                sample.pitch_rad,
                sample.t,
            )
        elif isinstance(sample, DrumSample):
            on = sample.drum_rps > DRUM_ON_RPS
            if on != self.ekf.drum_on:
                self.ekf.drum_on = on
                self.ekf.inflate_speed_scale(self.load_slip_sigma)
        elif isinstance(sample.message, GgaFix):
            self._gga(sample.t, sample.message, sample.gst)
        elif isinstance(sample.message, HdtHeading):
            self._hdt(sample.t, sample.message, sample.epoch_utc_s)
        elif isinstance(sample.message, GstError):
            self._gst(sample.message)

    def imu_silent(self, now: float) -> bool:
        """No IMU sample for longer than ``imu_timeout_s`` (or none yet): the
        prediction has no yaw rate, so navigation runs degraded (the follower stops)."""
        silent = self.imu_t is None or now - self.imu_t > self.imu_timeout_s
        if silent and not self._imu_silent and self.imu_t is not None:
            self.counters.imu_timeouts += 1
        self._imu_silent = silent
        return silent

    def _dead_reckon(self, s: EncoderSample) -> None:
        """While the IMU is silent the tracks carry the prediction: the yaw rate from
        their speeds' difference (the gyro's bias added back, the filter takes it off),
        so the pose follows a machine that is still stopping and the fixes stay timely."""
        if self.track_gauge_m is None or self.t is None or not self.ekf.initialized:
            return
        if self.imu_t is not None and s.t - self.imu_t <= self.imu_timeout_s:
            return
        dt = s.t - self.t
        if dt <= 0.0:
            return
        rate = self.sprocket_radius_m * (s.right_radps - s.left_radps) / self.track_gauge_m
        self.ekf.predict(dt, rate + self.ekf.estimate().gyro_bias_radps, self.speed_mps)
        self.counters.encoder_predictions += 1
        self.t = s.t

    def _imu(self, s: ImuSample) -> None:
        self.imu_t = s.t if self.imu_t is None else max(self.imu_t, s.t)
        if self.t is None or not self.ekf.initialized:
            self.t = s.t
            return
        dt = s.t - self.t
        if dt <= 0.0:
            self.counters.out_of_order += 1
            return
        if dt > MAX_PREDICT_GAP_S:
            self.counters.imu_gaps += 1
        self.ekf.predict(dt, s.yaw_rate_radps, self.speed_mps)
        self.counters.predictions += 1
        self.t = s.t
        if self.standing:
            self.ekf.update_standstill()
            self.standstill_s += dt

    def _gst(self, gst: GstError) -> None:
        self.last_gst = gst
        if gst.lat_sigma_m is not None and gst.lon_sigma_m is not None:
            self.gst_sigma_m = math.hypot(gst.lat_sigma_m, gst.lon_sigma_m)

    def _fix_sigma(self, fix: GgaFix, gst: GstError | None) -> tuple[float, float] | None:
        """(east, north) white noise from the epoch's GST (or the latest within
        MAX_GST_LAG_S); None: no GST, the filter's table by quality."""
        if gst is None:
            gst = self.last_gst
            if gst is None or gst.utc_s is None or fix.utc_s is None:
                return None
            if not 0.0 <= utc_age_s(gst.utc_s, fix.utc_s) <= MAX_GST_LAG_S:
                return None
        else:
            self._gst(gst)
        if gst.lat_sigma_m is None or gst.lon_sigma_m is None:
            return None
        e = self.ekf.gst_white_sigma_m(gst.lon_sigma_m, fix.quality, self.min_sigma_m)
        n = self.ekf.gst_white_sigma_m(gst.lat_sigma_m, fix.quality, self.min_sigma_m)
        return None if e is None or n is None else (e, n)

    def _gga(self, t_rx: float, fix: GgaFix, gst: GstError | None = None) -> None:
        if fix.quality != FixQuality.RTK_FIXED:
            self.fixed_since_t = None
        elif self.fix_quality != FixQuality.RTK_FIXED or self.fixed_since_t is None:
            self.fixed_since_t = t_rx
            if self.first_fixed_t is None:
                self.first_fixed_t = t_rx
        self.fix_quality = fix.quality
        if fix.utc_s is None:
            return
        epoch = t_rx - utc_age_s(fix.utc_s, t_rx % 86400.0)
        if not fix.has_position or fix.h_m is None:
            self.counters.no_fix += 1
            return
        self.fix_t = t_rx
        age = (self.t if self.t is not None else t_rx) - epoch
        if not -0.2 < age < MAX_FIX_AGE_S:
            self.counters.stale_fixes += 1
            return
        e, n, _ = self.frame.to_enu(fix.lat_deg, fix.lon_deg, fix.h_m)  # type: ignore[arg-type]
        self.fix_sigma_en_m = self._fix_sigma(fix, gst)
        self.ekf.update_position(
            e,
            n,
            fix.quality,
            age,
            roll_rad=self.roll_rad,
            pitch_rad=self.pitch_rad,
            sigma_en_m=self.fix_sigma_en_m,
        )

    def _hdt(self, t_rx: float, hdt: HdtHeading, epoch_utc_s: float | None) -> None:
        if epoch_utc_s is None:
            self.counters.untimed_headings += 1
            return  # a heading without its epoch's GGA: no time stamp to trust
        epoch = t_rx - utc_age_s(epoch_utc_s, t_rx % 86400.0)
        age = (self.t if self.t is not None else t_rx) - epoch
        if not -0.2 < age < MAX_FIX_AGE_S:
            return
        self.ekf.update_heading(hdt.yaw_rad, age)

    def pose_at(self, t: float) -> Pose2D:
        """The estimate moved along its arc from the filter's time to ``t`` (<= 0.1 s)."""
        est = self.ekf.estimate()
        dt = min(max(0.0, t - (self.t or t)), 0.1)
        mid = est.yaw_rad + 0.5 * est.yaw_rate_radps * dt
        return Pose2D(
            est.x_m + est.speed_mps * dt * math.cos(mid),
            est.y_m + est.speed_mps * dt * math.sin(mid),
            wrap_angle(est.yaw_rad + est.yaw_rate_radps * dt),
        )

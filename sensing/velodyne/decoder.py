"""VLP-32C packets -> frames, with velodyne-decoder, counting what it refuses.

``Vlp32cDecoder`` takes every UDP payload a reader got (data or position, with
the time it was received) and gives a ``LidarFrame`` per turn. Before a data
packet reaches velodyne-decoder's ``StreamDecoder`` it is checked
(packets.check_data_packet: ``truncated`` or ``garbage``) and put in order by
its timestamp: one that repeats the last timestamp is ``duplicated``, one
older than it (by less than ``JUMP_S``) ``reordered``; both are dropped, as
the decoder would otherwise cut a turn short. A timestamp that leaps (either
way, by more than ``JUMP_S``) is the sensor's clock jumping (or a long gap):
taken, counted (``clock_jumps``) and flagged by the ``SensorClock``; the frame
across it has no capture time (NaN). Nothing here raises on bad input.

The model (product id) and the return mode come from the packets, the
rotation speed from their azimuths and timestamps (``rpm``). The turn is cut
at ``CUT_AZIMUTH_DEG`` (behind the sensor, so the field ahead is never split
between two frames); velodyne-decoder completes a frame with the packet that
crosses it.

Time: a frame's capture time (``t_unix``) is its first firing, UTC, from the
packets' microseconds past the hour and the hour of the latest position
packet's $GPRMC (the VLP disciplines its clock by the receiver's PPS). With no
PPS lock (or no position packet yet) the sensor's time is mapped onto this
computer's by the ``SensorClock`` (NaN until it is trusted). Either way the
clock's estimate (offset, drift, jumps, trusted) goes with every frame.
"""

from __future__ import annotations

import calendar
import datetime as dt
import math
from dataclasses import asdict, dataclass

import numpy as np

from sensing.sensor_clock import ClockEstimate, SensorClock
from sensing.velodyne.packets import (
    POSITION_PACKET_BYTES,
    PPS_LOCKED,
    RETURN_MODE_NAMES,
    US_PER_HOUR,
    check_data_packet,
)
from sensing.velodyne.vlp32c import AZIMUTH_UNITS

CUT_AZIMUTH_DEG = 180.0  # behind the sensor
JUMP_S = 1.0  # a timestamp this far from the last one: the clock jumped, not a late packet


@dataclass
class InputCounters:
    """What the reader got and what it dropped (the guard's and the mapper's input)."""

    packets: int = 0  # data packets received
    position_packets: int = 0
    frames: int = 0  # frames decoded
    truncated: int = 0
    garbage: int = 0
    reordered: int = 0
    duplicated: int = 0
    position_bad: int = 0  # position packets without a readable $GPRMC
    clock_jumps: int = 0  # the packets' timestamps leapt

    @property
    def dropped(self) -> int:
        return self.truncated + self.garbage + self.reordered + self.duplicated

    def as_dict(self) -> dict[str, int]:
        return {**asdict(self), "dropped": self.dropped}


@dataclass
class LidarFrame:
    """One turn: the returns in the sensor frame (x forward, y left, z up)."""

    counter: int
    t_unix: float  # the first firing's capture time, UTC (NaN: unknown)
    points_sensor_m: np.ndarray  # (N, 3) float64
    time_s: np.ndarray  # (N,) each return's time after t_unix
    ring: np.ndarray  # (N,) laser ring, lowest elevation 0
    return_type: np.ndarray  # (N,) velodyne-decoder's return type
    received_unix: float  # when its last packet arrived
    packets: int
    rpm: float
    return_mode: str
    model: str
    clock: ClockEstimate
    pps_locked: bool


def _utc_s(t) -> float | None:
    """velodyne-decoder's time (a naive UTC datetime, or None) as Unix seconds."""
    if t is None:
        return None
    if isinstance(t, dt.datetime):
        return calendar.timegm(t.utctimetuple()) + t.microsecond * 1e-6
    t = float(t)
    return t if math.isfinite(t) else None


def _resolve_hour(t_s: float, reference_s: float) -> float:
    """velodyne-decoder's rule: the hour that puts t nearest the reference."""
    if t_s > reference_s + 1800.0:
        return t_s - 3600.0
    if t_s < reference_s - 1800.0:
        return t_s + 3600.0
    return t_s


@dataclass
class _Turn:
    packets: int = 0
    first_toh_us: int | None = None
    last_toh_us: int = 0
    azimuth_cdeg: int = 0  # travelled
    last_azimuth: int | None = None
    last_received: float = math.nan
    leapt: bool = False  # the timestamps leapt within it: its times make no sense


class Vlp32cDecoder:
    """Packets in, frames out (see the module doc); one per sensor."""

    def __init__(self, cut_azimuth_deg: float = CUT_AZIMUTH_DEG, min_range_m: float = 0.0) -> None:
        import velodyne_decoder as vd

        self._vd = vd
        # model and calibration from the packets (product id -> bundled table);
        # the guard judges near returns itself (its window rule): keep them all.
        self._config = vd.Config(cut_angle=cut_azimuth_deg, min_range=min_range_m)
        self._stream = vd.StreamDecoder(self._config)
        self.counters = InputCounters()
        self.clock = SensorClock(wrap_s=3600.0)
        self._last_toh_us: int | None = None
        self._turn = _Turn()
        self._pps_locked = False
        self._position_utc_s: float | None = None  # the latest position packet's time
        self.return_mode = "unknown"
        self.model = "unknown"
        self.rpm = math.nan

    # -- position packets ------------------------------------------------------------
    def feed_position(self, payload: bytes, received_unix: float) -> None:
        """A position packet: the PPS status and the hour its $GPRMC gives."""
        self.counters.position_packets += 1
        if len(payload) != POSITION_PACKET_BYTES:
            self.counters.position_bad += 1
            return
        try:
            tp = self._vd.TelemetryPacket(payload)
            # the RMC's hour + the packet's us past the hour, when PPS is locked
            t = _utc_s(tp.pps_time)
            locked = int(tp.pps_status.value) == PPS_LOCKED
            readable = tp.nmea_time is not None
        except Exception:  # noqa: BLE001 - a packet that does not parse is counted
            self.counters.position_bad += 1
            return
        if not readable:
            self.counters.position_bad += 1
        self._pps_locked = locked and t is not None
        if self._pps_locked:
            self._position_utc_s = t

    # -- data packets --------------------------------------------------------------
    def _order(self, toh_us: int) -> str | None:
        last = self._last_toh_us
        if last is None:
            return None
        step = (toh_us - last) % US_PER_HOUR  # forward, across the top of the hour
        if step == 0:
            return "duplicated"
        back = US_PER_HOUR - step
        if back <= JUMP_S * 1e6:
            return "reordered"
        if step > JUMP_S * 1e6 and back > JUMP_S * 1e6:
            self.counters.clock_jumps += 1
            self._turn.leapt = True
        return None

    def feed_data(self, payload: bytes, received_unix: float) -> LidarFrame | None:
        """A data packet: the frame it completes, or None."""
        c = self.counters
        c.packets += 1
        why = check_data_packet(payload)
        if why is not None:
            setattr(c, why, getattr(c, why) + 1)
            return None
        payload = bytes(payload)
        toh_us = int.from_bytes(payload[1200:1204], "little")
        why = self._order(toh_us)
        if why is not None:
            setattr(c, why, getattr(c, why) + 1)
            return None
        self._last_toh_us = toh_us
        self.return_mode = RETURN_MODE_NAMES[payload[1204]]
        self.model = "VLP-32C"  # the product id check_data_packet let through
        turn = self._turn
        az = int.from_bytes(payload[2:4], "little")
        if turn.last_azimuth is not None:
            turn.azimuth_cdeg += (az - turn.last_azimuth) % AZIMUTH_UNITS
        if turn.first_toh_us is None:
            turn.first_toh_us = toh_us
        turn.last_azimuth, turn.last_toh_us = az, toh_us
        turn.packets += 1
        turn.last_received = received_unix
        try:
            got = self._stream.decode(received_unix, payload)
        except Exception:  # noqa: BLE001 - the decoder refused it: counted, never raised
            c.garbage += 1
            return None
        if got is None:
            return None
        return self._frame(got, turn)

    def finish(self) -> LidarFrame | None:
        """The last, partial turn (at the end of a recording), or None."""
        got = self._stream.finish()
        return None if got is None else self._frame(got, self._turn)

    def feed(self, kind: str, payload: bytes, received_unix: float) -> LidarFrame | None:
        """``kind``: "data" or "position" (the port it came in on)."""
        if kind == "position":
            self.feed_position(payload, received_unix)
            return None
        return self.feed_data(payload, received_unix)

    def _frame(self, got, turn: _Turn) -> LidarFrame:
        stamp, cloud = got
        self._turn = _Turn()
        span_us = (turn.last_toh_us - (turn.first_toh_us or 0)) % US_PER_HOUR
        if span_us > 0 and turn.packets > 1:
            self.rpm = turn.azimuth_cdeg / 100.0 / 360.0 / (span_us * 1e-6) * 60.0
        cloud = np.asarray(cloud)
        times = cloud[:, 4].astype(np.float64) if len(cloud) else np.empty(0)
        first = float(times.min()) if len(times) else 0.0
        end_toh_s = float(stamp.device) % 3600.0  # the last packet's us past the hour
        self.clock.update(end_toh_s, turn.last_received)
        est = self.clock.estimate
        if turn.leapt:
            t_unix = math.nan  # a turn across a leap of the clock has no one time
        elif self._pps_locked and self._position_utc_s is not None:
            hour_s = math.floor(self._position_utc_s / 3600.0) * 3600.0
            end_utc = _resolve_hour(hour_s + end_toh_s, self._position_utc_s)
            t_unix = end_utc + first
        elif est.trusted:
            t_unix = self.clock.to_receive_time(end_toh_s) + first
        else:
            t_unix = math.nan
        self.counters.frames += 1
        return LidarFrame(
            counter=self.counters.frames - 1,
            t_unix=t_unix,
            points_sensor_m=cloud[:, :3].astype(np.float64),
            time_s=times - first,
            ring=cloud[:, 6].astype(np.int64) if len(cloud) else np.empty(0, np.int64),
            return_type=cloud[:, 7].astype(np.int64) if len(cloud) else np.empty(0, np.int64),
            received_unix=turn.last_received,
            packets=turn.packets,
            rpm=self.rpm,
            return_mode=self.return_mode,
            model=self.model,
            clock=est,
            pps_locked=self._pps_locked,
        )

    def status(self) -> dict[str, object]:
        """Counters, model, return mode, rpm and the clock's estimate (logs, status)."""
        e = self.clock.estimate
        return {
            **self.counters.as_dict(),
            "model": self.model,
            "return_mode": self.return_mode,
            "rpm": round(self.rpm, 1) if math.isfinite(self.rpm) else None,
            "pps_locked": self._pps_locked,
            # receive - sensor time, within the hour (the packets count from its top)
            "clock_offset_s": math.remainder(e.offset_s, 3600.0),
            "clock_drift_ppm": e.drift_ppm,
            "clock_trusted": e.trusted,
            "clock_jumps_flagged": e.jumps,
        }

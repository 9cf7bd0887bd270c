"""The MTi-G-710 on a serial port: navigation's Xbus input.

A thread opens the port with pyserial's ``serial_for_url`` (a device such as
/dev/ttyUSB0, the bench's pseudo-terminal, or ``socket://host:port`` for a
serial-to-network converter: one code path), decodes MTData2 with
sensing.xbus and puts an ``ImuSample`` (the yaw rate) and an
``AttitudeSample`` (roll, pitch) per message into the fusion's inbox.

Frames: the MTi's sensor frame is taken as mounted with x forward, y left,
z up (the machine's body frame); orientation output in ENU or NWU then
gives the machine's roll and pitch directly, NED output (x forward, y right,
z down) flips pitch and the z rate. The sensor's own time (SampleTimeFine,
10 kHz, wraps after 2**32 ticks) goes through ``SensorClock``: while the
clock is trusted, a sample's time is the sensor's time on this computer's
clock (free of the port's buffering jitter), else its receive time; a jump
is flagged and reported. Bad bytes are counted by the decoder, never raised;
a port that fails is reopened with backoff.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from nav.fusion import AttitudeSample, ImuSample, Inbox, InputCounters
from sensing.sensor_clock import ClockEstimate, SensorClock
from sensing.xbus import SAMPLE_TIME_FINE_HZ, SAMPLE_TIME_FINE_WRAP_S, MtData2, XbusDecoder
from sensing.xbus.protocol import STATUS_FILTER_VALID, STATUS_SELFTEST, euler_from_quaternion

READ_TIMEOUT_S = 0.05
CLOCK_JUMP_S = 0.5  # a step this large is the clock, not a busy computer's late read


def machine_attitude(m: MtData2) -> tuple[float, float] | None:
    """(roll, pitch) in rad of the machine (x forward, y left, z up) from the quaternion."""
    if m.quaternion is None:
        return None
    roll, pitch, _yaw = euler_from_quaternion(m.quaternion)
    if not (math.isfinite(roll) and math.isfinite(pitch)):
        return None
    if m.coordinates == "NED":
        pitch = -pitch  # FRD: nose up is positive; the machine's y-left: negative
    return roll, pitch


def machine_yaw_rate(m: MtData2) -> float | None:
    """Yaw rate in rad/s about the machine's z up (the rate of turn's z, body frame)."""
    if m.rate_of_turn_radps is None:
        return None
    wz = m.rate_of_turn_radps[2]
    return -wz if m.coordinates == "NED" else wz


@dataclass
class XbusStatus:
    """What the node reports about its IMU input (log, progress line, summary)."""

    connects: int = 0
    port_errors: int = 0
    selftest_failed: int = 0
    filter_invalid: int = 0
    last_error: str = ""


class XbusReader:
    """A thread: the MTi's port -> decoder -> samples in the inbox (see the module doc)."""

    def __init__(
        self,
        port: str,
        baud_rate: int,
        inbox: Inbox,
        counters: InputCounters,
        raw_log: str | Path | None = None,
    ) -> None:
        self.port, self.baud_rate = port, baud_rate
        self.inbox, self.counters = inbox, counters
        self.decoder = XbusDecoder()
        self.clock = SensorClock(
            window=600, warmup=5, jump_s=CLOCK_JUMP_S, settle=20,
            wrap_s=SAMPLE_TIME_FINE_WRAP_S, spacing_s=0.1,
        )  # fmt: skip
        self.status = XbusStatus()
        self._raw_path = Path(raw_log) if raw_log else None
        self._raw: BinaryIO | None = None
        self._last_t = -math.inf
        # Called with (receive unix s, bytes) for each chunk off the port (the recording).
        self.on_bytes: Callable[[float, bytes], None] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nav-xbus", daemon=True)

    @property
    def clock_estimate(self) -> ClockEstimate:
        return self.clock.estimate

    def start(self) -> None:
        if self._raw_path is not None:
            self._raw_path.parent.mkdir(parents=True, exist_ok=True)
            self._raw = open(self._raw_path, "wb")  # noqa: SIM115 - closed in stop()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._raw is not None:
            self._raw.close()
            self._raw = None

    def _run(self) -> None:
        import serial

        backoff = 0.1
        while not self._stop.is_set():
            try:
                port = serial.serial_for_url(
                    self.port, baudrate=self.baud_rate, timeout=READ_TIMEOUT_S
                )
            except (serial.SerialException, OSError, ValueError) as err:
                self.status.port_errors += 1
                self.status.last_error = f"{type(err).__name__}: {err}"
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, 2.0)
                continue
            self.status.connects += 1
            try:
                port.reset_input_buffer()  # what waited in the line is old
                while not self._stop.is_set():
                    chunk = port.read(max(1, min(port.in_waiting, 4096)))
                    if chunk:
                        backoff = 0.1
                        t = time.time()
                        if self.on_bytes is not None:
                            self.on_bytes(t, chunk)
                        self.feed(chunk, t)
            except (serial.SerialException, OSError) as err:
                self.status.port_errors += 1
                self.status.last_error = f"{type(err).__name__}: {err}"
            finally:
                port.close()
            self._stop.wait(backoff)
            backoff = min(2.0 * backoff, 2.0)

    def feed(self, chunk: bytes, received_s: float) -> int:
        """Bytes as they came off the port at ``received_s``; returns the messages decoded."""
        if self._raw is not None:
            self._raw.write(chunk)
        messages = self.decoder.feed(chunk)
        for m in messages:
            self._sample(m, received_s)
        d, c = self.decoder.counters, self.counters
        c.xbus_messages, c.xbus_bad_checksums = d.messages, d.bad_checksums
        c.xbus_resyncs, c.xbus_unknown_ids = d.resyncs, d.unknown_ids
        c.xbus_oversize, c.xbus_malformed = d.oversize, d.malformed
        return len(messages)

    def _sample(self, m: MtData2, received_s: float) -> None:
        t = received_s
        if m.sample_time_fine is not None:
            sensor_s = m.sample_time_fine / SAMPLE_TIME_FINE_HZ
            est = self.clock.update(sensor_s, received_s)
            if est.trusted:
                t = min(received_s, self.clock.to_receive_time(sensor_s))
        t = max(t, self._last_t + 1e-6)  # in order, whatever the clock did
        self._last_t = t
        status = m.status_word
        if status is not None and not status & STATUS_SELFTEST:
            self.status.selftest_failed += 1
            return
        rate = machine_yaw_rate(m)
        if rate is not None:
            self.inbox.put(ImuSample(t, rate))
            self.counters.imu_frames += 1
        att = machine_attitude(m)
        if att is not None and (status is None or status & STATUS_FILTER_VALID):
            self.inbox.put(AttitudeSample(t, *att))
            self.counters.attitude_frames += 1
        elif att is not None:
            self.status.filter_invalid += 1

    def summary(self) -> str:
        """One line: the decoder's counters and the clock's estimate."""
        c, e = self.decoder.counters, self.clock.estimate
        return (
            f"Xbus {c.messages} messages, bad checksums {c.bad_checksums}, resyncs "
            f"{c.resyncs}, unknown ids {c.unknown_ids}, oversize {c.oversize}, malformed "
            f"{c.malformed}, port opens {self.status.connects}; IMU clock offset "
            f"{e.offset_s:+.4f} s, drift {e.drift_ppm:+.1f} ppm, jumps {e.jumps}, "
            f"{'trusted' if e.trusted else 'NOT trusted'}"
        )

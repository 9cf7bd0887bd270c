"""The receiver's port: NMEA in, RTCM 3 out, over pyserial (a device, a pty, or socket://).

One call opens whatever the configuration names
(``serial.serial_for_url(port, baudrate, timeout)``): a serial device, a
pseudo-terminal on the bench, or ``socket://host:port`` (a serial-to-network
converter, or the bench's TCP port). A thread reads it; sensing.nmea's
strict parser turns the bytes into messages, each stamped on arrival.
Garbage on the line is counted and dropped by the parser; a lost port is
reopened with backoff. ``write`` sends the NTRIP client's RTCM to the same
port (a receiver takes its corrections on the line it talks on).

The receiver's UTC (GGA's time of day with the date from ZDA or RMC) goes
through a ``SensorClock`` against the receive time: the offset (the
receiver's latency, on the machine), its drift, jumps, and whether it is
trusted, for the nav log.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from sensing.nmea import GgaFix, GstError, NmeaMessage, NmeaParser, RmcFix, ZdaTime
from sensing.sensor_clock import ClockEstimate, SensorClock

READ_TIMEOUT_S = 0.05
MAX_BACKOFF_S = 2.0


@dataclass
class PortCounters:
    connects: int = 0
    open_errors: int = 0  # failed opens (the port is retried with backoff)
    read_errors: int = 0  # a read failed: the port is reopened
    bytes_in: int = 0
    bytes_out: int = 0  # RTCM written
    write_errors: int = 0
    gst_paired: int = 0  # a GGA with its epoch's GST


class GnssPort:
    """Reads the receiver (thread), calls ``on_message(t_rx, message, gst)`` for each message.

    A GGA is handed on with the GST of the same epoch when it follows in the same
    read (receivers send an epoch's sentences together); else with None."""

    def __init__(
        self,
        url: str,
        baud_rate: int,
        on_message: Callable[[float, NmeaMessage, GstError | None], None],
        parser: NmeaParser | None = None,
        clock: SensorClock | None = None,
    ) -> None:
        self.url, self.baud_rate = url, baud_rate
        self.on_message = on_message
        self.parser = parser or NmeaParser()
        self.counters = PortCounters()
        # NMEA UTC has 10 ms resolution, the latency is a few 10 ms, and a loaded
        # computer stalls its reader for up to a few 100 ms (measured on the bench's
        # 2-core machine): a jump of the receiver's clock is > 0.5 s.
        self.clock = clock or SensorClock(window=200, warmup=5, jump_s=0.5, spacing_s=0.5)
        self.date_unix_s: float | None = None  # midnight UTC of the receiver's date
        self._dated_unix_s = 0.0  # the full UTC the date came with
        self.error = ""
        # The recording's taps: (receive unix s, bytes) read, and RTCM bytes written.
        self.on_bytes: Callable[[float, bytes], None] | None = None
        self.on_write: Callable[[bytes], None] | None = None
        self._serial: serial.SerialBase | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nav-gnss", daemon=True)

    @property
    def clock_estimate(self) -> ClockEstimate:
        return self.clock.estimate

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._close()

    def _close(self) -> None:
        with self._lock:
            port, self._serial = self._serial, None
        if port is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                port.close()

    def write(self, data: bytes) -> bool:
        """Send bytes (RTCM) to the receiver; False if the port is not open or failed."""
        with self._lock:
            port = self._serial
            if port is None:
                return False
            try:
                port.write(data)
            except (OSError, serial.SerialException, serial.SerialTimeoutException):
                self.counters.write_errors += 1
                return False
        self.counters.bytes_out += len(data)
        if self.on_write is not None:
            self.on_write(data)
        return True

    def _open(self) -> serial.SerialBase:
        port = serial.serial_for_url(
            self.url, baudrate=self.baud_rate, timeout=READ_TIMEOUT_S, write_timeout=0.5
        )
        with self._lock:
            self._serial = port
        self.counters.connects += 1
        return port

    def _run(self) -> None:
        backoff = 0.1
        while not self._stop.is_set():
            try:
                port = self._open()
            except (OSError, ValueError, serial.SerialException) as err:
                self.counters.open_errors += 1
                self.error = f"{type(err).__name__}: {err}"
                self._stop.wait(backoff)
                backoff = min(2.0 * backoff, MAX_BACKOFF_S)
                continue
            try:
                while not self._stop.is_set():
                    data = port.read(4096)
                    if data:
                        backoff = 0.1
                        t = time.time()
                        if self.on_bytes is not None:
                            self.on_bytes(t, data)
                        self._handle(t, data)
            except (OSError, serial.SerialException) as err:
                self.counters.read_errors += 1
                self.error = f"{type(err).__name__}: {err}"
            self._close()
            self._stop.wait(backoff)
            backoff = min(2.0 * backoff, MAX_BACKOFF_S)

    def handle(self, t_rx: float, data: bytes) -> None:
        """Bytes received at ``t_rx`` (the reader calls it; tests may too)."""
        self._handle(t_rx, data)

    def _handle(self, t_rx: float, data: bytes) -> None:
        self.counters.bytes_in += len(data)
        messages = self.parser.feed(data)
        for i, msg in enumerate(messages):
            if (
                isinstance(msg, ZdaTime)
                or isinstance(msg, RmcFix)
                and msg.unix_s is not None
                and msg.utc_s is not None
            ):
                self.date_unix_s, self._dated_unix_s = msg.unix_s - msg.utc_s, msg.unix_s
            gst = None
            if isinstance(msg, GgaFix):
                for later in messages[i + 1 :]:
                    if isinstance(later, GgaFix):
                        break
                    if isinstance(later, GstError) and later.utc_s == msg.utc_s:
                        gst = later
                        self.counters.gst_paired += 1
                        break
                self._clock_sample(t_rx, msg)
            self.on_message(t_rx, msg, gst)

    def _clock_sample(self, t_rx: float, fix: GgaFix) -> None:
        if fix.utc_s is None or self.date_unix_s is None:
            return
        utc = self.date_unix_s + fix.utc_s
        # The date came with a time: a GGA's time of day far from it crossed midnight.
        if utc - self._dated_unix_s < -43200.0:
            utc += 86400.0
        elif utc - self._dated_unix_s > 43200.0:
            utc -= 86400.0
        self.clock.update(utc, t_rx)

"""The bench's MTi-G-710: the IMU simulator's values as Xbus MTData2 bytes on a serial line.

``XbusPort`` is the line: a pseudo-terminal (``os.openpty``; the slave's path
is a real tty that pyserial opens, as /dev/ttyUSB0 on the machine) or a TCP
server (a serial-to-network converter, ``socket://host:port`` for the
reader). Writes never block the simulator's loop: what the line cannot take
is dropped and counted, as bytes on a real line nobody reads are lost.
``XbusImu`` makes the messages (sensing.xbus's encoder): SampleTimeFine from
the MTi's own 10 kHz clock (its own start and a small drift against this
computer's), the orientation quaternion (roll and pitch with the IMU's
error, the true heading), the acceleration (specific force: gravity in z),
the rate of turn and the status word. ``stop_until_s`` silences it (the
console's ``imu-silence SECONDS``: a cable pulled), ``garbage`` puts bytes
on the line (``imu-garbage BYTES``: noise on the line).
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import tty

import numpy as np

from sensing.xbus import MtData2, encode_mtdata2, quaternion_from_euler
from sensing.xbus.protocol import STATUS_FILTER_VALID, STATUS_GNSS_FIX, STATUS_SELFTEST

XBUS_RATE_HZ = 100.0
GRAVITY_MPS2 = 9.80665
CLOCK_DRIFT_PPM = 20.0  # the MTi's crystal against this computer's clock


class XbusPort:
    """The MTi's serial line: ``"pty"`` or ``"tcp:PORT"`` (0: any free port)."""

    def __init__(self, spec: str) -> None:
        self.dropped_bytes = 0
        self.written_bytes = 0
        self._master: int | None = None
        self._slave: int | None = None
        self._server: socket.socket | None = None
        self._clients: list[socket.socket] = []
        if spec == "pty":
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)  # bytes, not lines: no CR/LF translation, no echo
            os.set_blocking(self._master, False)
            self.url = os.ttyname(self._slave)
        elif spec.startswith("tcp:"):
            port = int(spec[4:])
            if not 0 <= port <= 65535:
                raise ValueError(f"Xbus TCP port must be 0..65535, got {port}")
            self._server = socket.create_server(("127.0.0.1", port))
            self._server.setblocking(False)
            self.url = f"socket://127.0.0.1:{self._server.getsockname()[1]}"
        else:
            raise ValueError(f"Xbus port must be 'pty' or 'tcp:PORT', got {spec!r}")

    def write(self, data: bytes) -> None:
        if self._master is not None:
            try:
                n = os.write(self._master, data)
            except (BlockingIOError, OSError):
                n = 0
            self.written_bytes += n
            self.dropped_bytes += len(data) - n
            return
        self._accept()
        for client in list(self._clients):
            try:
                n = client.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self._clients.remove(client)
                client.close()
                continue
            self.written_bytes += n
            self.dropped_bytes += len(data) - n

    def _accept(self) -> None:
        assert self._server is not None
        while True:
            try:
                client, _ = self._server.accept()
            except (BlockingIOError, OSError):
                return
            client.setblocking(False)
            self._clients.append(client)

    def close(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        for client in self._clients:
            client.close()
        if self._server is not None:
            self._server.close()


class XbusImu:
    """MTData2 messages from the IMU simulator's values (see the module doc)."""

    def __init__(self, port: XbusPort, seed: int, drift_ppm: float = CLOCK_DRIFT_PPM) -> None:
        self.port = port
        rng = np.random.default_rng(seed)
        self._tick0 = int(rng.integers(0, 2**32))  # the MTi has been on for a while
        self.drift_ppm = drift_ppm
        self.period_s = 1.0 / XBUS_RATE_HZ
        self.next_s = 0.0
        self.messages_sent = 0
        self.stop_until_s = -math.inf
        self._counter = 0
        self._garbage = np.random.default_rng(seed + 1)

    def sample_time_fine(self, t_s: float) -> int:
        """The MTi's 10 kHz counter at loop time ``t_s`` (its own rate; wraps at 2**32)."""
        return (self._tick0 + int(t_s * 10_000.0 * (1.0 + 1e-6 * self.drift_ppm))) % 2**32

    def due(self, now_s: float) -> bool:
        return now_s >= self.next_s

    def send(
        self,
        now_s: float,
        yaw_rate_radps: float,
        accel_xy_mps2: tuple[float, float],
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
    ) -> None:
        """One message at loop time ``now_s`` (the caller checks ``due``)."""
        self.next_s += self.period_s
        if self.next_s <= now_s:  # a stalled loop: no burst
            self.next_s = now_s + self.period_s
        if now_s < self.stop_until_s:
            return
        gz = GRAVITY_MPS2 * math.cos(roll_rad) * math.cos(pitch_rad)
        msg = MtData2(
            sample_time_fine=self.sample_time_fine(now_s),
            quaternion=quaternion_from_euler(roll_rad, pitch_rad, yaw_rad),
            acceleration_mps2=(accel_xy_mps2[0], accel_xy_mps2[1], gz),
            rate_of_turn_radps=(0.0, 0.0, yaw_rate_radps),
            status_word=STATUS_SELFTEST | STATUS_FILTER_VALID | STATUS_GNSS_FIX,
            packet_counter=self._counter,
        )
        self._counter = (self._counter + 1) & 0xFFFF
        self.port.write(encode_mtdata2(msg))
        self.messages_sent += 1

    def garbage(self, n_bytes: int) -> None:
        """Noise on the line: random bytes, preambles among them."""
        data = bytearray(self._garbage.integers(0, 256, n_bytes, dtype=np.uint8).tobytes())
        for i in range(0, len(data) - 1, 37):
            data[i : i + 2] = b"\xfa\xff"
        self.port.write(bytes(data))

    def close(self) -> None:
        self.port.close()

"""End-to-end protection of safety frames, AUTOSAR E2E profile 1/11 style.

Layout shared by every protected frame in dbc/turner.dbc: byte 0 is the
CRC, the low nibble of byte 1 the alive counter. The CRC is CRC-8 SAE J1850
(poly 0x1D, init 0xFF, xor-out 0xFF; check value 0x4B) over the 16-bit data
ID, low byte first, then payload bytes 1..n-1. Including the data ID means a
frame that lands on the wrong identifier fails its CRC.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from crc import Calculator, Crc8

_CRC8 = Calculator(Crc8.SAEJ1850, optimized=True)
COUNTER_MODULO = 16


class E2EStatus(enum.Enum):
    OK = "ok"
    WRONG_LENGTH = "wrong_length"
    WRONG_CRC = "wrong_crc"
    REPEATED = "repeated"  # counter did not move: sender frozen or frame replayed
    WRONG_SEQUENCE = "wrong_sequence"  # counter jumped more than allowed


def crc8(data_id: int, body: bytes) -> int:
    """CRC over the data ID and the frame without its CRC byte."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"E2E data ID must be 16-bit, got {data_id:#x}")
    return _CRC8.checksum(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + bytes(body))


def protect(data_id: int, frame: bytes | bytearray, counter: int) -> bytes:
    """Return the frame with alive counter and CRC filled in."""
    buf = bytearray(frame)
    if len(buf) < 2:
        raise ValueError("an E2E-protected frame needs at least 2 bytes")
    buf[1] = (buf[1] & 0xF0) | (counter % COUNTER_MODULO)
    buf[0] = crc8(data_id, buf[1:])
    return bytes(buf)


def counter_of(frame: bytes | bytearray) -> int:
    return frame[1] & 0x0F


@dataclass
class E2ESender:
    """Keeps the alive counter of one transmitted message."""

    data_id: int
    counter: int = 0

    def protect(self, frame: bytes | bytearray) -> bytes:
        out = protect(self.data_id, frame, self.counter)
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return out


@dataclass
class E2EReceiver:
    """Checks one received message; counts each kind of error.

    The first valid frame after start is accepted with any counter value.
    After a gap longer than max_counter_delta the first frame is reported
    WRONG_SEQUENCE and its counter adopted, so the one after it is OK again:
    a lost link costs one extra rejected frame, never an accepted stale one.
    """

    data_id: int
    length: int
    max_counter_delta: int = 2
    last_counter: int | None = None
    errors: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in E2EStatus})
    consecutive_errors: int = 0

    def check(self, frame: bytes | bytearray) -> E2EStatus:
        status = self._classify(frame)
        self.errors[status.value] += 1
        if status is E2EStatus.OK:
            self.consecutive_errors = 0
        else:
            self.consecutive_errors += 1
        return status

    def _classify(self, frame: bytes | bytearray) -> E2EStatus:
        if len(frame) != self.length:
            return E2EStatus.WRONG_LENGTH
        if crc8(self.data_id, frame[1:]) != frame[0]:
            return E2EStatus.WRONG_CRC
        counter = counter_of(frame)
        previous, self.last_counter = self.last_counter, counter
        if previous is None:
            return E2EStatus.OK
        delta = (counter - previous) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta > self.max_counter_delta:
            return E2EStatus.WRONG_SEQUENCE
        return E2EStatus.OK

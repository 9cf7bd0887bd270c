"""E2E protection of safety frames (safety/e2e.py): CRC-8 SAE J1850 + alive counter."""

from __future__ import annotations

import pytest
from crc import Calculator, Crc8
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import e2e_data_id, load_database
from safety import e2e
from safety.e2e import E2EReceiver, E2ESender, E2EStatus, counter_of, crc8, protect

DATA_ID = 0x0100  # PLC_DriveCommand


def _reference_crc8(data: bytes) -> int:
    """Bitwise CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF), written
    out from the definition so the library is checked against something."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc_check_value():
    assert e2e._CRC8.checksum(b"123456789") == 0x4B  # the calculator e2e uses
    assert Calculator(Crc8.SAEJ1850).checksum(b"123456789") == 0x4B
    assert _reference_crc8(b"123456789") == 0x4B


@given(st.integers(0, 0xFFFF), st.binary(max_size=7))
@settings(max_examples=300)
def test_crc_covers_data_id_low_byte_first_then_body(data_id, body):
    """crc8 is CRC-8 SAE J1850 over (data ID low byte, high byte, body)."""
    expected = _reference_crc8(bytes((data_id & 0xFF, data_id >> 8)) + body)
    assert crc8(data_id, body) == expected


def test_protect_fills_crc_and_counter_and_keeps_the_rest():
    raw = bytes([0x00, 0xA5, 1, 2, 3, 4, 5, 6])
    out = protect(DATA_ID, raw, 19)
    assert counter_of(out) == 3  # 19 mod 16
    assert out[1] & 0xF0 == 0xA0  # high nibble of byte 1 is payload, kept
    assert out[2:] == raw[2:]
    assert out[0] == crc8(DATA_ID, out[1:])


def test_protect_needs_two_bytes():
    with pytest.raises(ValueError):
        protect(DATA_ID, b"\x00", 0)


def test_round_trip_over_counter_wrap():
    """A sender's frames all pass, including the wrap 15 -> 0 (40 frames)."""
    tx = E2ESender(DATA_ID)
    rx = E2EReceiver(DATA_ID, length=8)
    counters = []
    for i in range(40):
        frame = tx.protect(bytes([0, 0, i, 0, 0, 0, 0, i]))
        counters.append(counter_of(frame))
        assert rx.check(frame) is E2EStatus.OK
    assert counters[14:18] == [14, 15, 0, 1]
    assert rx.errors["ok"] == 40 and rx.consecutive_errors == 0


def test_wrap_15_to_0_is_one_step():
    rx = E2EReceiver(DATA_ID, length=8)
    assert rx.check(protect(DATA_ID, bytes(8), 15)) is E2EStatus.OK
    assert rx.check(protect(DATA_ID, bytes(8), 0)) is E2EStatus.OK


def test_repeated_counter_is_detected():
    rx = E2EReceiver(DATA_ID, length=8)
    frame = protect(DATA_ID, bytes(8), 5)
    assert rx.check(frame) is E2EStatus.OK
    assert rx.check(frame) is E2EStatus.REPEATED  # replay or frozen sender
    changed = protect(DATA_ID, bytes([0, 0, 9, 0, 0, 0, 0, 0]), 5)
    assert rx.check(changed) is E2EStatus.REPEATED  # new data, frozen counter
    assert rx.errors["repeated"] == 2 and rx.consecutive_errors == 2


@pytest.mark.parametrize("max_delta", [1, 2, 5])
def test_counter_jump_beyond_max_delta(max_delta):
    rx = E2EReceiver(DATA_ID, length=8, max_counter_delta=max_delta)
    rx.check(protect(DATA_ID, bytes(8), 0))
    # Exactly max_delta (max_delta - 1 frames lost) is accepted ...
    assert rx.check(protect(DATA_ID, bytes(8), max_delta)) is E2EStatus.OK
    # ... one more is not.
    assert rx.check(protect(DATA_ID, bytes(8), 2 * max_delta + 1)) is E2EStatus.WRONG_SEQUENCE
    assert rx.errors["wrong_sequence"] == 1


def test_counter_going_backwards_is_a_sequence_error():
    rx = E2EReceiver(DATA_ID, length=8)
    rx.check(protect(DATA_ID, bytes(8), 6))
    assert rx.check(protect(DATA_ID, bytes(8), 5)) is E2EStatus.WRONG_SEQUENCE


def test_after_a_jump_the_receiver_follows_the_new_counter():
    rx = E2EReceiver(DATA_ID, length=8)
    rx.check(protect(DATA_ID, bytes(8), 0))
    assert rx.check(protect(DATA_ID, bytes(8), 8)) is E2EStatus.WRONG_SEQUENCE
    assert rx.check(protect(DATA_ID, bytes(8), 9)) is E2EStatus.OK
    assert rx.consecutive_errors == 0


@pytest.mark.parametrize("length", [0, 1, 7, 9])
def test_wrong_length(length):
    rx = E2EReceiver(DATA_ID, length=8)
    frame = bytes(length) if length < 2 else protect(DATA_ID, bytes(length), 1)
    assert rx.check(frame) is E2EStatus.WRONG_LENGTH
    assert rx.errors["wrong_length"] == 1


def test_frame_on_the_wrong_identifier_fails_its_crc():
    rx = E2EReceiver(0x0180, length=8)  # MCU_Status's data ID
    assert rx.check(protect(DATA_ID, bytes(8), 1)) is E2EStatus.WRONG_CRC


def test_consecutive_errors_count_and_reset():
    rx = E2EReceiver(DATA_ID, length=8)
    good = [protect(DATA_ID, bytes(8), c) for c in range(4)]
    assert rx.check(good[0]) is E2EStatus.OK
    bad = bytes([good[1][0] ^ 0xFF]) + good[1][1:]
    assert rx.check(bad) is E2EStatus.WRONG_CRC
    assert rx.check(bytes(3)) is E2EStatus.WRONG_LENGTH
    assert rx.consecutive_errors == 2
    assert rx.check(good[2]) is E2EStatus.OK  # one frame lost: delta 2 accepted
    assert rx.consecutive_errors == 0
    assert rx.errors == {
        "ok": 2,
        "wrong_length": 1,
        "wrong_crc": 1,
        "repeated": 0,
        "wrong_sequence": 0,
    }


@given(
    st.integers(0, 0x7FF),
    st.binary(min_size=2, max_size=8),
    st.integers(0, 15),
    st.data(),
)
@settings(max_examples=500)
def test_any_single_bit_flip_is_detected(data_id, payload, counter, data):
    """Flipping any one bit of a protected frame (CRC byte, counter, payload)
    makes the receiver report WRONG_CRC: CRC-8 detects every single-bit error."""
    frame = bytearray(protect(data_id, payload, counter))
    byte = data.draw(st.integers(0, len(frame) - 1), label="byte")
    bit = data.draw(st.integers(0, 7), label="bit")
    frame[byte] ^= 1 << bit
    rx = E2EReceiver(data_id, length=len(frame))
    assert rx.check(bytes(frame)) is E2EStatus.WRONG_CRC


@given(st.binary(min_size=8, max_size=8), st.integers(0, 15))
@settings(max_examples=100)
def test_layout_matches_the_dbc(payload, counter):
    """The E2E_CRC and E2E_Counter signals of the DBC decode to exactly what
    protect() wrote, on the real PLC_DriveCommand definition."""
    msg = load_database().get_message_by_name("PLC_DriveCommand")
    data_id = e2e_data_id(msg)
    assert data_id is not None
    frame = protect(data_id, payload, counter)
    decoded = msg.decode(frame, decode_choices=False, scaling=False)
    assert decoded["E2E_Counter"] == counter
    assert decoded["E2E_CRC"] == frame[0] == crc8(data_id, frame[1:])

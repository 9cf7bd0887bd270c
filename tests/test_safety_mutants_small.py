"""Tests written to kill mutants that survived mutation testing of
safety/e2e.py, safety/watchdog.py and safety/plausibility.py; each docstring
names the rule, the comment after it the mutants it kills."""

from __future__ import annotations

import re

import numpy as np
import pytest

from safety.e2e import E2EReceiver, E2ESender, E2EState, E2EStatus, protect
from safety.params import Limits
from safety.plausibility import RANGE_TOLERANCE, check_nav_command

DATA_ID = 0x0100  # PLC_DriveCommand
DEFAULT = Limits()
OFF = DEFAULT.drum_off


def _exact(message: str) -> str:
    """A match= pattern for exactly this message (no prefix, suffix or other case)."""
    return "^" + re.escape(message) + "$"


# ------------------------------------------------------------ counter extension bit
EXT_BIT_OK = [(8, 16), (8, 20), (8, 56), (8, 60), (3, 16), (3, 20)]
EXT_BIT_BAD = [(8, 0), (8, 12), (8, 17), (8, 18), (8, 62), (8, 64), (3, 24)]


@pytest.mark.parametrize(("length", "ext_bit"), EXT_BIT_OK)
def test_counter_extension_on_a_payload_nibble_is_accepted(length, ext_bit):
    """The counter extension may sit on any nibble boundary from bit 16 (the
    first payload bit) up to the frame's last nibble, both ends included."""
    # _check_ext_bit__mutmut_6 / _7 (bit 16 refused)
    frame = protect(DATA_ID, bytes(length), 0, ext_bit)
    assert len(frame) == length
    E2EReceiver(DATA_ID, length, ext_bit=ext_bit)


@pytest.mark.parametrize(("length", "ext_bit"), EXT_BIT_BAD)
def test_counter_extension_off_a_payload_nibble_is_refused(length, ext_bit):
    """The counter extension must sit on a nibble boundary inside the payload:
    not in the E2E header (bits 0..15), not between nibbles, not past the frame's
    end; protect() and the receiver both refuse it, naming the bit."""
    # _check_ext_bit__mutmut_2 (or -> and), _9 / _11 (upper bound), _13 (message),
    # protect__mutmut_10 (protect does not check the bit)
    message = _exact(f"counter extension must be a payload nibble, got bit {ext_bit}")
    with pytest.raises(ValueError, match=message):
        protect(DATA_ID, bytes(length), 0, ext_bit)
    with pytest.raises(ValueError, match=message):
        E2EReceiver(DATA_ID, length, ext_bit=ext_bit)


@pytest.mark.parametrize("old", [0x00, 0xFF, 0xA5, 0x5A])
@pytest.mark.parametrize("ext_bit", [56, 60])
def test_the_counter_extension_replaces_its_nibble_and_keeps_the_other(old, ext_bit):
    """Writing the counter extension replaces exactly its own nibble of the
    payload byte: the byte's other nibble and all other payload bytes stay."""
    # _write_nibble__mutmut_9 (| instead of &), _10 (mask << shift), _11 (mask 241)
    payload = bytes([0, 0, 0x11, 0x22, 0x33, 0x44, 0x55, old])
    for ext in range(16):
        frame = protect(DATA_ID, payload, 15 * ext + 3, ext_bit)
        low = ext_bit == 56  # 56: the low nibble of byte 7, 60: its high nibble
        expected = (old & 0xF0) | ext if low else (old & 0x0F) | (ext << 4)
        assert frame[7] == expected, (hex(old), ext)
        assert frame[2:7] == payload[2:7]


@pytest.mark.parametrize("length", [0, 1])
def test_a_protected_frame_needs_two_bytes(length):
    """A frame shorter than the 2-byte E2E header is refused with that reason."""
    # protect__mutmut_6 .. _9 (message None, XX-wrapped, lower case, upper case)
    with pytest.raises(ValueError, match=_exact("an E2E-protected frame needs at least 2 bytes")):
        protect(DATA_ID, bytes(length), 0)


def test_without_an_extension_the_sender_sequence_is_the_alive_counter():
    """Without a counter extension the sender's sequence is the alive counter
    itself: it runs 0..14 and wraps 14 -> 0; with one it runs 0..239."""
    # E2ESender.protect__mutmut_12 (always modulo 240)
    tx = E2ESender(DATA_ID)
    for i in range(40):
        tx.protect(bytes(8))
        assert tx.sequence == (i + 1) % 15
    tx = E2ESender(DATA_ID, ext_bit=60)
    for i in range(250):
        tx.protect(bytes(8))
        assert tx.sequence == (i + 1) % 240


# ------------------------------------------------------------ receiver parameters
@pytest.mark.parametrize(
    ("ext_bit", "delta"),
    [(None, 1), (None, 6), (60, 1), (60, 119)],
)
def test_max_counter_delta_boundaries_accepted(ext_bit, delta):
    """max_counter_delta may be 1 up to just under half the sequence period:
    1..6 with the counter alone (period 15), 1..119 with the extension (240)."""
    # __post_init__mutmut_11 / _12 (1 refused), _15 (// 3)
    rx = E2EReceiver(DATA_ID, 8, max_counter_delta=delta, ext_bit=ext_bit)
    assert rx.max_counter_delta == delta


@pytest.mark.parametrize(
    ("ext_bit", "delta", "top"),
    [(None, 0, 6), (None, 7, 6), (60, 0, 119), (60, 120, 119)],
)
def test_max_counter_delta_boundaries_refused(ext_bit, delta, top):
    """max_counter_delta of 0, or half the sequence period or more (a jump
    back would look like frames lost ahead), is refused, naming the range."""
    # __post_init__mutmut_13 (<=), _14 (/ 2), _16 .. _20 (message)
    with pytest.raises(ValueError, match=_exact(f"max_counter_delta must be 1..{top}")):
        E2EReceiver(DATA_ID, 8, max_counter_delta=delta, ext_bit=ext_bit)


@pytest.mark.parametrize(
    "kw",
    [
        {"sync_counter": 1},
        {"max_consecutive_errors": 1},
        {"sync_counter": 1, "max_consecutive_errors": 1},
        {"max_no_new_or_repeated": 0},
    ],
)
def test_smallest_sync_error_and_repeat_limits_accepted(kw):
    """sync_counter and max_consecutive_errors may be 1, max_no_new_or_repeated 0."""
    # __post_init__mutmut_24 / _25 (max_consecutive_errors 1 refused),
    # _29 / _30 (max_no_new_or_repeated 0 refused)
    rx = E2EReceiver(DATA_ID, 8, **kw)
    for name, value in kw.items():
        assert getattr(rx, name) == value


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"sync_counter": 0}, "sync_counter and max_consecutive_errors must be >= 1"),
        ({"max_consecutive_errors": 0}, "sync_counter and max_consecutive_errors must be >= 1"),
        ({"sync_counter": -1}, "sync_counter and max_consecutive_errors must be >= 1"),
        ({"max_no_new_or_repeated": -1}, "max_no_new_or_repeated must be >= 0"),
    ],
)
def test_sync_error_and_repeat_limits_below_the_minimum_refused(kw, message):
    """sync_counter or max_consecutive_errors below 1, or max_no_new_or_repeated
    below 0, is refused, naming the parameters."""
    # __post_init__mutmut_21 (or -> and), _26 .. _28, _31 .. _33 (messages)
    with pytest.raises(ValueError, match=_exact(message)):
        E2EReceiver(DATA_ID, 8, **kw)


# ------------------------------------------------------------ receiver behaviour
def _frame(sequence: int) -> bytes:
    return protect(DATA_ID, bytes(8), sequence, 60)


def test_each_checked_frame_counts_its_status_once():
    """errors counts each status up by exactly one per frame of that status."""
    # check__mutmut_3 (= 1), _4 (-= 1), _5 (+= 2)
    rx = E2EReceiver(DATA_ID, 8, ext_bit=60, sync_counter=2, max_consecutive_errors=10)
    bad = bytearray(_frame(0))
    bad[0] ^= 0xFF
    expected = dict.fromkeys(rx.errors, 0)
    sequence = [
        (_frame(0), E2EStatus.SYNC),
        (bytes(bad), E2EStatus.WRONG_CRC),
        (bytes(bad), E2EStatus.WRONG_CRC),
        (bytes(bad), E2EStatus.WRONG_CRC),
        (_frame(1), E2EStatus.SYNC),
        (_frame(2), E2EStatus.OK),
        (_frame(3), E2EStatus.OK),
        (_frame(3), E2EStatus.REPEATED),
        (bytes(7), E2EStatus.WRONG_LENGTH),
    ]
    for n, (frame, status) in enumerate(sequence, start=1):
        assert rx.check(frame) is status
        expected[status.value] += 1
        assert rx.errors == expected
        assert sum(rx.errors.values()) == n


def test_the_first_frame_starts_synchronising_in_state_init():
    """The first sound frame moves the stream from NODATA to INIT, where it
    stays while synchronising."""
    # _classify__mutmut_22 (state None)
    rx = E2EReceiver(DATA_ID, 8, ext_bit=60, sync_counter=3)
    assert rx.state is E2EState.NODATA
    assert rx.check(_frame(0)) is E2EStatus.SYNC
    assert rx.state is E2EState.INIT
    for sequence in (1, 2):
        assert rx.check(_frame(sequence)) is E2EStatus.SYNC
        assert rx.state is E2EState.INIT
    assert rx.check(_frame(3)) is E2EStatus.OK
    assert rx.state is E2EState.VALID


def test_the_first_frame_starts_the_repeat_count_at_zero():
    """The first frame starts counting repeats afresh: one repeat of it is one
    repeat, tolerated with max_no_new_or_repeated 1 (still INIT), a second one
    is too many (INVALID)."""
    # _classify__mutmut_24 (None: the repeat raises), _25 (starts at 1)
    rx = E2EReceiver(DATA_ID, 8, ext_bit=60, max_no_new_or_repeated=1)
    first = _frame(5)
    assert rx.check(first) is E2EStatus.SYNC
    assert rx.repeated_in_row == 0
    assert rx.check(first) is E2EStatus.REPEATED
    assert rx.repeated_in_row == 1
    assert rx.state is E2EState.INIT
    assert rx.check(first) is E2EStatus.REPEATED
    assert rx.state is E2EState.INVALID


# ------------------------------------------------------------ plausibility
def test_minus_inf_of_another_real_type_is_named():
    """-inf is a fault named as such for any real type (numpy floats too), not
    only for Python floats."""
    # _number_fault__mutmut_14 (-inf -> +inf)
    assert check_nav_command(np.float32("-inf"), 0.0, DEFAULT) == "linear_mps is -inf"
    assert check_nav_command(0.0, np.float64("-inf"), DEFAULT) == "angular_radps is -inf"


def test_the_envelope_includes_its_tolerance_at_both_ends():
    """The envelope's bounds, tolerance included, are inside it: exactly
    -max_reverse - 1e-9, max_linear + 1e-9 and +-(max_angular + 1e-9) pass."""
    # check_nav_command__mutmut_21, _22 (linear ends), _30, _31 (angular ends)
    v_min = -OFF.max_reverse_mps - RANGE_TOLERANCE
    v_max = OFF.max_linear_mps + RANGE_TOLERANCE
    w_max = OFF.max_angular_radps + RANGE_TOLERANCE
    assert check_nav_command(v_min, 0.0, DEFAULT) is None
    assert check_nav_command(v_max, 0.0, DEFAULT) is None
    assert check_nav_command(0.0, -w_max, DEFAULT) is None
    assert check_nav_command(0.0, w_max, DEFAULT) is None
    # and the next float beyond each end is out
    assert check_nav_command(np.nextafter(v_min, -1.0), 0.0, DEFAULT) == "linear_mps out of range"
    assert check_nav_command(np.nextafter(v_max, 2.0), 0.0, DEFAULT) == "linear_mps out of range"
    w_out = float(np.nextafter(w_max, 2.0))
    assert check_nav_command(0.0, w_out, DEFAULT) == "angular_radps out of range"
    assert check_nav_command(0.0, -w_out, DEFAULT) == "angular_radps out of range"

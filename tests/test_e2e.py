"""E2E protection (safety/e2e.py): AUTOSAR Profile 11 on the wire, checked
against the `autosar-e2e` package as an oracle, and the receiver's state
machine against replayed, frozen and jumping streams."""

from __future__ import annotations

import e2e as oracle  # the autosar-e2e package: a test oracle only
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import e2e_profile, load_database
from safety.e2e import (
    REPLAY_LOOP_FRAMES,
    SEQUENCE_MODULO,
    E2EReceiver,
    E2ESender,
    E2EState,
    E2EStatus,
    check_frame,
    counter_of,
    crc8,
    protect,
    sequence_of,
)
from tests.safety_budget import examples

DATA_ID = 0x0100  # PLC_DriveCommand
NIBBLE = oracle.p11.E2E_P11_DATAID_NIBBLE
DB = load_database()
PROTECTED = [m.name for m in DB.messages if e2e_profile(m) is not None]


def _oracle_ok(frame: bytes, data_id: int) -> bool:
    return oracle.p11.e2e_p11_check(bytearray(frame), data_id, data_id_mode=NIBBLE)


def test_profile11_vectors_of_the_oracle():
    """The oracle's own published vectors (data ID 0x123, zero payload, nibble mode)."""
    assert protect(0x123, bytes(8), 0) == bytes.fromhex("2a10000000000000")
    assert protect(0x123, bytes(8), 1) == bytes.fromhex("7711000000000000")


@given(
    data_id=st.integers(0, 0xFFF),
    payload=st.binary(min_size=2, max_size=8),
    sequence=st.integers(0, 10_000),
)
@pytest.mark.hazard("H11")
@settings(max_examples=400)
def test_our_frames_pass_the_oracle(data_id, payload, sequence):
    """Every frame protect() builds passes autosar-e2e's Profile 11 check
    (nibble mode) under its own data ID, and fails under any other."""
    frame = protect(data_id, payload, sequence)
    assert _oracle_ok(frame, data_id)
    assert not _oracle_ok(frame, data_id ^ 0x001)
    assert counter_of(frame) == sequence % 15


@given(
    data_id=st.integers(0, 0xFFF),
    payload=st.binary(min_size=2, max_size=8),
    counter=st.integers(0, 13),
)
@pytest.mark.hazard("H11")
@settings(max_examples=400)
def test_oracle_frames_pass_our_check_byte_for_byte(data_id, payload, counter):
    """A frame autosar-e2e protects (counter incremented by the oracle) is byte for
    byte what protect() writes, and passes our stateless check."""
    buf = bytearray(payload)
    buf[1] = (buf[1] & 0xF0) | counter
    oracle.p11.e2e_p11_protect(buf, data_id, data_id_mode=NIBBLE, increment_counter=True)
    assert counter_of(buf) == counter + 1
    assert bytes(buf) == protect(data_id, payload, counter + 1)
    assert check_frame(data_id, len(buf), buf) is None


def test_oracle_counter_wraps_14_to_0_and_15_is_invalid():
    buf = bytearray(protect(DATA_ID, bytes(8), 14))
    oracle.p11.e2e_p11_protect(buf, DATA_ID, data_id_mode=NIBBLE, increment_counter=True)
    assert counter_of(buf) == 0 and bytes(buf) == protect(DATA_ID, bytes(8), 15)
    bad = bytearray(protect(DATA_ID, bytes(8), 0))
    bad[1] |= 0x0F
    bad[0] = crc8(DATA_ID, bad[1:])  # a correct CRC over an invalid counter
    assert not _oracle_ok(bytes(bad), DATA_ID)
    assert check_frame(DATA_ID, 8, bad) is E2EStatus.WRONG_CRC


@pytest.mark.parametrize("name", PROTECTED)
def test_dbc_messages_are_profile11_frames(name):
    """Each protected DBC message, encoded with cantools and protected by the
    sender, passes the oracle; the DBC's fields decode to counter, nibble and
    extension."""
    msg = DB.get_message_by_name(name)
    profile = e2e_profile(msg)
    assert profile is not None and profile["ext_bit"] is not None
    sender = E2ESender(profile["data_id"], profile["ext_bit"], sequence=37)
    raw = msg.encode({s.name: 0 for s in msg.signals})
    frame = sender.protect(raw)
    assert _oracle_ok(frame, profile["data_id"])
    values = msg.decode(frame, decode_choices=False)
    assert values["E2E_Counter"] == 37 % 15
    assert values["E2E_CounterExt"] == 37 // 15
    assert values["E2E_DataIDNibble"] == profile["data_id"] >> 8
    assert sequence_of(frame, profile["ext_bit"]) == 37


@pytest.mark.hazard("H11")
@given(st.integers(0, 0xFFF), st.binary(min_size=2, max_size=8), st.integers(0, 239), st.data())
@settings(max_examples=examples(4, cap=12_000))
@pytest.mark.safety
def test_any_single_bit_flip_is_detected(data_id, payload, sequence, data):
    """Flipping any one bit of a protected frame (CRC, counter, nibble, payload)
    makes the stateless check fail: CRC-8 detects every single-bit error."""
    frame = bytearray(protect(data_id, payload, sequence))
    byte = data.draw(st.integers(0, len(frame) - 1), label="byte")
    bit = data.draw(st.integers(0, 7), label="bit")
    frame[byte] ^= 1 << bit
    assert check_frame(data_id, len(frame), frame) is E2EStatus.WRONG_CRC


def test_wrong_length_and_wrong_identifier():
    assert check_frame(DATA_ID, 8, bytes(7)) is E2EStatus.WRONG_LENGTH
    frame = protect(DATA_ID, bytes(8), 3)
    assert check_frame(0x180, 8, frame) is E2EStatus.WRONG_CRC  # same nibble, other ID
    assert check_frame(0x300, 8, frame) is E2EStatus.WRONG_CRC  # other nibble


def test_data_id_must_fit_nibble_mode():
    with pytest.raises(ValueError, match="12 bits"):
        protect(0x1000, bytes(8), 0)


# ---------------------------------------------------------------- the state machine
def _rx(**kw) -> E2EReceiver:
    kw.setdefault("ext_bit", 60)
    return E2EReceiver(DATA_ID, 8, **kw)


def _frames(sequences, ext_bit=60):
    return [protect(DATA_ID, bytes(8), s, ext_bit) for s in sequences]


def _feed(rx, frames):
    return [(rx.check(f), rx.accepted) for f in frames]


def test_first_frames_synchronise_then_valid():
    rx = _rx(sync_counter=3)
    got = _feed(rx, _frames(range(6)))
    assert [s for s, _ in got] == [E2EStatus.SYNC] * 3 + [E2EStatus.OK] * 3
    assert [a for _, a in got] == [False, False, False, True, True, True]
    assert rx.state is E2EState.VALID


def test_round_trip_over_the_whole_sequence():
    """A live sender's frames all pass across counter and extension wraps."""
    tx = E2ESender(DATA_ID, ext_bit=60)
    rx = _rx()
    statuses = [rx.check(tx.protect(bytes(8))) for _ in range(3 * SEQUENCE_MODULO)]
    assert set(statuses[REPLAY_LOOP_FRAMES:]) == {E2EStatus.OK}


@pytest.mark.hazard("H11")
def test_wrong_sequence_invalidates_until_sync_counter_frames_in_a_row():
    rx = _rx(sync_counter=4)
    _feed(rx, _frames(range(10)))
    assert rx.valid
    got = _feed(rx, _frames([20, 21, 22, 23, 24, 25]))
    assert [s for s, _ in got] == [
        E2EStatus.WRONG_SEQUENCE,
        E2EStatus.SYNC,
        E2EStatus.SYNC,
        E2EStatus.SYNC,
        E2EStatus.OK,
        E2EStatus.OK,
    ]
    assert rx.valid


def test_some_lost_is_accepted_within_max_delta():
    rx = _rx(sync_counter=1, max_counter_delta=3)
    _feed(rx, _frames([0, 1]))
    assert _feed(rx, _frames([4])) == [(E2EStatus.OK_SOME_LOST, True)]
    assert _feed(rx, _frames([8])) == [(E2EStatus.WRONG_SEQUENCE, False)]


@pytest.mark.hazard("H11")
def test_repeated_is_no_new_data_and_too_many_invalidate():
    rx = _rx(sync_counter=1, max_no_new_or_repeated=2)
    _feed(rx, _frames([0, 1]))
    same = _frames([1])[0]
    assert _feed(rx, [same, same]) == [(E2EStatus.REPEATED, False)] * 2
    assert rx.valid  # two tolerated
    assert _feed(rx, [same]) == [(E2EStatus.REPEATED, False)]
    assert rx.state is E2EState.INVALID
    assert _feed(rx, _frames([2])) == [(E2EStatus.OK, True)]  # sync_counter 1


def test_consecutive_crc_errors_invalidate():
    rx = _rx(sync_counter=2, max_consecutive_errors=2)
    _feed(rx, _frames(range(4)))
    bad = bytearray(_frames([4])[0])
    bad[0] ^= 0xFF
    assert rx.check(bytes(bad)) is E2EStatus.WRONG_CRC and rx.valid  # one tolerated
    assert rx.check(bytes(7)) is E2EStatus.WRONG_LENGTH and rx.state is E2EState.INVALID
    got = _feed(rx, _frames([5, 6, 7]))
    assert [a for _, a in got] == [False, True, True]


def test_two_frame_replay_is_never_accepted():
    """The issue's example: a recorded pair 5, 6 replayed as 5, 6, 5, 6, ..."""
    rx = _rx()
    _feed(rx, _frames(range(30)))
    pair = _frames([5, 6])
    assert not any(a for _, a in _feed(rx, pair * 50))
    assert rx.state is E2EState.INVALID


@given(
    live=st.integers(REPLAY_LOOP_FRAMES + 1, 600),
    k=st.integers(2, REPLAY_LOOP_FRAMES),
    start_back=st.integers(0, 200),
    loops=st.integers(1, 20),
)
@pytest.mark.hazard("H11")
@settings(max_examples=examples(3, cap=12_000))
@pytest.mark.safety
def test_a_replayed_loop_of_2_to_15_frames_is_never_accepted(live, k, start_back, loops):
    """Invariant: after a live stream, a loop of k = 2..15 recorded frames (any k
    consecutive frames of the last 214 recorded) replayed over and over never
    yields a single accepted frame, so it never refreshes freshness and the
    stream goes stale within the status timeout of the last live frame."""
    rx = _rx()
    tx = E2ESender(DATA_ID, ext_bit=60)
    recorded = [tx.protect(bytes([0, 0, i % 256, 0, 0, 0, 0, 0])) for i in range(live)]
    _feed(rx, recorded)
    assert rx.valid
    first = max(0, live - k - start_back)
    loop = recorded[first : first + k]
    assert not any(a for _, a in _feed(rx, loop * loops))


def test_a_recording_one_sequence_period_old_passes_one_loop_at_most():
    """The limit of a finite sequence: frames recorded 238-239 frames ago (the
    sequence period is 240) continue the live stream for one pass of the loop;
    the loop's first jump back then invalidates it for good."""
    rx = _rx()
    tx = E2ESender(DATA_ID, ext_bit=60)
    recorded = [tx.protect(bytes(8)) for _ in range(300)]
    _feed(rx, recorded)
    loop = recorded[300 - 239 : 300 - 239 + 15]
    accepted = [a for _, a in _feed(rx, loop * 10)]
    assert all(accepted[:15]) and not any(accepted[15:])


def test_without_the_extension_a_15_frame_loop_is_a_perfect_stream():
    """Why the extension exists: Profile 11's 4-bit counter cannot tell a loop
    of 15 recorded frames from a live sender."""
    rx = _rx(ext_bit=None)
    tx = E2ESender(DATA_ID)
    recorded = [tx.protect(bytes(8)) for _ in range(40)]
    _feed(rx, recorded)
    loop = recorded[-15:]
    assert all(a for _, a in _feed(rx, loop * 5))


def test_receiver_refuses_unsafe_parameters():
    with pytest.raises(ValueError):
        E2EReceiver(DATA_ID, 8, max_counter_delta=0)
    with pytest.raises(ValueError):
        E2EReceiver(DATA_ID, 8, max_counter_delta=8)  # counter alone: 8 back = 7 ahead
    with pytest.raises(ValueError):
        E2EReceiver(DATA_ID, 8, ext_bit=3)


def test_crc_matches_the_library_and_is_safe_across_threads():
    """The table-driven CRC equals the crc library's Profile 11 configuration,
    and threads computing CRCs at once (the scan thread protecting, the CAN
    receive thread checking) never disturb each other: a shared
    crc.Calculator did, now and then."""
    import threading

    from crc import Calculator

    from safety.e2e import PROFILE11_CRC

    lib = Calculator(PROFILE11_CRC)
    bodies = [bytes((i, i * 7 % 256, 255 - i, 3)) for i in range(256)]
    for body in bodies:
        assert crc8(0x180, body) == lib.checksum(bytes((0x80, 0x00)) + body)
    expected = [crc8(0x180, b) for b in bodies]
    wrong = []

    def hammer() -> None:
        for _ in range(100):
            got = [crc8(0x180, b) for b in bodies]
            if got != expected:
                wrong.append(got)

    threads = [threading.Thread(target=hammer) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not wrong

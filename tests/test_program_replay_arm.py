"""An arm needs a live MCU: a replayed MCU_Status recording must not satisfy it.

The E2E state machine accepts a replayed loop of N > 15 recorded frames for
N - 15 of every N frames (the sync counter re-validates the stream after
each jump back). AUTO stops at the first jump, but in STOCK, with the real
MCU silent, a replayed STOCK / standstill / RemoteReady stream could let an
arm through. The CAN gateway counts how long the MCU_Status stream has been
in sequence without a break; an arm needs ``e2e.arm_sequence_frames`` (a
whole turn, 240, of counter and extension: a loop of fewer frames always has
a jump back within any 240 of them).

The link tests run the real CanLink on python-can's virtual bus with frames
built from the DBC; the program tests the real TurnerProgram on the harness.
"""

from __future__ import annotations

import time
import uuid

import can
import pytest

from dbc import e2e_profile, load_database
from dbc.contract import MCU_STATUS, McuMode, Mode
from gateway.can_link import CanLink
from plc.config import TurnerConfig, config_from_dict
from plc.image import InputImage
from safety.e2e import SEQUENCE_MODULO, protect
from tests.program_harness import Harness

pytestmark = pytest.mark.hazard("H11", "H1")

DB = load_database()
MCU = DB.get_message_by_name(MCU_STATUS)
PROFILE = e2e_profile(MCU)
CFG = TurnerConfig()


def _status(sequence: int) -> can.Message:
    """A STOCK, standstill, RemoteReady MCU_Status with this sequence number."""
    values = {s.name: (min(s.choices) if s.choices else 0) for s in MCU.signals}
    values.update(McuMode=int(McuMode.STOCK), RemoteReady=1)
    data = protect(PROFILE["data_id"], MCU.encode(values), sequence, PROFILE["ext_bit"])
    return can.Message(arbitration_id=MCU.frame_id, data=data, is_extended_id=False)


def _health(link: CanLink):
    image = InputImage()
    link.update_inputs(image)
    return image.health


@pytest.fixture
def bus_pair():
    channel = f"test-{uuid.uuid4().hex}"
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    link = CanLink(a, CFG, clock=time.monotonic)
    link.start()
    yield link, b
    link.close()
    a.shutdown()
    b.shutdown()


def _send(link: CanLink, peer: can.BusABC, sequences) -> list[tuple[bool, int]]:
    """Send each frame, wait until the link has it; the health after each."""
    seen = []
    for seq in sequences:
        before = link.counters["rx_frames"]
        peer.send(_status(seq % SEQUENCE_MODULO))
        deadline = time.monotonic() + 5.0
        while link.counters["rx_frames"] == before:
            assert time.monotonic() < deadline, "frame not received"
            time.sleep(0.0005)
        h = _health(link)
        seen.append((h.mcu_sequence_unproven, h.mcu_in_sequence_frames))
    return seen


def test_a_live_stream_is_proven_after_a_whole_turn_of_its_counter(bus_pair):
    """Unproven until e2e.arm_sequence_frames frames in sequence, proven on that frame."""
    link, peer = bus_pair
    need = CFG.e2e.arm_sequence_frames
    seen = _send(link, peer, range(7, 7 + need + 5))
    assert [s[1] for s in seen[:3]] == [1, 2, 3]
    assert all(unproven for unproven, _ in seen[: need - 1])
    assert seen[need - 1] == (False, need)
    assert not any(unproven for unproven, _ in seen[need:])


def test_a_replayed_100_frame_recording_is_never_proven(bus_pair):
    """A loop of 100 recorded frames jumps back every 100 frames: the run
    never reaches the arm's length, although E2E accepts most frames."""
    link, peer = bus_pair
    recording = list(range(40, 140))
    seen = _send(link, peer, recording * 4)
    assert all(unproven for unproven, _ in seen)
    assert max(run for _, run in seen) < CFG.e2e.arm_sequence_frames
    c = link.counters
    assert c["rx_frames"] - c["sync"] - c["wrong_sequence"] > 300  # E2E alone takes most


def test_a_jump_restarts_the_run(bus_pair):
    """A proven stream that jumps (a replay starts, the MCU restarts) is
    unproven again until a whole run in sequence after re-synchronising."""
    link, peer = bus_pair
    need = CFG.e2e.arm_sequence_frames
    _send(link, peer, range(need))
    assert not _health(link).mcu_sequence_unproven
    seen = _send(link, peer, range(100, 100 + need))
    assert seen[0] == (True, 0)
    assert all(unproven for unproven, _ in seen)


# ---------------------------------------------------------------- the program


def _stock_harness() -> Harness:
    h = Harness()
    h.scan(40)  # commands arriving, statuses fresh, standstill held
    return h


def test_arm_refused_while_the_mcu_stream_is_unproven():
    """The same arm that is accepted on a proven stream is refused, named."""
    h = _stock_harness()
    h.image.health.mcu_sequence_unproven = True
    h.image.health.mcu_in_sequence_frames = 85
    h.press("arm")
    assert h.mode is Mode.STOCK and not h.out.transmit_drive_command
    assert h.out.last_event.startswith("arm refused: MCU status stream in sequence for only 85")
    h.image.health.mcu_sequence_unproven = False
    h.scan()  # the button released
    h.press("arm")
    assert h.mode is Mode.ARMING


def test_panel_confirmed_arm_refused_while_the_mcu_stream_is_unproven():
    """With the panel's confirmation too: the stream is judged when the arm acts."""
    h = Harness(config=config_from_dict({"operator": {"require_panel_arm": True}}))
    h.scan(40)
    h.press("arm")
    h.image.health.mcu_sequence_unproven = True
    h.image.panel.reset_button = True
    h.scan()
    h.image.panel.reset_button = False
    h.scan()
    assert h.mode is Mode.STOCK
    assert "MCU status stream in sequence for only" in h.out.last_event


def test_arm_sequence_frames_below_a_replay_loop_is_a_config_error():
    from plc.config import ConfigError

    with pytest.raises(ConfigError, match="arm_sequence_frames"):
        config_from_dict({"e2e": {"arm_sequence_frames": 14}})

"""The PLC's CAN link on real python-can buses with the real DBC.

In-process tests use python-can's ``virtual`` interface (a unique channel per
test); the cross-process tests run python-can-remote's hub
(``python -m can_remote``, virtual backend, 127.0.0.1, a free port) as a
subprocess.
"""

from __future__ import annotations

import math
import os
import random
import re
import select
import socket
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from dataclasses import dataclass

import can
import pytest

from dbc import DBC_PATH, e2e_profile, load_database
from dbc.contract import McuMode, Mode, SwitchState
from gateway.can_bus import CanBusOpenError, close_bus, open_bus, resolve_bus_config
from gateway.can_link import COUNTER_NAMES, CanLink
from plc.config import Can, TurnerConfig, config_from_dict
from plc.image import InputImage, OutputImage
from safety.e2e import SEQUENCE_MODULO, E2EReceiver, E2EStatus, protect

DB = load_database()
CFG = TurnerConfig()
MCU = DB.get_message_by_name("MCU_Status")
DRIVE = DB.get_message_by_name("PLC_DriveCommand")


# ---------------------------------------------------------------- helpers
class FakeClock:
    """The PLC runtime's clock, set by the test."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def encode(name: str, counter: int = 0, **values: float) -> bytes:
    msg = DB.get_message_by_name(name)
    full = {s.name: (min(s.choices) if s.choices else 0) for s in msg.signals}
    full.update(values)
    data = msg.encode(full)
    profile = e2e_profile(msg)
    if profile is None:
        return data
    return protect(profile["data_id"], data, counter, profile["ext_bit"])


SYNC = CFG.e2e.sync_counter


def prime(peer, link, name: str = "MCU_Status", upto: int = 0) -> None:
    """Send the SYNC in-sequence frames the E2E state machine needs, so the
    frame with sequence ``upto`` is the first accepted one."""
    before = link.counters["rx_frames"]
    for k in range(SYNC, 0, -1):
        peer.send(frame(name, counter=(upto - k) % SEQUENCE_MODULO))
    wait_for(lambda: link.counters["rx_frames"] == before + SYNC, what="sync frames")


def frame(name: str, counter: int = 0, **values: float) -> can.Message:
    return can.Message(
        arbitration_id=DB.get_message_by_name(name).frame_id,
        data=encode(name, counter, **values),
        is_extended_id=False,
    )


def raw(frame_id: int, data: bytes, extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended)


def wait_for(predicate, timeout_s: float = 5.0, what: str = "condition"):
    """Poll until predicate() is truthy; the timeout is only a safety bound."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.002)
    raise AssertionError(f"timed out waiting for {what}")


def inputs(link: CanLink) -> InputImage:
    image = InputImage()
    link.update_inputs(image)
    return image


def driving(left: float = 0.2, right: float = 0.3, drum: float = 0.0) -> OutputImage:
    return OutputImage(
        mode=Mode.AUTO,
        transmit_drive_command=True,
        remote_request=True,
        left_track_setpoint_mps=left,
        right_track_setpoint_mps=right,
        drum_setpoint_rps=drum,
    )


def drain(bus: can.BusABC, timeout_s: float = 0.0) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout_s)) is not None:
        out.append(msg)
    return out


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4().hex}"


@pytest.fixture
def link_bus(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


@pytest.fixture
def peer(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def link(link_bus, clock):
    lk = CanLink(link_bus, CFG, clock=clock)
    lk.start()
    yield lk
    lk.close()


# ---------------------------------------------------------------- receive side
def test_valid_mcu_status_fills_the_image(link, peer, clock):
    assert inputs(link).mcu.received_s is None  # never received
    prime(peer, link, upto=3)
    assert inputs(link).mcu.received_s is None  # in sequence, still synchronising
    clock.t = 123.5
    peer.send(
        frame(
            "MCU_Status",
            counter=3,
            McuMode=1,
            EStopActive=1,
            LeftTrackSpeed=0.25,
            RightTrackSpeed=-0.5,
            DrumSpeed=2.9,
            FaultCode=17,
        )
    )
    wait_for(lambda: inputs(link).mcu.received_s is not None, what="MCU_Status")
    image = inputs(link)
    mcu = image.mcu
    assert mcu.mode is McuMode.REMOTE
    assert mcu.estop_active is True
    assert mcu.left_track_speed_mps == pytest.approx(0.25)
    assert mcu.right_track_speed_mps == pytest.approx(-0.5)
    assert mcu.drum_speed_rps == pytest.approx(2.9, abs=0.01)
    assert mcu.fault_code == 17
    assert mcu.remote_ready is False
    assert 123.5 - 0.05 < mcu.received_s <= 123.5  # the bus timestamp, on the link's clock
    assert not (image.health.can_bus_error or image.health.mcu_e2e_error)
    c = link.counters
    assert c["rx_frames"] == SYNC + 1 and c["sync"] == SYNC
    assert sum(c[k] for k in COUNTER_NAMES if k not in ("rx_frames", "sync")) == 0


def test_panel_and_encoders_fill_the_image(link, peer, clock):
    prime(peer, link, "IO_Panel", upto=1)
    clock.t = 7.0
    peer.send(frame("IO_Panel", counter=1, MaintenanceSwitch=0, EStop=1, ResetButton=1))
    peer.send(
        frame(
            "MCU_Encoders",
            LeftSprocketSpeed=1.5,
            RightSprocketSpeed=-2.25,
            LeftEncoderCount=65535,
            RightEncoderCount=42,
        )
    )
    peer.send(frame("IMU_Motion", YawRate=0.1))  # navigation's: checked, not in the image
    wait_for(lambda: link.counters["rx_frames"] == SYNC + 3, what="three frames")
    image = inputs(link)
    assert image.panel.maintenance_switch is SwitchState.OFF
    assert image.panel.estop is SwitchState.ON
    assert image.panel.reset_button is True and 6.95 < image.panel.received_s <= 7.0
    assert image.encoders.left_sprocket_radps == pytest.approx(1.5)
    assert image.encoders.right_sprocket_radps == pytest.approx(-2.25)
    assert (image.encoders.left_count, image.encoders.right_count) == (65535, 42)
    assert link.counters_by_message["IMU_Motion"]["rx_frames"] == 1


def _send_valid_then(peer, link, bad_frames: list[can.Message], expect: str):
    """One valid MCU_Status (left speed 0.3), then frames that must be dropped
    (they all claim left speed 1.5)."""
    prime(peer, link, upto=0)
    peer.send(frame("MCU_Status", counter=0, McuMode=1, LeftTrackSpeed=0.3))
    wait_for(lambda: inputs(link).mcu.received_s is not None, what="valid frame")
    for msg in bad_frames:
        peer.send(msg)
    n = SYNC + 1 + len(bad_frames)
    wait_for(lambda: link.counters["rx_frames"] == n, what="bad frames")
    image = inputs(link)
    assert image.mcu.left_track_speed_mps == pytest.approx(0.3), "a bad frame was forwarded"
    assert link.counters[expect] == len(bad_frames)
    assert link.counters_by_message["MCU_Status"][expect] == len(bad_frames)
    return image


def _resume(peer, link, counter: int):
    """Valid frames resume: the stream re-synchronises (SYNC frames in sequence,
    the first of them may still be a counter jump: the receiver does not move
    its counter on a bad CRC or length) and then the E2E flag goes back to False."""
    for c in range(counter, counter + SYNC + 2):
        peer.send(frame("MCU_Status", counter=c % SEQUENCE_MODULO, McuMode=1, LeftTrackSpeed=0.4))
    wait_for(lambda: math.isclose(inputs(link).mcu.left_track_speed_mps, 0.4), what="resumed frame")
    inputs(link)  # the scan that saw the errors
    assert inputs(link).health.mcu_e2e_error is False


def test_bad_crc_counted_not_forwarded_and_flagged(link, peer):
    bad = []
    for counter in (1, 2, 3):
        data = bytearray(encode("MCU_Status", counter, McuMode=1, LeftTrackSpeed=1.5))
        data[0] ^= 0x5A
        bad.append(raw(MCU.frame_id, bytes(data)))
    image = _send_valid_then(peer, link, bad, "wrong_crc")
    assert image.health.mcu_e2e_error is True
    assert image.health.panel_e2e_error is False and image.health.can_bus_error is False
    _resume(peer, link, counter=4)


def test_frozen_counter_counted_not_forwarded_and_flagged(link, peer):
    bad = [frame("MCU_Status", counter=0, McuMode=1, LeftTrackSpeed=1.5) for _ in range(3)]
    image = _send_valid_then(peer, link, bad, "repeated")
    assert image.health.mcu_e2e_error is True
    _resume(peer, link, counter=1)


def test_counter_jump_counted_not_forwarded_and_flagged(link, peer):
    # max_counter_delta is 2: steps of 4 are lost frames or a replay
    bad = [frame("MCU_Status", counter=c, McuMode=1, LeftTrackSpeed=1.5) for c in (4, 8, 12)]
    image = _send_valid_then(peer, link, bad, "wrong_sequence")
    assert image.health.mcu_e2e_error is True
    _resume(peer, link, counter=13)


def test_wrong_dlc_counted_not_forwarded_and_flagged(link, peer):
    good = encode("MCU_Status", 1, McuMode=1, LeftTrackSpeed=1.5)
    bad = [raw(MCU.frame_id, good[:7]), raw(MCU.frame_id, good[:2]), raw(MCU.frame_id, b"")]
    image = _send_valid_then(peer, link, bad, "wrong_length")
    assert image.health.mcu_e2e_error is True
    # unprotected frames get the length check too
    peer.send(raw(DB.get_message_by_name("MCU_Encoders").frame_id, bytes(6)))
    wait_for(lambda: link.counters["wrong_length"] == 4, what="short encoder frame")
    assert inputs(link).encoders.received_s is None


def test_single_e2e_error_is_dropped_but_not_a_link_fault(link, peer):
    """One lost or corrupted frame among good ones is tolerated
    (e2e.max_consecutive_errors = 2)."""
    data = bytearray(encode("MCU_Status", 1, McuMode=1))
    data[3] ^= 1
    _send_valid_then(peer, link, [raw(MCU.frame_id, bytes(data))], "wrong_crc")
    peer.send(frame("MCU_Status", counter=2, McuMode=1, LeftTrackSpeed=0.5))
    wait_for(lambda: link.counters["rx_frames"] == SYNC + 3)
    image = inputs(link)
    assert image.health.mcu_e2e_error is False
    assert image.mcu.left_track_speed_mps == pytest.approx(0.5)  # accepted: one frame lost


def test_panel_e2e_error_flags_the_panel_only(link, peer):
    prime(peer, link, "IO_Panel", upto=5)
    for _ in range(3):
        peer.send(frame("IO_Panel", counter=5))  # frozen after the first
    wait_for(lambda: link.counters["rx_frames"] == SYNC + 3)
    health = inputs(link).health
    assert health.panel_e2e_error is True and health.mcu_e2e_error is False


def test_guard_status_fills_the_image_and_its_e2e_errors_flag_the_guard_only(link, peer, clock):
    """Guard_Status (the protective field's OSSD) is E2E-checked on its own
    stream: accepted frames reach image.guard, a frozen counter flags
    health.guard_e2e_error and nothing else."""
    from dbc.contract import GuardState

    prime(peer, link, "Guard_Status", upto=3)
    peer.send(frame("Guard_Status", counter=3, GuardState=2, ObjectDistance=1.25, FieldLength=1.5))
    wait_for(lambda: inputs(link).guard.received_s is not None, what="guard frame")
    image = inputs(link)
    assert image.guard.state is GuardState.PROTECTIVE_STOP
    assert image.guard.object_distance_m == pytest.approx(1.25)
    assert image.guard.field_length_m == pytest.approx(1.5)
    assert not image.health.guard_e2e_error
    before = link.counters["rx_frames"]
    for _ in range(3):
        peer.send(frame("Guard_Status", counter=3, GuardState=0))  # frozen
    wait_for(lambda: link.counters["rx_frames"] == before + 3)
    health = inputs(link).health
    assert health.guard_e2e_error and not health.mcu_e2e_error and not health.panel_e2e_error
    assert inputs(link).guard.state is GuardState.PROTECTIVE_STOP  # the frozen CLEAR never got in
    assert link.counters_by_message["Guard_Status"]["repeated"] >= 2


def test_a_short_error_burst_is_seen_by_the_next_scan(link, peer):
    """An E2E error state that clears again before the next scan is still
    reported once (two repeated frames make the stream INVALID; it then
    re-synchronises)."""
    prime(peer, link, upto=0)
    peer.send(frame("MCU_Status", counter=0))
    peer.send(frame("MCU_Status", counter=0))
    peer.send(frame("MCU_Status", counter=0))
    for c in range(1, SYNC + 1):
        peer.send(frame("MCU_Status", counter=c))
    wait_for(lambda: link.counters["rx_frames"] == 2 * SYNC + 3)
    assert inputs(link).health.mcu_e2e_error is True
    assert inputs(link).health.mcu_e2e_error is False


def test_flood_of_unknown_ids_is_ignored_and_valid_frames_get_through(link, peer):
    rng = random.Random(3)
    known = {m.frame_id for m in DB.messages}
    unknown_ids = [i for i in range(1, 0x800) if i not in known]
    prime(peer, link, upto=1)
    counter = 0
    for i in range(5000):
        if i % 1000 == 999:
            # a known ID in extended format is not the contract's frame
            peer.send(raw(MCU.frame_id, encode("MCU_Status", 0), extended=True))
        else:
            peer.send(raw(rng.choice(unknown_ids), bytes(rng.randrange(9))))
        if i % 100 == 0:
            counter = (counter + 1) % SEQUENCE_MODULO
            peer.send(frame("MCU_Status", counter=counter, McuMode=1, FaultCode=i // 100))
    wait_for(lambda: link.counters["rx_frames"] == SYNC + 5050, timeout_s=30, what="flood")
    c = link.counters
    assert c["unknown_id"] == 5000
    assert link.counters_by_message["MCU_Status"]["rx_frames"] == SYNC + 50
    assert sum(c[k] for k in ("wrong_length", "wrong_crc", "repeated", "wrong_sequence")) == 0, str(
        c
    )
    image = inputs(link)
    assert image.mcu.fault_code == 49 and image.mcu.mode is McuMode.REMOTE
    assert not image.health.mcu_e2e_error and not image.health.can_bus_error


def test_own_identifier_from_another_node_is_reported_as_foreign(link, peer):
    """A PLC_DriveCommand the link did not send is a foreign sender: counted and
    reported to the program for one scan at least (bus integrity)."""
    peer.send(raw(DRIVE.frame_id, encode("PLC_DriveCommand", 0)))
    wait_for(lambda: link.counters["rx_frames"] == 1)
    assert link.counters["own_id_received"] == 1 and link.counters["unknown_id"] == 0
    assert inputs(link).health.foreign_sender is True
    assert inputs(link).health.foreign_sender is False  # reported once; the program latches


# ---------------------------------------------------------------- transmit side
def test_transmit_is_silent_while_not_allowed(link, peer):
    out = OutputImage()  # STOCK: transmit_drive_command False
    for i in range(50):
        link.transmit(out, i * 0.01)
    # the silent output must stay silent even with setpoints filled in
    out.left_track_setpoint_mps = 0.5
    out.remote_request = True
    for i in range(50, 100):
        link.transmit(out, i * 0.01)
    assert peer.recv(0.2) is None
    assert link.counters["tx_frames"] == 0


def _scan_loop(link, out_at, period_s: float, n: int, jitter_s: float, seed: int = 1):
    """A scan loop on virtual time; returns the scan times at which frames left."""
    rng = random.Random(seed)
    sent_at = []
    for i in range(n):
        now = i * period_s + rng.uniform(-jitter_s, jitter_s)
        before = link.counters["tx_frames"]
        link.transmit(out_at(i), now)
        if link.counters["tx_frames"] > before:
            sent_at.append(now)
    return sent_at


def test_drive_command_at_its_cycle_time_under_scan_jitter(link, peer):
    out = driving(left=0.2, right=-0.35, drum=3.0)
    # jitter up to a quarter period (the design target is 0.5 ms p99)
    sent_at = _scan_loop(link, lambda i: out, period_s=0.01, n=200, jitter_s=0.0024)
    assert len(sent_at) == 200  # 10 ms cycle, 10 ms scan: every scan sends, none doubles
    frames = drain(peer, 0.05)
    assert len(frames) == 200
    rx = E2EReceiver(**e2e_profile(DRIVE), max_counter_delta=1, sync_counter=1)
    for msg in frames:
        assert msg.arbitration_id == DRIVE.frame_id and not msg.is_extended_id
        # CRC right, counter +1 every frame (the first one only synchronises)
        assert rx.check(msg.data) in (E2EStatus.OK, E2EStatus.SYNC)
    assert rx.errors["ok"] == 199
    values = DRIVE.decode(frames[-1].data, decode_choices=False)
    assert values["PlcMode"] == Mode.AUTO and values["RemoteRequest"] == 1
    assert values["LeftTrackSetpoint"] == pytest.approx(0.2)
    assert values["RightTrackSetpoint"] == pytest.approx(-0.35)
    assert values["DrumSetpoint"] == pytest.approx(3.0)


def test_faster_scan_sends_at_the_dbc_cycle(link_bus, peer):
    cfg = config_from_dict({"runtime": {"period_s": 0.005}})
    lk = CanLink(link_bus, cfg, clock=FakeClock())
    try:
        sent_at = _scan_loop(lk, lambda i: driving(), period_s=0.005, n=400, jitter_s=0.001)
        assert len(sent_at) == 200  # every other scan
        gaps = [b - a for a, b in zip(sent_at, sent_at[1:], strict=False)]
        assert min(gaps) >= 0.010 - 0.0025 and max(gaps) <= 0.010 + 0.005
        assert len(drain(peer, 0.05)) == 200
    finally:
        lk.close()


def test_first_frame_at_once_and_silence_after_stop(link, peer):
    on, off = driving(), OutputImage(mode=Mode.STOCK)
    # scans 0..9 transmit, 10..29 silent, 30..39 transmit again
    schedule = [on] * 10 + [off] * 20 + [on] * 10
    sent_at = _scan_loop(link, lambda i: schedule[i], period_s=0.01, n=40, jitter_s=0.0)
    assert sent_at[0] == 0.0
    assert len(sent_at) == 20
    assert sent_at[10] == pytest.approx(0.30)  # the first frame after silence at once
    assert not any(0.095 < t < 0.295 for t in sent_at)
    assert len(drain(peer, 0.05)) == 20


def test_cycle_kept_when_not_a_multiple_of_the_scan_period(link_bus, peer):
    """A 3 ms scan still sends 100 frames per second on average (no drift), and
    a stalled scan does not make up for lost frames with a burst."""
    cfg = config_from_dict({"runtime": {"period_s": 0.003}})
    lk = CanLink(link_bus, cfg, clock=FakeClock())
    try:
        sent_at = _scan_loop(lk, lambda i: driving(), period_s=0.003, n=1000, jitter_s=0.0)
        assert 299 <= len(sent_at) <= 301  # 3 s of scans at 10 ms
        before = lk.counters["tx_frames"]
        lk.transmit(driving(), now_s=10.0)  # the scan stalled for 7 s
        lk.transmit(driving(), now_s=10.003)
        lk.transmit(driving(), now_s=10.006)
        assert lk.counters["tx_frames"] - before == 1
    finally:
        lk.close()


def test_setpoints_clamped_into_the_dbc_range(link, peer):
    """Track setpoints into [-2, 2] m/s, the drum into [0, 5] rev/s; NaN and
    inf become 0 (stop), never a full-scale command."""
    cases = [  # value, expected track, expected drum
        (5.0, 2.0, 5.0),
        (-7.0, -2.0, 0.0),
        (math.nan, 0.0, 0.0),
        (math.inf, 0.0, 0.0),
        (-math.inf, 0.0, 0.0),
    ]
    for i, (value, track, drum) in enumerate(cases):
        link.transmit(driving(left=value, right=value, drum=value), now_s=i * 1.0)
        msg = peer.recv(1.0)
        assert msg is not None
        values = DRIVE.decode(msg.data, decode_choices=False)
        assert values["LeftTrackSetpoint"] == pytest.approx(track)
        assert values["RightTrackSetpoint"] == pytest.approx(track)
        assert values["DrumSetpoint"] == pytest.approx(drum)
    # every value above is out of range except the drum at exactly 5.0
    assert link.counters["setpoint_clamped"] == 3 * len(cases) - 1
    assert link.counters["tx_frames"] == len(cases)


# ---------------------------------------------------------------- bus failures
def test_closed_bus_is_a_bus_error_not_an_exception(link, link_bus, peer, clock):
    prime(peer, link, upto=0)
    peer.send(frame("MCU_Status", counter=0, McuMode=1))
    wait_for(lambda: inputs(link).mcu.received_s is not None)
    assert inputs(link).health.can_bus_error is False
    link_bus.shutdown()  # the bus goes away under the running link
    wait_for(lambda: inputs(link).health.can_bus_error, what="can_bus_error")
    for i in range(20):  # the scan keeps calling; nothing raises
        link.transmit(driving(), now_s=1.0 + i * 0.01)
        assert inputs(link).health.can_bus_error is True
    assert link.counters["bus_errors"] >= 20
    assert link.counters["tx_frames"] == 0
    t0 = time.monotonic()
    link.close()
    assert time.monotonic() - t0 < 3.0  # generous bound: the receive thread ends


def test_send_error_reported_for_one_scan_at_least(link_bus, peer, clock):
    """A send error on a bus that otherwise works is still seen by the program."""
    lk = CanLink(link_bus, CFG, clock=clock)  # not started: no receive thread
    link_bus.shutdown()
    lk.transmit(driving(), 0.0)
    assert inputs(lk).health.can_bus_error is True
    assert lk.counters["bus_errors"] == 1
    lk.close()


# ---------------------------------------------------------------- CAN log
@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_log_holds_rx_and_tx_and_decodes_with_the_dbc(link_bus, peer, clock, tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    lk = CanLink(link_bus, CFG, clock=clock, log_path=path)
    lk.start()
    for c in range(5):
        peer.send(frame("MCU_Status", counter=c, McuMode=1, LeftTrackSpeed=0.1 * c))
    peer.send(raw(0x7AB, b"\x01\x02"))  # unknown: logged too (the log is the bus)
    for i in range(5):
        lk.transmit(driving(left=0.05 * i), now_s=i * 0.01)
    wait_for(lambda: lk.counters["rx_frames"] == 6)
    lk.close()

    frames = list(can.LogReader(path))
    ids = [m.arbitration_id for m in frames]
    assert ids.count(MCU.frame_id) == 5 and ids.count(DRIVE.frame_id) == 5 and 0x7AB in ids
    tx = [m for m in frames if m.arbitration_id == DRIVE.frame_id]
    assert all(not m.is_rx for m in tx)
    assert DRIVE.decode(tx[-1].data)["LeftTrackSetpoint"] == pytest.approx(0.2)
    for m in frames:
        if m.arbitration_id != 0x7AB:
            DB.decode_message(m.arbitration_id, m.data)

    if suffix == ".log":  # cantools' own CLI reads candump logs
        with path.open() as stdin:
            result = subprocess.run(
                [sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
                stdin=stdin,
                capture_output=True,
                text=True,
                timeout=60,
            )
        assert result.returncode == 0, result.stderr
        assert result.stdout.count("PLC_DriveCommand(") == 5
        assert result.stdout.count("MCU_Status(") == 5
        assert "McuMode: REMOTE" in result.stdout


def test_unwritable_log_refused_at_start(link_bus, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OSError, match="cannot open CAN log"):
        CanLink(link_bus, CFG, log_path=blocker / "sub" / "can.log")


# ---------------------------------------------------------------- open_bus
@pytest.fixture
def clean_can_env(monkeypatch, tmp_path):
    """No CAN_* variables and a HOME without python-can config files."""
    for key in list(os.environ):
        if key.startswith("CAN_"):
            monkeypatch.delenv(key)
    monkeypatch.setenv("HOME", str(tmp_path))
    return tmp_path


def _channel_of(bus: can.BusABC) -> str:
    return bus.channel_id  # VirtualBus keeps its channel name here


def test_open_bus_precedence(clean_can_env, monkeypatch):
    toml = Can(interface="virtual", channel="from-toml")
    with open_bus(toml) as bus:
        assert _channel_of(bus) == "from-toml"

    (clean_can_env / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    with open_bus(toml) as bus:
        assert _channel_of(bus) == "from-file"  # config file beats TOML

    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    with open_bus(toml) as bus:
        assert _channel_of(bus) == "from-env"  # environment beats config file

    with open_bus(toml, channel="from-cli") as bus:
        assert _channel_of(bus) == "from-cli"  # explicit beats everything


def test_toml_channel_only_pairs_with_the_toml_interface(clean_can_env, monkeypatch):
    toml = Can()  # remote on ws://127.0.0.1:54701/
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    cfg = resolve_bus_config(toml)
    assert cfg["interface"] == "socketcan" and "channel" not in cfg
    assert resolve_bus_config(toml, channel="vcan0")["channel"] == "vcan0"
    monkeypatch.delenv("CAN_INTERFACE")
    assert resolve_bus_config(toml) == {
        "interface": "remote",
        "channel": "ws://127.0.0.1:54701/",
        "bitrate": 500_000,
    }


def test_socketcan_configuration_is_kept(clean_can_env):
    """socketcan/vcan0 where the kernel has it; here (no AF_CAN) a clear error."""
    try:
        bus = open_bus(Can(), interface="socketcan", channel="vcan0")
    except CanBusOpenError as err:
        assert "socketcan" in str(err) and "vcan0" in str(err)
    else:
        bus.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_open_errors_name_interface_and_channel(clean_can_env):
    url = f"ws://127.0.0.1:{_free_port()}/"
    with pytest.raises(CanBusOpenError, match=re.escape(url)) as err:
        open_bus(Can(), interface="remote", channel=url)
    assert "remote" in str(err.value)
    with pytest.raises(CanBusOpenError, match="no-such-interface"):
        open_bus(Can(), interface="no-such-interface", channel="x")


# ---------------------------------------------------------------- across processes
@dataclass
class Hub:
    proc: subprocess.Popen
    url: str


@pytest.fixture
def hub(tmp_path):
    """python-can-remote's server with a virtual backend on 127.0.0.1, port 0
    (the OS picks a free one; the server logs which)."""
    log_path = tmp_path / "hub.log"
    with log_path.open("w") as log_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "hub",
             "-H", "127.0.0.1", "-p", "0"],
            stdout=subprocess.DEVNULL,
            stderr=log_file,
        )  # fmt: skip
    try:
        port = wait_for(
            lambda: re.search(r"ws://localhost:(\d+)/", log_path.read_text()),
            timeout_s=30,
            what="hub start",
        ).group(1)
        yield Hub(proc, f"ws://127.0.0.1:{port}/")
    finally:
        proc.kill()
        proc.wait(timeout=10)


MCU_PEER = textwrap.dedent(
    """
    import sys, time
    import can
    from dbc import load_database, e2e_profile
    from safety.e2e import E2ESender
    db = load_database()
    msg = db.get_message_by_name("MCU_Status")
    profile = e2e_profile(msg)
    sender = E2ESender(profile["data_id"], profile["ext_bit"])
    bus = can.Bus(interface="remote", channel=sys.argv[1])
    for i in range(int(sys.argv[2])):
        data = msg.encode({s.name: 0 for s in msg.signals} | {"McuMode": 1, "FaultCode": i})
        bus.send(can.Message(arbitration_id=msg.frame_id, data=sender.protect(data),
                             is_extended_id=False))
        time.sleep(0.005)
    bus.shutdown()
    """
)


def test_across_processes_through_the_hub(hub, clean_can_env):
    bus = open_bus(Can(interface="remote", channel=hub.url))
    listener = open_bus(Can(), interface="remote", channel=hub.url)
    link = CanLink(bus, CFG)
    link.start()
    try:
        peer = subprocess.run(
            [sys.executable, "-c", MCU_PEER, hub.url, "55"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert peer.returncode == 0, peer.stderr
        wait_for(lambda: inputs(link).mcu.fault_code == 54, what="MCU_Status over the hub")
        image = inputs(link)
        assert image.mcu.mode is McuMode.REMOTE
        assert link.counters_by_message["MCU_Status"]["rx_frames"] == 55
        assert link.counters["wrong_sequence"] == link.counters["repeated"] == 0
        # and the drive command reaches another client of the hub
        for i in range(10):
            link.transmit(driving(left=0.1), now_s=i * 0.01)
        got = [m for m in drain(listener, 1.0) if m.arbitration_id == DRIVE.frame_id]
        assert len(got) == 10
        assert DRIVE.decode(got[0].data)["LeftTrackSetpoint"] == pytest.approx(0.1)
    finally:
        link.close()
        bus.shutdown()
        listener.shutdown()


def test_hub_that_dies_is_a_bus_error_and_the_scan_survives(hub, clean_can_env):
    bus = open_bus(Can(interface="remote", channel=hub.url))
    link = CanLink(bus, CFG)
    link.start()
    try:
        for i in range(3):
            link.transmit(driving(), now_s=i * 0.01)
        assert inputs(link).health.can_bus_error is False
        hub.proc.kill()
        hub.proc.wait(timeout=10)
        wait_for(lambda: inputs(link).health.can_bus_error, what="can_bus_error")
        scan_thread_errors = []

        def scan():  # the scan thread keeps running its calls
            try:
                for i in range(100):
                    link.transmit(driving(), now_s=1.0 + i * 0.01)
                    assert inputs(link).health.can_bus_error is True
            except BaseException as exc:  # noqa: BLE001 - report anything
                scan_thread_errors.append(exc)

        t = threading.Thread(target=scan)
        t.start()
        t.join(timeout=30)
        assert not t.is_alive() and scan_thread_errors == []
        assert link.counters["bus_errors"] >= 1
    finally:
        link.close()
        close_bus(bus)  # the hub is gone: the client's own shutdown raises


def test_cantools_monitor_shows_the_bus_through_the_hub(hub):
    """`cantools monitor` (curses, so on a pseudo-terminal) decodes live frames
    with the DBC; 'q' quits it."""
    master, slave = os.openpty()
    env = dict(os.environ, TERM="xterm", LINES="40", COLUMNS="120")
    monitor = subprocess.Popen(
        [sys.executable, "-m", "cantools", "monitor", "-i", "remote", "-c", hub.url,
         str(DBC_PATH)],
        stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True,
    )  # fmt: skip
    os.close(slave)
    bus = can.Bus(interface="remote", channel=hub.url)
    screen = b""
    try:
        deadline = time.monotonic() + 30
        counter = 0
        while b"McuMode: REMOTE" not in screen and time.monotonic() < deadline:
            counter = (counter + 1) % SEQUENCE_MODULO
            bus.send(frame("MCU_Status", counter=counter, McuMode=1))
            if select.select([master], [], [], 0.05)[0]:
                screen += os.read(master, 65536)
        assert b"MCU_Status(" in screen and b"McuMode: REMOTE" in screen
        os.write(master, b"q")
        assert monitor.wait(timeout=10) == 0
    finally:
        if monitor.poll() is None:
            monitor.kill()
            monitor.wait()
        os.close(master)
        bus.shutdown()


def test_own_echo_and_foreign_frames_through_the_hub(hub, clean_can_env):
    """Through python-can-remote's hub with receive_own_messages (the hub's
    per-client bus then loops the PLC's frames back, without python-can's
    is_rx): the link recognises its own frames byte for byte and flags only
    the foreign one. Without own echo (the production default) every frame
    on 0x100 is foreign, which the bench's driving runs prove never trips on
    the PLC's own transmissions."""
    bus = open_bus(Can(interface="remote", channel=hub.url), receive_own_messages=True)
    other = open_bus(Can(), interface="remote", channel=hub.url)
    link = CanLink(bus, CFG, own_echo=True)
    link.start()
    try:
        for i in range(10):
            link.transmit(driving(left=0.1), now_s=i * 0.01)
        wait_for(lambda: link.counters["own_echo"] == 10, what="own echoes over the hub")
        assert inputs(link).health.foreign_sender is False
        got = [m for m in drain(other, 1.0) if m.arbitration_id == DRIVE.frame_id]
        assert len(got) == 10
        other.send(got[-1])  # a foreign node repeats the PLC's last frame
        wait_for(lambda: link.counters["own_id_received"] == 1, what="foreign frame")
        assert inputs(link).health.foreign_sender is True
    finally:
        link.close()
        bus.shutdown()
        other.shutdown()


def test_can_log_names_the_bus_it_is_on_not_a_kernel_interface():
    """The PLC's CAN log says hub0 for the bench hub (a URL channel), the bus's own name
    for socketcan-style channels, never can0 for a bus that is no kernel interface."""
    from gateway.can_link import _log_channel_name

    class FakeRemote:  # stands in for can_remote's RemoteBus: only its type is read
        channel = "ws://127.0.0.1:1/"

    FakeRemote.__module__ = "can_remote.client"
    assert _log_channel_name(FakeRemote()) == "hub0"  # type: ignore[arg-type]

    class FakeSocketcan:  # a SocketCAN bus carries its interface name as channel
        channel = "vcan0"

    assert _log_channel_name(FakeSocketcan()) == "vcan0"  # type: ignore[arg-type]
    with can.Bus(interface="virtual", channel="x") as bus:
        assert _log_channel_name(bus) == "virtual0"


@pytest.mark.hazard("H8")
def test_a_backlog_older_than_the_freshness_bound_stays_old(link_bus, peer, clock):
    """A stalled hub that flushes its queue later: a frame stamped 6 s before the
    link reads it carries its own age into the image (a status that old is
    stale for every watchdog), never the moment it arrived."""
    lk = CanLink(link_bus, CFG, clock=clock, wall_clock=lambda: time.time() + 6.0)
    lk.start()
    try:
        prime(peer, lk, upto=0)
        clock.t = 200.0
        peer.send(frame("MCU_Status", counter=0, McuMode=1, LeftTrackSpeed=0.3))
        wait_for(lambda: inputs(lk).mcu.received_s is not None, what="MCU_Status")
        received_s = inputs(lk).mcu.received_s
        assert received_s <= 200.0 - 6.0 + 0.05, received_s
        assert 200.0 - received_s > CFG.watchdog.mcu_status_timeout_s
        assert lk.counters["stale_timestamp"] >= 1  # counted as what it is
    finally:
        lk.close()

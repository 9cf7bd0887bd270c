"""The PLC process and its CAN link supervise the bus.

Real python-can ``virtual`` buses (a unique channel per test), the real DBC
and the real PLC process object (`gateway.plc_process.PlcProcess`, without
OPC-UA); its scan is driven by the test on a virtual clock.
"""

from __future__ import annotations

import time
import uuid

import can
import pytest

from dbc import e2e_profile, load_database
from dbc.contract import McuMode, Mode
from gateway.can_link import CanLink
from gateway.plc_process import PlcProcess
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage
from plc.runtime import ScanTask, VirtualClock
from safety.e2e import SEQUENCE_MODULO, protect

DB = load_database()
CFG = TurnerConfig()
MCU = DB.get_message_by_name("MCU_Status")
DRIVE = DB.get_message_by_name("PLC_DriveCommand")
MCU_E2E = e2e_profile(MCU)
SYNC = CFG.e2e.sync_counter


def status_frame(sequence: int, **values) -> can.Message:
    full = {s.name: 0 for s in MCU.signals} | {"McuMode": 0, "RemoteReady": 1} | values
    data = protect(MCU_E2E["data_id"], MCU.encode(full), sequence, MCU_E2E["ext_bit"])
    return can.Message(arbitration_id=MCU.frame_id, data=data, is_extended_id=False)


def wait_for(predicate, timeout_s: float = 5.0, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.002)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def channel() -> str:
    return f"test-{uuid.uuid4().hex}"


@pytest.fixture
def peer(channel):
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    yield bus
    bus.shutdown()


@pytest.fixture
def process(channel):
    # The reset tests here drive ResetFault's pulse through the image: its release
    # is the reset only with the panel's confirmation off (with it on, the panel's
    # button is the reset: tests/test_plc_process_reset.py).
    config = CFG.model_copy(
        update={"operator": CFG.operator.model_copy(update={"require_panel_confirmation": False})}
    )
    proc = PlcProcess(config, can_interface="virtual", can_channel=channel, opcua=False)
    proc.can.start()
    yield proc
    proc.can.close()
    proc.bus.shutdown()


def _stamped(msg: can.Message, age_s: float = 0.0) -> can.Message:
    msg.timestamp = time.time() - age_s
    return msg


# ---------------------------------------------------------------- bus integrity
@pytest.mark.hazard("H9")
def test_foreign_drive_command_in_stock_latches_fault(process, peer):
    """Another node sends PLC_DriveCommand while the PLC is silent in STOCK:
    the production receive filter lets 0x100 in, the link reports it, the
    program latches FAULT with the reason, and stays silent."""
    full = {s.name: 0 for s in DRIVE.signals} | {"RemoteRequest": 1}
    drive = e2e_profile(DRIVE)
    data = protect(drive["data_id"], DRIVE.encode(full), 0, drive["ext_bit"])
    for k in range(10):
        process.cycle(k * 0.01)
    assert process.last_output.mode is Mode.STOCK
    peer.send(_stamped(can.Message(arbitration_id=DRIVE.frame_id, data=data, is_extended_id=False)))
    wait_for(lambda: process.can.counters["own_id_received"] == 1, what="foreign frame")
    for k in range(10, 60):
        process.cycle(k * 0.01)
    out = process.last_output
    assert out.mode is Mode.FAULT
    assert "foreign sender on 0x100" in out.faults
    assert process.can.counters["tx_frames"] == 0  # a stock machine's bus: no PLC frame


@pytest.mark.hazard("H9")
def test_own_echo_is_told_from_a_foreign_frame(channel):
    """On a bus that loops the PLC's frames back (receive_own_messages), its
    own frames are recognised byte for byte and only a foreign one is flagged."""
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    other = can.Bus(interface="virtual", channel=channel)
    link = CanLink(bus, CFG, own_echo=True)
    link.start()
    try:
        out = OutputImage(mode=Mode.AUTO, transmit_drive_command=True, remote_request=True)
        sent = []
        for i in range(20):
            link.transmit(out, i * 0.01)
        wait_for(lambda: link.counters["own_echo"] == 20, what="echoes")
        image = InputImage()
        link.update_inputs(image)
        assert image.health.foreign_sender is False
        while (msg := other.recv(0.1)) is not None:
            sent.append(msg)
        other.send(sent[-1])  # a foreign node replays the PLC's last frame
        wait_for(lambda: link.counters["own_id_received"] == 1, what="foreign frame")
        link.update_inputs(image)
        assert image.health.foreign_sender is True
    finally:
        link.close()
        bus.shutdown()
        other.shutdown()


# ---------------------------------------------------------------- watchdog holes
@pytest.mark.hazard("H14")
def test_held_reset_does_not_keep_clearing_the_overrun_watchdog(process):
    """Reset held (panel button stuck, or ResetFault every scan) while every
    scan overruns: the overrun watchdog still latches and the PLC goes to FAULT."""
    clock = VirtualClock()

    def cycle(now_s: float) -> None:
        process.image.operator.reset = True  # held, every scan
        process.cycle(now_s)
        clock.advance(0.025)  # each scan takes 25 ms of a 10 ms period

    process.task = ScanTask(0.01, cycle, clock, overrun_fault_count=3)
    process.task.run(max_scans=10)
    assert process.task.overrun_fault
    assert process.last_output.mode is Mode.FAULT
    assert "scan overrun watchdog" in process.last_output.faults


@pytest.mark.hazard("H14")
def test_reset_clears_the_runtime_latch_once_on_release(process):
    clock = VirtualClock()
    plan = {"slow": True, "reset": False}

    def cycle(now_s: float) -> None:
        process.image.operator.reset = plan["reset"]
        process.cycle(now_s)
        clock.advance(0.025 if plan["slow"] else 0.001)

    process.task = ScanTask(0.01, cycle, clock, overrun_fault_count=3)
    process.task.run(max_scans=5)
    assert process.task.overrun_fault and process.last_output.mode is Mode.FAULT
    plan["slow"] = False
    process.task.run(max_scans=5)
    plan["reset"] = True
    process.task.run(max_scans=20)  # pressed and held: nothing yet
    assert process.task.overrun_fault and process.last_output.mode is Mode.FAULT
    plan["reset"] = False
    process.task.run(max_scans=2)  # released: once
    assert not process.task.overrun_fault
    assert process.last_output.mode is Mode.STOCK


class FlakySendBus(can.BusABC):
    """A virtual bus whose sends fail while ``failing`` (a transient transmit
    failure such as socketcan's ENOBUFS, which cannot be produced here: the
    kernel has no CAN); receiving works throughout."""

    def __init__(self, channel: str) -> None:
        self._bus = can.Bus(interface="virtual", channel=channel)
        self.failing = False
        super().__init__(channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failing:
            raise can.CanOperationError("No buffer space available")
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self._bus.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self._bus.shutdown()


def test_transmit_failure_clears_once_the_bus_is_healthy(channel, peer):
    """A FAULT after a transmit failure is silent, so no send can prove the bus
    healthy again: frames received after the failure (and no bus-off state) do."""
    bus = FlakySendBus(channel)
    link = CanLink(bus, CFG)
    link.start()
    try:
        image = InputImage()
        bus.failing = True
        link.transmit(OutputImage(transmit_drive_command=True), 0.0)
        link.update_inputs(image)
        assert image.health.can_bus_error is True
        bus.failing = False
        for k in range(3):
            peer.send(_stamped(status_frame(k)))
        wait_for(lambda: link.counters["rx_frames"] == 3, what="frames after the failure")
        link.update_inputs(image)  # the latch of the failed scan
        link.update_inputs(image)
        assert image.health.can_bus_error is False
    finally:
        link.close()
        bus.shutdown()


# ---------------------------------------------------------------- E2E and freshness
def _synced(link: CanLink, peer: can.BusABC, n: int) -> InputImage:
    for k in range(n):
        peer.send(_stamped(status_frame(k % SEQUENCE_MODULO, McuMode=int(McuMode.REMOTE))))
    wait_for(lambda: link.counters["rx_frames"] == n, what="live frames")
    image = InputImage()
    link.update_inputs(image)
    return image


@pytest.fixture
def link(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    lk = CanLink(bus, CFG)
    lk.start()
    yield lk
    lk.close()
    bus.shutdown()


@pytest.mark.hazard("H11")
def test_replayed_pair_of_recorded_frames_keeps_the_mcu_stale(link, peer):
    """Counters 5, 6, 5, 6, ...: today's receiver alternated WRONG_SEQUENCE/OK
    and kept a dead MCU looking alive. Now no replayed frame reaches the
    image, and the stream is flagged INVALID."""
    image = _synced(link, peer, 30)
    last = image.mcu.received_s
    assert last is not None and not image.health.mcu_e2e_error
    for _ in range(20):
        for seq in (5, 6):
            peer.send(_stamped(status_frame(seq, McuMode=int(McuMode.REMOTE))))
    wait_for(lambda: link.counters["rx_frames"] == 70, what="replay")
    link.update_inputs(image)
    assert image.mcu.received_s == last  # nothing refreshed
    assert image.health.mcu_e2e_error is True


@pytest.mark.hazard("H11")
def test_a_backlog_does_not_look_fresh(link, peer):
    """Frames are stamped with the bus's receive time, not when the receive
    thread got to them: a frame that sat 0.5 s in a queue is 0.5 s old."""
    image = _synced(link, peer, SYNC + 1)
    fresh = image.mcu.received_s
    assert fresh is not None and abs(time.monotonic() - fresh) < 0.1
    peer.send(_stamped(status_frame(SYNC + 1, FaultCode=3), age_s=0.5))
    wait_for(lambda: link.counters["rx_frames"] == SYNC + 2, what="late frame")
    link.update_inputs(image)
    assert image.mcu.fault_code == 3
    assert time.monotonic() - image.mcu.received_s > 0.45

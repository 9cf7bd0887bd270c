"""The SocketCAN additions that run without a kernel CAN stack.

What needs vcan0 (kernel filters, ENOBUFS, kernel timestamps) runs in the VM:
tests/test_vm_vcan.py. Here: the filter list from the DBC, the bus-off error
frame on python-can's ``virtual`` bus (which carries error frames as they
are), the VM's pure parts and its command line.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import uuid

import can
import pytest

from bench import vm
from dbc import load_database
from gateway import socketcan
from gateway.can_link import CanLink
from plc.config import TurnerConfig
from plc.image import InputImage


def test_kernel_filters_cover_every_standard_dbc_id_once():
    """One exact-match filter per 11-bit ID of the DBC, the PLC's own included."""
    db = load_database()
    ids = [m.frame_id for m in db.messages if not m.is_extended_frame]
    filters = socketcan.kernel_filters(ids + ids[:2])
    assert [f["can_id"] for f in filters] == sorted(set(ids))
    assert all(f["can_mask"] == 0x7FF and not f["extended"] for f in filters)
    assert db.get_message_by_name("PLC_DriveCommand").frame_id in {f["can_id"] for f in filters}


def test_virtual_bus_gets_no_kernel_filters():
    bus = can.Bus(interface="virtual", channel=f"t-{uuid.uuid4().hex}")
    try:
        assert not socketcan.is_socketcan(bus)
        assert CanLink(bus, TurnerConfig()).socketcan is None
    finally:
        bus.shutdown()


def test_bus_off_error_frame_latches_a_can_bus_error():
    """An error frame of class bus-off is a CAN bus error (FAULT); another
    error frame is only counted."""
    channel = f"t-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    link = CanLink(bus, TurnerConfig())
    link.start()
    try:
        peer.send(can.Message(arbitration_id=socketcan.CAN_ERR_CRTL, is_error_frame=True))
        _wait(lambda: link.counters["error_frames"] == 1)
        image = InputImage()
        link.update_inputs(image)
        assert not image.health.can_bus_error and link.counters["bus_off"] == 0
        peer.send(can.Message(arbitration_id=socketcan.CAN_ERR_BUSOFF, is_error_frame=True))
        _wait(lambda: link.counters["error_frames"] == 2)
        link.update_inputs(image)
        assert image.health.can_bus_error and link.counters["bus_off"] == 1
    finally:
        link.close()
        peer.shutdown()
        bus.shutdown()


def _wait(predicate, timeout_s: float = 5.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s  # a safety bound only
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def test_guest_job_quotes_the_command_and_keeps_the_folder(tmp_path):
    cmd = ["sh", "-c", "echo 'a b' $HOME; exit 3"]
    vm._write_job(tmp_path, cmd, tmp_path, "tcg")
    text = (tmp_path / "job.sh").read_text()
    assert f"exec {shlex.join(cmd)}" in text
    assert f"cd {shlex.quote(str(tmp_path))}" in text
    assert "export TURNER_VM_ACCEL=tcg" in text
    proc = subprocess.run(["sh", str(tmp_path / "job.sh")], capture_output=True, text=True)
    assert proc.returncode == 3 and proc.stdout.strip() == "a b /tmp/home"


def test_time_scale_only_under_tcg(monkeypatch):
    monkeypatch.delenv("TURNER_VM_ACCEL", raising=False)
    assert vm.time_scale() == 1.0
    monkeypatch.setenv("TURNER_VM_ACCEL", "kvm")
    assert vm.time_scale() == 1.0
    monkeypatch.setenv("TURNER_VM_ACCEL", "tcg")
    assert vm.time_scale() == vm.TCG_TIME_SCALE


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["vm", "run"], "no command"),
        (["vm", "run", "--writable", "/tmp/a b", "--", "true"], "whitespace"),
    ],
)
def test_vm_cli_refuses_bad_input_clearly(args, message, tmp_path, monkeypatch):
    if message == "whitespace" and not vm.built():
        pytest.skip("the VM is not built here")
    proc = subprocess.run(
        [sys.executable, "-m", "turner", *args], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode in (2, 125) and message in proc.stderr


def test_the_full_queue_fault_holds_only_the_plcs_own_ids():
    """The fault row holds the PLC's controller queue, not the MCU's status frames.

    On vcan all nodes share one queue; a hold of the whole queue starved the
    MCU's frames first. The filter takes exactly the ids the DBC gives the PLC.
    """
    from bench.faults.socketcan import hold_commands, plc_frame_ids

    db = load_database()
    assert plc_frame_ids() == [db.get_message_by_name("PLC_DriveCommand").frame_id]
    qdisc, netem, filt = hold_commands("vcan0", [0x100, 0x101])
    assert qdisc[qdisc.index("priomap") + 1 :] == ["1"] * 16  # all else: the unheld band
    assert netem[netem.index("parent") + 1] == "1:1" and "limit" in netem
    assert filt[filt.index("match") + 1] == "canid(sff 0x100 sff 0x101)"
    assert filt[-1] == "1:1"

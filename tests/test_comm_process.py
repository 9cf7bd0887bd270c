"""The scan process and the communication process: the process image
in shared memory, and the supervisor that restarts a dead or hung OPC-UA process.

Real components: the asyncua server (OpcUaGateway) on loopback, real clients,
real `turner plc-comm` processes, a python-can virtual bus.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.faults.opcua_attacks import _args, _call, _close, _connect
from dbc.contract import Mode
from gateway.comm_image import COMMAND_FMT, GRANT_BITS, CommSide, ScanSide
from gateway.opcua_server import OpcUaGateway
from nav.client import call_operator
from plc.image import InputImage, OutputImage
from plc.shm import SharedRecord
from tests.opcua_helpers import free_port, make_config

pytest_plugins = ["tests.opcua_fixtures"]


def _dup(fds: tuple[int, int, int]) -> tuple[int, int, int]:
    """The other side's own descriptors (each side closes its own)."""
    return tuple(os.dup(fd) for fd in fds)  # type: ignore[return-value]


def test_a_command_crosses_whole_with_its_sequence_stamp_and_authority(gateway, pki, clock):
    """SetCommand over a real secure channel -> gateway -> shared memory -> the
    scan's image: the values, the sequence and the gateway's accepted time arrive
    unchanged (the watchdog measures the age of the whole command), and an
    operator act is one pulse, exactly once."""
    scan = ScanSide()
    comm = CommSide(_dup(scan.fds), 3, gateway)
    gateway.on_input = comm.push
    image = InputImage()
    try:

        async def command_while_connected() -> str:
            client = await _connect(gateway.endpoint, pki.root, "navigation")
            try:
                status = await _call(client, _args(0.3, -0.1, False, 1))
                scan.update_inputs(image)  # the scan, while the session holds the authority
                return status
            finally:
                await _close(client)

        assert asyncio.run(command_while_connected()) == "Good"
        assert (image.nav.linear_mps, image.nav.angular_radps) == (0.3, -0.1)
        assert image.nav.sequence == 1
        assert image.nav.accepted_s == clock.t
        assert image.nav.authority >> GRANT_BITS == 3 and image.nav.authority & 0xFFFFF >= 1
        _wait(lambda: scan.read_command()[5] == 0, 10.0, "the authority was not released")
        scan.update_inputs(image)
        assert image.nav.authority == 0  # the connection closed: no session holds it
        assert image.nav.sequence == 1  # the last whole command stays, ageing
        assert not image.operator.arm
        asyncio.run(
            call_operator(gateway.endpoint, pki.root, "operator", pki.passwords["operator"], "arm")
        )
        scan.update_inputs(image)
        assert image.operator.arm  # one pulse ...
        scan.update_inputs(image)
        assert not image.operator.arm  # ... for one scan
        # The scan's output goes the other way, to the gateway's Status.
        scan.publish(OutputImage(mode=Mode.ARMING, remote_request=True), 1.0)
        comm.pull()
        assert gateway._mode is Mode.ARMING
    finally:
        gateway.on_input = None
        comm.close()
        scan.close()


def test_a_restarted_communication_process_replays_nothing(pki):
    """A new generation replays no operator act (the scan baselines its counters),
    starts without a command (stale: dead for the watchdog) and without authority."""
    config = make_config(pki, free_port())
    scan = ScanSide()
    first = CommSide(_dup(scan.fds), 1, OpcUaGateway(config))
    image = InputImage()
    try:
        first.push()  # the start-up heartbeat, before the server listens
        scan.update_inputs(image)
        first.gateway._pulse["arm"] = True  # what an accepted Arm call leaves
        first.push()
        scan.update_inputs(image)
        assert image.operator.arm
        first.close()  # killed
        second = CommSide(_dup(scan.fds), 2, OpcUaGateway(config))
        second.push()
        scan.update_inputs(image)
        assert not image.operator.arm
        assert image.nav.accepted_s is None and image.nav.authority == 0
        assert scan.heartbeat()[0] == 2
        second.close()
    finally:
        scan.close()


_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=200, deadline=None)
@given(
    linear=_finite,
    angular=_finite,
    drum=st.booleans(),
    sequence=st.integers(0, 2**64 - 1),
    accepted=st.one_of(st.none(), _finite),
    grant=st.integers(0, 2**GRANT_BITS - 1),
    generation=st.integers(1, 2**12 - 1),
)
def test_the_command_record_reaches_the_image_unchanged(
    linear, angular, drum, sequence, accepted, grant, generation
):
    """Whatever whole command the communication side publishes reaches the scan's
    image unchanged; the authority is 0 exactly when no grant is held, and the
    same grant number of two generations is two different authorities."""
    scan = ScanSide()
    try:
        writer = SharedRecord.attach(COMMAND_FMT, os.dup(scan.command.fd))
        stamp = math.nan if accepted is None else accepted
        writer.write(linear, angular, drum, sequence, stamp, grant, generation, 0, 0, 0, 1.0, 1)
        image = InputImage()
        scan.update_inputs(image)
        nav = image.nav
        assert (nav.linear_mps, nav.angular_radps, nav.drum_request) == (linear, angular, drum)
        assert nav.sequence == sequence and nav.accepted_s == accepted
        assert (nav.authority == 0) == (grant == 0)
        if grant:
            writer.write(
                linear, angular, drum, sequence, stamp, grant, generation + 1, 0, 0, 0, 1, 1
            )
            before = nav.authority
            scan.update_inputs(image)
            assert image.nav.authority != before
        writer.close()
    finally:
        scan.close()


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout_s} s")
        time.sleep(0.05)


def test_the_scan_keeps_scanning_while_the_opcua_process_is_killed_or_stopped(pki):
    """`turner plc`'s supervisor restarts a SIGKILLed communication process and
    kills and restarts a SIGSTOPped one; the scan never stops meanwhile (its scans
    go on, its cycle never raises)."""
    from gateway.plc_process import PlcProcess

    config = make_config(
        pki,
        free_port(),
        can={"interface": "virtual", "channel": f"comm-{uuid.uuid4().hex}"},
        comm={"hang_timeout_s": 0.5},
    )
    process = PlcProcess(config)
    shutdown = threading.Event()
    runner = threading.Thread(target=process.run, args=(shutdown,), daemon=True)
    runner.start()
    sup = process.supervisor
    try:
        _wait(lambda: sup._ready, 90.0, "the communication process did not listen")
        for sig, gen in ((signal.SIGKILL, 2), (signal.SIGSTOP, 3)):
            scans0 = process.task.stats.scans
            t0 = time.monotonic()
            os.kill(sup.pid, sig)
            _wait(lambda g=gen: sup.generation == g and sup._ready, 120.0, f"no generation {gen}")
            elapsed = time.monotonic() - t0
            scans = process.task.stats.scans - scans0
            # It went on scanning (a generous bound: this VM stalls an empty task for
            # 30-50 ms now and then, so overruns, even a latched overrun fault, are
            # the host's and not asserted on here; the bench's rows report them).
            assert scans >= 0.5 * elapsed / config.runtime.period_s
            assert process.task.stats.errors == 0
        assert sup.restarts == 2
    finally:
        shutdown.set()
        runner.join(30.0)
    assert sup.proc.poll() is not None  # stopped with the PLC


def test_a_communication_process_that_cannot_listen_stops_start_up_with_a_message(pki, tmp_path):
    """The OPC-UA port in use: `turner plc` exits 2 naming the endpoint, no READY."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        toml = tmp_path / "turner.toml"
        toml.write_text(
            f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{port}"\npki_dir = "{pki.root}"\n'
            f'users_file = "{pki.users_file}"\n[can]\ninterface = "virtual"\n'
            f'channel = "busy-{uuid.uuid4().hex}"\nlog_dir = "{tmp_path}"\n'
        )
        proc = subprocess.run(
            [sys.executable, "-m", "turner", "plc", "--config", str(toml), "--duration-s", "5"],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert proc.returncode == 2
    assert "READY" not in proc.stdout
    assert "already in use" in proc.stderr and "cannot start" in proc.stderr


def test_a_child_of_a_realtime_thread_is_set_back_to_normal_scheduling():
    """What the scan process starts (the communication process) never keeps the
    scan process's SCHED_FIFO: a flooded server must not run above every normal
    process. Skipped where SCHED_FIFO is not permitted."""
    from plc.runtime import set_normal_priority, set_realtime_priority

    result: dict[str, int] = {}

    def realtime_parent() -> None:
        if not set_realtime_priority(5):
            return
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
        try:
            result["inherited"] = os.sched_getscheduler(child.pid)
            set_normal_priority(child.pid)
            result["after"] = os.sched_getscheduler(child.pid)
        finally:
            child.kill()
            child.wait()

    thread = threading.Thread(target=realtime_parent)
    thread.start()
    thread.join(30.0)
    if not result:
        pytest.skip("SCHED_FIFO not permitted here")
    assert result["inherited"] == os.SCHED_FIFO
    assert result["after"] == os.SCHED_OTHER


def _torn(rec: SharedRecord) -> None:
    """What a writer killed mid-write leaves: the sequence odd, half a payload."""
    from plc.shm import _HEADER

    seq, crc, _ = _HEADER.unpack_from(rec._view, 0)
    _HEADER.pack_into(rec._view, 0, seq + 1, crc, 0)
    rec._view[_HEADER.size + 2] ^= 0x5A


@pytest.mark.hazard("H1", "H14")
def test_a_process_killed_mid_write_fakes_no_operator_act_in_its_successor(pki):
    """Operator acts are only what a person gave: a communication process killed
    mid-write (sequence left odd, its record unreadable) is followed by one whose
    counters start where it cannot know; the scan takes the new generation's first
    record as the baseline of every counter, so no arm, disable or reset appears
    that nobody gave - and a real act in the new generation still counts once."""
    config = make_config(pki, free_port())
    scan = ScanSide()
    first = CommSide(_dup(scan.fds), 1, OpcUaGateway(config))
    image = InputImage()
    try:
        first.push()  # start-up heartbeat
        scan.update_inputs(image)
        for act in ("arm", "disable", "reset"):
            first.gateway._pulse[act] = True  # accepted calls: counters at 1
        first.push()
        scan.update_inputs(image)
        assert image.operator.arm and image.operator.disable and image.operator.reset
        _torn(first.command)  # SIGKILLed (or OOM-killed) mid-write
        first.close()
        second = CommSide(_dup(scan.fds), 2, OpcUaGateway(config))
        second.push()  # its start-up heartbeat: counters it could not continue
        for _ in range(3):
            scan.update_inputs(image)
            op = image.operator
            assert not (op.arm or op.disable or op.reset), "an act nobody gave"
        second.gateway._pulse["reset"] = True  # a person's reset in the new generation
        second.push()
        scan.update_inputs(image)
        assert image.operator.reset and not image.operator.arm
        scan.update_inputs(image)
        assert not image.operator.reset
        second.close()
    finally:
        scan.close()

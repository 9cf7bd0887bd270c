"""Observing a running stack: command scripts, the bus log, E2E onsets, a link cutter.

Shared by the fault campaign and the cross-process tests.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
from pathlib import Path

import can
import numpy as np

from bench.analysis.metrics import BusLog, read_bus_log
from bench.stack import Stack, _merge
from bench.vm import time_scale
from dbc import e2e_profile, load_database
from dbc.contract import DRIVE_COMMAND_ID, MCU_STATUS_ID, Mode
from safety.e2e import E2EStatus, check_frame, sequence_of

DRIVE_ID = DRIVE_COMMAND_ID
STATUS_ID = MCU_STATUS_ID
HUB_FLUSH_S = 0.6  # the hub flushes its candump log every 0.2 s

# This machine kind pauses every process at once for 60-300 ms now and then
# (seen with an empty loop pinned to each core). The production link
# timeouts (100 ms) then trip although nothing was lost. Scenario runs and the
# test suite's stacks therefore use these pause-tolerant timeouts; the fault
# campaign measures the production defaults.
TOLERANT_MCU_STATUS_TIMEOUT_S = 0.4
TOLERANT_PLC_TIMEOUT_S = 0.4
_PAUSE_TOLERANT = {
    "watchdog": {
        "mcu_status_timeout_s": TOLERANT_MCU_STATUS_TIMEOUT_S,
        "panel_timeout_s": 0.6,
        "max_scan_gap_s": 0.4,
    },
    "runtime": {"overrun_fault_count": 25},
}
# Under software emulation (the vcan VM's TCG guest, bench/vm.py) the stack's six
# processes saturate the guest's two vCPUs. Measured there on a quiet host
# (2026-12-21): MCU_Status gaps on vcan0 up to 0.77 s, navigation's commands
# stale for more than 0.5 s. Under TCG the link and handoff timeouts below then
# replace the pause-tolerant ones; every check of a run stays the same.
EMULATION_TIMEOUT_S = 2.0
# The MCU stand-in is a Python process among the others in the guest: measured
# there on 2026-12-24, its MCU_Status frames came up to 1.9 s apart on a quiet host
# and 2.0 s on half a host core (up to 3.1 s on a quarter), mostly while an
# operator's OPC-UA session was being opened (the end-of-run disable), while the
# PLC's own frames stayed within 55 ms. Against 2 s that safe-stopped two runs of
# eleven; the PLC's status timeout under emulation is therefore twice the rest.
EMULATION_MCU_STATUS_TIMEOUT_S = 2 * EMULATION_TIMEOUT_S
EMULATION_CONFIG = {
    "watchdog": {
        "mcu_status_timeout_s": EMULATION_MCU_STATUS_TIMEOUT_S,
        "panel_timeout_s": EMULATION_TIMEOUT_S,
        "max_scan_gap_s": EMULATION_TIMEOUT_S,
        "heartbeat_timeout_s": EMULATION_TIMEOUT_S,
    },
    "handoff": {
        "ack_timeout_s": 2 * EMULATION_TIMEOUT_S,
        "disable_timeout_s": 2 * EMULATION_TIMEOUT_S,
    },
    # The emulated MCU's measured speeds lag its setpoints by scans of seconds: a
    # track 0.25 m/s behind for 0.5 s stopped the first VM fault run in AUTO.
    "supervision": {"track_time_s": EMULATION_TIMEOUT_S, "drum_time_s": EMULATION_TIMEOUT_S},
    "runtime": {"overrun_fault_count": 1000},
    "comm": {"hang_timeout_s": 3 * EMULATION_TIMEOUT_S},
    # Timeouts of seconds let the bench machine go this far blind at 1 m/s plus its
    # stop ramp (4 s + 0.625 m): the emulated bench's bound, never a site's.
    "limits": {"max_blind_travel_m": 5.0},
}


def _emulated() -> bool:
    return time_scale() > 1.0


def _for_this_cpu(config: dict) -> dict:
    return _merge(config, EMULATION_CONFIG) if _emulated() else config


PAUSE_TOLERANT_CONFIG = _for_this_cpu(_PAUSE_TOLERANT)
PAUSE_TOLERANT_MCU_ARGS = [
    "--plc-timeout-s",
    str(EMULATION_TIMEOUT_S if _emulated() else TOLERANT_PLC_TIMEOUT_S),
]
TOLERANT_STACK = {"config": PAUSE_TOLERANT_CONFIG, "mcu_args": PAUSE_TOLERANT_MCU_ARGS}
# Scenario runs also give navigation's heartbeat ros2 diff_drive's 0.5 s.
BENCH_PROFILE = _for_this_cpu(_merge(_PAUSE_TOLERANT, {"watchdog": {"heartbeat_timeout_s": 0.5}}))


def write_script(path: Path, rows: list[tuple[float, float, float, bool]]) -> Path:
    lines = []
    for t, v, w, drum in rows:
        lines += [
            "[[step]]",
            f"t_s = {t}",
            f"linear_mps = {v}",
            f"angular_radps = {w}",
            f"drum = {'true' if drum else 'false'}",
            "",
        ]
    path.write_text("\n".join(lines))
    return path


def cruise_script(path: Path, speed_mps: float = 0.5, duration_s: float = 120.0) -> Path:
    return write_script(path, [(0.0, speed_mps, 0.0, False), (duration_s, 0.0, 0.0, False)])


class SpuriousStop(RuntimeError):
    """The machine stopped before the fault was injected (a stall of this
    shared machine tripped a watchdog): the stop was safe, the run proves
    nothing about the fault, so it is repeated."""


def start_driving(
    stack: Stack, script: Path, settle_s: float = 2.5, nav_args: list[str] | None = None
) -> None:
    """Arm through the operator, wait for AUTO, let the tracks reach speed."""
    stack.start_nav(script, arm=True, extra=nav_args)
    plc = stack.procs["plc"]
    # The handoff itself can meet a stall of this machine (a scan gap, a lost
    # heartbeat): the PLC then stops safely before AUTO, which proves nothing.
    m = plc.wait_for_line(
        r"EVENT .*mode=(AUTO|FAULT|DISABLING|SAFE_STOP|MAINTENANCE|STOCK arm refused)",
        20.0 * time_scale(),
    )
    if m.group(1) != "AUTO":
        raise SpuriousStop(m.string)
    time.sleep(settle_s)
    events = [ln for ln in plc.lines if ln.startswith("EVENT ") and " mode=" in ln]
    if not events or "mode=AUTO" not in events[-1]:
        raise SpuriousStop(events[-1] if events else "no mode event")


def retry_spurious(run, tries: int = 3):
    """Run `run(attempt)` until it gets past `start_driving` without a spurious stop."""
    for attempt in range(tries):
        try:
            return run(attempt)
        except SpuriousStop:
            if attempt == tries - 1:
                raise
    raise AssertionError("unreachable")


def bus(stack: Stack) -> BusLog:
    time.sleep(HUB_FLUSH_S)
    return read_bus_log(stack.bus_log)


def raw_frames(path: Path, frame_id: int) -> list[can.Message]:
    return [m for m in can.LogReader(str(path)) if m.arbitration_id == frame_id]


def first_bad_status(path: Path) -> tuple[float, str] | None:
    """Time and kind of the first MCU_Status that fails its E2E check."""
    profile = e2e_profile(load_database().get_message_by_frame_id(STATUS_ID))
    assert profile is not None
    data_id, length, ext_bit = profile["data_id"], profile["length"], profile["ext_bit"]
    last = None
    for m in raw_frames(path, STATUS_ID):
        data = bytes(m.data)
        bad = check_frame(data_id, length, data)
        if bad is not None:
            return m.timestamp, bad.value
        sequence = sequence_of(data, ext_bit)
        if last is not None and sequence == last:
            return m.timestamp, E2EStatus.REPEATED.value
        if last is not None and (sequence - last) % 240 > 2:
            return m.timestamp, E2EStatus.WRONG_SEQUENCE.value
        last = sequence
    return None


def first_drive_frame(
    log: BusLog, after_s: float, mode: Mode | None = None, zero: bool = False
) -> float | None:
    d = log.drive
    mask = d.t_s >= after_s
    if mode is not None:
        mask &= d.plc_mode == int(mode)
    if zero:
        mask &= (d.left_mps == 0.0) & (d.right_mps == 0.0)
    idx = np.flatnonzero(mask)
    return float(d.t_s[idx[0]]) if idx.size else None


def wait_until(predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


class TcpLinkCutter:
    """A loopback TCP relay between navigation and the PLC's OPC-UA server.

    `cut()` closes every relayed connection on the server side (the PLC sees
    its socket closed) while new connections are still accepted, so the
    client can reconnect. Used for the "link cut" watchdog test.
    """

    def __init__(self, target_host: str, target_port: int) -> None:
        self.target = (target_host, target_port)
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self._loop = asyncio.new_event_loop()
        self._writers: list[asyncio.StreamWriter] = []
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        self._server = await asyncio.start_server(self._handle, sock=self.listener)
        with contextlib.suppress(asyncio.CancelledError):
            await self._server.serve_forever()
        # End the relay tasks of links still open, so none is destroyed pending.
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _handle(self, reader, writer) -> None:
        up_reader, up_writer = await asyncio.open_connection(*self.target)
        self._writers += [writer, up_writer]

        async def pump(src, dst):
            with contextlib.suppress(Exception):
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            with contextlib.suppress(Exception):
                dst.close()

        # Cancelled at close: end quietly (the stream callback reads the result).
        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.gather(pump(reader, up_writer), pump(up_reader, writer))

    def cut(self) -> None:
        def close_all():
            for w in self._writers:
                with contextlib.suppress(Exception):
                    w.transport.abort()
            self._writers.clear()

        self._loop.call_soon_threadsafe(close_all)

    def close(self) -> None:
        """Cut every link and stop accepting; the relay thread then ends."""
        self.cut()
        self._loop.call_soon_threadsafe(self._server.close)
        self._thread.join(timeout=2.0)

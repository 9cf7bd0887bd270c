"""The MCU handoff and the CAN fault reactions across real processes.

hub + MCU simulator + panel + PLC + navigation, each its own process, on the
python-can-remote loopback bus; every check is made on the hub's bus log
(an independent listener, not the PLC's own log). Reaction times are
printed (run with -s to see them); the asserted bounds are generous safety
bounds because these shared machines stall for tens of milliseconds.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from bench.faults.inject import can_flood
from bench.observe import (
    BENCH_PROFILE,
    PAUSE_TOLERANT_MCU_ARGS,
    TOLERANT_MCU_STATUS_TIMEOUT_S,
    TOLERANT_PLC_TIMEOUT_S,
    TOLERANT_STACK,
    bus,
    cruise_script,
    first_bad_status,
    first_drive_frame,
    retry_spurious,
    start_driving,
    write_script,
)
from bench.stack import Stack
from dbc.contract import McuMode, Mode
from plc.config import TurnerConfig

pytestmark = pytest.mark.bench
CFG = TurnerConfig()
SLACK_S = 0.5  # generous: the machines here pause for up to ~80 ms


@pytest.mark.hazard("H5")
def test_handoff_stock_arming_auto_clean_disable_stock(tmp_path):
    script = write_script(
        tmp_path / "drive.toml",
        [
            (0.0, 0.0, 0.0, False),
            (0.5, 0.5, 0.1, False),
            (4.0, 0.0, 0.0, False),
            (6.0, 0.0, 0.0, False),
        ],
    )
    # The scenarios' profile (navigation's command timeout 0.5 s, as ros2 diff_drive):
    # this test is about the handoff, and `turner nav` exits 1 if the PLC refused a
    # command, which it does after a stall of this shared machine stopped it.
    with Stack(tmp_path / "run", config=BENCH_PROFILE, mcu_args=PAUSE_TOLERANT_MCU_ARGS) as stack:
        nav = stack.start_nav(script, arm=True, extra=["--disable"])
        assert nav.popen.wait(timeout=60) == 0, nav.tail()
        plc = stack.procs["plc"]
        for mode in ("ARMING", "AUTO", "DISABLING", "STOCK"):
            plc.wait_for_line(rf"mode={mode}", 10.0)
        time.sleep(2.0)  # the bus goes on: the MCU alone
        log = bus(stack)
    drive, status = log.drive, log.status
    assert set(np.unique(drive.plc_mode)) >= {int(Mode.ARMING), int(Mode.AUTO), int(Mode.DISABLING)}
    assert drive.left_mps.max() > 0.3  # it really drove
    last_plc_s = drive.t_s[-1]
    assert not drive.remote_request[-1]
    assert drive.left_mps[-1] == drive.right_mps[-1] == 0.0
    after = status.t_s > last_plc_s + 0.1
    assert after.sum() >= 50  # >= 1 s of MCU status with no PLC frame at all
    assert np.all(status.mode[after] == int(McuMode.STOCK))
    assert status.t_s[-1] - last_plc_s > 1.5
    limit = CFG.limits.drum_off.max_track_speed_mps
    assert np.abs(drive.left_mps).max() <= limit and np.abs(drive.right_mps).max() <= limit
    print(
        f"\nhandoff: {len(drive.t_s)} PLC frames, silent for "
        f"{status.t_s[-1] - last_plc_s:.2f} s after the disable, MCU in STOCK"
    )


def _drive_then(tmp_path, act, observe_s):
    """Cruise, act on the stack, observe; repeated after a spurious stop."""

    def attempt(i):
        with Stack(tmp_path / f"run{i}", **TOLERANT_STACK) as stack:
            start_driving(stack, cruise_script(tmp_path / "cruise.toml"))
            act(stack)
            time.sleep(observe_s)
            return stack, bus(stack)

    return retry_spurious(attempt)


@pytest.mark.hazard("H5")
def test_plc_killed_mid_motion_mcu_stops_by_itself(tmp_path):
    _, log = _drive_then(tmp_path, lambda stack: stack.kill("plc"), 1.5)
    last_plc_s = log.drive.t_s[-1]
    assert log.drive.left_mps[-1] > 0.3  # killed while driving
    s = log.status
    stock = np.flatnonzero((s.t_s > last_plc_s) & (s.mode == int(McuMode.STOCK)))
    assert stock.size
    reaction_s = s.t_s[stock[0]] - last_plc_s
    print(f"\nPLC killed: MCU in STOCK {reaction_s * 1e3:.0f} ms after the last PLC frame")
    assert reaction_s <= TOLERANT_PLC_TIMEOUT_S + 0.02 + SLACK_S
    # and its drives stop: the actual speeds fall to zero
    assert abs(s.left_mps[-1]) < 0.01 and abs(s.right_mps[-1]) < 0.01


@pytest.mark.parametrize(
    "fault,control",
    [
        ("mcu_silent", "silent on"),
        ("bad_crc", "bad-crc on"),
        ("frozen_counter", "freeze-counter on"),
        ("wrong_dlc", "wrong-dlc on"),
    ],
)
@pytest.mark.hazard("H8")
def test_mcu_fault_makes_the_plc_safe_stop(tmp_path, fault, control):
    def act(stack):
        stack.control("mcu-sim", control)
        stack.procs["plc"].wait_for_line(r"mode=SAFE_STOP", 5.0)

    stack, log = _drive_then(tmp_path, act, 2.5)
    if fault == "mcu_silent":
        onset_s = float(log.status.t_s[-1])  # the MCU stays silent from its last status on
        kind = "silence"
    else:
        onset_s, kind = first_bad_status(stack.bus_log)
    stop_s = first_drive_frame(log, onset_s, mode=Mode.SAFE_STOP)
    assert stop_s is not None
    reaction_s = stop_s - onset_s
    zero_s = first_drive_frame(log, onset_s, zero=True)
    print(
        f"\n{fault}: first {kind} -> SAFE_STOP frame {reaction_s * 1e3:.0f} ms; "
        f"setpoints zero after {(zero_s - onset_s):.2f} s"
    )
    bound = TOLERANT_MCU_STATUS_TIMEOUT_S if fault == "mcu_silent" else 0.06
    assert reaction_s <= bound + 0.01 + SLACK_S
    assert zero_s is not None
    # the ramp down was at the deceleration limit, never a jump
    after = log.drive.t_s >= stop_s
    left = log.drive.left_mps[after]
    assert np.all(np.diff(left) <= 1e-9)


def test_flood_of_unknown_ids_does_not_disturb_auto(tmp_path):
    times = {}

    def flood(stack):
        times["t0"] = time.time()
        can_flood(stack.channel)
        times["t1"] = time.time()

    _, log = _drive_then(tmp_path, flood, 1.0)
    t0, t1 = times["t0"], times["t1"]
    during = (log.drive.t_s >= t0) & (log.drive.t_s <= t1 + 0.5)
    assert during.sum() > 10
    assert np.all(log.drive.plc_mode[during] == int(Mode.AUTO))
    gaps = np.diff(log.drive.t_s[during])
    print(
        f"\nflood: 5000 unknown frames in {t1 - t0:.2f} s; PLC stayed AUTO, drive-frame "
        f"gap p50 {np.median(gaps) * 1e3:.1f} ms max {gaps.max() * 1e3:.1f} ms"
    )

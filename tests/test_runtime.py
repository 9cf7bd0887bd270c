"""The scan task: absolute deadlines, overruns, the overrun watchdog and the
statistics, under a VirtualClock (far faster than real time), plus one
real-clock smoke test and the `turner perf scan` benchmark as a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plc.runtime import MonotonicClock, ScanTask, VirtualClock, apply_switch_interval


class LateClock(VirtualClock):
    """A virtual clock whose sleeper always wakes ``lag_s`` late: a stand-in
    for a real scheduler's wake-up latency, to check the jitter bookkeeping."""

    def __init__(self, lag_s: float) -> None:
        super().__init__()
        self.lag_s = lag_s

    def sleep_until(self, deadline_s: float) -> None:
        super().sleep_until(deadline_s + self.lag_s)


def test_deadlines_stay_on_the_grid_over_10000_scans() -> None:
    clock = VirtualClock(start_s=1000.0)
    starts: list[float] = []

    def cycle(now_s: float) -> None:
        starts.append(now_s)
        clock.advance(0.0037 if len(starts) % 3 else 0.0091)  # varied execution, < period

    task = ScanTask(0.01, cycle, clock)
    stats = task.run(max_scans=10_000)
    assert stats.scans == 10_000 and stats.overruns == 0 and stats.skipped_deadlines == 0
    # Each start is exactly t0 + k * period: no drift, whatever the scans took.
    assert all(s == 1000.0 + k * 0.01 for k, s in enumerate(starts))
    assert starts[-1] == pytest.approx(1000.0 + 9999 * 0.01, abs=1e-9)


@pytest.mark.hazard("H15")
def test_overrun_is_detected_and_missed_deadlines_are_skipped() -> None:
    clock = VirtualClock()
    starts: list[float] = []
    long_scans = {3: 0.015, 6: 0.035}  # 1.5 and 3.5 periods

    def cycle(now_s: float) -> None:
        starts.append(now_s)
        clock.advance(long_scans.get(len(starts) - 1, 0.002))

    task = ScanTask(0.01, cycle, clock, overrun_fault_count=3)
    stats = task.run(max_scans=10)
    k = [round(s / 0.01) for s in starts]
    # Scan 3 ends at 0.045: grid point 4 is skipped. Scan 4 runs at 0.05 (k=5), 5 at
    # k=6; scan 6 (k=7) ends at 0.105: grid points 8, 9 and 10 are skipped.
    assert k == [0, 1, 2, 3, 5, 6, 7, 11, 12, 13]
    assert stats.overruns == 2
    assert stats.skipped_deadlines == 4
    assert stats.consecutive_overruns == 0
    assert not task.overrun_fault  # never 3 in a row
    assert stats.max_exec_s == pytest.approx(0.035)


@pytest.mark.hazard("H15")
def test_consecutive_overruns_latch_the_fault_until_reset() -> None:
    clock = VirtualClock()
    n = [0]
    overrunning = range(5, 8)  # three in a row

    def cycle(now_s: float) -> None:
        clock.advance(0.012 if n[0] in overrunning else 0.001)
        n[0] += 1

    task = ScanTask(0.01, cycle, clock, overrun_fault_count=3)
    task.run(max_scans=7)
    assert task.stats.consecutive_overruns == 2 and not task.overrun_fault
    task.run(max_scans=1)
    assert task.overrun_fault and "3 consecutive overruns" in task.fault_reason
    task.run(max_scans=20)  # good scans again: the latch holds
    stats = task.stats
    assert task.overrun_fault and stats.consecutive_overruns == 0 and stats.overruns == 3
    assert stats.max_consecutive_overruns == 3
    task.reset_overrun_fault()
    assert not task.overrun_fault and task.fault_reason == ""
    task.run(max_scans=5)
    assert not task.overrun_fault


def test_two_overruns_then_a_good_scan_do_not_latch() -> None:
    clock = VirtualClock()
    pattern = iter([0.02, 0.02, 0.001] * 10)
    task = ScanTask(0.01, lambda now_s: clock.advance(next(pattern)), clock, overrun_fault_count=3)
    stats = task.run(max_scans=30)
    assert stats.overruns == 20 and not task.overrun_fault


def test_stats_exec_and_jitter() -> None:
    clock = LateClock(lag_s=0.0005)
    execs = iter([0.001, 0.003, 0.002, 0.004])
    task = ScanTask(0.01, lambda now_s: clock.advance(next(execs)), clock)
    assert task.stats.scans == 0 and task.stats.mean_exec_s == 0.0
    stats = task.run(max_scans=4)
    assert stats.scans == 4
    assert stats.last_exec_s == pytest.approx(0.004)
    assert stats.min_exec_s == pytest.approx(0.001)
    assert stats.max_exec_s == pytest.approx(0.004)
    assert stats.mean_exec_s == pytest.approx(0.0025)
    assert stats.last_jitter_s == pytest.approx(0.0005)
    assert stats.max_jitter_s == pytest.approx(0.0005)
    assert stats.overruns == 0
    assert task.recent_exec_s() == pytest.approx([0.001, 0.003, 0.002, 0.004])
    assert task.recent_jitter_s() == pytest.approx([0.0005] * 4)


def test_stats_is_a_snapshot_copy() -> None:
    clock = VirtualClock()
    task = ScanTask(0.01, lambda now_s: None, clock)
    task.run(max_scans=3)
    snap = task.stats
    task.run(max_scans=3)
    assert snap.scans == 3 and task.stats.scans == 6


def test_ring_buffer_keeps_the_latest_samples_in_order() -> None:
    clock = VirtualClock()
    n = [0]

    def cycle(now_s: float) -> None:
        n[0] += 1
        clock.advance(n[0] * 1e-4)

    task = ScanTask(0.01, cycle, clock, history=5)
    task.run(max_scans=3)
    assert task.recent_exec_s() == pytest.approx([1e-4, 2e-4, 3e-4])
    task.run(max_scans=9)
    assert task.recent_exec_s() == pytest.approx([8e-4, 9e-4, 10e-4, 11e-4, 12e-4])


def test_a_raising_cycle_latches_the_fault_and_the_task_scans_on() -> None:
    clock = VirtualClock()
    seen: list[float] = []

    def cycle(now_s: float) -> None:
        seen.append(now_s)
        if len(seen) in (3, 4):
            raise ZeroDivisionError("program bug")

    task = ScanTask(0.01, cycle, clock)
    stats = task.run(max_scans=10)
    assert len(seen) == 10  # kept scanning on the grid
    assert stats.errors == 2
    assert isinstance(task.last_error, ZeroDivisionError)
    assert task.overrun_fault and "ZeroDivisionError" in task.fault_reason
    task.reset_overrun_fault()
    assert not task.overrun_fault


def test_until_s_and_stop_event_end_the_run() -> None:
    clock = VirtualClock()
    task = ScanTask(0.01, lambda now_s: None, clock)
    assert task.run(until_s=0.995).scans == 100  # deadlines 0.00 .. 0.99
    stop = threading.Event()
    count = [0]

    def cycle(now_s: float) -> None:
        count[0] += 1
        if count[0] == 7:
            stop.set()

    ScanTask(0.01, cycle, VirtualClock()).run(stop=stop)
    assert count[0] == 7


def test_bad_parameters_are_refused() -> None:
    for period in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="period_s"):
            ScanTask(period, lambda now_s: None)
    with pytest.raises(ValueError, match="overrun_fault_count"):
        ScanTask(0.01, lambda now_s: None, overrun_fault_count=0)
    with pytest.raises(ValueError, match="back"):
        VirtualClock().advance(-1.0)
    with pytest.raises(ValueError, match="spin_s"):
        MonotonicClock(spin_s=-1.0)


P = Fraction(1, 4)  # a period and execution times exact in binary floats


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 20), min_size=1, max_size=60), st.integers(1, 4))
def test_schedule_matches_the_grid_model(exec_sixteenths: list[int], n_fault: int) -> None:
    """For any sequence of execution times: every scan starts on a grid point
    t0 + k*period; after a scan, the next start is the first grid point at or
    after its end (never the same one); the skipped grid points are counted;
    an overrun is a scan ending after the next grid point; and the fault
    latches exactly when some run of consecutive overruns reaches N."""
    clock = VirtualClock()
    execs = [Fraction(e, 16) for e in exec_sixteenths]
    it = iter(execs)
    starts: list[float] = []

    def cycle(now_s: float) -> None:
        starts.append(now_s)
        clock.advance(float(next(it)))

    task = ScanTask(float(P), cycle, clock, overrun_fault_count=n_fault)
    stats = task.run(max_scans=len(execs))

    # The model, in exact arithmetic.
    k, overruns, skipped, run_len, latched = 0, 0, 0, 0, False
    expected_starts = []
    for x in execs:
        expected_starts.append(float(k * P))
        end = k * P + x
        k_next = max(k + 1, -(-end // P))  # ceil(end / P)
        if k_next > k + 1:
            overruns += 1
            skipped += k_next - k - 1
            run_len += 1
            latched = latched or run_len >= n_fault
        else:
            run_len = 0
        k = int(k_next)
    assert starts == expected_starts
    assert stats.overruns == overruns
    assert stats.skipped_deadlines == skipped
    assert stats.consecutive_overruns == run_len
    assert (stats.max_consecutive_overruns >= n_fault) == latched
    assert task.overrun_fault == latched


def test_virtual_clock_runs_far_faster_than_real_time() -> None:
    t = time.monotonic()
    stats = ScanTask(0.01, lambda now_s: None, VirtualClock()).run(until_s=600.0)
    assert stats.scans == 60_000  # ten minutes of scans...
    assert time.monotonic() - t < 30.0  # ...in (much) less than ten minutes: generous bound


def test_thread_start_stop_with_a_virtual_clock() -> None:
    task = ScanTask(0.01, lambda now_s: None, VirtualClock())
    task.start(max_scans=500)
    assert task.join(10.0)
    assert task.stats.scans == 500 and not task.running
    task.start()
    time.sleep(0.01)
    task.stop()
    assert not task.running


def test_real_clock_smoke_50_scans() -> None:
    """MonotonicClock at 5 ms: 50 scans complete, each start at or after its
    deadline (a wake-up never comes early). No assertion on jitter."""
    starts: list[float] = []
    task = ScanTask(0.005, starts.append, MonotonicClock())
    task.start(max_scans=50)
    assert task.join(20.0)  # 0.25 s nominal: generous bound
    stats = task.stats
    assert stats.scans == 50 and stats.errors == 0
    assert stats.max_jitter_s >= 0.0 and min(task.recent_jitter_s()) >= 0.0
    assert starts == sorted(starts)


def test_monotonic_sleep_until_never_returns_early() -> None:
    for spin_s in (0.0, 0.0002):
        clock = MonotonicClock(spin_s)
        for _ in range(5):
            deadline = clock.now() + 0.002
            clock.sleep_until(deadline)
            assert clock.now() >= deadline
        clock.sleep_until(clock.now() - 1.0)  # past deadline: returns at once


def test_apply_switch_interval_sets_and_returns_previous() -> None:
    original = sys.getswitchinterval()
    try:
        assert apply_switch_interval(0.0005) == pytest.approx(original)
        assert sys.getswitchinterval() == pytest.approx(0.0005)
        with pytest.raises(ValueError):
            apply_switch_interval(0.0)
    finally:
        sys.setswitchinterval(original)


def test_perf_scan_prints_one_json_object_on_stdout() -> None:
    """`turner perf scan --json` as a user runs it (short settings): the real
    program is the one under test, AUTO was exercised, stdout is pure JSON."""
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "turner",
            "perf",
            "scan",
            "--json",
            "--scans",
            "3000",
            "--duration-s",
            "1.5",
            "--baseline-s",
            "0.2",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["program_under_test"] == "plc.program.TurnerProgram"
    assert result["program"]["scans"] == 3000
    assert result["program"]["scans_per_mode"].get("AUTO", 0) > 2000
    assert {"p50", "p99", "max"} <= set(result["program"]["exec_us"])
    rt = result["runtime"]
    assert rt["scans"] > 0 and rt["cycle_errors"] == 0
    assert {"p50", "p99", "max"} <= set(rt["jitter_us"])
    assert "overruns" in rt
    assert "timing" in proc.stderr  # progress goes to stderr


def test_rt_priority_is_applied_in_the_scan_thread_or_reported_refused() -> None:
    """SCHED_FIFO where the OS allows it (root here), a clear False where not;
    either way the task scans, and the caller's thread keeps its policy."""
    import os

    before = os.sched_getscheduler(0)
    task = ScanTask(0.002, lambda now_s: None, MonotonicClock(), rt_priority=5)
    task.start(max_scans=20)
    assert task.join(20.0)
    assert task.stats.scans == 20
    assert isinstance(task.rt_applied, bool)
    assert os.sched_getscheduler(0) == before

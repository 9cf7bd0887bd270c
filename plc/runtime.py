"""The PLC task: a fixed-period scan on absolute deadlines, as CODESYS and
TwinCAT run a cyclic task.

Deadlines lie on the grid ``t0 + k * period_s``: a late scan never shifts the
ones after it (no drift). A scan that has not finished by the next grid point
is an *overrun*; the grid points it ran over are skipped (not run late in a
burst) and counted. N overruns in a row latch ``overrun_fault``, which only
``reset_overrun_fault()`` clears. The host copies that latch into
``InputImage.health.runtime_overrun_fault`` so the program stops the machine.

An exception raised by the cycle does not kill the task: it is logged (with
its traceback the first time), stored in ``last_error``, counted, and latches
the same runtime fault; the task keeps scanning so the program's next scans
see the fault and bring the machine to a stop. A cycle that keeps raising
keeps the latch set.

The clock is injected. ``MonotonicClock`` runs in real time; ``VirtualClock``
advances only when asked, so the same program runs far faster than real time
in tests and a cycle can simulate its own execution time by advancing it.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

log = logging.getLogger(__name__)

__all__ = [
    "Clock",
    "CycleStats",
    "MonotonicClock",
    "ScanTask",
    "VirtualClock",
    "apply_switch_interval",
    "set_normal_priority",
    "set_realtime_priority",
]


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time base."""
        ...

    def sleep_until(self, deadline_s: float) -> None:
        """Return at (never before) ``deadline_s``; at once if it has passed."""
        ...


class MonotonicClock:
    """Real time from ``time.monotonic``.

    ``sleep_until`` sleeps to an absolute deadline (CPython sleeps with
    ``clock_nanosleep`` on Linux, which never returns early). It sleeps until
    ``spin_s`` before the deadline and busy-waits the rest: the kernel's
    wake-up latency (timer slack, idle exit: about 0.1 ms here) moves out of
    the scan's start. Measured with ``turner perf scan --spin-us``: median
    jitter 111 µs without the spin, 1.1 µs with 200 µs, for about 1 % of a
    core; the tail (vCPU pauses of a virtual machine) is the same either way.
    ``spin_s=0`` sleeps only.
    """

    __slots__ = ("spin_s",)

    def __init__(self, spin_s: float = 0.0002) -> None:
        if not 0.0 <= spin_s < 0.1:
            raise ValueError(f"spin_s must be in [0, 0.1) s, got {spin_s!r}")
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        remaining = deadline_s - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        if self.spin_s > 0.0:
            while time.monotonic() < deadline_s:
                pass


class VirtualClock:
    """Time that moves only when told: ``sleep_until`` jumps to the deadline,
    ``advance`` lets a cycle spend simulated execution time."""

    __slots__ = ("_t",)

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)

    def now(self) -> float:
        return self._t

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self._t:
            self._t = deadline_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0.0 or dt_s != dt_s:
            raise ValueError(f"a virtual clock cannot go back: dt_s={dt_s!r}")
        self._t += dt_s


@dataclass
class CycleStats:
    """Task statistics since construction; all times in seconds.

    ``jitter`` is the scan's actual start minus its deadline (>= 0 on a clock
    that never wakes early). min/mean are 0 before the first scan.
    """

    scans: int = 0
    last_exec_s: float = 0.0
    min_exec_s: float = 0.0
    max_exec_s: float = 0.0
    mean_exec_s: float = 0.0
    last_jitter_s: float = 0.0
    max_jitter_s: float = 0.0
    overruns: int = 0
    consecutive_overruns: int = 0
    max_consecutive_overruns: int = 0
    skipped_deadlines: int = 0
    errors: int = 0


class ScanTask:
    """Runs ``cycle(now_s)`` every ``period_s`` on an absolute deadline grid.

    ``history`` recent (jitter, exec) samples are kept in a fixed ring buffer
    (no growth) for percentiles: ``recent_jitter_s()`` / ``recent_exec_s()``.
    ``rt_priority > 0`` puts the thread that calls ``run`` under SCHED_FIFO at
    that priority (``rt_applied`` tells whether the OS allowed it).
    """

    def __init__(
        self,
        period_s: float,
        cycle: Callable[[float], None],
        clock: Clock | None = None,
        overrun_fault_count: int = 3,
        history: int = 4096,
        name: str = "plc-scan",
        rt_priority: int = 0,
    ) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError(f"period_s must be finite and > 0, got {period_s!r}")
        if overrun_fault_count < 1:
            raise ValueError(f"overrun_fault_count must be >= 1, got {overrun_fault_count!r}")
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history!r}")
        self.period_s = float(period_s)
        self.cycle = cycle
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.overrun_fault_count = int(overrun_fault_count)
        self.name = name
        self.rt_priority = int(rt_priority)
        self.rt_applied = False
        self.last_error: BaseException | None = None
        self.fault_reason = ""
        self._fault = False
        self._lock = threading.Lock()  # guards the stats snapshot against the scan thread
        self._s = CycleStats()
        self._exec_sum_s = 0.0
        self._ring_n = int(history)
        self._ring_jitter = array("d", bytes(8 * self._ring_n))
        self._ring_exec = array("d", bytes(8 * self._ring_n))
        self._ring_i = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # -- state for the host -------------------------------------------------

    @property
    def overrun_fault(self) -> bool:
        """Latched runtime fault: ``overrun_fault_count`` consecutive overruns,
        or an exception in the cycle. Cleared only by ``reset_overrun_fault``."""
        return self._fault

    def reset_overrun_fault(self) -> None:
        """Operator reset: clears the latch (it sets again on the next fault).

        The count of consecutive overruns is not cleared: while the scans keep
        overrunning, the next overrun latches again at once. Call it once per
        accepted reset (the program says when: ``OutputImage.reset_runtime_fault``)."""
        with self._lock:
            self._fault = False
            self.fault_reason = ""

    @property
    def stats(self) -> CycleStats:
        """A consistent copy (cheap: safe to call from another thread)."""
        with self._lock:
            return replace(self._s)

    def recent_jitter_s(self) -> list[float]:
        """The last min(scans, history) jitter samples, oldest first."""
        return self._ring_view(self._ring_jitter)

    def recent_exec_s(self) -> list[float]:
        """The last min(scans, history) execution times, oldest first."""
        return self._ring_view(self._ring_exec)

    def _ring_view(self, ring: array) -> list[float]:
        with self._lock:
            n = min(self._s.scans, self._ring_n)
            i = self._ring_i
            data = ring.tolist()
        if n < self._ring_n:
            return data[:n]
        return data[i:] + data[:i]

    # -- the loop -----------------------------------------------------------

    def run(
        self,
        stop: threading.Event | None = None,
        max_scans: int | None = None,
        until_s: float | None = None,
    ) -> CycleStats:
        """Scan until ``stop`` is set, ``max_scans`` scans ran, or the next
        deadline is at or past ``until_s`` (clock time). The first deadline is
        the clock's time at the call. Returns the final statistics."""
        clock = self.clock
        period = self.period_s
        cycle = self.cycle
        stats = self._s
        lock = self._lock
        ring_j, ring_e, ring_n = self._ring_jitter, self._ring_exec, self._ring_n
        if self.rt_priority > 0 and not self.rt_applied:
            self.rt_applied = set_realtime_priority(self.rt_priority)
        t0 = clock.now()
        k = 0
        done = 0
        while True:
            deadline = t0 + k * period
            if until_s is not None and deadline >= until_s:
                break
            if max_scans is not None and done >= max_scans:
                break
            if stop is not None and stop.is_set():
                break
            clock.sleep_until(deadline)
            start = clock.now()
            try:
                cycle(start)
                error = None
            except Exception as err:  # noqa: BLE001 - the task must survive its program
                error = err
            end = clock.now()
            exec_s = end - start
            jitter = start - deadline

            # Next deadline: the first grid point at or after the end of this
            # scan, never earlier than k + 1; the ones in between are skipped.
            k_next = k + 1
            if end > t0 + k_next * period:
                k_next = max(k + 2, int((end - t0) / period))
                while t0 + k_next * period < end:
                    k_next += 1
            skipped = k_next - k - 1

            with lock:
                n = stats.scans
                stats.scans = n + 1
                stats.last_exec_s = exec_s
                if n == 0 or exec_s < stats.min_exec_s:
                    stats.min_exec_s = exec_s
                if exec_s > stats.max_exec_s:
                    stats.max_exec_s = exec_s
                self._exec_sum_s += exec_s
                stats.mean_exec_s = self._exec_sum_s / (n + 1)
                stats.last_jitter_s = jitter
                if jitter > stats.max_jitter_s:
                    stats.max_jitter_s = jitter
                if skipped:
                    stats.overruns += 1
                    stats.skipped_deadlines += skipped
                    stats.consecutive_overruns += 1
                    if stats.consecutive_overruns > stats.max_consecutive_overruns:
                        stats.max_consecutive_overruns = stats.consecutive_overruns
                    if stats.consecutive_overruns >= self.overrun_fault_count and not self._fault:
                        self._fault = True
                        self.fault_reason = (
                            f"{stats.consecutive_overruns} consecutive overruns "
                            f"(last scan {exec_s * 1e3:.2f} ms, period {period * 1e3:.2f} ms)"
                        )
                        log.error("%s: overrun fault: %s", self.name, self.fault_reason)
                else:
                    stats.consecutive_overruns = 0
                if error is not None:
                    stats.errors += 1
                    self.last_error = error
                    if not self._fault:
                        self._fault = True
                        self.fault_reason = f"cycle raised {type(error).__name__}: {error}"
                i = self._ring_i
                ring_j[i] = jitter
                ring_e[i] = exec_s
                self._ring_i = i + 1 if i + 1 < ring_n else 0
            if error is not None:
                if stats.errors == 1:
                    log.error(
                        "%s: cycle raised (runtime fault latched, scanning on)",
                        self.name,
                        exc_info=error,
                    )
                elif stats.errors % 1000 == 0:
                    log.error("%s: cycle raised %d times, last: %r", self.name, stats.errors, error)
            k = k_next
            done += 1
        return self.stats

    # -- as a thread in the PLC process -------------------------------------

    def start(self, max_scans: int | None = None, until_s: float | None = None) -> None:
        """Run in a daemon thread until ``stop()``."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError(f"{self.name} is already running")
        self._stop.clear()
        self._thread = threading.Thread(
            target=self.run,
            kwargs={"stop": self._stop, "max_scans": max_scans, "until_s": until_s},
            name=self.name,
            daemon=True,
        )
        self._thread.start()

    def stop(self, timeout_s: float | None = 5.0) -> None:
        """Ask the thread to stop after its current scan and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("%s: did not stop within %.1f s", self.name, timeout_s or 0.0)
            else:
                self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout_s: float | None = None) -> bool:
        """Wait for the thread; True once it has ended."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


def apply_switch_interval(interval_s: float) -> float:
    """Set the interpreter's GIL switch interval (``config.runtime.switch_interval_s``):
    the longest a thread holding the GIL (asyncua, cantools) can delay the scan
    thread before it is asked to let go. Returns the previous value."""
    if not (interval_s > 0.0 and math.isfinite(interval_s)):
        raise ValueError(f"switch interval must be finite and > 0 s, got {interval_s!r}")
    previous = sys.getswitchinterval()
    sys.setswitchinterval(interval_s)
    return previous


def set_realtime_priority(priority: int, tid: int = 0) -> bool:
    """Linux: put the calling thread (or thread ``tid``) under SCHED_FIFO at
    ``priority`` (1-99), so other processes cannot delay a due scan (they still
    can through the GIL: see ``apply_switch_interval``). Call it from the scan
    thread. Threads it starts afterwards inherit it, and so do child processes
    (``set_normal_priority`` undoes that). Returns False (and changes nothing)
    where not permitted or not supported."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, ValueError) as err:
        log.warning("SCHED_FIFO priority %s refused: %s", priority, err)
        return False
    return True


def set_normal_priority(tid: int = 0) -> bool:
    """Linux: SCHED_OTHER for the calling thread (or thread ``tid``, e.g. a child
    process's main thread right after it started, before it starts threads of its
    own): what a process started by a real-time thread must not inherit."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, ValueError):
        return False
    return True

"""Supervision of the communication process by the scan process.

The scan never waits for it: this runs in the scan process's main thread
(every 50 ms), beside the scan thread. The communication process is
restarted when it exits, when its heartbeat (in the command record) is older
than ``comm.hang_timeout_s`` (SIGSTOP, a hung interpreter: then SIGKILL
first), or when it does not listen within ``comm.start_timeout_s`` (times
``plc.emulation.startup_scale()``: a start-up wait, longer in the emulated VM); quick
successive failures back off up to ``comm.restart_backoff_max_s``. Each
restart gets the next generation, so the program sees a new command
authority (and, with the command gone stale, has already stopped the
machine; AUTO then needs a new arm). Every act is one line for the log:
``comm: <what>``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable

from gateway.comm_image import ScanSide
from plc.config import TurnerConfig
from plc.emulation import startup_scale

log = logging.getLogger("turner.plc")


class CommStartError(RuntimeError):
    """The communication process did not come up (its own message is on stderr)."""


class CommSupervisor:
    def __init__(
        self,
        config: TurnerConfig,
        side: ScanSide,
        report: Callable[[float, str], None],
        clock: Callable[[], float] = time.monotonic,
        stdout: int | None = None,
        stderr: int | None = None,
    ) -> None:
        self.config = config
        self._stdout = stdout  # None: the PLC's own (its audit lines join the PLC's)
        self._stderr = stderr
        self.side = side
        self.report = report  # (monotonic time, text) -> the PLC's event log
        self.clock = clock
        self.generation = 0
        self.restarts = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self._started_s = 0.0
        self._ready = False
        self._restart_at: float | None = None
        self._backoff_s = 0.0
        self.stopping = False

    @property
    def start_timeout_s(self) -> float:
        return self.config.comm.start_timeout_s * startup_scale()

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def _spawn(self) -> None:
        self.generation += 1
        cmd = [
            sys.executable,
            "-m",
            "turner",
            "plc-comm",
            "--fds",
            ",".join(str(fd) for fd in self.side.fds),
            "--generation",
            str(self.generation),
            "--parent-pid",
            str(os.getpid()),
        ]
        for fd in self.side.fds:
            os.set_inheritable(fd, True)
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=self._stdout,
            stderr=self._stderr,
            pass_fds=self.side.fds,
        )
        # It must not inherit the scan process's SCHED_FIFO (its main thread, before it
        # starts threads of its own; it also resets itself at start).
        from plc.runtime import set_normal_priority, set_realtime_priority

        if self.config.comm.rt_priority > 0:
            set_realtime_priority(self.config.comm.rt_priority, proc.pid)
        else:
            set_normal_priority(proc.pid)
        assert proc.stdin is not None
        try:
            proc.stdin.write(self.config.model_dump_json().encode())
            proc.stdin.close()
        except OSError:  # it died at once: seen as an exit by check()
            pass
        self.proc = proc
        self._started_s = self.clock()
        self._ready = False
        self.report(self._started_s, f"comm: started pid={proc.pid} generation={self.generation}")

    def start(self) -> None:
        """First start: wait until it listens (or raise CommStartError)."""
        self._spawn()
        limit = self._started_s + self.start_timeout_s
        while self.clock() < limit:
            if self._is_ready():
                self._became_ready()
                return
            if self.proc is not None and self.proc.poll() is not None:
                raise CommStartError(
                    f"the communication process exited with code {self.proc.returncode}"
                )
            time.sleep(0.02)
        self._kill()
        raise CommStartError(
            f"the communication process did not listen within {self.start_timeout_s:g} s"
        )

    def _is_ready(self) -> bool:
        beat = self.side.heartbeat()
        return beat is not None and beat[0] == self.generation and beat[2]

    def _became_ready(self) -> None:
        self._ready = True
        self.report(
            self.clock(), f"comm: ready pid={self.pid} generation={self.generation} (listening)"
        )

    def check(self) -> None:
        """One supervision step (main thread, every ~50 ms)."""
        if self.stopping:
            return
        now = self.clock()
        if self._restart_at is not None:
            if now >= self._restart_at:
                self._restart_at = None
                self.restarts += 1
                self._spawn()
            return
        proc = self.proc
        if proc is None:
            return
        rc = proc.poll()
        if rc is not None:
            self._failed(now, f"comm: process pid={proc.pid} exited with code {rc}")
            return
        if not self._ready:
            if self._is_ready():
                self._became_ready()
                self._backoff_s = 0.0
            elif now - self._started_s > self.start_timeout_s:
                self._kill()
                self._failed(now, f"comm: pid={proc.pid} did not listen in time: killed")
            return
        beat = self.side.heartbeat()
        age = now - beat[1] if beat is not None else float("inf")
        if age > self.config.comm.hang_timeout_s:
            self._kill()
            self._failed(
                now, f"comm: pid={proc.pid} not responding for {age:.2f} s: killed (SIGKILL)"
            )

    def _failed(self, now: float, why: str) -> None:
        log.error("%s; restarting", why)
        self.report(now, f"{why}; restart in {self._backoff_s:.1f} s")
        self._restart_at = now + self._backoff_s
        limit = self.config.comm.restart_backoff_max_s
        self._backoff_s = min(limit, max(0.25, 2.0 * self._backoff_s))
        self._ready = False

    def _kill(self) -> None:
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5.0)

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM, then SIGKILL; no more restarts."""
        self.stopping = True
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGCONT)  # a stopped process cannot act on SIGTERM
            proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._kill()

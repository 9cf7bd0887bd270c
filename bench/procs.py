"""Process helpers for the bench runner and the tests: start `turner ...`
subprocesses that can always be stopped again.

Each child runs in its own process group (its own session), so stopping it
stops everything it started, and a Ctrl-C at the terminal reaches only the
parent, which then stops the children in order. On Linux a child also gets
SIGTERM if the thread that spawned it dies (``die_with_parent``), so even a
SIGKILLed parent leaves no orphan behind.
"""

from __future__ import annotations

import ctypes
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager, suppress
from pathlib import Path

_PR_SET_PDEATHSIG = 1
try:  # loaded here, not in the forked child (no dlopen between fork and exec)
    _LIBC: ctypes.CDLL | None = ctypes.CDLL(None, use_errno=True)
except OSError:
    _LIBC = None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (prefer `--port 0`
    and reading the port back where the program supports it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (for a receiver that
    binds it: the sender must know it in advance)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _die_with_parent() -> None:  # runs in the child between fork and exec
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))


class ProcessExited(RuntimeError):
    """The process ended while we waited for a line from it."""


class ManagedProcess:
    """One `turner` subprocess: stdout read line by line (and copied to the
    log), stderr straight to the log, stdin for control lines."""

    def __init__(
        self,
        args: list[str],
        log_path: str | Path,
        env: dict[str, str] | None = None,
        die_with_parent: bool = True,
        name: str | None = None,
    ) -> None:
        self.args = list(args)
        self.name = name or (args[0] if args else "turner")
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        child_env = dict(os.environ if env is None else env)
        child_env.setdefault("PYTHONUNBUFFERED", "1")
        self._log = open(self.log_path, "ab", buffering=0)  # noqa: SIM115 (closed in _reap)
        self._lines: list[str] = []
        self._cursor = 0
        self._cond = threading.Condition()
        self._eof = False
        self.popen = subprocess.Popen(
            [sys.executable, "-m", "turner", *self.args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            env=child_env,
            start_new_session=True,
            preexec_fn=_die_with_parent if die_with_parent else None,
        )
        self.pid = self.popen.pid
        self._reader = threading.Thread(
            target=self._read_stdout, name=f"stdout-{self.name}", daemon=True
        )
        self._reader.start()

    # -- output -----------------------------------------------------------
    def _read_stdout(self) -> None:
        assert self.popen.stdout is not None
        for raw in self.popen.stdout:
            with suppress(OSError, ValueError):
                self._log.write(raw)
            with self._cond:
                self._lines.append(raw.decode(errors="replace").rstrip("\r\n"))
                self._cond.notify_all()
        with self._cond:
            self._eof = True
            self._cond.notify_all()

    @property
    def lines(self) -> list[str]:
        """Every stdout line so far."""
        with self._cond:
            return list(self._lines)

    def wait_for_line(self, pattern: str, timeout_s: float = 10.0) -> re.Match[str]:
        """Wait for a stdout line matching the regex ``pattern`` (searched in
        lines after the previous match) and return its match."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                while self._cursor < len(self._lines):
                    line = self._lines[self._cursor]
                    self._cursor += 1
                    m = regex.search(line)
                    if m:
                        return m
                if self._eof:
                    raise ProcessExited(
                        f"{self.name} exited (rc={self.popen.poll()}) before printing "
                        f"/{pattern}/; see {self.log_path}:\n{self.tail()}"
                    )
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(
                        f"{self.name} did not print /{pattern}/ within {timeout_s} s; "
                        f"see {self.log_path}:\n{self.tail()}"
                    )
                self._cond.wait(remaining)

    def wait_for_latest(self, pattern: str, wanted: str, timeout_s: float = 10.0) -> bool:
        """Wait until the last stdout line matching ``pattern`` has ``wanted`` as its
        first group; the lines stay for :meth:`wait_for_line` (no cursor moves).
        False on timeout or when the process ended."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in reversed(self._lines):
                    m = regex.search(line)
                    if m:
                        if m.group(1) == wanted:
                            return True
                        break
                remaining = deadline - time.monotonic()
                if self._eof or remaining <= 0:
                    return False
                self._cond.wait(remaining)

    def tail(self, n: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-n:])

    # -- input ------------------------------------------------------------
    def send(self, line: str) -> None:
        """Write one control line to the process's stdin."""
        assert self.popen.stdin is not None
        self.popen.stdin.write((line.rstrip("\n") + "\n").encode())
        self.popen.stdin.flush()

    # -- lifetime ---------------------------------------------------------
    def poll(self) -> int | None:
        return self.popen.poll()

    @property
    def running(self) -> bool:
        return self.popen.poll() is None

    def _signal_group(self, sig: int) -> None:
        with suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, sig)  # the group id is the child's pid (own session)

    def terminate(self, timeout_s: float = 5.0) -> int:
        """SIGTERM to the group, then SIGKILL if it has not ended in time."""
        if self.popen.poll() is None:
            self._signal_group(signal.SIGTERM)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._signal_group(signal.SIGKILL)
                self.popen.wait(5.0)
        self._signal_group(signal.SIGKILL)  # whatever the leader left behind in its group
        self._reap()
        return self.popen.returncode

    def kill(self) -> int:
        """SIGKILL the whole group at once (fault tests: a crashed process)."""
        self._signal_group(signal.SIGKILL)
        self.popen.wait(5.0)
        self._reap()
        return self.popen.returncode

    def group_alive(self) -> bool:
        """True while any process of this child's group still exists."""
        try:
            os.killpg(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def _reap(self) -> None:
        self._reader.join(2.0)
        for stream in (self.popen.stdin, self.popen.stdout):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass
        with suppress(OSError):
            self._log.close()

    def __enter__(self) -> ManagedProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.terminate()

    def __repr__(self) -> str:
        return f"ManagedProcess({self.name!r}, pid={self.pid}, rc={self.popen.poll()})"


def spawn(
    args: list[str],
    log_path: str | Path,
    env: dict[str, str] | None = None,
    *,
    die_with_parent: bool = True,
    name: str | None = None,
) -> ManagedProcess:
    """Run ``turner ARGS...`` (as ``python -m turner``) in its own process group.

    ``die_with_parent``: the child receives SIGTERM when the spawning *thread*
    ends (Linux PR_SET_PDEATHSIG); spawn from a long-lived thread, or pass False.
    """
    return ManagedProcess(args, log_path, env, die_with_parent=die_with_parent, name=name)


class ProcessGroup(ExitStack):
    """The set of processes of one run: stopped in reverse start order on
    exit, whatever ended the block (exception, Ctrl-C, or SIGTERM, which is
    turned into SystemExit while the group is open in the main thread)."""

    def __init__(self, terminate_timeout_s: float = 5.0) -> None:
        super().__init__()
        self.processes: list[ManagedProcess] = []
        self._timeout_s = terminate_timeout_s
        self._old_sigterm: object = None

    def spawn(self, args: list[str], log_path: str | Path, **kw: object) -> ManagedProcess:
        proc = spawn(args, log_path, **kw)  # type: ignore[arg-type]
        self.processes.append(proc)
        self.callback(proc.terminate, self._timeout_s)
        return proc

    def add(self, proc: ManagedProcess) -> ManagedProcess:
        self.processes.append(proc)
        self.callback(proc.terminate, self._timeout_s)
        return proc

    def __enter__(self) -> ProcessGroup:
        super().__enter__()
        if threading.current_thread() is threading.main_thread():
            self._old_sigterm = signal.signal(signal.SIGTERM, _sigterm_to_exit)
            self.callback(signal.signal, signal.SIGTERM, self._old_sigterm)
        return self


def _sigterm_to_exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def start_hub(
    log_path: str | Path | None = None,
    *,
    can_log_path: str | Path | None = None,
    timeout_s: float = 10.0,
    record_dir: str | Path | None = None,
) -> tuple[ManagedProcess, str]:
    """Start `turner hub --port 0` and return it with its channel URL
    (``ws://127.0.0.1:PORT/``, for ``can.Bus(interface="remote", channel=...)``).

    ``log_path`` is the process log (a temporary file if None); ``can_log_path``
    the candump log of every frame."""
    if log_path is None:
        fd, name = tempfile.mkstemp(prefix="turner-hub-", suffix=".log")
        os.close(fd)
        log_path = name
    args = ["hub", "--port", "0"]
    if can_log_path is not None:
        args += ["--log", str(can_log_path)]
    if record_dir is not None:
        args += ["--record", str(record_dir)]
    proc = spawn(args, log_path, name="hub")
    try:
        m = proc.wait_for_line(r"^READY (ws://\S+)", timeout_s)
    except BaseException:
        proc.terminate()
        raise
    return proc, m.group(1)


@contextmanager
def hub(
    log_path: str | Path | None = None, can_log_path: str | Path | None = None
) -> Iterator[str]:
    """``with hub() as channel:`` a hub for the duration of the block."""
    proc, channel = start_hub(log_path, can_log_path=can_log_path)
    try:
        yield channel
    finally:
        proc.terminate()

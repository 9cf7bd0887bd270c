"""systemd's notify protocol (sd_notify(3)), without libsystemd: one datagram per message
to the unix socket named in ``NOTIFY_SOCKET``.

A unit of ``Type=notify`` is started once its process says ``READY=1``; with
``WatchdogSec`` set, systemd kills it (and ``Restart=on-failure`` starts it again)
when ``WATCHDOG=1`` stops arriving. The ping must come from the loop whose health it
vouches for - the PLC's scan thread, the guard's cycle, navigation's event loop -
never from a helper thread that would go on pinging while the loop hangs.

Outside systemd (no ``NOTIFY_SOCKET``) every call is a no-op.
"""

from __future__ import annotations

import os
import socket
import time

__all__ = ["Notifier", "Watchdog", "watchdog_interval_s"]


def _address(raw: str) -> str | bytes:
    # "@name" is an abstract socket: a leading NUL byte on Linux.
    return b"\0" + raw[1:].encode() if raw.startswith("@") else raw


def watchdog_interval_s(environ: dict[str, str] | None = None) -> float:
    """``WATCHDOG_USEC`` in seconds, 0 if unset or meant for another process
    (``WATCHDOG_PID``)."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC", "")
    pid = env.get("WATCHDOG_PID", "")
    if not usec.isdigit() or (pid.isdigit() and int(pid) != os.getpid()):
        return 0.0
    return int(usec) / 1e6


class Notifier:
    """The notify socket of this process's unit (or nothing outside systemd)."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        raw = env.get("NOTIFY_SOCKET", "")
        self.address = _address(raw) if raw else None
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)  # never wait on systemd from a real-time loop

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        """Send ``KEY=value`` fields as one message; False if not sent (no socket,
        systemd gone, its queue full: the caller's loop must not stall on it)."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode(), self.address)  # type: ignore[arg-type]
        except OSError:
            return False
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class Watchdog:
    """``WATCHDOG=1`` at most every ``interval_s`` (half of WatchdogSec by default),
    only on a call that says the loop is healthy: a loop that hangs, or that reports
    itself unhealthy (the scan's overrun fault), stops the pings and systemd kills it.

    ``beat`` costs a clock read and a comparison on the calls that send nothing, so
    the scan can call it every cycle."""

    def __init__(
        self,
        notifier: Notifier,
        interval_s: float | None = None,
        clock=time.monotonic,  # noqa: ANN001 - a () -> float
    ) -> None:
        if interval_s is None:
            interval_s = watchdog_interval_s() / 2.0
        self.notifier = notifier
        self.interval_s = float(interval_s)
        self.clock = clock
        self.sent = 0
        self._next_s = 0.0

    @property
    def enabled(self) -> bool:
        return self.notifier.enabled and self.interval_s > 0.0

    def beat(self, healthy: bool = True) -> bool:
        """Ping if healthy and due; True when a ping went out."""
        if not healthy or self.interval_s <= 0.0:
            return False
        now = self.clock()
        if now < self._next_s:
            return False
        self._next_s = now + self.interval_s
        if self.notifier.notify("WATCHDOG=1"):
            self.sent += 1
            return True
        return False


def ready_when(
    notifier: Notifier,
    done,  # noqa: ANN001 - a () -> bool
    status: str = "",
    timeout_s: float = 10.0,
    poll_s: float = 0.005,
) -> bool:
    """``READY=1`` once ``done()`` holds (the PLC: its first scan ran); False, and
    no READY, if it does not within ``timeout_s`` (systemd's start timeout then
    fails the start)."""
    limit = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() >= limit:
            return False
        time.sleep(poll_s)
    return notifier.ready(status)


def lock_memory(mode: str = "auto", environ: dict[str, str] | None = None) -> str:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: the scan process never waits on a page
    fault to swap. ``mode`` is ``deploy.lock_memory``: "on", "off", or "auto" (when
    systemd started the process: ``INVOCATION_ID`` set). Returns what happened, for
    the start-up log line."""
    env = os.environ if environ is None else environ
    if mode == "off" or (mode == "auto" and not env.get("INVOCATION_ID")):
        return f"memory not locked (deploy.lock_memory: {mode}, not under systemd)"
    import ctypes

    mcl_current, mcl_future = 1, 2
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(mcl_current | mcl_future) != 0:
        err = ctypes.get_errno()
        return f"mlockall refused: {os.strerror(err)} (LimitMEMLOCK too low?)"
    return "memory locked (mlockall MCL_CURRENT|MCL_FUTURE)"


async def loop_watchdog(watchdog: Watchdog) -> None:
    """Ping from an asyncio loop for as long as it runs its tasks: a loop blocked by
    synchronous work (or hung) stops the pings. Returns at once without a watchdog."""
    import asyncio

    if not watchdog.enabled:
        return
    while True:
        watchdog.beat()
        await asyncio.sleep(watchdog.interval_s / 2.0)

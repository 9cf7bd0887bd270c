"""Watchdogs on the PLC's inputs: navigation heartbeat and message freshness.

The caller hands in the scan's time (seconds on one monotonic clock); nothing
here reads a clock, so a virtual clock drives every test.
"""

from __future__ import annotations

import math


def _check_timeout(timeout_s: float) -> float:
    if not (isinstance(timeout_s, int | float) and 0.0 < timeout_s < math.inf):
        raise ValueError(f"timeout_s must be finite and > 0, got {timeout_s!r}")
    return float(timeout_s)


class HeartbeatWatchdog:
    """Alive iff the counter changed within timeout_s (a constant counter is a dead nav).

    The first counter seen is only a baseline: a navigation that froze before
    the PLC started (or after a reset) must not count as alive. ``None``
    means "no value" (never written) and is not a change. A scan time before
    the last change (a clock that went backwards, NaN) counts as dead until
    the next change, which is fail-safe and recovers on the next heartbeat.
    """

    __slots__ = ("timeout_s", "_last", "_changed_s")

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = _check_timeout(timeout_s)
        self._last: int | None = None
        self._changed_s: float | None = None

    def update(self, counter: int | None, now_s: float) -> bool:
        """Feed this scan's counter; True while alive."""
        if counter is not None and counter != self._last:
            if self._last is not None:
                self._changed_s = now_s
            self._last = counter
        changed = self._changed_s
        if changed is None:
            return False
        return 0.0 <= now_s - changed < self.timeout_s

    @property
    def last_change_s(self) -> float | None:
        """Scan time of the last counter change, None before the first one."""
        return self._changed_s

    def reset(self) -> None:
        """Forget everything: dead until the counter is seen to change again."""
        self._last = None
        self._changed_s = None


class FreshnessMonitor:
    """A message is fresh iff it was received within timeout_s (None = never).

    A receive time slightly after the scan's time (the gateway stamped a frame
    while the scan was starting) counts as fresh; NaN never does.
    """

    __slots__ = ("timeout_s",)

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = _check_timeout(timeout_s)

    def fresh(self, received_s: float | None, now_s: float) -> bool:
        if received_s is None:
            return False
        return now_s - received_s < self.timeout_s

"""A sensor's own clock against the navigation computer's: offset, drift and jumps.

Every sample carries the time this computer received it; a sensor that has a
clock of its own (the VLP-32C's microseconds past the hour, disciplined by
PPS; the MTi's SampleTimeFine at 10 kHz; the receiver's UTC) gives its time
too. ``SensorClock`` estimates ``received = sensor + offset + drift * (sensor
- reference)`` over a sliding window: the drift is the least-squares slope of
the offsets, the offset their lower envelope (the transport only ever adds
delay, so the fastest samples tell the clock). A sample more than
``jump_s`` away from the prediction is a jump: the clock is flagged and not
trusted until ``settle`` samples agree on the new relation. Counters that
wrap (microseconds past the hour, a 32-bit tick) are unwrapped with
``wrap_s``. Pure arithmetic: the caller hands in both times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class ClockEstimate:
    """The relation after a sample; ``offset_s`` = received - sensor time at the sample."""

    offset_s: float
    drift_ppm: float
    trusted: bool  # warmed up and no jump pending
    jumps: int  # how many times the sensor's clock has jumped
    samples: int  # in the window


class SensorClock:
    """Offset and drift of one sensor's clock (see the module doc)."""

    def __init__(
        self,
        window: int = 200,
        warmup: int = 5,
        jump_s: float = 0.1,
        settle: int = 5,
        wrap_s: float | None = None,
        spacing_s: float = 0.0,
    ) -> None:
        if window < 2 or warmup < 1 or settle < 1 or not jump_s > 0 or spacing_s < 0:
            raise ValueError("window >= 2, warmup >= 1, settle >= 1, jump_s > 0, spacing_s >= 0")
        self.window, self.warmup, self.jump_s, self.settle = window, warmup, jump_s, settle
        self.wrap_s = wrap_s
        # The window keeps a sample every ``spacing_s`` of sensor time (so it spans
        # long enough to see a drift); one between them can only lower the floor.
        self.spacing_s = spacing_s
        self._t = np.empty(window)
        self._o = np.empty(window)
        self._n = 0  # samples held
        self._head = 0  # where the next goes
        self._pending: list[tuple[float, float]] = []  # samples after a jump
        self._last_raw: float | None = None
        self._wraps = 0
        self.jumps = 0
        self.estimate = ClockEstimate(math.nan, 0.0, False, 0, 0)

    def _unwrap(self, sensor_s: float) -> float:
        if self.wrap_s is None:
            return sensor_s
        if self._last_raw is not None and sensor_s < self._last_raw - 0.5 * self.wrap_s:
            self._wraps += 1
        elif self._last_raw is not None and sensor_s > self._last_raw + 0.5 * self.wrap_s:
            self._wraps -= 1  # a sample from before the wrap, late
        self._last_raw = sensor_s
        return sensor_s + self._wraps * self.wrap_s

    def _add(self, t: float, offset: float) -> None:
        last = (self._head - 1) % self.window
        if self._n and t - self._t[last] < self.spacing_s:
            if offset < self._o[last]:  # a faster sample: the floor is lower there
                self._t[last], self._o[last] = t, offset
            return
        self._t[self._head], self._o[self._head] = t, offset
        self._head = (self._head + 1) % self.window
        self._n = min(self._n + 1, self.window)

    def _reset(self, pairs: list[tuple[float, float]]) -> None:
        self._n = self._head = 0
        for t, o in pairs:
            self._add(t, o)

    def _fit(self) -> tuple[float, float, float]:
        """(reference sensor time, offset at it, slope) of the lower envelope."""
        t, o = self._t[: self._n], self._o[: self._n]
        t0 = float(self._t[(self._head - 1) % self.window])
        if self._n < 2:
            return t0, float(o[-1]), 0.0
        dt = t - t0
        mt = dt.mean()
        var = float(((dt - mt) ** 2).sum())
        slope = 0.0 if var < 1e-9 else float(((dt - mt) * (o - o.mean())).sum()) / var
        return t0, float((o - slope * dt).min()), slope

    def predict_offset_s(self, sensor_s: float) -> float:
        """The offset the window predicts at this sensor time (NaN before any sample)."""
        if not self._n:
            return math.nan
        t0, off, slope = self._fit()
        return off + slope * (sensor_s - t0)

    def update(self, sensor_s: float, received_s: float) -> ClockEstimate:
        """One sample; returns (and keeps in ``estimate``) the relation after it."""
        if not (math.isfinite(sensor_s) and math.isfinite(received_s)):
            self.estimate = ClockEstimate(
                self.estimate.offset_s, self.estimate.drift_ppm, False, self.jumps, self._n
            )
            return self.estimate
        t = self._unwrap(sensor_s)
        offset = received_s - t
        if self._n and abs(offset - self.predict_offset_s(t)) > self.jump_s:
            if not self._pending:
                self.jumps += 1
            self._pending.append((t, offset))
            consistent = max(o for _, o in self._pending) - min(o for _, o in self._pending)
            if len(self._pending) >= self.settle and consistent <= self.jump_s:
                self._reset(self._pending)  # the new relation
                self._pending = []
            elif consistent > self.jump_s:
                self._pending = self._pending[-1:]
        else:
            self._pending = []
            self._add(t, offset)
        t0, off, slope = self._fit()
        trusted = not self._pending and self._n >= self.warmup
        self.estimate = ClockEstimate(
            off + slope * (t - t0), slope * 1e6, trusted, self.jumps, self._n
        )
        return self.estimate

    def to_receive_time(self, sensor_s: float) -> float:
        """A sensor time on this computer's clock (NaN until there is an estimate)."""
        return self._unwrap_peek(sensor_s) + self.predict_offset_s(self._unwrap_peek(sensor_s))

    def _unwrap_peek(self, sensor_s: float) -> float:
        if self.wrap_s is None or self._last_raw is None:
            return sensor_s
        wraps = self._wraps
        if sensor_s < self._last_raw - 0.5 * self.wrap_s:
            wraps += 1
        elif sensor_s > self._last_raw + 0.5 * self.wrap_s:
            wraps -= 1
        return sensor_s + wraps * self.wrap_s

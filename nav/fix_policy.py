"""How fast navigation may drive on the position it has: the fix's quality and the filter's sigma.

A machine straddling a windrow follows it on the filter's position; when the
receiver loses its corrections (the caster gone, the radio link down) the
position degrades from RTK fixed (centimetres) to RTK float (decimetres) and
further, and the filter's covariance grows with the receiver's GST. Driving
on at the plan's speed then runs the tracks into the windrow's flanks before
anyone knows. ``FixPolicy`` turns the fix into a speed level:

* ``FULL``: RTK fixed, the filter's horizontal sigma at most ``slow_sigma_m``.
* ``CREEP``: RTK float, or the sigma above ``slow_sigma_m``: a fraction
  (``creep_fraction``) of the plan's speed, so the error grows over a short
  distance while the receiver may still fix again.
* ``STOP``: DGPS, autonomous, no valid fix, no fix for ``stale_s``, or the sigma
  above ``stop_sigma_m``: stop and hold.

Worse levels apply at once; better ones only after the fix has been RTK fixed
with the sigma at most ``resume_sigma_m`` (below the first bound: hysteresis)
for ``settle_s``, and then straight to ``FULL`` (a stop is not lifted by a
float fix). The follower (nav/follow.py) ramps its speed cap to the level's
speed with the tracker's own acceleration limits and uses its degraded state
(as for a silent IMU) to stop, hold and resume.

The bounds, for the windrow job's tolerance (the windrow bench checks the
machine within 0.05 m of the windrow's line): the sigma here is the filter's
horizontal one, hypot(sigma_x, sigma_y), so across the track about sigma/sqrt(2).

* ``slow_sigma_m`` 0.035 m: about 25 mm across the track, the 0.05 m limit at
  two sigma; RTK fixed on the bench holds 10-15 mm, an RTK float solution 60-80 mm.
* ``resume_sigma_m`` 0.025 m: about 18 mm across, below the first bound so a
  sigma hovering at it does not toggle the speed.
* ``stop_sigma_m`` 0.10 m: about 70 mm across, the 0.05 m limit inside one
  sigma: the filter no longer knows on which side of the tolerance the machine is.
* ``creep_fraction`` 0.25: a quarter of the plan's speed (0.2 m/s at the
  windrow's 0.8 m/s): a float solution's error moves slowly (decimetres over
  tens of seconds), so the distance driven on it per second of degradation is a
  quarter, and the stop from creep takes a quarter of the time and a sixteenth
  of the distance of a stop from full speed.
* ``stale_s`` 1.0 s: ten epochs at the receiver's 10 Hz; the filter drops fixes
  older than that as stale (nav/fusion.py ``MAX_FIX_AGE_S``) too.
* ``settle_s`` 2.0 s: twenty fixed epochs, the follower's start waits as long
  on RTK fixed (a fresh fix can still be a wrong integer set that slips back).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from sensing.nmea import FixQuality


class SpeedLevel(Enum):
    FULL = "full"
    CREEP = "creep"
    STOP = "stop"


_RANK = {SpeedLevel.FULL: 0, SpeedLevel.CREEP: 1, SpeedLevel.STOP: 2}


@dataclass(frozen=True)
class FixPolicyParams:
    """The bounds (see the module's docstring for the values)."""

    slow_sigma_m: float = 0.035
    resume_sigma_m: float = 0.025
    stop_sigma_m: float = 0.10
    creep_fraction: float = 0.25
    stale_s: float = 1.0
    settle_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("slow_sigma_m", "resume_sigma_m", "stop_sigma_m", "stale_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (self.resume_sigma_m <= self.slow_sigma_m < self.stop_sigma_m):
            raise ValueError("expected resume_sigma_m <= slow_sigma_m < stop_sigma_m")
        if not 0.0 < self.creep_fraction < 1.0:
            raise ValueError(f"creep_fraction must be in (0, 1), got {self.creep_fraction!r}")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0.0):
            raise ValueError(f"settle_s must be finite and >= 0, got {self.settle_s!r}")

    def fraction(self, level: SpeedLevel) -> float:
        """The share of the plan's speed allowed at ``level``."""
        return {SpeedLevel.FULL: 1.0, SpeedLevel.CREEP: self.creep_fraction}.get(level, 0.0)


def classify(
    quality: FixQuality, sigma_m: float, fix_age_s: float, params: FixPolicyParams
) -> tuple[SpeedLevel, str]:
    """The level this fix alone allows (no hysteresis), and why."""
    p = params
    sigma_text = f"sigma {sigma_m * 1e3:.0f} mm"
    if not math.isfinite(fix_age_s) or fix_age_s > p.stale_s:
        age = "ever" if not math.isfinite(fix_age_s) else f"{fix_age_s:.1f} s"
        return SpeedLevel.STOP, f"no fix for {age}"
    if quality not in (FixQuality.RTK_FIXED, FixQuality.RTK_FLOAT):
        return SpeedLevel.STOP, f"fix {quality.name}, {sigma_text}"
    if not math.isfinite(sigma_m) or sigma_m > p.stop_sigma_m:
        return SpeedLevel.STOP, f"fix {quality.name}, {sigma_text} > {p.stop_sigma_m * 1e3:.0f}"
    if quality == FixQuality.RTK_FLOAT:
        return SpeedLevel.CREEP, f"fix RTK_FLOAT, {sigma_text}"
    if sigma_m > p.slow_sigma_m:
        return SpeedLevel.CREEP, f"fix RTK_FIXED, {sigma_text} > {p.slow_sigma_m * 1e3:.0f}"
    return SpeedLevel.FULL, f"fix RTK_FIXED, {sigma_text}"


class FixPolicy:
    """The level with hysteresis: worse at once, back to ``FULL`` after ``settle_s``
    of RTK fixed with the sigma at most ``resume_sigma_m``."""

    def __init__(self, params: FixPolicyParams | None = None) -> None:
        self.params = params or FixPolicyParams()
        self.level = SpeedLevel.FULL
        self.reason = ""
        self.spells = {SpeedLevel.CREEP: 0, SpeedLevel.STOP: 0}  # entered, for the summary
        self._good_since: float | None = None

    @property
    def fraction(self) -> float:
        return self.params.fraction(self.level)

    def update(
        self, now: float, quality: FixQuality, sigma_m: float, fix_age_s: float
    ) -> SpeedLevel:
        raw, why = classify(quality, sigma_m, fix_age_s, self.params)
        if _RANK[raw] > _RANK[self.level]:
            self.level = raw
            self.spells[raw] += 1
            self._good_since = None
        if self.level == SpeedLevel.FULL:
            self.reason = why
            return self.level
        good = raw == SpeedLevel.FULL and sigma_m <= self.params.resume_sigma_m
        if not good:
            self._good_since = None
            self.reason = why  # what holds it now
            return self.level
        if self._good_since is None:
            self._good_since = now
        if now - self._good_since >= self.params.settle_s:
            self.level = SpeedLevel.FULL
            self._good_since = None
            self.reason = why
        else:
            self.reason = f"{why}, settling {now - self._good_since:.1f} s"
        return self.level

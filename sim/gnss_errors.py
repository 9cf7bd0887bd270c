"""The RTK receiver's errors as receivers make them (pure, seeded, no I/O).

Defaults come from the published figures in sensing/sensor_specs.py (8 mm + 1
ppm horizontal and 15 mm + 1 ppm vertical RMS, Leica GS25/GS12; correlation
times 115 s and 17 / 36 min, GPS Solutions 2012 and Miller et al. 2012;
dual-antenna heading sigma = sigma_baseline / L, Spectra SP90m manual). The
model, per epoch:

* **RTK fixed**: per axis (east, north, up) white noise plus two
  first-order Gauss-Markov components, a short one (multipath, 115 s) and a
  long one (atmosphere and network, 17 min; 36 min vertical). The composite
  model is the one the GPS Solutions paper fits best. The components run on
  whatever the fix state is: they belong to the sky and the site, not to the
  ambiguities, so a re-fix lands where the fix was.
* **Fix changes**: RTK-loss events arrive as a Poisson process (exponential
  durations); a loss is a float solution (or, a share of them, no fix at
  all). Float adds its own Gauss-Markov error (decimetres, tens of seconds),
  drawn afresh at each loss: the position *jumps* when the fix is lost and
  jumps back when it returns. Scripted outages and forced qualities (fault
  injection, scenario events) override the process.
* **Correction age** (network RTK): the receiver fixes its ambiguities only
  while RTCM corrections arrive. ``CorrectionState`` turns the age of the
  last correction into the solution: RTK fixed (after ``fix_after_s`` of
  corrections since they resumed), float once they have been missing for
  ``float_after_s`` (10 s), DGPS after ``dgps_after_s``, autonomous after
  ``single_after_s`` or without any; the error model then draws the
  statistics of that solution (the float and single errors above), and
  ``reported_sigma_m`` is what the receiver's GST says for it.
* **Multipath near walls and tall windrows**: a position-dependent bias from
  each reflector (a wall segment with a height) in the spirit of carrier-
  phase multipath: its amplitude falls off with the distance d to the
  reflector (exp(-d / decay)), it oscillates as d changes (one period per
  lambda / (2 sin e) of distance: L1 at 30 deg elevation, 19 cm) and slowly
  as the satellites move (``multipath_period_s``). Mostly across the wall.
* **Drum-on vibration of the antenna**: the mast sways at the drum's
  frequency; a narrow-band random oscillation (a sine with a wandering
  phase) whose RMS grows with the drum speed.
* **Dual-antenna heading**: white noise plus its own Gauss-Markov wander,
  and dropouts (a Poisson process of short gaps, e.g. a cycle slip on one
  antenna), none without a fix.

Latency and jitter of the sentences are the receiver's (sim/sensors.py).
Everything is drawn from one ``numpy`` generator per model: a seed repeats a
run exactly. ``GaussMarkov`` steps exactly for any step length, so the
statistics tests (tests/test_gnss_model.py) can run hours of it in
seconds with large steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from sensing.nmea import FixQuality
from sensing.sensor_specs import (
    ANTENNA_VIBRATION_M,
    DEFAULT_BASELINE_KM,
    FLOAT_SIGMA_M,
    FLOAT_TAU_S,
    HEADING_BASELINE_M,
    HEADING_TAU_S,
    NOMINAL_DRUM_RPS,
    SINGLE_SIGMA_M,
    SINGLE_TAU_S,
    heading_budget,
    rtk_budget,
)

L1_WAVELENGTH_M = 0.1903


class GaussMarkov:
    """Independent first-order Gauss-Markov processes (``shape``), stationary
    from the start: x' = -x / tau + noise, variance ``sigma_m**2``.

    ``step(dt)`` is the exact discretisation: x <- a x + sigma sqrt(1 - a^2) n,
    a = exp(-dt / tau), so the statistics do not depend on the step."""

    def __init__(
        self, sigma: float, tau_s: float, shape: int | tuple[int, ...], rng: np.random.Generator
    ) -> None:
        if not (math.isfinite(sigma) and sigma >= 0.0):
            raise ValueError(f"sigma must be finite and >= 0, got {sigma!r}")
        if not tau_s > 0.0:
            raise ValueError(f"tau_s must be > 0, got {tau_s!r}")
        self.sigma, self.tau_s, self.shape = sigma, tau_s, shape
        self._rng = rng
        self.x = np.zeros(shape)
        self.redraw()

    def redraw(self) -> np.ndarray:
        """A fresh draw from the stationary distribution (a jump)."""
        if self.sigma > 0.0:
            self.x = self.sigma * self._rng.standard_normal(self.shape)
        return self.x

    def step(self, dt_s: float) -> np.ndarray:
        if self.sigma > 0.0 and dt_s > 0.0:
            a = math.exp(-dt_s / self.tau_s)
            self.x = a * self.x + self.sigma * math.sqrt(1.0 - a * a) * self._rng.standard_normal(
                self.shape
            )
        return self.x


@dataclass(frozen=True)
class Reflector:
    """A wall (or a tall windrow) between two points, ``height_m`` high."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    height_m: float = 3.0


def _default_rtk(part: str, vertical: bool = False) -> float:
    b = rtk_budget(DEFAULT_BASELINE_KM, vertical)
    return float(getattr(b, part))


@dataclass(frozen=True)
class GnssErrorParams:
    """Error model parameters (SI units, 1 sigma); defaults from sensing.sensor_specs."""

    # RTK fixed, per horizontal axis
    white_m: float = field(default_factory=lambda: _default_rtk("white_m"))
    short_m: float = field(default_factory=lambda: _default_rtk("short_m"))
    short_tau_s: float = field(default_factory=lambda: _default_rtk("short_tau_s"))
    long_m: float = field(default_factory=lambda: _default_rtk("long_m"))
    long_tau_s: float = field(default_factory=lambda: _default_rtk("long_tau_s"))
    # RTK fixed, height (the short component shares the horizontal tau)
    vertical_white_m: float = field(default_factory=lambda: _default_rtk("white_m", True))
    vertical_short_m: float = field(default_factory=lambda: _default_rtk("short_m", True))
    vertical_long_m: float = field(default_factory=lambda: _default_rtk("long_m", True))
    vertical_long_tau_s: float = field(default_factory=lambda: _default_rtk("long_tau_s", True))
    # float / single solutions (their extra error, per axis; height x 1.5)
    float_sigma_m: float = FLOAT_SIGMA_M
    float_tau_s: float = FLOAT_TAU_S
    single_sigma_m: float = SINGLE_SIGMA_M
    single_tau_s: float = SINGLE_TAU_S
    # fix changes
    rtk_loss_rate_per_s: float = 1.0 / 300.0  # an RTK loss every 5 min on average
    rtk_loss_mean_s: float = 8.0
    rtk_loss_none_fraction: float = 0.2  # share of losses with no fix at all (else float)
    outages: tuple[tuple[float, float], ...] = ()  # [t0, t1) with no fix (quality 0)
    # dual-antenna heading
    heading_white_rad: float = field(default_factory=lambda: heading_budget()[0])
    heading_wander_rad: float = field(default_factory=lambda: heading_budget()[1])
    heading_tau_s: float = HEADING_TAU_S
    heading_dropout_rate_per_s: float = 1.0 / 120.0
    heading_dropout_mean_s: float = 2.0
    heading_baseline_m: float = HEADING_BASELINE_M  # for the record; sigmas set above
    # multipath
    reflectors: tuple[Reflector, ...] = ()
    multipath_sigma_m: float = 0.015  # amplitude at the reflector
    multipath_decay_m: float = 3.0
    multipath_period_s: float = 300.0  # the satellites' motion turns the phase
    multipath_elevation_deg: float = 30.0
    # drum-on vibration of the antenna mast (RMS per horizontal axis at nominal drum speed)
    vibration_m: float = ANTENNA_VIBRATION_M
    nominal_drum_rps: float = NOMINAL_DRUM_RPS
    vibration_bandwidth_hz: float = 0.5

    def __post_init__(self) -> None:
        non_negative = (
            "white_m",
            "short_m",
            "long_m",
            "vertical_white_m",
            "vertical_short_m",
            "vertical_long_m",
            "float_sigma_m",
            "single_sigma_m",
            "rtk_loss_rate_per_s",
            "heading_white_rad",
            "heading_wander_rad",
            "heading_dropout_rate_per_s",
            "multipath_sigma_m",
            "vibration_m",
            "vibration_bandwidth_hz",
        )
        for name in non_negative:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        positive = (
            "short_tau_s",
            "long_tau_s",
            "vertical_long_tau_s",
            "float_tau_s",
            "single_tau_s",
            "rtk_loss_mean_s",
            "heading_tau_s",
            "heading_dropout_mean_s",
            "heading_baseline_m",
            "multipath_decay_m",
            "multipath_period_s",
            "nominal_drum_rps",
        )
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not 0.0 <= self.rtk_loss_none_fraction <= 1.0:
            raise ValueError("rtk_loss_none_fraction must be in [0, 1]")
        if not 0.0 < self.multipath_elevation_deg < 90.0:
            raise ValueError("multipath_elevation_deg must be in (0, 90)")

    @property
    def horizontal_sigma_m(self) -> float:
        """RTK-fixed error per horizontal axis (all three parts)."""
        return math.sqrt(self.white_m**2 + self.short_m**2 + self.long_m**2)

    @property
    def vertical_sigma_m(self) -> float:
        return math.sqrt(
            self.vertical_white_m**2 + self.vertical_short_m**2 + self.vertical_long_m**2
        )

    @property
    def heading_sigma_rad(self) -> float:
        return math.hypot(self.heading_white_rad, self.heading_wander_rad)

    def ideal(self) -> GnssErrorParams:
        """The same sigmas as white noise: no correlation, no fix changes, no
        multipath, no vibration, no heading dropouts (the textbook receiver)."""
        return replace(
            self,
            white_m=self.horizontal_sigma_m,
            short_m=0.0,
            long_m=0.0,
            vertical_white_m=self.vertical_sigma_m,
            vertical_short_m=0.0,
            vertical_long_m=0.0,
            rtk_loss_rate_per_s=0.0,
            heading_white_rad=self.heading_sigma_rad,
            heading_wander_rad=0.0,
            heading_dropout_rate_per_s=0.0,
            reflectors=(),
            vibration_m=0.0,
        )


@dataclass(frozen=True, slots=True)
class GnssError:
    """One epoch's error: what to add to the true antenna position and heading."""

    quality: FixQuality
    de_m: float
    dn_m: float
    du_m: float
    dheading_rad: float | None  # None: no heading this epoch


class _Poisson:
    """Episodes of a Poisson process (rate per s, exponential durations)."""

    def __init__(self, rate_per_s: float, mean_s: float, rng: np.random.Generator) -> None:
        self.rate, self.mean, self._rng = rate_per_s, mean_s, rng
        self.next_s: float | None = None
        self.until_s = -math.inf
        self.started = False  # an episode began at the last call

    def active(self, t_s: float) -> bool:
        self.started = False
        if self.rate <= 0.0:
            return False
        if self.next_s is None:
            self.next_s = t_s + self._rng.exponential(1.0 / self.rate)
        if t_s >= self.next_s:
            self.until_s = t_s + self._rng.exponential(self.mean)
            self.next_s = self.until_s + self._rng.exponential(1.0 / self.rate)
            self.started = True
        return t_s < self.until_s


def multipath_bias(
    e_m: np.ndarray,
    n_m: np.ndarray,
    t_s: float,
    params: GnssErrorParams,
    phases: np.ndarray,
) -> np.ndarray:
    """(3, N) east/north/up bias at antenna positions (e_m, n_m) at time t_s.

    ``phases`` (reflectors x 3): each reflector's satellite-geometry phases."""
    e, n = np.atleast_1d(np.asarray(e_m, float)), np.atleast_1d(np.asarray(n_m, float))
    out = np.zeros((3, len(e)))
    p = params
    k = 4.0 * math.pi * math.sin(math.radians(p.multipath_elevation_deg)) / L1_WAVELENGTH_M
    turn = 2.0 * math.pi * t_s / p.multipath_period_s
    for i, r in enumerate(p.reflectors):
        a = np.array([r.x0_m, r.y0_m])
        ab = np.array([r.x1_m - r.x0_m, r.y1_m - r.y0_m])
        length2 = float(ab @ ab)
        s = (
            np.zeros_like(e)
            if length2 == 0.0
            else ((e - a[0]) * ab[0] + (n - a[1]) * ab[1]) / length2
        )
        s = np.clip(s, 0.0, 1.0)
        de, dn = e - (a[0] + s * ab[0]), n - (a[1] + s * ab[1])
        d = np.hypot(de, dn)
        safe = np.maximum(d, 1e-9)
        ne, nn = de / safe, dn / safe  # from the wall to the antenna
        te, tn = -nn, ne  # along the wall
        # A taller wall reflects for more satellites: amplitude grows with its height.
        amp = p.multipath_sigma_m * math.sqrt(2.0) * np.exp(-d / p.multipath_decay_m)
        amp = amp * min(1.0, r.height_m / 3.0)
        phase = k * d + turn
        across = amp * np.cos(phase + phases[i, 0])
        along = 0.5 * amp * np.cos(phase + phases[i, 1])
        out[0] += across * ne + along * te
        out[1] += across * nn + along * tn
        out[2] += 1.5 * amp * np.cos(phase + phases[i, 2])
    return out


@dataclass(frozen=True)
class CorrectionTimes:
    """How the solution follows the age of the RTCM corrections (s)."""

    fix_after_s: float = 3.0  # corrections again for this long: RTK fixed (the receiver's time)
    float_after_s: float = 10.0  # no correction for this long: float
    dgps_after_s: float = 60.0  # then code-differential
    single_after_s: float = 120.0  # then autonomous

    def __post_init__(self) -> None:
        t = (self.fix_after_s, self.float_after_s, self.dgps_after_s, self.single_after_s)
        if not (all(math.isfinite(v) and v >= 0.0 for v in t) and t[1] <= t[2] <= t[3]):
            raise ValueError("correction times: finite, >= 0, float <= dgps <= single")


class CorrectionState:
    """The receiver's solution from the age of its corrections (call in time order)."""

    def __init__(self, times: CorrectionTimes | None = None) -> None:
        self.times = times or CorrectionTimes()
        self.last_s: float | None = None  # the last correction received
        self.since_s: float | None = None  # corrections without a long gap since then

    def received(self, t_s: float) -> None:
        """A correction (any good RTCM message) arrived at ``t_s``."""
        if self.last_s is None or t_s - self.last_s > self.times.float_after_s:
            self.since_s = t_s  # the fix was lost: the ambiguities are resolved afresh
        self.last_s = t_s

    def age_s(self, t_s: float) -> float | None:
        return None if self.last_s is None else max(0.0, t_s - self.last_s)

    def quality(self, t_s: float) -> FixQuality:
        age = self.age_s(t_s)
        tm = self.times
        if age is None or age > tm.single_after_s:
            return FixQuality.SINGLE
        if age > tm.dgps_after_s:
            return FixQuality.DGPS
        if age > tm.float_after_s:
            return FixQuality.RTK_FLOAT
        assert self.since_s is not None
        return (
            FixQuality.RTK_FIXED if t_s - self.since_s >= tm.fix_after_s else (FixQuality.RTK_FLOAT)
        )


def reported_sigma_m(params: GnssErrorParams, quality: FixQuality) -> tuple[float, float] | None:
    """(horizontal per axis, vertical) one sigma the receiver reports (GST) for a solution:
    the error model's own statistics for it; None without a fix."""
    h, v = params.horizontal_sigma_m, params.vertical_sigma_m
    if quality == FixQuality.RTK_FIXED:
        return h, v
    if quality == FixQuality.RTK_FLOAT:
        f = params.float_sigma_m
        return math.hypot(h, f), math.hypot(v, 1.5 * f)
    if quality in (FixQuality.SINGLE, FixQuality.DGPS):
        s = params.single_sigma_m
        return math.hypot(h, s), math.hypot(v, 1.5 * s)
    return None


class GnssErrorModel:
    """The receiver's error process; call ``step(t_s, e_m, n_m, drum_rps)`` once per epoch."""

    def __init__(self, params: GnssErrorParams | None = None, seed: int = 0) -> None:
        self.params = p = params or GnssErrorParams()
        self._rng = rng = np.random.default_rng(seed)
        self.white = np.array([p.white_m, p.white_m, p.vertical_white_m])
        self.short = GaussMarkov(1.0, p.short_tau_s, 3, rng)
        self.long_h = GaussMarkov(p.long_m, p.long_tau_s, 2, rng)
        self.long_v = GaussMarkov(p.vertical_long_m, p.vertical_long_tau_s, 1, rng)
        self._short_scale = np.array([p.short_m, p.short_m, p.vertical_short_m])
        self.float_err = GaussMarkov(p.float_sigma_m, p.float_tau_s, 3, rng)
        self.single_err = GaussMarkov(p.single_sigma_m, p.single_tau_s, 3, rng)
        self.heading_wander = GaussMarkov(p.heading_wander_rad, p.heading_tau_s, 1, rng)
        self._loss = _Poisson(p.rtk_loss_rate_per_s, p.rtk_loss_mean_s, rng)
        self._loss_quality = FixQuality.RTK_FLOAT
        self._dropout = _Poisson(p.heading_dropout_rate_per_s, p.heading_dropout_mean_s, rng)
        self._phases = rng.uniform(0.0, 2.0 * math.pi, (len(p.reflectors), 3))
        self._vib_phase = rng.uniform(0.0, 2.0 * math.pi, 2)
        self._scripted: list[tuple[float, float, FixQuality]] = []
        self._t: float | None = None
        self._quality = FixQuality.RTK_FIXED
        self.components: dict[str, np.ndarray] = {}  # the last epoch's parts (for tests, plots)

    def force_quality(self, t0_s: float, t1_s: float, quality: FixQuality) -> None:
        """Fix quality ``quality`` (RTK_FLOAT, SINGLE, INVALID...) in [t0, t1)."""
        self._scripted.append((t0_s, t1_s, FixQuality(quality)))

    def quality_at(self, t_s: float, base: FixQuality = FixQuality.RTK_FIXED) -> FixQuality:
        """Advance the fix-state process to ``t_s`` (call in time order). ``base``: the
        solution the corrections allow (RTK losses happen only to a fix)."""
        p = self.params
        lost = self._loss.active(t_s)  # runs always, so scripts do not shift it
        if self._loss.started:
            none = self._rng.random() < p.rtk_loss_none_fraction
            self._loss_quality = FixQuality.INVALID if none else FixQuality.RTK_FLOAT
        for t0, t1 in p.outages:
            if t0 <= t_s < t1:
                return FixQuality.INVALID
        for t0, t1, q in self._scripted:
            if t0 <= t_s < t1:
                return q
        if base != FixQuality.RTK_FIXED:
            return base
        return self._loss_quality if lost else FixQuality.RTK_FIXED

    def vibration(self, t_s: float, dt_s: float, drum_rps: float) -> np.ndarray:
        """The mast's sway (east-north, body-independent) at the drum's frequency."""
        p = self.params
        if p.vibration_m <= 0.0:
            return np.zeros(2)
        # The phase wanders (a random walk) so the line has a bandwidth: a random oscillation.
        self._vib_phase += math.sqrt(2.0 * math.pi * p.vibration_bandwidth_hz * max(dt_s, 0.0)) * (
            self._rng.standard_normal(2)
        )
        if drum_rps <= 0.0:
            return np.zeros(2)
        amp = math.sqrt(2.0) * p.vibration_m * min(2.0, drum_rps / p.nominal_drum_rps)
        return amp * np.sin(2.0 * math.pi * drum_rps * t_s + self._vib_phase)

    def step(
        self,
        t_s: float,
        e_m: float,
        n_m: float,
        drum_rps: float = 0.0,
        base: FixQuality = FixQuality.RTK_FIXED,
    ) -> GnssError:
        """The error of the epoch at ``t_s`` for an antenna at (e_m, n_m); ``base``: the
        solution the corrections allow (``CorrectionState``)."""
        p = self.params
        dt = 0.0 if self._t is None else max(0.0, t_s - self._t)
        self._t = t_s
        quality = self.quality_at(t_s, base)
        short = self.short.step(dt) * self._short_scale
        long = np.concatenate([self.long_h.step(dt), self.long_v.step(dt)])
        white = self.white * self._rng.standard_normal(3)
        fl = self.float_err.step(dt)
        si = self.single_err.step(dt)
        vib = self.vibration(t_s, dt, drum_rps)
        wander = float(self.heading_wander.step(dt)[0])
        h_white = p.heading_white_rad * float(self._rng.standard_normal())
        dropout = self._dropout.active(t_s)
        if quality != self._quality:
            # A new float (or single) solution starts with an error of its own: the jump.
            if quality == FixQuality.RTK_FLOAT:
                fl = self.float_err.redraw()
            elif quality in (FixQuality.SINGLE, FixQuality.DGPS) and self._quality not in (
                FixQuality.SINGLE,
                FixQuality.DGPS,
            ):
                si = self.single_err.redraw()
            self._quality = quality
        mp = multipath_bias(np.array([e_m]), np.array([n_m]), t_s, p, self._phases)[:, 0]
        extra = np.zeros(3)
        if quality == FixQuality.RTK_FLOAT:
            extra = fl * np.array([1.0, 1.0, 1.5])
        elif quality in (FixQuality.SINGLE, FixQuality.DGPS):
            extra = si * np.array([1.0, 1.0, 1.5])
        total = white + short + long + mp + extra
        total[:2] += vib
        self.components = {
            "white": white,
            "short": short,
            "long": long,
            "multipath": mp,
            "fix": extra,
            "vibration": vib,
            "heading_wander": np.array([wander]),
            "heading_white": np.array([h_white]),
        }
        heading = None if (quality == FixQuality.INVALID or dropout) else wander + h_white
        return GnssError(quality, float(total[0]), float(total[1]), float(total[2]), heading)

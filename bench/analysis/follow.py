"""A follow log, afterwards: read it, replay its commands, judge the run.

Offline analysis of ``turner nav --follow --log`` files (nav/follow.py's
``LOG_COLUMNS``): the bench's runner and windrow scenario call it after a run.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from nav.controller import CONTROLLER_RATE_HZ
from nav.follow import LOG_COLUMNS
from nav.tracker import oscillation_metrics


def read_log(path: str | FilePath) -> dict[str, np.ndarray]:
    """The follow log's columns as arrays (numbers as float, the rest as str)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, np.ndarray] = {}
    text = {"phase", "tracker", "plc_mode", "fix", "nav_policy"}
    for col in LOG_COLUMNS:
        values = [r.get(col, "") or "" for r in rows]
        if col in text:
            out[col] = np.array(values, dtype=str)
        else:
            out[col] = np.array([float(v) if v not in ("", "nan") else math.nan for v in values])
    return out


def follow_commands(log: Mapping[str, np.ndarray]) -> list[tuple[float, float, float, bool]]:
    """(t_s, V, omega, drum) of every tick from the follow start on."""
    t = log["t_s"]
    keep = np.isfinite(t) & (t >= 0.0)
    return [
        (float(a), float(b), float(c), bool(d))
        for a, b, c, d in zip(
            t[keep],
            log["linear_mps"][keep],
            log["angular_radps"][keep],
            log["drum"][keep] > 0,
            strict=True,
        )
    ]


def _since(t: np.ndarray, event: np.ndarray) -> np.ndarray:
    """Time since the last tick where ``event`` was true (inf before the first): a
    degraded spell's stop and restart are transients like the start's."""
    times = t[event]
    if not len(times):
        return np.full(len(t), np.inf)
    i = np.searchsorted(times, t, side="right") - 1
    return np.where(i >= 0, t - times[np.clip(i, 0, None)], np.inf)


def analyse_log(
    log: Mapping[str, np.ndarray],
    truth: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    dt_s: float = 1.0 / max(CONTROLLER_RATE_HZ.values()),  # the fastest loop's grid
    cruise_after_s: float = 5.0,
) -> dict[str, Any]:
    """Figures of a follow run from its log, for summary.json.

    ``oscillation``: nav.tracker.oscillation_metrics of the commanded omega
    against the path's own yaw rate (V * curvature at the machine), resampled
    to a uniform ``dt_s``, while cruising: from ``cruise_after_s`` after the
    start to the final stop ramp (the start's turn-in and the stop are
    transients, not a weave; the tracker's tests use the same window);
    (and ``cruise_after_s`` after a degraded spell: the IMU silent, the stop,
    the restart); ``angular_residual_rms_radps``: the RMS of that difference (noise);
    ``estimated_cross_track_*``: what the nav saw; ``completed``: it followed
    to the end; with ``truth`` (unix_s, x_m, y_m, yaw_rad arrays of the true
    pose), ``estimate_error_*`` and ``estimate_cross_track_error_*``: how far
    the filter's position was from the true one (in all, and across the
    track: along it, a few ms of clock offset between logs show as mm)."""
    following = np.isin(log["tracker"], ["following", "stopping"]) & (log["phase"] == "follow")
    out: dict[str, Any] = {
        "follow_ticks": int(following.sum()),
        "completed": bool(np.any(log["phase"] == "done")),
    }
    if following.sum() < 32:
        return out
    cruise = (log["tracker"] == "following") & (log["phase"] == "follow")
    cruise &= log["t_s"] >= cruise_after_s
    cruise &= _since(log["t_s"], log["tracker"] == "degraded") >= cruise_after_s
    if cruise.sum() >= 32:
        t = log["t_s"][cruise]
        grid = np.arange(t[0], t[-1], dt_s)
        w = np.interp(grid, t, log["angular_radps"][cruise])
        ref = np.interp(grid, t, log["linear_mps"][cruise] * log["curvature_1pm"][cruise])
        out["oscillation"] = oscillation_metrics(w, ref, dt_s)
        resid = w - ref
        out["angular_residual_rms_radps"] = float(np.sqrt(np.mean((resid - resid.mean()) ** 2)))
    e = np.abs(log["cross_track_m"][following])
    out["estimated_cross_track_max_m"] = float(np.max(e))
    out["estimated_cross_track_rms_m"] = float(np.sqrt(np.mean(e * e)))
    late = np.diff(log["unix_s"][following])
    out["control_period_p99_s"] = float(np.percentile(late, 99)) if len(late) else None
    if truth is not None:
        tu, tx, ty, tyaw = (np.asarray(a, dtype=float) for a in truth)
        u = log["unix_s"][following]
        inside = (u >= tu[0]) & (u <= tu[-1])
        if inside.any():
            dx = log["x_m"][following][inside] - np.interp(u[inside], tu, tx)
            dy = log["y_m"][following][inside] - np.interp(u[inside], tu, ty)
            yaw = np.interp(u[inside], tu, np.unwrap(tyaw))
            d = np.hypot(dx, dy)
            cross = np.abs(-dx * np.sin(yaw) + dy * np.cos(yaw))
            out["estimate_error_max_m"] = float(np.max(d))
            out["estimate_error_rms_m"] = float(np.sqrt(np.mean(d * d)))
            out["estimate_error_p95_m"] = float(np.percentile(d, 95))
            out["estimate_cross_track_error_max_m"] = float(np.max(cross))
            out["estimate_cross_track_error_rms_m"] = float(np.sqrt(np.mean(cross * cross)))
            if "p_xx_m2" in log:
                sel = following.copy()
                sel[following] = inside
                pxx, pxy, pyy = (log[k][sel] for k in ("p_xx_m2", "p_xy_m2", "p_yy_m2"))
                det = pxx * pyy - pxy * pxy
                ok = np.isfinite(det) & (det > 0)
                nees = (dx * dx * pyy - 2 * dx * dy * pxy + dy * dy * pxx)[ok] / det[ok]
                if len(nees) >= 32:
                    out["nees"] = consistency_figures(nees, dof=2)
    if "nis" in log:
        nis = log["nis"][following]
        nis = nis[np.isfinite(nis)]
        fresh = np.concatenate([[True], np.diff(nis) != 0]) if len(nis) else nis.astype(bool)
        if fresh.sum() >= 32:
            out["nis"] = consistency_figures(nis[fresh], dof=2)
    return out


def integrated_correlation_time(x: np.ndarray, max_lag: int | None = None) -> float:
    """1 + 2 sum of the autocorrelation until it first drops below 0.05 (samples)."""
    x = np.asarray(x, dtype=float) - float(np.mean(x))
    n = len(x)
    var = float(np.dot(x, x)) / n
    if n < 4 or var == 0.0:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag or n // 4, n - 1)):
        rho = float(np.dot(x[:-lag], x[lag:])) / ((n - lag) * var)
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return tau


def consistency_figures(values: np.ndarray, dof: int) -> dict[str, float]:
    """Mean of a NEES or NIS series with its two-sided 95 % chi-square band for the
    series' effective number of independent samples (its length over its integrated
    correlation time: a run's errors are correlated, so the band is the honest one
    for a single run, wide when the errors are slow)."""
    from scipy.stats import chi2

    n = len(values)
    n_eff = max(1.0, n / integrated_correlation_time(values))
    lo, hi = chi2.ppf([0.025, 0.975], dof * n_eff) / n_eff
    return {
        "mean": float(np.mean(values)),
        "dof": dof,
        "samples": n,
        "effective_samples": float(n_eff),
        "band_lo": float(lo),
        "band_hi": float(hi),
    }

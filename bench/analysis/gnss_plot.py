"""The GNSS error model beside the published figures it was tuned to (``turner gnss-model``).

One figure, ``gnss_model.png``:

1. the model's east, north and up error over 10 minutes at 10 Hz, with the
   datasheet's RMS (8 mm + 1 ppm horizontal, 15 mm + 1 ppm vertical, Leica
   GS25/GS12) as bands and an RTK float episode shaded (the jump out and
   back);
2. the dual-antenna heading error over the same 10 minutes, with
   sigma_baseline / L (Spectra SP90m manual) and the dropouts;
3. the autocorrelation of the horizontal and vertical error (many long
   realisations) against the model's own composite curve and the published
   correlation times: 115 s (Miller et al. 2012, carrier phase over short
   baselines), 17 min horizontal and 36 min vertical (GPS Solutions 2012,
   network RTK);
4. a table: each figure of the model against its published value.

``gnss_model.json`` has the same numbers. Agg canvas, no display.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from sensing.nmea import FixQuality
from sensing.sensor_specs import (
    DEFAULT_BASELINE_KM,
    HEADING_BASELINE_M,
    RTK_LONG_TAU_S,
    RTK_LONG_TAU_VERTICAL_S,
    RTK_SHORT_TAU_S,
    heading_sigma_rad,
    rtk_rms_m,
)
from sim.gnss_errors import GnssErrorModel, GnssErrorParams

DPI = 110


def series(params: GnssErrorParams, minutes: float, seed: int, float_at_s: float | None):
    """10 Hz epochs: t, (e, n, u), heading error (nan: none), quality."""
    model = GnssErrorModel(params, seed)
    if float_at_s is not None:
        model.force_quality(float_at_s, float_at_s + 15.0, FixQuality.RTK_FLOAT)
    n = int(minutes * 600)
    t = np.arange(n) * 0.1
    enu = np.zeros((n, 3))
    heading = np.full(n, np.nan)
    quality = np.zeros(n, dtype=int)
    for k in range(n):
        e = model.step(float(t[k]), 0.0, 0.0)
        enu[k] = (e.de_m, e.dn_m, e.du_m)
        quality[k] = int(e.quality)
        if e.dheading_rad is not None:
            heading[k] = e.dheading_rad
    return t, enu, heading, quality


def autocorrelation(
    params: GnssErrorParams, seeds: int = 40, hours: float = 3.0, dt_s: float = 5.0
) -> dict[str, np.ndarray]:
    """Empirical autocorrelation of the RTK-fixed error over many realisations."""
    p = replace(params, rtk_loss_rate_per_s=0.0, reflectors=(), vibration_m=0.0)
    steps = int(hours * 3600 / dt_s)
    xs = np.zeros((steps, seeds, 4))
    for s in range(seeds):
        m = GnssErrorModel(replace(p, heading_dropout_rate_per_s=0.0), seed=10_000 + s)
        for k in range(steps):
            e = m.step(k * dt_s, 0.0, 0.0)
            xs[k, s] = (e.de_m, e.dn_m, e.du_m, e.dheading_rad)
    max_lag = int(3600 / dt_s)
    lags = np.unique(np.round(np.geomspace(1, max_lag, 60)).astype(int))
    horiz = xs[..., :2]
    up = xs[..., 2]
    rho_h = np.array([np.mean(horiz[lag:] * horiz[:-lag]) for lag in lags]) / np.mean(horiz**2)
    rho_v = np.array([np.mean(up[lag:] * up[:-lag]) for lag in lags]) / np.mean(up**2)
    return {"lag_s": lags * dt_s, "horizontal": rho_h, "vertical": rho_v, "xs": xs}


def _composite(lag_s: np.ndarray, white: float, parts: list[tuple[float, float]]) -> np.ndarray:
    total = white**2 + sum(s * s for s, _ in parts)
    return sum(s * s * np.exp(-lag_s / tau) for s, tau in parts) / total


def _fit_tau(lag_s: np.ndarray, rho: np.ndarray, level: float = math.exp(-1.0)) -> float:
    """The lag where the autocorrelation falls to 1/e (interpolated)."""
    below = np.nonzero(rho < level)[0]
    if not len(below):
        return math.inf
    i = below[0]
    if i == 0:
        return float(lag_s[0])
    x0, x1, y0, y1 = lag_s[i - 1], lag_s[i], rho[i - 1], rho[i]
    return float(x0 + (level - y0) * (x1 - x0) / (y1 - y0))


def make_figure(
    out_dir: str | Path,
    params: GnssErrorParams | None = None,
    minutes: float = 10.0,
    seed: int = 1,
    baseline_km: float = DEFAULT_BASELINE_KM,
    progress=print,
) -> dict[str, Any]:
    """Draw gnss_model.png and write gnss_model.json in ``out_dir``; returns the figures."""
    p = params or GnssErrorParams()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    progress(f"gnss-model: {minutes:g} min at 10 Hz ...")
    float_at = min(0.7 * minutes * 60.0, minutes * 60.0 - 30.0)
    t, enu, heading, quality = series(p, minutes, seed, float_at)
    progress("gnss-model: autocorrelation over 40 x 3 h realisations ...")
    ac = autocorrelation(p)
    xs = ac["xs"]
    spec_h, spec_v = rtk_rms_m(baseline_km), rtk_rms_m(baseline_km, vertical=True)
    spec_hd = heading_sigma_rad(HEADING_BASELINE_M)
    model_h = float(np.sqrt(np.mean(xs[..., 0] ** 2 + xs[..., 1] ** 2)))
    model_v = float(np.sqrt(np.mean(xs[..., 2] ** 2)))
    fixed = quality == int(FixQuality.RTK_FIXED)
    stats = {
        "baseline_km": baseline_km,
        "horizontal_rms_m": {"model": model_h, "datasheet": spec_h},
        "vertical_rms_m": {"model": model_v, "datasheet": spec_v},
        "heading_rms_rad": {
            "model": float(np.sqrt(np.mean(xs[..., 3] ** 2))),
            "datasheet": spec_hd,
        },
        "autocorrelation_1_over_e_s": {
            "horizontal_model": _fit_tau(ac["lag_s"], ac["horizontal"]),
            "vertical_model": _fit_tau(ac["lag_s"], ac["vertical"]),
        },
        "published_correlation_s": {
            "carrier_phase_short_baseline": RTK_SHORT_TAU_S,
            "network_rtk_horizontal": RTK_LONG_TAU_S,
            "network_rtk_vertical": RTK_LONG_TAU_VERTICAL_S,
        },
        "ten_minutes": {
            "horizontal_rms_fixed_m": float(
                np.sqrt(np.mean(enu[fixed, 0] ** 2 + enu[fixed, 1] ** 2))
            ),
            "float_epochs": int(np.count_nonzero(quality == int(FixQuality.RTK_FLOAT))),
            "no_fix_epochs": int(np.count_nonzero(quality == int(FixQuality.INVALID))),
            "heading_dropout_epochs": int(np.count_nonzero(~np.isfinite(heading))),
        },
        "params": {k: v for k, v in vars(p).items() if isinstance(v, float | int)},
    }
    _draw(out / "gnss_model.png", p, t, enu, heading, quality, ac, stats)
    (out / "gnss_model.json").write_text(json.dumps(stats, indent=2) + "\n")
    return stats


def _draw(path: Path, p, t, enu, heading, quality, ac, stats) -> None:
    import matplotlib as mpl

    with mpl.rc_context({"font.size": 9, "axes.grid": True, "grid.alpha": 0.35}):
        fig = Figure(figsize=(12.0, 9.0), dpi=DPI, layout="constrained")
        gs = fig.add_gridspec(3, 2, height_ratios=[1.2, 0.8, 1.1])
        ax1 = fig.add_subplot(gs[0, :])
        ax2 = fig.add_subplot(gs[1, :], sharex=ax1)
        ax3 = fig.add_subplot(gs[2, 0])
        ax4 = fig.add_subplot(gs[2, 1])
    tm = t / 60.0
    colours = {"east": "#1f77b4", "north": "#2ca02c", "up": "#9467bd"}
    for i, name in enumerate(("east", "north", "up")):
        ax1.plot(tm, 1000 * enu[:, i], lw=0.7, color=colours[name], label=f"{name} error")
    sh = 1000 * stats["horizontal_rms_m"]["datasheet"] / math.sqrt(2.0)
    sv = 1000 * stats["vertical_rms_m"]["datasheet"]
    for s, c, lab in (
        (sh, "#d62728", "datasheet RMS per horizontal axis (8 mm + 1 ppm, 2-D)"),
        (sv, "#ff7f0e", "datasheet RMS vertical (15 mm + 1 ppm)"),
    ):
        ax1.axhline(s, color=c, ls="--", lw=1.0, label=lab)
        ax1.axhline(-s, color=c, ls="--", lw=1.0)
    flt = (quality == int(FixQuality.RTK_FLOAT)).astype(int)
    edges = np.diff(np.concatenate([[0], flt, [0]]))
    for j, (i0, i1) in enumerate(
        zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0], strict=True)
    ):
        label = "RTK float (the jump out and back)" if j == 0 else None
        ax1.axvspan(tm[i0], tm[i1 - 1], color="#fdae6b", alpha=0.4, label=label)
    none = quality == int(FixQuality.INVALID)
    if none.any():
        ax1.plot(tm[none], np.zeros(none.sum()), "|", color="k", ms=6, label="no fix")
    ax1.set_ylim(-3.5 * sv, 3.5 * sv)
    ax1.set_ylabel("error, mm")
    ax1.set_title(
        f"RTK error model over {tm[-1]:.0f} min at 10 Hz (baseline {stats['baseline_km']:g} km): "
        "white + 115 s + 17 min (36 min up) Gauss-Markov"
    )
    ax1.legend(loc="upper left", ncol=3, fontsize=8)
    ax2.plot(tm, np.degrees(heading), lw=0.7, color="#8c564b", label="heading error")
    sd = math.degrees(stats["heading_rms_rad"]["datasheet"])
    ax2.axhline(sd, color="#d62728", ls="--", lw=1.0, label=f"sigma_baseline / L = {sd:.2f} deg")
    ax2.axhline(-sd, color="#d62728", ls="--", lw=1.0)
    gaps = ~np.isfinite(heading)
    if gaps.any():
        ax2.plot(tm[gaps], np.zeros(gaps.sum()), "|", color="k", ms=6, label="no heading")
    ax2.set_ylabel("deg")
    ax2.set_xlabel("time, min")
    ax2.legend(loc="upper left", ncol=3, fontsize=8)
    lag_min = ac["lag_s"] / 60.0
    ax3.semilogx(lag_min, ac["horizontal"], "o", ms=3, color="#1f77b4", label="model, horizontal")
    ax3.semilogx(lag_min, ac["vertical"], "s", ms=3, color="#9467bd", label="model, vertical")
    ax3.semilogx(
        lag_min,
        _composite(ac["lag_s"], p.white_m, [(p.short_m, p.short_tau_s), (p.long_m, p.long_tau_s)]),
        color="#1f77b4",
        lw=1.0,
        label="composite Gauss-Markov, horizontal (the model's parameters)",
    )
    ax3.semilogx(
        lag_min,
        _composite(
            ac["lag_s"],
            p.vertical_white_m,
            [(p.vertical_short_m, p.short_tau_s), (p.vertical_long_m, p.vertical_long_tau_s)],
        ),
        color="#9467bd",
        lw=1.0,
        label="composite Gauss-Markov, vertical",
    )
    for tau, style, label in (
        (RTK_SHORT_TAU_S, ":", "exp(-t/115 s): carrier phase, Miller et al. 2012"),
        (RTK_LONG_TAU_S, "--", "exp(-t/17 min): network RTK horizontal, GPS Sol. 2012"),
        (RTK_LONG_TAU_VERTICAL_S, "-.", "exp(-t/36 min): network RTK vertical, GPS Sol. 2012"),
    ):
        ax3.semilogx(
            lag_min, np.exp(-ac["lag_s"] / tau), color="#7f7f7f", ls=style, lw=1.2, label=label
        )
    ax3.set_xlabel("lag, min")
    ax3.set_ylabel("autocorrelation")
    ax3.set_ylim(-0.1, 1.0)
    ax3.set_title("autocorrelation (40 x 3 h) vs published correlation times")
    ax3.legend(fontsize=7, loc="lower left")
    ax4.axis("off")
    rows = [
        ("horizontal RMS, 2-D", stats["horizontal_rms_m"], 1000, "mm", "Leica GS25/GS12"),
        ("vertical RMS", stats["vertical_rms_m"], 1000, "mm", "Leica GS25/GS12"),
        ("heading RMS", stats["heading_rms_rad"], 180 / math.pi, "deg", "sigma_b / L (SP90m)"),
    ]
    cell = [
        [r[0], f"{r[1]['model'] * r[2]:.2f} {r[3]}", f"{r[1]['datasheet'] * r[2]:.2f} {r[3]}", r[4]]
        for r in rows
    ]
    ac_fit = stats["autocorrelation_1_over_e_s"]
    cell += [
        [
            "short correlation",
            f"{p.short_tau_s:.0f} s",
            f"{RTK_SHORT_TAU_S:.0f} s",
            "Miller et al. 2012",
        ],
        [
            "long correlation, horiz.",
            f"{p.long_tau_s / 60:.0f} min",
            "17 min",
            "GPS Solutions 2012",
        ],
        [
            "long correlation, vert.",
            f"{p.vertical_long_tau_s / 60:.0f} min",
            "36-37 min",
            "GPS Solutions 2012",
        ],
        [
            "1/e of the composite, h / v",
            f"{ac_fit['horizontal_model'] / 60:.1f} / {ac_fit['vertical_model'] / 60:.1f} min",
            "-",
            "(white 20 %, 40 %, 40 %)",
        ],
    ]
    table = ax4.table(
        cellText=cell,
        colLabels=["figure", "model", "published", "source"],
        loc="center",
        cellLoc="left",
        colWidths=[0.32, 0.2, 0.16, 0.32],
    )
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    table.scale(1.0, 1.6)
    ax4.set_title("model vs published figures")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)

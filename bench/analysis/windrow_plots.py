"""Scenario 3's figures (the paper's figs. 19-21, from the bench's truth).

* ``route.png``: the planned route over the plant map (height above ground
  from the LiDAR map), the windrows detection found, the true driven track.
* ``drum.png``: drum speed and both track speeds over time, setpoint (PLC)
  and actual, with each windrow's stretch shaded and its entry marked (the
  drum spins up on the lead-in, is at speed at the tip, ramps down after it).
* ``lateral.png``: the true position across the turning line along each
  turned windrow, with its max and RMS.

Agg canvas (no display), as bench/analysis/plots.py.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure

from bench.analysis.metrics import RunData
from bench.analysis.plots import ACTUAL, RC, SETPOINT, TARGET, _save
from bench.analysis.windrow_metrics import WindrowPass
from nav.route.plot import draw_route

SHADE = "#fdd0a2"


def plot_route_run(
    out: Path, route, windrows, boundary, obstacles, track_map_xy, heightmap
) -> Path:
    minx, miny, maxx, maxy = boundary.bounds
    scale = 10.0 / max(maxx - minx, maxy - miny)
    with mpl.rc_context(RC):
        fig = Figure(
            figsize=(max(5.0, (maxx - minx) * scale) + 3.0, max(4.0, (maxy - miny) * scale) + 1.0)
        )
        ax = fig.add_subplot(1, 1, 1)
        draw_route(ax, route, windrows, boundary, obstacles, track_map_xy, heightmap)
        order = ", ".join(f"{w}{' (reversed)' if r else ''}" for w, r in route.order)
        ax.set_title(
            f"scenario 3: route through windrows {order} ({route.length_m:.0f} m), driven track"
        )
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
        ax.grid(False)
        fig.tight_layout()
        return _save(fig, out, tight=True)


def plot_drum(
    out: Path,
    data: RunData,
    passes: list[WindrowPass],
    nav_drum: tuple[np.ndarray, np.ndarray] | None,
) -> Path:
    tr, dr = data.truth, data.bus.drive
    with mpl.rc_context(RC):
        fig = Figure(figsize=(11.0, 8.5), layout="constrained")
        axes = fig.subplots(3, 1, sharex=True)
        titles = [
            ("drum speed", "rev/s"),
            ("left track speed", "m/s"),
            ("right track speed", "m/s"),
        ]
        for ax, (title, unit) in zip(axes, titles, strict=True):
            ax.set_title(title, loc="left", fontsize=10)
            ax.set_ylabel(unit)
            for p in passes:
                if p.entry_s is not None and p.exit_s is not None:
                    ax.axvspan(p.entry_s, p.exit_s, color=SHADE, alpha=0.6, lw=0)
                    ax.axvline(p.entry_s, color="#e6550d", lw=1.0, linestyle="--")
        if nav_drum is not None:
            t, on = nav_drum
            axes[0].step(
                t,
                on * data.config.limits.drum_speed_rps,
                where="post",
                **{**TARGET, "label": "request (nav)"},
            )
        for ax, y in zip(axes, (dr.drum_rps, dr.left_mps, dr.right_mps), strict=True):
            ax.plot(dr.t_s, y, **{**SETPOINT, "marker": ""})
        for ax, y in zip(axes, (tr.drum_rps, tr.left_mps, tr.right_mps), strict=True):
            ax.plot(tr.t_s, y, **ACTUAL)
        ymax = axes[0].get_ylim()[1]
        for p in passes:
            if p.entry_s is not None:
                axes[0].text(
                    p.entry_s, 0.92 * ymax, f" windrow {p.windrow_id}", fontsize=9, va="top"
                )
        axes[-1].set_xlabel("time since the start of the route, s")
        handles: dict[str, object] = {}
        for ax in axes:
            for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
                handles.setdefault(label, h)
        fig.legend(
            list(handles.values()),
            list(handles.keys()),
            loc="outside lower center",
            ncols=len(handles),
            frameon=False,
        )
        fig.suptitle(
            "scenario 3: drum and tracks, windrow stretches shaded (entry dashed)", fontsize=12
        )
        return _save(fig, out)


def plot_lateral(out: Path, passes: list[WindrowPass]) -> Path:
    shown = [p for p in passes if len(p.s_m)]
    with mpl.rc_context(RC):
        fig = Figure(figsize=(11.0, 2.6 * max(1, len(shown)) + 0.8), layout="constrained")
        axes = fig.subplots(max(1, len(shown)), 1, squeeze=False)[:, 0]
        for ax, p in zip(axes, shown, strict=False):
            order = np.argsort(p.t_s)
            mm = 1000.0 * p.lateral_m[order]
            ax.plot(p.s_m[order], mm, **{**ACTUAL, "linewidth": 1.5})
            mx, rms = float(np.max(np.abs(mm))), float(np.sqrt(np.mean(mm * mm)))
            ax.axhline(0.0, color="0.4", lw=0.8)
            ax.set_title(
                f"windrow {p.windrow_id}: max {mx:.1f} mm, RMS {rms:.1f} mm",
                loc="left",
                fontsize=10,
            )
            ax.set_ylabel("across, mm")
        if not shown:
            axes[0].text(
                0.5, 0.5, "no windrow was turned", ha="center", transform=axes[0].transAxes
            )
        axes[-1].set_xlabel("along the turning line, m")
        fig.suptitle(
            "scenario 3: true position across the turning line inside the windrows", fontsize=12
        )
        return _save(fig, out)

"""The run's figures as PNG (the paper's figs 15-21, for every run).

trajectory.png (target vs actual in the x-y plane), velocities.png (linear
and angular velocity, both tracks, drum, 2D error: nav target vs PLC
setpoint vs actual on one time axis) and error.png (2D error with its max
and RMS, PLC and MCU modes shaded). Colours follow the paper: actual blue,
target orange; the PLC's setpoint in green between them; line styles differ
too (solid, dashed, dash-dot), so a grey-scale print still tells them apart.

Figures are drawn on matplotlib's Agg canvas directly (``Figure``, not
pyplot): no display, no global state, safe in any process.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from bench.analysis.metrics import (
    RunData,
    body_velocity,
    mcu_mode_intervals,
    plc_mode_intervals,
    run_span,
)

DPI = 150
# Drawn actual first (wide, underneath), then setpoint, then target (on top,
# dashed): where they coincide the dashes still show both.
ACTUAL = {"color": "#1f77b4", "linestyle": "-", "linewidth": 2.4, "label": "actual", "zorder": 2}
SETPOINT = {
    "color": "#2ca02c",
    "linestyle": "-.",
    "linewidth": 1.4,
    "label": "setpoint (PLC)",
    "zorder": 3,
}
TARGET = {
    "color": "#ff7f0e",
    "linestyle": (0, (4, 3)),
    "linewidth": 1.6,
    "label": "target (nav)",
    "zorder": 4,
}
MODE_COLOURS = {
    "STOCK": "#bdbdbd",
    "SILENT": "#f0f0f0",
    "ARMING": "#9ecae1",
    "AUTO": "#a1d99b",
    "REMOTE": "#74c476",
    "SAFE_STOP": "#fdae6b",
    "DISABLING": "#fdd0a2",
    "MAINTENANCE": "#bcbddc",
    "FAULT": "#fc9272",
    "NOT_AVAILABLE": "#d9d9d9",
}
RC = {
    "font.size": 10,
    "axes.titlesize": 12,
    "axes.labelsize": 10,
    "legend.fontsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.35,
}


def _mm(value_m: float) -> str:
    """Metres as millimetres with three significant digits (6.1 mm, 0.0149 mm)."""
    return f"{1000 * value_m:.3g} mm"


def _figure(width_in: float, height_in: float) -> Figure:
    import matplotlib as mpl

    with mpl.rc_context(RC):
        return Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")


def _save(fig: Figure, path: Path, tight: bool = False) -> Path:
    """Write the figure; ``tight`` grows the canvas to a legend placed outside the axes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight" if tight else None)
    return path


def _events(ax: Axes, data: RunData, label: bool) -> None:
    """Scenario events as dotted red lines; labels staggered so neighbours
    do not overprint each other."""
    for i, (t, text) in enumerate(data.events):
        ax.axvline(t, color="#d62728", linestyle=":", linewidth=1.1, zorder=5)
        if label:
            ax.annotate(
                text,
                (t, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(3, -3 - 11 * (i % 3)),
                textcoords="offset points",
                va="top",
                fontsize=8,
                color="#d62728",
                zorder=6,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
            )


def _end_of_following(ax: Axes, metrics: dict) -> None:
    t = metrics.get("following_end_s")
    if isinstance(t, int | float):
        ax.axvline(t, color="#404040", linestyle="-.", linewidth=1.0, label="end of following")


def _mode_label(mode: str) -> str:
    """Legend text of a mode lane entry: a PLC without frames is not 'SILENT' mode."""
    return "PLC silent (STOCK, MAINTENANCE or FAULT)" if mode == "SILENT" else mode


def _time_axis(ax: Axes, data: RunData) -> None:
    """The run's span (the script may go on after the run was cut short)."""
    t0, t1 = run_span(data)
    if t1 > t0:
        pad = 0.01 * (t1 - t0)
        ax.set_xlim(t0 - pad, t1 + pad)


def _magnified_deviation(data: RunData) -> tuple[float, np.ndarray] | None:
    """Millimetres on a 10 m path are invisible at scale: the true trajectory with
    its deviation from the path's nearest point magnified k times (k a round
    number up to 1000, the largest deviation drawn as up to 4 % of the path's extent)."""
    err, tr, path = data.error, data.truth, data.path
    if err is None or path is None or not len(tr) or len(err.s_m) != len(tr):
        return None
    mask = err.following & np.isfinite(err.s_m)
    if mask.sum() < 2:
        return None
    xy = np.column_stack([tr.x_m[mask], tr.y_m[mask]])
    foot = np.asarray(path.point_at(err.s_m[mask]), dtype=float).reshape(-1, 2)
    dev = xy - foot
    worst = float(np.max(np.hypot(dev[:, 0], dev[:, 1])))
    extent = float(np.ptp(path.xy_m, axis=0).max())
    if worst <= 0.0:
        return None
    raw = 0.04 * extent / worst
    if raw < 10.0:
        return None  # visible at scale (over 4 mm on a 10 m path)
    # 10, 20, 50, ... 1000: beyond, sub-0.1 mm noise would be drawn as a shape.
    k = max(x for x in (10, 20, 50, 100, 200, 500, 1000) if x <= raw)
    return float(k), foot + k * dev


def plot_trajectory(data: RunData, out: Path) -> Path:
    """Target path vs true trajectory in the x-y plane (equal aspect)."""
    import matplotlib as mpl

    with mpl.rc_context(RC):
        fig = _figure(7.5, 7.0)
        ax = fig.subplots()
        tr = data.truth
        if len(tr):
            ax.plot(tr.x_m, tr.y_m, **{**ACTUAL, "label": "actual trajectory"})
            ax.plot(
                tr.x_m[0],
                tr.y_m[0],
                marker="o",
                color="#2ca02c",
                markersize=9,
                linestyle="none",
                label="actual start",
                zorder=5,
            )
            ax.plot(
                tr.x_m[-1],
                tr.y_m[-1],
                marker="s",
                color="#d62728",
                markersize=7,
                linestyle="none",
                label="actual end",
                zorder=6,
            )
        if data.path is not None:
            p = data.path
            ax.plot(p.xy_m[:, 0], p.xy_m[:, 1], **{**TARGET, "label": "target path"})
            # Direction of travel: an arrow a little way along the path.
            s_arrow = min(0.08 * p.length_m, 3.0)
            a, b = p.point_at(s_arrow), p.point_at(s_arrow + 0.05 * p.length_m / 4)
            ax.annotate(
                "",
                xy=b,
                xytext=a,
                zorder=7,
                arrowprops={
                    "arrowstyle": "-|>",
                    "color": TARGET["color"],
                    "lw": 2,
                    "mutation_scale": 22,
                },
            )
        magnified = _magnified_deviation(data)
        if magnified is not None:
            k, xy = magnified
            ax.plot(
                xy[:, 0],
                xy[:, 1],
                color="#9467bd",
                linewidth=1.2,
                zorder=3,
                label=f"actual, deviation from the path x{k:g}",
            )
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (east), m")
        ax.set_ylabel("y (north), m")
        m = data.metrics
        sub = ""
        if m.get("max_2d_error_m") is not None:
            sub = f"\n2D error max {_mm(m['max_2d_error_m'])}, RMS {_mm(m['rms_2d_error_m'])}"
        ax.set_title(f"{data.scenario}: target vs actual trajectory{sub}")
        ax.legend(loc="best")
        return _save(fig, out)


def _step(ax: Axes, t: np.ndarray, y: np.ndarray, style: dict) -> None:
    if len(t):
        ax.step(t, y, where="post", **style)


def _line(ax: Axes, t: np.ndarray, y: np.ndarray, style: dict) -> None:
    if len(t):
        ax.plot(t, y, **style)


def plot_velocities(data: RunData, out: Path) -> Path:
    """Stacked: V, omega, left track, right track, drum, 2D error over time."""
    import matplotlib as mpl

    b = data.config.machine.track_gauge_m
    tr, dr = data.truth, data.bus.drive
    # The body's motion from the true pose over +-0.25 s: slip shows, the bumps of
    # the yard (the antenna-free pose still pitches and rolls) average out instead
    # of reading as an overshoot of the limits that the tracks never made.
    v_act, w_act = body_velocity(tr, half_window=25)
    v_sp, w_sp = (dr.left_mps + dr.right_mps) / 2.0, (dr.right_mps - dr.left_mps) / b
    sc = data.script
    with mpl.rc_context(RC):
        fig = _figure(11.0, 14.0)
        axes = fig.subplots(6, 1, sharex=True)
        panels = [
            ("linear velocity V", "m/s"),
            ("angular velocity ω", "rad/s"),
            ("left track speed", "m/s"),
            ("right track speed", "m/s"),
            ("drum speed", "rev/s"),
            ("2D error to the target path", "mm"),
        ]
        for ax, (title, unit) in zip(axes, panels, strict=True):
            ax.set_title(title, loc="left", fontsize=10)
            ax.set_ylabel(unit)
        if sc is not None:
            _step(axes[0], sc["t_s"], sc["linear_mps"], TARGET)
            _step(axes[1], sc["t_s"], sc["angular_radps"], TARGET)
            _step(axes[2], sc["t_s"], sc["linear_mps"] - sc["angular_radps"] * b / 2, TARGET)
            _step(axes[3], sc["t_s"], sc["linear_mps"] + sc["angular_radps"] * b / 2, TARGET)
            drum_target = np.where(sc["drum"], data.config.limits.drum_speed_rps, 0.0)
            _step(axes[4], sc["t_s"], drum_target, TARGET)
        for ax, y in zip(
            axes[:5], (v_sp, w_sp, dr.left_mps, dr.right_mps, dr.drum_rps), strict=True
        ):
            _line(ax, dr.t_s, y, {**SETPOINT, "marker": "", "linewidth": 1.2})
        for ax, y in zip(
            axes[:5], (v_act, w_act, tr.left_mps, tr.right_mps, tr.drum_rps), strict=True
        ):
            _line(ax, tr.t_s, y, ACTUAL)
        err = data.error
        if err is not None and len(err.t_s):
            _error_line(axes[5], err)
            _end_of_following(axes[5], data.metrics)
        else:
            axes[5].text(0.5, 0.5, "no target path", transform=axes[5].transAxes, ha="center")
        for i, ax in enumerate(axes):
            _events(ax, data, label=i == 0)
        _time_axis(axes[-1], data)
        axes[-1].set_xlabel("time since the start of the commands, s")
        fig.suptitle(f"{data.scenario}: velocities, target vs setpoint vs actual", fontsize=13)
        # One legend for all panels (same styles everywhere), above the first.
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
        return _save(fig, out)


def _error_line(ax: Axes, err) -> None:
    """2D error in mm: blue while following the path, grey outside the window."""
    e_mm = 1000 * err.error_m
    style = {**ACTUAL, "linewidth": 1.5}  # thinner: a small error is mostly noise
    if err.following.all():
        ax.plot(err.t_s, e_mm, **{**style, "label": "2D error"})
        return
    ax.plot(err.t_s, e_mm, color="#9e9e9e", linewidth=1.2, label="2D error, not following")
    ax.plot(
        err.t_s,
        np.where(err.following, e_mm, np.nan),
        **{**style, "label": "2D error while following"},
    )


def _shade_modes(ax: Axes, spans: list[tuple[float, float, str]], y: float, h: float) -> None:
    for a, b, label in spans:
        ax.broken_barh(
            [(a, b - a)], (y, h), facecolors=MODE_COLOURS.get(label, "#ffffff"), edgecolor="none"
        )


def plot_error(data: RunData, out: Path) -> Path:
    """2D error with max and RMS lines; PLC mode shaded behind it; a strip
    below with the PLC mode (from its frames) and the MCU mode (MCU_Status)."""
    import matplotlib as mpl

    plc, mcu = plc_mode_intervals(data), mcu_mode_intervals(data)
    m = data.metrics
    with mpl.rc_context(RC):
        fig = _figure(11.0, 6.5)
        ax, strip = fig.subplots(2, 1, sharex=True, height_ratios=[4, 1])
        for a, b, label in plc:
            if label not in ("SILENT", "STOCK"):
                ax.axvspan(a, b, color=MODE_COLOURS.get(label, "#ffffff"), alpha=0.35, lw=0)
        err = data.error
        if err is not None and len(err.t_s):
            _error_line(ax, err)
            mx, rms = m.get("max_2d_error_m"), m.get("rms_2d_error_m")
            if mx is not None:
                ax.axhline(
                    1000 * mx,
                    color="#d62728",
                    linestyle="--",
                    linewidth=1.1,
                    label=f"max {_mm(mx)}",
                )
                ax.axhline(
                    1000 * rms,
                    color="#9467bd",
                    linestyle=":",
                    linewidth=1.4,
                    label=f"RMS {_mm(rms)}",
                )
            ax.set_ylim(bottom=0)
            if err.following.any() and not err.following.all():
                # The scale is the following's: drift after the end would squash it.
                top = float(np.nanmax(1000 * err.error_m[err.following]))
                ax.set_ylim(0, 1.25 * top if top > 0 else 1.0)
            _end_of_following(ax, m)
        else:
            ax.text(0.5, 0.5, "no target path", transform=ax.transAxes, ha="center")
        _events(ax, data, label=True)
        ax.set_ylabel("2D error, mm")
        ax.set_title(f"{data.scenario}: 2D error to the target path")
        handles, labels = ax.get_legend_handles_labels()
        ax.legend(handles, labels, loc="upper left")
        _shade_modes(strip, plc, 1.1, 0.8)
        _shade_modes(strip, mcu, 0.1, 0.8)
        strip.set_yticks([0.5, 1.5], ["MCU", "PLC"])
        strip.set_ylim(0, 2)
        strip.grid(False)
        _events(strip, data, label=False)
        seen = list(dict.fromkeys(label for a, b, label in plc + mcu if b - a > 0.05))
        strip.legend(
            [Patch(color=MODE_COLOURS.get(s, "#ffffff"), label=_mode_label(s)) for s in seen],
            [_mode_label(s) for s in seen],
            loc="upper center",
            bbox_to_anchor=(0.5, -0.55),
            ncols=min(len(seen), 8),
            frameon=False,
        )
        _time_axis(strip, data)
        strip.set_xlabel("time since the start of the commands, s")
        return _save(fig, out)


def plot_run(run_dir: str | Path, data: RunData) -> dict[str, Path]:
    """All figures of a run into ``run_dir``; returns name -> file."""
    run_dir = Path(run_dir)
    return {
        "trajectory": plot_trajectory(data, run_dir / "trajectory.png"),
        "velocities": plot_velocities(data, run_dir / "velocities.png"),
        "error": plot_error(data, run_dir / "error.png"),
    }

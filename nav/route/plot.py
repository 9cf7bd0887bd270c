"""The route over the plant, top view (``turner route plan --plot``, the bench's route.png).

Boundary, structures and obstacles (grey), windrows (base outline, id), the
route coloured by segment kind with the drum-on stretches thick, the start
(triangle) and the end (square); optionally a height map underneath and a
driven track on top. Axes in metres from the route's local origin.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from shapely.geometry import Polygon

from nav.route.planner import Route
from nav.windrows.model import DetectedWindrow

KIND_STYLE = {
    "approach": {"color": "#1f77b4", "lw": 1.6},
    "lead_in": {"color": "#ff7f0e", "lw": 3.0},
    "windrow": {"color": "#d62728", "lw": 3.0},
    "lead_out": {"color": "#8c564b", "lw": 3.0},
    "run_out": {"color": "#9467bd", "lw": 1.6},
    "turn": {"color": "#17becf", "lw": 1.6},
    "park": {"color": "#2ca02c", "lw": 1.6},
}
LABELS = {
    "approach": "approach",
    "lead_in": "lead-in (drum spinning up)",
    "windrow": "turning (drum on)",
    "lead_out": "lead-out (drum on past the end)",
    "run_out": "run-out (drum ramps down)",
    "turn": "turn",
    "park": "to the parking position",
}


def draw_route(
    ax: Axes,
    route: Route,
    windrows: Sequence[DetectedWindrow],
    boundary: Polygon,
    obstacles: Sequence[tuple[str, Polygon]] = (),
    track_xy: np.ndarray | None = None,
    heightmap: tuple[np.ndarray, tuple[float, float, float, float]] | None = None,
) -> None:
    o = np.asarray(route.origin_xy)
    if heightmap is not None:
        img, ext = heightmap
        ax.imshow(
            np.clip(img, 0.0, None),
            origin="lower",
            extent=ext,
            cmap="Greens",
            vmin=0.0,
            vmax=3.0,
            interpolation="nearest",
            alpha=0.8,
        )
    b = np.asarray(boundary.exterior.coords) - o
    ax.plot(b[:, 0], b[:, 1], color="black", lw=1.2, label="boundary")
    for _name, poly in obstacles:
        q = np.asarray(poly.exterior.coords) - o
        ax.fill(q[:, 0], q[:, 1], facecolor="0.65", edgecolor="0.3", lw=0.6)
    for w in windrows:
        q = w.base_outline - o
        ax.fill(q[:, 0], q[:, 1], facecolor="#a6d96a", edgecolor="#1a9641", lw=0.8, alpha=0.7)
        m = w.ridge[len(w.ridge) // 2, :2] - o
        ax.text(m[0], m[1], f"{w.id}", fontsize=10, fontweight="bold", ha="center", va="center")
    seen: set[str] = set()
    for seg in route.segments:
        style = KIND_STYLE[seg.kind]
        label = None if seg.kind in seen else LABELS[seg.kind]
        seen.add(seg.kind)
        ax.plot(seg.poses[:, 0], seg.poses[:, 1], label=label, zorder=3, **style)
    if track_xy is not None and len(track_xy):
        t = np.asarray(track_xy) - o
        ax.plot(
            t[:, 0],
            t[:, 1],
            color="black",
            lw=0.8,
            linestyle=(0, (3, 2)),
            label="driven (true)",
            zorder=4,
        )
    first, last = route.segments[0].poses[0], route.segments[-1].poses[-1]
    ax.plot(*first[:2], marker="^", color="black", ms=9, zorder=5, label="start")
    ax.plot(*last[:2], marker="s", color="black", ms=8, zorder=5, label="end")
    ax.set_aspect("equal")
    ax.set_xlabel(f"east - {o[0]:.0f}, m")
    ax.set_ylabel(f"north - {o[1]:.0f}, m")


def plot_route(
    out: str | Path,
    route: Route,
    windrows: Sequence[DetectedWindrow],
    boundary: Polygon,
    obstacles: Sequence[tuple[str, Polygon]] = (),
    track_xy: np.ndarray | None = None,
    heightmap=None,
    title: str | None = None,
) -> Path:
    minx, miny, maxx, maxy = boundary.bounds
    scale = 10.0 / max(maxx - minx, maxy - miny)
    fig = Figure(
        figsize=(max(5.0, (maxx - minx) * scale) + 2.5, max(4.0, (maxy - miny) * scale) + 0.8)
    )
    ax = fig.add_subplot(1, 1, 1)
    draw_route(ax, route, windrows, boundary, obstacles, track_xy, heightmap)
    order = ", ".join(f"{w}{'r' if r else ''}" for w, r in route.order)
    ax.set_title(title or f"route through windrows {order}: {route.length_m:.0f} m")
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp-{os.getpid()}{out.suffix}")
    try:
        fig.savefig(tmp, dpi=110)
        tmp.replace(out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out

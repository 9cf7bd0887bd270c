"""A run's recording as one figure (`turner record plot RUN.mcap OUT.png`), made from
the MCAP alone, as the Foxglove layout shows it: the path and the route in the site
frame with the protective stops marked, the tracks' setpoints against the measured
speeds (the bus), and the modes, the guard's verdicts and the fix quality over time.
Drawn on matplotlib's Agg canvas (``Figure``): no display needed."""

from __future__ import annotations

import json
from pathlib import Path

from matplotlib.figure import Figure

from record import channels as ch
from record.reader import Recording

DPI = 120


def _series(rec: Recording, topic: str, key):
    t, v = [], []
    for m in rec.topic(topic):
        value = key(m.message)
        if value is not None:
            t.append(m.log_time_ns / 1e9)
            v.append(value)
    return t, v


def plot_recording(rec: Recording, out: str | Path) -> Path:
    """The figure of ``rec`` to ``out`` (PNG)."""
    times = [m.log_time_ns / 1e9 for m in rec.messages]
    t0 = min(times) if times else 0.0
    fig = Figure(figsize=(11, 8), dpi=DPI)
    ax_xy = fig.add_subplot(2, 2, 1)
    ax_v = fig.add_subplot(2, 2, 2)
    ax_mode = fig.add_subplot(2, 1, 2)
    # the path
    _, pose = _series(rec, ch.NAV_POSE, lambda m: m["pose"]["position"])
    if pose:
        ax_xy.plot([p["x"] for p in pose], [p["y"] for p in pose], color="#1f77b4", label="EKF")
    stops = [
        m.message
        for m in rec.topic(ch.GUARD_VERDICT)
        if m.message.get("verdict") == "PROTECTIVE_STOP"
    ]
    ax_xy.set_title(f"path ({len(pose)} poses; {len(stops)} protective-stop frames)")
    ax_xy.set_xlabel("east (m)")
    ax_xy.set_ylabel("north (m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(loc="best", fontsize=8)
    # setpoints against measured
    for key, style, label in (
        ("left_setpoint_mps", "--", "left setpoint"),
        ("left_speed_mps", "-", "left measured"),
        ("right_setpoint_mps", "--", "right setpoint"),
        ("right_speed_mps", "-", "right measured"),
    ):
        t, v = _series(rec, ch.BUS_PLC, lambda m, k=key: m["values"].get(k))
        if t:
            ax_v.plot([x - t0 for x in t], v, style, linewidth=1, label=label)
    t, v = _series(rec, ch.NAV_COMMAND, lambda m: m["linear_mps"])
    if t:
        ax_v.plot([x - t0 for x in t], v, ":", color="k", linewidth=1, label="nav V")
    ax_v.set_title("tracks: setpoints (PLC) against measured (MCU), m/s")
    ax_v.set_xlabel("t (s)")
    ax_v.legend(loc="best", fontsize=7)
    # modes, verdicts, fix quality as levels over time
    lanes = [
        ("PLC mode", ch.NAV_PLC, lambda m: m["mode"] or "?"),
        ("MCU mode", ch.BUS_PLC, lambda m: m["values"].get("mcu_mode")),
        ("guard", ch.GUARD_VERDICT, lambda m: m.get("verdict")),
        ("fix", ch.NAV_FIX, lambda m: m.get("quality")),
    ]
    y = 0
    ticks, labels = [], []
    for name, topic, key in lanes:
        t, v = _series(rec, topic, key)
        if not t:
            continue
        states = sorted(set(v))
        for s in states:
            xs = [a - t0 for a, b in zip(t, v, strict=True) if b == s]
            ax_mode.plot(xs, [y] * len(xs), "|", markersize=8, label=f"{name}: {s}")
            ticks.append(y)
            labels.append(f"{name}: {s}")
            y += 1
        y += 1
    ax_mode.set_yticks(ticks, labels, fontsize=7)
    ax_mode.set_xlabel("t (s) from the recording's start")
    ax_mode.set_title("modes, guard verdicts, GNSS fix quality")
    route = rec.topic(ch.NAV_ROUTE)
    if route:
        n = len(json.loads(route[0].message["geojson"])["features"][0]["geometry"]["coordinates"])
        fig.suptitle(f"{rec.path.name}: {len(rec.messages)} messages; route of {n} vertices")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out)
    return out

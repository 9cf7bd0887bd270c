"""Open-loop command scripts made from a target path (until closed-loop nav drives).

The script drives the path by dead reckoning: V(t) ramps up to the cruise
speed, stays there (or lower where the curvature or the drum needs it) and
ramps down to stop at the path's end; omega(t) = V(t) * curvature at the arc
length reached. Every value stays inside the PLC's limits with a margin
(default 80 %), so the PLC passes the commands through instead of clipping
them and the plant drives the intended curvature at the intended place:

* speed: body speed, each track's speed |V| (1 + |k| b / 2) and the yaw rate
  |V k| under the limit set in force (drum-on while the drum is requested or
  still running down, drum-off otherwise), and slow enough that a fast
  change of curvature does not exceed the track or yaw acceleration limits;
* acceleration: one ramp rate below both the linear and the (curvature-
  scaled) track acceleration limits of the tighter set; braking for the
  path's end and for lower speed caps ahead starts in time (a backward pass
  over the path), and the drum-on limits are reached before the drum starts.

Rows are sampled at 50 Hz as (t_s, linear_mps, angular_radps, drum), the
format nav/script.py loads (CSV, zero-order hold); the last row commands zero.
"""

from __future__ import annotations

import bisect
import csv
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bench.paths import TargetPath
from safety.params import MotionLimits
from siteconf.config import SiteConfig

DEFAULT_RATE_HZ = 50.0
DEFAULT_MARGIN = 0.8


class CommandRow(NamedTuple):
    t_s: float
    linear_mps: float
    angular_radps: float
    drum: bool


def _speed_cap(
    ml: MotionLimits, path: TargetPath, b_m: float, margin: float, rate_limits: MotionLimits
) -> np.ndarray:
    """Largest forward speed per path vertex under one limit set (with margin).

    Besides speed, track speed and yaw rate, a fast change of curvature makes
    the tracks and the yaw rate accelerate at constant V (d omega/dt =
    V^2 dk/ds): that share is held to the part of the acceleration limits the
    ramp leaves free, ``1 - margin`` (at least 10 %)."""
    k = np.abs(path.curvature_1pm)
    cap = np.full_like(k, ml.max_linear_mps)
    cap = np.minimum(cap, ml.max_track_speed_mps / (1.0 + k * b_m / 2.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.minimum(cap, np.where(k > 0, ml.max_angular_radps / k, np.inf))
        dk = np.abs(np.gradient(path.curvature_1pm, path.s_m))
        budget = max(1.0 - margin, 0.1) * min(
            rate_limits.track_accel_mps2 / (b_m / 2.0), rate_limits.angular_accel_radps2
        )
        kdot_cap = np.where(dk > 1e-9, np.sqrt(budget / np.where(dk > 1e-9, dk, 1.0)), np.inf)
    return np.minimum(margin * cap, kdot_cap)


def _interp(xs: list[float], ys: list[float], x: float) -> float:
    """np.interp for one scalar on sorted lists, without numpy's call overhead."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x) - 1
    f = (x - xs[i]) / (xs[i + 1] - xs[i])
    return ys[i] + f * (ys[i + 1] - ys[i])


def _backward_pass(s: np.ndarray, cap: np.ndarray, accel: float) -> np.ndarray:
    """Speed profile over arc length: v(s) <= cap(s) and braking at ``accel``
    reaches every lower cap ahead and zero at the end."""
    v = cap.copy()
    v[-1] = 0.0
    for i in range(len(s) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * accel * (s[i + 1] - s[i])))
    return v


def _ramp_accel(ml: MotionLimits, k_max: float, b_m: float, margin: float) -> float:
    track = ml.track_accel_mps2 / (1.0 + k_max * b_m / 2.0)
    angular = ml.angular_accel_radps2 / k_max if k_max > 0 else math.inf
    return margin * min(ml.linear_accel_mps2, ml.linear_decel_mps2, track, angular)


def command_rows(
    path: TargetPath,
    speed_mps: float,
    config: SiteConfig | None = None,
    drum_on_s: float | None = None,
    drum_off_s: float | None = None,
    rate_hz: float = DEFAULT_RATE_HZ,
    margin: float = DEFAULT_MARGIN,
) -> list[CommandRow]:
    """The open-loop script that drives ``path`` at up to ``speed_mps``.

    The drum is requested from ``drum_on_s`` to ``drum_off_s`` (script time;
    None: never / until the end)."""
    if not (math.isfinite(speed_mps) and speed_mps > 0):
        raise ValueError(f"speed_mps must be finite and > 0, got {speed_mps}")
    if not (0 < margin <= 1):
        raise ValueError(f"margin must be in (0, 1], got {margin}")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz}")
    cfg = config or SiteConfig()
    lim, b = cfg.limits, cfg.machine.track_gauge_m
    k_max = float(np.max(np.abs(path.curvature_1pm)))
    uses_drum = drum_on_s is not None
    tight = lim.drum_on if uses_drum else lim.drum_off
    accel = _ramp_accel(tight, k_max, b, margin)
    profiles = {}
    for name, ml in (("off", lim.drum_off), ("on", lim.drum_on)):
        cap = np.minimum(speed_mps, _speed_cap(ml, path, b, margin, tight))
        profiles[name] = _backward_pass(path.s_m, cap, accel).tolist()
    s_list, k_list = path.s_m.tolist(), path.curvature_1pm.tolist()

    dt = 1.0 / rate_hz
    # Drum-on limits hold from before the request (time to brake from cruise)
    # until the drum has run down after it (the PLC keeps them meanwhile).
    lead_s = speed_mps / accel + 0.5
    rundown_s = lim.drum_speed_rps / lim.drum_decel_rps2 + 0.5

    def drum_at(t: float) -> bool:
        return uses_drum and drum_on_s <= t and (drum_off_s is None or t < drum_off_s)

    def tight_at(t: float) -> bool:
        if not uses_drum or t < drum_on_s - lead_s:
            return False
        return drum_off_s is None or t < drum_off_s + rundown_s

    rows: list[CommandRow] = []
    length = path.length_m
    s, v, t = 0.0, 0.0, 0.0
    creep = accel * dt  # never stall short of the end on a vanishing profile
    max_steps = int(10 * (length / (speed_mps * margin) + 2 * speed_mps / accel) * rate_hz) + 100
    for i in range(max_steps):
        t = i * dt
        if length - s <= 1e-4:
            break
        profile = profiles["on" if tight_at(t) else "off"]
        # Read the profile one step ahead: the speed chosen now is driven for dt.
        allowed = max(_interp(s_list, profile, s + v * dt), creep)
        # Never brake harder than the ramp rate: a lower cap is met in time by
        # the profile or by the lead before the drum starts.
        v = min(max(allowed, v - accel * dt), v + accel * dt)
        step = min(v * dt, length - s)
        v_cmd = step / dt
        k = _interp(s_list, k_list, s + step / 2.0)  # curvature where this step drives
        rows.append(CommandRow(round(t, 6), v_cmd, v_cmd * k, drum_at(t)))
        s += step
    rows.append(CommandRow(round(len(rows) * dt, 6), 0.0, 0.0, False))
    return rows


def script_arrays(rows: list[CommandRow]) -> dict[str, np.ndarray]:
    """Rows as arrays keyed t_s, linear_mps, angular_radps, drum."""
    arr = np.array([(r.t_s, r.linear_mps, r.angular_radps, float(r.drum)) for r in rows], float)
    if arr.size == 0:
        arr = np.zeros((0, 4))
    return {
        "t_s": arr[:, 0],
        "linear_mps": arr[:, 1],
        "angular_radps": arr[:, 2],
        "drum": arr[:, 3] > 0.5,
    }


def write_script(rows: list[CommandRow], path: str | Path) -> Path:
    """Write rows as a nav script (nav/script.py format): CSV for a ``.csv``
    suffix (zero-order hold between rows), TOML ``[[step]]`` tables otherwise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".csv":
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(("t_s", "linear_mps", "angular_radps", "drum"))
            for r in rows:
                w.writerow(
                    (
                        f"{r.t_s:.4f}",
                        f"{r.linear_mps:.6f}",
                        f"{r.angular_radps:.6f}",
                        "true" if r.drum else "false",
                    )
                )
        return path
    lines = ['interpolate = "hold"', ""]
    for r in rows:
        lines += [
            "[[step]]",
            f"t_s = {r.t_s:.4f}",
            f"linear_mps = {r.linear_mps:.6f}",
            f"angular_radps = {r.angular_radps:.6f}",
            f"drum = {'true' if r.drum else 'false'}",
            "",
        ]
    path.write_text("\n".join(lines))
    return path


def read_script(path: str | Path) -> list[CommandRow]:
    """Rows from a nav script file (through nav/script.py's own loader)."""
    from nav.script import load_script

    script = load_script(path)
    return [CommandRow(s.t_s, s.linear_mps, s.angular_radps, s.drum) for s in script.steps]


def rows_for_scenario(scenario, config: SiteConfig | None = None) -> list[CommandRow]:
    """The command rows a ``bench.scenario.Scenario`` drives: its own script
    file if it names one, else the open-loop script from its path."""
    if scenario.script is not None:
        return read_script(scenario.script)
    path = scenario.target_path()
    drum = scenario.drum
    return command_rows(
        path,
        scenario.path.speed_mps,
        config,
        drum_on_s=None if drum is None else drum.on_s,
        drum_off_s=None if drum is None else drum.off_s,
    )

"""Scripted navigation commands: drive the stack before closed-loop navigation exists.

A script is a list of rows (t_s, linear_mps, angular_radps, drum). Each
row's command holds from its t_s until the next row's (zero-order hold);
with ``interpolate = "linear"`` the velocities ramp between rows instead
(drum always holds). The script ends at the last row's t_s, which should
command zero. Times start at 0 and strictly increase; values must be finite
(the PLC limits them again; out-of-range values are refused at its boundary,
so keep them inside the configured limits).

TOML (``bench/scenarios/example_nav.toml``)::

    interpolate = "hold"          # optional: "hold" (default) or "linear"
    [[step]]
    t_s = 0.0
    linear_mps = 0.0
    angular_radps = 0.0           # optional, default 0
    drum = false                  # optional, default false

CSV (header required, ``drum`` as true/false/1/0)::

    t_s,linear_mps,angular_radps,drum
    0.0,0.0,0.0,false
"""

from __future__ import annotations

import bisect
import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path


class ScriptError(ValueError):
    """A script that cannot be replayed (names the row and field)."""


@dataclass(frozen=True)
class Step:
    t_s: float
    linear_mps: float
    angular_radps: float
    drum: bool


@dataclass(frozen=True)
class NavScript:
    steps: tuple[Step, ...]
    interpolate: str = "hold"

    @property
    def duration_s(self) -> float:
        return self.steps[-1].t_s

    def command_at(self, t_s: float) -> tuple[float, float, bool]:
        """(linear_mps, angular_radps, drum) at script time ``t_s``."""
        times = [s.t_s for s in self.steps]
        i = max(0, bisect.bisect_right(times, t_s) - 1)
        step = self.steps[i]
        if self.interpolate == "linear" and i + 1 < len(self.steps):
            nxt = self.steps[i + 1]
            a = min(1.0, max(0.0, (t_s - step.t_s) / (nxt.t_s - step.t_s)))
            return (
                step.linear_mps + a * (nxt.linear_mps - step.linear_mps),
                step.angular_radps + a * (nxt.angular_radps - step.angular_radps),
                step.drum,
            )
        return step.linear_mps, step.angular_radps, step.drum


_FIELDS = {"t_s", "linear_mps", "angular_radps", "drum"}


def _number(where: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScriptError(f"{where}: {name}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ScriptError(f"{where}: {name}: must be finite, got {value!r}")
    return x


def _bool(where: str, value: object) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "1", "false", "0", ""):
        return value.strip().lower() in ("true", "1")
    raise ScriptError(f"{where}: drum: expected true/false, got {value!r}")


def _step(where: str, row: dict[str, object]) -> Step:
    unknown = set(row) - _FIELDS
    if unknown:
        raise ScriptError(f"{where}: {sorted(unknown)[0]}: unknown key")
    for key in ("t_s", "linear_mps"):
        if key not in row:
            raise ScriptError(f"{where}: {key}: missing")
    return Step(
        t_s=_number(where, "t_s", row["t_s"]),
        linear_mps=_number(where, "linear_mps", row["linear_mps"]),
        angular_radps=_number(where, "angular_radps", row.get("angular_radps", 0.0)),
        drum=_bool(where, row.get("drum", False)),
    )


def _check(path: Path, steps: list[Step], interpolate: str) -> NavScript:
    if not steps:
        raise ScriptError(f"{path}: no steps")
    if steps[0].t_s != 0.0:
        raise ScriptError(f"{path}: step 1: t_s: the first step must be at 0.0")
    for i in range(1, len(steps)):
        if not steps[i].t_s > steps[i - 1].t_s:
            raise ScriptError(f"{path}: step {i + 1}: t_s: times must strictly increase")
    if interpolate not in ("hold", "linear"):
        raise ScriptError(f"{path}: interpolate: expected 'hold' or 'linear', got {interpolate!r}")
    return NavScript(tuple(steps), interpolate)


def load_script(path: str | Path) -> NavScript:
    """Load a TOML or CSV script (by suffix); ScriptError names what is wrong."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ScriptError(f"cannot read script {path}: {err.strerror}") from None
    if path.suffix.lower() == ".csv":
        reader = csv.DictReader(text.splitlines())
        rows: list[Step] = []
        for n, row in enumerate(reader, start=1):
            where = f"{path}: row {n + 1}"
            parsed: dict[str, object] = {}
            for key, value in row.items():
                if key is None:
                    raise ScriptError(f"{where}: more values than header fields")
                key = key.strip()
                value = (value or "").strip()
                if key == "drum":
                    parsed[key] = value
                elif value != "":
                    try:
                        parsed[key] = float(value)
                    except ValueError:
                        raise ScriptError(f"{where}: {key}: not a number: {value!r}") from None
            rows.append(_step(where, parsed))
        return _check(path, rows, "hold")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScriptError(f"{path}: not valid TOML: {err}") from None
    unknown = set(data) - {"step", "interpolate", "description"}
    if unknown:
        raise ScriptError(f"{path}: {sorted(unknown)[0]}: unknown key")
    raw = data.get("step", [])
    if not isinstance(raw, list):
        raise ScriptError(f"{path}: step: must be an array of tables ([[step]])")
    steps = []
    for i, row in enumerate(raw, start=1):
        if not isinstance(row, dict):
            raise ScriptError(f"{path}: step {i}: must be a table")
        steps.append(_step(f"{path}: step {i}", row))
    return _check(path, steps, str(data.get("interpolate", "hold")))

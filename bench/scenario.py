"""Bench scenarios as TOML files: what to drive, what to do to the stack, what must hold.

A scenario describes the run, not the driver: the target path (circle or
Bernoulli lemniscate), the start pose (the path's start unless given), the
drum phases, timed events for the runner to perform, and the expectations
that summary.json is checked against. Until closed-loop navigation exists
(``driver = "script"``) the runner replays an open-loop command script made
from the path (bench/commands.py); with ``driver = "follower"`` navigation
follows the same path, so the file keeps its meaning.

Time: ``t_s = 0`` is the start of the navigation commands; by default the
runner arms the PLC and waits for AUTO before it (``arm_at_start``) and
disables cleanly after ``duration_s`` (``disable_at_end``).

    name = "circle"
    duration_s = 90
    path = {kind = "circle", radius_m = 5, speed_mps = 0.4, laps = 1, direction = "left"}
    drum = {on_s = 5, off_s = 60}
    [[events]]
    t_s = 12.0
    action = "maintenance"
    value = "on"
    [expect]
    final_mcu_mode = "STOCK"

A closed-loop scenario (``driver = "follower"``) also says which world the
sensors live in: its ``[sensors]`` table (sim/sensor_model.py), realistic
errors by default, ``model = "ideal"`` for the textbook bench. A scenario
can ``extends = "other"`` (a shipped name or a file next to it): the other
file's keys, with this file's tables merged over them, so a variant states
only what differs (``circle_ideal.toml`` is ``circle.toml`` with ideal
sensors).

Loading is strict (pydantic): unknown keys, wrong types and inconsistent
values are refused with a ``ScenarioError`` naming the key.
"""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from nav.controller import CONTROLLERS

SCENARIO_DIR = Path(__file__).with_name("scenarios")

PROCESSES = ("nav", "plc", "mcu", "panel", "sensors")
_MCU_LINE = re.compile(
    r"^(?:(?:silent|freeze-counter|bad-crc|wrong-dlc|estop) (?:on|off)|fault \d{1,3}"
    r"|gnss-(?:outage|float) \d+(?:\.\d+)?"
    r"|imu-silence \d+(?:\.\d+)?|imu-garbage \d{1,6})$"
)
_PANEL_LINE = re.compile(r"^silent (?:on|off)$")


class ScenarioError(ValueError):
    """A scenario file that cannot be run (the message names the key)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
_NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
_Finite = Annotated[float, Field(allow_inf_nan=False)]


class CirclePath(_Strict):
    """Scenario 1 of the paper: a circle, by default one lap turning left."""

    kind: Literal["circle"]
    radius_m: _Pos
    speed_mps: _Pos = Field(description="cruise speed along the path")
    laps: _Pos = 1.0
    direction: Literal["left", "right"] = "left"


class LemniscatePath(_Strict):
    """Scenario 2 of the paper: one Bernoulli lemniscate, t from 0 to 2 pi."""

    kind: Literal["lemniscate"]
    a_m: _Pos = Field(description="the lemniscate's half width")
    speed_mps: _Pos


PathSpec = Annotated[CirclePath | LemniscatePath, Field(discriminator="kind")]


class StartPose(_Strict):
    x_m: _Finite = 0.0
    y_m: _Finite = 0.0
    yaw_rad: _Finite = 0.0


class DrumPhase(_Strict):
    """The drum is requested from ``on_s`` until ``off_s`` (or the path's end)."""

    on_s: _NonNeg
    off_s: _NonNeg | None = None

    @model_validator(mode="after")
    def _ordered(self) -> DrumPhase:
        if self.off_s is not None and self.off_s <= self.on_s:
            raise ValueError(f"off_s: {self.off_s} must be after on_s ({self.on_s})")
        return self


class PlantSpec(_Strict):
    """Plant options passed to the MCU simulator (None: its defaults)."""

    left_slip: Annotated[float, Field(ge=0, lt=1)] | None = None
    right_slip: Annotated[float, Field(ge=0, lt=1)] | None = None
    yaw_slip: Annotated[float, Field(ge=0, lt=1)] | None = None
    track_tau_s: _Pos | None = None
    drum_tau_s: _Pos | None = Field(
        default=None, description="the drum's lag (s): how slowly it spins up and coasts down"
    )


Action = Literal[
    "maintenance",  # panel maintenance switch, value on|off
    "estop",  # panel e-stop, value on|off
    "reset",  # operator reset (panel button; target "opcua" for the method)
    "arm",  # operator arm over OPC-UA
    "disable",  # operator disable over OPC-UA
    "kill",  # SIGKILL a process (target)
    "freeze",  # SIGSTOP a process (target)
    "thaw",  # SIGCONT a process (target)
    "mcu",  # a line for the MCU simulator's console (value), e.g. "bad-crc on"
    "panel",  # a line for the panel's console (value): "silent on" = IO node lost
]


class Event(_Strict):
    t_s: _NonNeg
    action: Action
    value: str | None = None
    target: str | None = None

    @model_validator(mode="after")
    def _consistent(self) -> Event:
        a, v, t = self.action, self.value, self.target
        if a in ("maintenance", "estop"):
            if v not in ("on", "off"):
                raise ValueError(f"value: {a} needs 'on' or 'off', got {v!r}")
            if t not in (None, "panel"):
                raise ValueError(f"target: {a} is a panel input, got {t!r}")
        elif a in ("kill", "freeze", "thaw"):
            if t not in PROCESSES:
                raise ValueError(f"target: {a} needs one of {', '.join(PROCESSES)}, got {t!r}")
            if v is not None:
                raise ValueError(f"value: {a} takes none, got {v!r}")
        elif a == "mcu":
            if v is None or not _MCU_LINE.match(v):
                raise ValueError(
                    "value: mcu needs a simulator command (silent|freeze-counter|bad-crc|"
                    f"wrong-dlc|estop on|off, fault N, gnss-outage|gnss-float SECONDS, "
                    f"imu-silence SECONDS, imu-garbage BYTES), got {v!r}"
                )
        elif a == "panel":
            if v is None or not _PANEL_LINE.match(v):
                raise ValueError(f"value: panel needs 'silent on' or 'silent off', got {v!r}")
        else:  # reset, arm, disable
            if v is not None:
                raise ValueError(f"value: {a} takes none, got {v!r}")
            allowed = (None, "panel", "opcua") if a == "reset" else (None, "opcua")
            if t not in allowed:
                raise ValueError(f"target: {a} accepts {' or '.join(allowed[1:])}, got {t!r}")
        return self


class Expect(_Strict):
    """What summary.json must show. Times are measured from the first event."""

    final_mcu_mode: Literal["STOCK", "REMOTE", "FAULT", "NOT_AVAILABLE"] | None = None
    silent_after_s: _Pos | None = Field(
        default=None, description="no PLC frame on the bus later than this after the first event"
    )
    stopped_after_s: _Pos | None = Field(
        default=None, description="both tracks at standstill for good within this after it"
    )
    max_2d_error_m: _Pos | None = None
    rms_2d_error_m: _Pos | None = None
    limit_violations: Annotated[int, Field(ge=0)] = 0
    safety_reactions: Annotated[int, Field(ge=0)] | None = Field(
        default=None,
        description="how often the PLC enters SAFE_STOP or FAULT (its frames' mode); "
        "0: nothing in the run may trip one",
    )


class Scenario(_Strict):
    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    duration_s: _Pos
    path: PathSpec | None = None
    script: str | None = Field(default=None, description="nav script file instead of the path's")
    driver: Literal["script", "follower"] = "script"
    controller: str = Field(
        default="tracker", description="the follower's path controller (nav.controller)"
    )
    start: StartPose | None = None
    drum: DrumPhase | None = None
    events: list[Event] = Field(default_factory=list)
    expect: Expect = Field(default_factory=Expect)
    arm_at_start: bool = True
    disable_at_end: bool = True
    config: str | None = Field(default=None, description="turner TOML configuration for the PLC")
    plant: PlantSpec = Field(default_factory=PlantSpec)
    sensors_table: dict[str, Any] | None = Field(
        default=None,
        alias="sensors",
        description="the sensors' world (sim/sensor_model.py); None: realistic defaults",
    )

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        from sim import sensor_model

        sensor_model.from_table(self.sensors_table)  # ValueError names the key
        if self.path is None and self.script is None:
            raise ValueError("path: a scenario needs a path (or a script)")
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"controller: expected one of {', '.join(CONTROLLERS)}, got {self.controller!r}"
            )
        if self.driver == "follower" and self.path is None:
            raise ValueError("path: driver 'follower' needs a path to follow")
        for i, ev in enumerate(self.events):
            if ev.t_s > self.duration_s:
                raise ValueError(
                    f"events[{i}].t_s: {ev.t_s} is after the end of the run "
                    f"(duration_s = {self.duration_s})"
                )
        times = [ev.t_s for ev in self.events]
        if times != sorted(times):
            raise ValueError("events: must be in time order")
        for key in ("silent_after_s", "stopped_after_s"):
            if getattr(self.expect, key) is not None and not self.events:
                raise ValueError(f"expect.{key}: is measured from the first event; there is none")
        return self

    @property
    def sensors(self):  # -> sim.sensor_model.SensorModel
        """The sensors' world of a closed-loop run (realistic unless the table says ideal)."""
        from sim import sensor_model

        return sensor_model.from_table(self.sensors_table)

    @property
    def loop(self) -> str:
        """ "closed": navigation follows the path on the sensors; "open": a script replays."""
        return "closed" if self.driver == "follower" else "open"

    @property
    def first_event_s(self) -> float | None:
        return self.events[0].t_s if self.events else None

    def target_path(self, spacing_m: float | None = None):  # -> bench.paths.TargetPath | None
        """The target path as a dense polyline (None for a script-only scenario)."""
        from bench import paths

        kw = {} if spacing_m is None else {"spacing_m": spacing_m}
        if self.path is None:
            return None
        if isinstance(self.path, CirclePath):
            return paths.circle(self.path.radius_m, self.path.laps, self.path.direction, **kw)
        return paths.lemniscate(self.path.a_m, **kw)

    def turner_config(self):  # -> plc.config.TurnerConfig
        """The PLC configuration the run uses (``config`` file, else defaults);
        plc.config.ConfigError names the key if the file is bad."""
        from plc.config import load_config

        return load_config(self.config)

    def start_pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_rad) for the plant: ``start`` if given, else the path's start."""
        if self.start is not None:
            return self.start.x_m, self.start.y_m, self.start.yaw_rad
        path = self.target_path(spacing_m=0.05)
        return path.start_pose if path is not None else (0.0, 0.0, 0.0)


def _describe(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        key = ""
        for p in e["loc"]:
            if isinstance(p, int):
                key += f"[{p}]"
            elif not (key.endswith("path") and p in ("circle", "lemniscate")):  # union tag
                key += f".{p}" if key else str(p)
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "missing":
            msg = "missing"
        if e["type"] == "value_error" and _KEYED.match(msg):
            # The validator's message starts with the key it is about.
            lines.append(f"{key}.{msg}" if key else msg)
        else:
            lines.append(f"{key or '(top level)'}: {msg}")
    return "; ".join(lines)


_KEYED = re.compile(r"^[A-Za-z_][\w\[\].]*: ")


def scenario_from_dict(data: dict[str, Any], where: str = "scenario") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{where}: {_describe(err)}") from None


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def _read(path: Path, depth: int = 0) -> dict[str, Any]:
    """A scenario file's data with its ``extends`` chain merged in, paths resolved."""
    try:
        text = path.read_text()
    except OSError as err:
        raise ScenarioError(f"cannot read scenario {path}: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from None
    for key in ("script", "config"):
        value = data.get(key)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            data[key] = str((path.parent / value).resolve())
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ScenarioError(f"{path}: extends: expected a scenario name or file, got {base!r}")
    if depth >= 4:
        raise ScenarioError(f"{path}: extends: more than 4 levels (a loop?)")
    sibling = path.parent / (base if base.endswith(".toml") else f"{base}.toml")
    base_path = sibling if sibling.exists() else resolve(base)
    return _merged(_read(base_path, depth + 1), data)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by file path, or by name from bench/scenarios/ ("circle").

    Relative ``script`` and ``config`` paths are resolved against the file's
    folder; ``extends`` merges the named scenario under this one."""
    path = resolve(name_or_path)
    return scenario_from_dict(_read(path), str(path))


def resolve(name_or_path: str | Path) -> Path:
    """A scenario file: a shipped name first (``circle`` is bench/scenarios/circle.toml
    even beside a folder called circle), else a path to a file."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and "/" not in str(name_or_path):
        packaged = Path(str(resources.files("bench").joinpath("scenarios", f"{p.name}.toml")))
        if packaged.is_file():
            return packaged
        if not p.is_file():
            raise ScenarioError(
                f"no scenario {p.name!r}; shipped scenarios: {', '.join(available())} "
                "(or a scenario file; `turner bench run --list` describes them)"
            )
    if p.is_dir():
        raise ScenarioError(f"{p} is a folder, not a scenario file")
    return p


def describe() -> list[tuple[str, str]]:
    """(name, description) of every shipped scenario."""
    out = []
    for name in available():
        try:
            data = _read(SCENARIO_DIR / f"{name}.toml")
        except ScenarioError:
            continue
        out.append((name, str(data.get("description", "")).strip()))
    return out


def available() -> list[str]:
    """Names of the scenarios shipped in bench/scenarios/ (not the nav scripts)."""
    out = []
    for f in sorted(SCENARIO_DIR.glob("*.toml")):
        try:
            data = _read(f)
        except ScenarioError:
            continue
        if "duration_s" in data and "step" not in data:
            out.append(f.stem)
    return out

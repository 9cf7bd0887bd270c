"""One TOML configuration for the whole PLC process, validated at start.

The sections every process shares (machine, limits, stop, can, opcua, lidar,
route, guard) are the site's (siteconf/config.py); the PLC-only ones are
here, and ``TurnerConfig`` composes both, checking across them.

Every section is a strict pydantic model: an unknown key, a wrong type, a
negative limit or an unsafe combination stops start-up with a message that
names the key (``ConfigError``). ``turner config --defaults`` prints the
documented defaults.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import Field, model_validator

from dbc import cycle_time_s, signal_range
from dbc.contract import DRIVE_COMMAND, GUARD_STATUS, IO_PANEL, MCU_STATUS
from safety.params import E2E, Strict, Supervision, Watchdogs
from siteconf.config import (  # re-exported: the PLC's users see one configuration
    Can,
    ConfigError,
    Guard,
    Lidar,
    OpcUa,
    Route,
    SiteConfig,
    load_with,
    validated,
)

__all__ = [
    "Can",
    "Comm",
    "ConfigError",
    "Guard",
    "Handoff",
    "Lidar",
    "OpcUa",
    "GUARD_KEY",
    "Operator",
    "PANEL_CONFIRMATION_KEY",
    "Route",
    "Runtime",
    "STOCK_CONFIRMATIONS",
    "SiteConfig",
    "TurnerConfig",
    "Uplink",
    "config_from_dict",
    "cross_check",
    "defaults_toml",
    "iter_keys",
    "load_config",
    "startup_warnings",
    "unit_of",
]


# MCU stock reports after the withdrawal that end a clean disable (plc/program.py);
# the bench's clean-disable check measures from the same report.
STOCK_CONFIRMATIONS = 2


# The longest an MCU may take to acknowledge remote: the machine stands at zero
# setpoints meanwhile (no travel to bound it), but a request taken long after the
# operator's act is no longer that act (and 1000 meant as ms is a mistake).
MAX_ACK_TIMEOUT_S = 10.0


class Handoff(Strict):
    ack_timeout_s: float = Field(
        default=1.0,
        gt=0,
        le=MAX_ACK_TIMEOUT_S,
        allow_inf_nan=False,
        description="MCU must acknowledge remote (the machine stands meanwhile)",
    )
    disable_timeout_s: float = Field(
        default=1.0, gt=0, allow_inf_nan=False, description="MCU must report stock after"
    )
    standstill_timeout_s: float = Field(
        default=6.0,
        gt=0,
        allow_inf_nan=False,
        description="after the stop ramp the measured machine (the drum coasting behind "
        "its setpoint) must reach standstill within this; it must keep slowing down, "
        "at the latest every disable_timeout_s",
    )


class Runtime(Strict):
    period_s: float = Field(
        default=0.01, gt=0, le=1.0, allow_inf_nan=False, description="scan cycle period"
    )
    overrun_fault_count: int = Field(
        default=3, ge=1, description="consecutive overruns that latch FAULT"
    )
    switch_interval_s: float = Field(
        default=0.0005, gt=0, le=0.1, allow_inf_nan=False, description="sys.setswitchinterval"
    )
    rt_priority: int = Field(
        default=20,
        ge=0,
        le=99,
        description="SCHED_FIFO priority of the scan thread where the OS permits it "
        "(0: normal; refused: a warning, normal scheduling)",
    )


class Uplink(Strict):
    """The compost data uplink to the plant server (gateway/uplink.py)."""

    enabled: bool = Field(default=False, description="send compost readings to the plant server")
    url: str = Field(default="", description="plant server base URL, https://host:port")
    turner_id: str = Field(default="turner-1", description="this turner's id at the server")
    token_file: str = Field(default="uplink/token", description="file with this turner's token")
    ca_file: str = Field(default="", description="server certificate to trust (empty: system CAs)")
    queue_path: str = Field(default="uplink/queue.sqlite", description="SQLite WAL queue on disk")
    max_queued_readings: int = Field(default=1_000_000, ge=1, description="then refuse new ones")
    batch_max_readings: int = Field(default=500, ge=1, le=5000, description="readings per batch")
    timeout_s: float = Field(default=10.0, gt=0, allow_inf_nan=False, description="per request")
    retry_max_s: float = Field(
        default=30.0, gt=0, allow_inf_nan=False, description="longest wait between retries"
    )

    @model_validator(mode="after")
    def _https(self) -> Uplink:
        if self.enabled and not self.url.startswith("https://"):
            raise ValueError(f"url: {self.url!r} must be an https:// URL when enabled")
        return self


# The configuration key that lets the over-the-wire Arm and ResetFault act alone
# (its old name, require_panel_arm, still reads).
PANEL_CONFIRMATION_KEY = "operator.require_panel_confirmation"
# ... and the one that runs AUTO without the protective field.
GUARD_KEY = "guard.enabled"


class Operator(Strict):
    """The operator's acts: the over-the-wire Arm and ResetFault are the request,
    the release of the panel's reset button (a person at the machine) confirms."""

    require_panel_confirmation: bool = Field(
        default=True,
        description="Arm and ResetFault also need the panel's reset button pressed and "
        "released within panel_confirm_s after the call (false: a warning at start)",
    )
    panel_confirm_s: float = Field(
        default=10.0,
        gt=0,
        le=600,
        allow_inf_nan=False,
        description="time after an Arm or ResetFault call in which the panel must confirm it",
    )

    @model_validator(mode="before")
    @classmethod
    def _old_name(cls, data: Any) -> Any:
        """``require_panel_arm`` is the key's former name (it covered Arm only)."""
        if isinstance(data, dict) and "require_panel_arm" in data:
            data = dict(data)
            old = data.pop("require_panel_arm")
            if data.setdefault("require_panel_confirmation", old) != old:
                raise ValueError(
                    "require_panel_arm: the former name of require_panel_confirmation; "
                    "give one of them"
                )
        return data

    @property
    def require_panel_arm(self) -> bool:
        return self.require_panel_confirmation


class Comm(Strict):
    """The communication process (OPC-UA server, uplink) beside the scan process."""

    process: bool = Field(
        default=True,
        description="run the OPC-UA server and the uplink in a process of their own, "
        "supervised by the scan process (false: threads in the scan process)",
    )
    hang_timeout_s: float = Field(
        default=1.0,
        gt=0,
        le=60,
        allow_inf_nan=False,
        description="no heartbeat from the communication process this long: killed, restarted",
    )
    start_timeout_s: float = Field(
        default=60.0, gt=0, allow_inf_nan=False, description="to listen after a (re)start"
    )
    restart_backoff_max_s: float = Field(
        default=5.0, gt=0, allow_inf_nan=False, description="longest wait between restarts"
    )
    scan_cpu: int = Field(
        default=-1, ge=-1, description="pin the scan process to this CPU (-1: no affinity)"
    )
    rt_priority: int = Field(
        default=0,
        ge=0,
        le=99,
        description="SCHED_FIFO priority of the communication process (0: normal); keep "
        "it below runtime.rt_priority",
    )
    gc_freeze: bool = Field(
        default=True,
        description="gc.freeze() in the scan process after start (no collection walks "
        "the start-up objects)",
    )


class TurnerConfig(SiteConfig):
    """The PLC process's whole configuration: the site's sections and its own."""

    supervision: Supervision = Field(default_factory=Supervision)
    watchdog: Watchdogs = Field(default_factory=Watchdogs)
    e2e: E2E = Field(default_factory=E2E)
    handoff: Handoff = Field(default_factory=Handoff)
    operator: Operator = Field(default_factory=Operator)
    runtime: Runtime = Field(default_factory=Runtime)
    comm: Comm = Field(default_factory=Comm)
    uplink: Uplink = Field(default_factory=Uplink)

    @model_validator(mode="after")
    def _cross_checks(self) -> TurnerConfig:
        problems = cross_check(self)
        if problems:  # every bad key at once: one edit, one restart
            raise ValueError("; ".join(problems))
        return self


def cross_check(cfg: TurnerConfig) -> list[str]:
    """Checks across sections and against the DBC (ranges and cycle times read
    from dbc/, never copied). Each problem names its key."""
    problems: list[str] = []
    lim, stop = cfg.limits, cfg.stop
    # Stop ramps: never slower than normal braking, never harder than the machine can brake.
    for set_name in ("drum_off", "drum_on"):
        ml = getattr(lim, set_name)
        for key in ("track_decel_mps2", "linear_decel_mps2"):
            if stop.decel_mps2 < getattr(ml, key):
                problems.append(
                    f"stop.decel_mps2 ({stop.decel_mps2}) is below limits.{set_name}.{key} "
                    f"({getattr(ml, key)}): a stop ramp would be slower than normal braking"
                )
            if getattr(ml, key) > cfg.machine.max_decel_mps2:
                problems.append(
                    f"limits.{set_name}.{key} ({getattr(ml, key)}) exceeds "
                    f"machine.max_decel_mps2 ({cfg.machine.max_decel_mps2})"
                )
    if stop.decel_mps2 > cfg.machine.max_decel_mps2:
        problems.append(
            f"stop.decel_mps2 ({stop.decel_mps2}) exceeds machine.max_decel_mps2 "
            f"({cfg.machine.max_decel_mps2}): faster than the machine can brake"
        )
    # Limits inside the DBC's signal ranges: a track clamped alone at transmit
    # would lose the curvature.
    lo, hi = signal_range(DRIVE_COMMAND, "LeftTrackSetpoint")
    track = min(-lo, hi)
    off = lim.drum_off
    if off.max_track_speed_mps > track:
        problems.append(
            f"limits.drum_off.max_track_speed_mps ({off.max_track_speed_mps}) exceeds the DBC "
            f"range of PLC_DriveCommand.LeftTrackSetpoint (+-{track})"
        )
    _, drum_hi = signal_range(DRIVE_COMMAND, "DrumSetpoint")
    if lim.max_drum_speed_rps > drum_hi:
        problems.append(
            f"limits.max_drum_speed_rps ({lim.max_drum_speed_rps}) exceeds the DBC range of "
            f"PLC_DriveCommand.DrumSetpoint ({drum_hi})"
        )
    # The measured values must be able to show a runaway beyond limit + band: a
    # signal saturates at its DBC range, so limit + band must stay below it.
    band = cfg.supervision.track_band_mps
    for signal in ("LeftTrackSpeed", "RightTrackSpeed"):
        mlo, mhi = signal_range(MCU_STATUS, signal)
        if off.max_track_speed_mps + band >= min(-mlo, mhi):
            problems.append(
                f"supervision.track_band_mps ({band}): limits.drum_off.max_track_speed_mps + "
                f"band reaches the DBC range of MCU_Status.{signal} (+-{min(-mlo, mhi)}): "
                "a runaway would not be seen"
            )
    drum_band = cfg.supervision.drum_band_rps
    _, dmax = signal_range(MCU_STATUS, "DrumSpeed")
    if lim.max_drum_speed_rps + drum_band >= dmax:
        problems.append(
            f"supervision.drum_band_rps ({drum_band}): limits.max_drum_speed_rps "
            f"({lim.max_drum_speed_rps}) + band reaches the DBC range of MCU_Status.DrumSpeed "
            f"({dmax}): a drum runaway would not be seen"
        )
    problems += _blind_travel_checks(cfg)
    if band <= lim.standstill_mps:
        problems.append(
            f"supervision.track_band_mps ({band}) must exceed limits.standstill_mps "
            f"({lim.standstill_mps})"
        )
    # E2E tolerances must not outlast the freshness timeouts they protect.
    e2e, wd = cfg.e2e, cfg.watchdog
    for message, timeout_key in (
        (MCU_STATUS, "mcu_status_timeout_s"),
        (IO_PANEL, "panel_timeout_s"),
    ):
        cycle = cycle_time_s(message)
        timeout = getattr(wd, timeout_key)
        for key, frames in (
            ("max_counter_delta", e2e.max_counter_delta),
            ("max_consecutive_errors", e2e.max_consecutive_errors),
            ("max_no_new_or_repeated", e2e.max_no_new_or_repeated + 1),
        ):
            if frames * cycle > timeout + 1e-9:
                problems.append(
                    f"e2e.{key} ({getattr(e2e, key)}): {frames} frames of {message} "
                    f"({frames * cycle * 1e3:.0f} ms) outlast watchdog.{timeout_key} ({timeout})"
                )
        if timeout <= cycle:
            problems.append(
                f"watchdog.{timeout_key} ({timeout}) must exceed the {message} cycle ({cycle})"
            )
    problems += _guard_checks(cfg)
    # The scan period below the largest scan step the program accepts.
    if cfg.runtime.period_s >= wd.max_scan_gap_s:
        problems.append(
            f"runtime.period_s ({cfg.runtime.period_s}) must be below watchdog.max_scan_gap_s "
            f"({wd.max_scan_gap_s})"
        )
    return problems


def _blind_travel_checks(cfg: TurnerConfig) -> list[str]:
    """Every timeout bounded by the machine: while one runs the PLC waits for
    evidence (a command, a status, the panel, a scan, a measured speed, the
    MCU's stock, the guard's verdict) and the machine may go on at its top
    speed; then it stops on the stop ramp. That distance must stay within
    limits.max_blind_travel_m (a timeout meant in ms, or 1e6, fails here)."""
    lim, sup = cfg.limits, cfg.supervision
    off = lim.drum_off
    v = max(off.max_linear_mps, off.max_reverse_mps, off.max_track_speed_mps)
    timeouts: list[tuple[str, float, float]] = [
        (f"watchdog.{key}", getattr(cfg.watchdog, key), v)
        for key in ("heartbeat_timeout_s", "mcu_status_timeout_s", "panel_timeout_s")
    ]
    timeouts += [
        ("watchdog.max_scan_gap_s", cfg.watchdog.max_scan_gap_s, v),
        # A track that runs away goes at most its band faster before it is seen.
        ("supervision.track_time_s", sup.track_time_s, v + sup.track_band_mps),
        ("supervision.drum_time_s", sup.drum_time_s, v),
        ("handoff.disable_timeout_s", cfg.handoff.disable_timeout_s, v),
    ]
    if cfg.guard.enabled:
        timeouts += [
            ("guard.timeout_s", cfg.guard.timeout_s, v),
            ("guard.frame_timeout_s", cfg.guard.frame_timeout_s, v),
        ]
    problems = []
    for key, timeout_s, speed_mps in timeouts:
        travel_m = speed_mps * timeout_s + speed_mps**2 / (2 * cfg.stop.decel_mps2)
        if travel_m > lim.max_blind_travel_m:
            problems.append(
                f"{key} ({timeout_s:g}): {speed_mps:g} m/s for it and the stop ramp at "
                f"stop.decel_mps2 travel {travel_m:.2f} m, beyond limits.max_blind_travel_m "
                f"({lim.max_blind_travel_m:g} m)"
            )
    return problems


def _guard_checks(cfg: TurnerConfig) -> list[str]:
    """The guard's timeouts against its frame's cycle, its reaction time against
    the chain it stands for, its speed limit against the limits."""
    problems: list[str] = []
    g, e2e = cfg.guard, cfg.e2e
    if not g.enabled:  # a PLC without a guard node: the keys are unused
        return problems
    cycle = cycle_time_s(GUARD_STATUS)
    if g.timeout_s <= cycle:
        problems.append(
            f"guard.timeout_s ({g.timeout_s}) must exceed the Guard_Status cycle ({cycle})"
        )
    for key, frames in (
        ("max_counter_delta", e2e.max_counter_delta),
        ("max_consecutive_errors", e2e.max_consecutive_errors),
        ("max_no_new_or_repeated", e2e.max_no_new_or_repeated + 1),
    ):
        if frames * cycle > g.timeout_s + 1e-9:
            problems.append(
                f"e2e.{key} ({getattr(e2e, key)}): {frames} frames of Guard_Status "
                f"({frames * cycle * 1e3:.0f} ms) outlast guard.timeout_s ({g.timeout_s})"
            )
    # Worst case: an object appears just after a frame (one period until the
    # next), that frame is judged (at most one period), the verdict waits for
    # its cycle, then a scan and a drive command.
    chain = 2 * g.frame_period_s + cycle + 2 * cfg.runtime.period_s
    if g.reaction_time_s < chain - 1e-9:
        problems.append(
            f"guard.reaction_time_s ({g.reaction_time_s}) is below the detection chain "
            f"({chain:.3f} s: 2 x guard.frame_period_s + Guard_Status cycle + 2 x runtime.period_s)"
        )
    if g.frame_timeout_s < 2 * g.frame_period_s:
        problems.append(
            f"guard.frame_timeout_s ({g.frame_timeout_s}) must be at least two "
            f"guard.frame_period_s ({g.frame_period_s})"
        )
    if g.warning_speed_mps > cfg.limits.drum_off.max_linear_mps:
        problems.append(
            f"guard.warning_speed_mps ({g.warning_speed_mps}) exceeds "
            f"limits.drum_off.max_linear_mps ({cfg.limits.drum_off.max_linear_mps})"
        )
    _, max_len = signal_range(GUARD_STATUS, "FieldLength")
    v = cfg.limits.drum_off.max_linear_mps
    longest = v * g.reaction_time_s + v * v / (2 * cfg.stop.decel_mps2) + g.margin_m
    if max(longest, g.min_length_m) > max_len:
        problems.append(
            f"guard: the protective field at limits.drum_off.max_linear_mps ({longest:.2f} m) "
            f"exceeds the DBC range of Guard_Status.FieldLength ({max_len})"
        )
    return problems


def startup_warnings(cfg: TurnerConfig) -> dict[str, str]:
    """What a site may turn off but must be told about at every start: the
    configuration key -> why (the PLC process logs it and shows it in Status)."""
    warnings: dict[str, str] = {}
    if not cfg.operator.require_panel_confirmation:
        warnings[PANEL_CONFIRMATION_KEY] = (
            "false: Arm and ResetFault over OPC-UA act without a person confirming at the panel"
        )
    if not cfg.guard.enabled:
        warnings[GUARD_KEY] = (
            "false: AUTO is possible without the protective field (no person detection)"
        )
    return warnings


def config_from_dict(data: dict[str, Any]) -> TurnerConfig:
    return validated(TurnerConfig, data)


def load_config(path: str | Path | None) -> TurnerConfig:
    """Load and validate a TOML file; ``None`` gives the defaults."""
    return load_with(path, config_from_dict, TurnerConfig)


# Unit of a key, read from its name's suffix (the project's naming rule).
UNITS: tuple[tuple[str, str], ...] = (
    ("_mps2", "m/s^2"),
    ("_radps2", "rad/s^2"),
    ("_rps2", "rev/s^2"),
    ("_mps", "m/s"),
    ("_radps", "rad/s"),
    ("_rps", "rev/s"),
    ("_deg", "deg"),
    ("_s", "s"),
    ("_m", "m"),
)
UNITS_BY_NAME = {"bitrate": "bit/s"}


def unit_of(key: str) -> str:
    """The key's unit from its suffix; "" for counts, flags, names and paths."""
    if key in UNITS_BY_NAME:
        return UNITS_BY_NAME[key]
    return next((unit for suffix, unit in UNITS if key.endswith(suffix)), "")


def iter_keys(model: Strict | None = None, prefix: str = ""):
    """Every scalar key as (dotted name, field info, default value), in file order."""
    model = TurnerConfig() if model is None else model
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        if isinstance(value, Strict):
            yield from iter_keys(value, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", info, value


def defaults_toml() -> str:
    """The default configuration as a TOML file one can edit: each key with
    its description and unit. Loading it back gives exactly the defaults."""
    out: list[str] = [
        "# turner configuration: every key with its default, description and [unit].",
        "# `turner plc --config FILE` (and every other process) reads it;",
        "# `turner config --check FILE` validates it. Keys left out keep their default.",
        "",
    ]

    def emit(model: Strict, prefix: str) -> None:
        scalars, tables = [], []
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            (tables if isinstance(value, Strict) else scalars).append((name, info, value))
        if scalars:
            doc = (type(model).__doc__ or "").strip().split("\n\n")[0]
            if doc:
                out.extend("# " + line.strip() for line in doc.splitlines())
            out.append(f"[{prefix}]")
            for name, info, value in scalars:
                out.append(f"{name} = {_toml_value(value)}{_comment(name, info.description)}")
            out.append("")
        for name, _info, value in tables:
            emit(value, f"{prefix}.{name}" if prefix else name)

    emit(TurnerConfig(), "")
    return "\n".join(out)


def _comment(name: str, description: str | None) -> str:
    unit = unit_of(name)
    text = description or ""
    if unit and text.startswith(unit + ":"):
        text = text[len(unit) + 1 :].strip()  # the unit is said once, in brackets
    parts = [text] if text else []
    if unit:
        parts.append(f"[{unit}]")
    return "  # " + " ".join(parts) if parts else ""


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)

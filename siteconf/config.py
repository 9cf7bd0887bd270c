"""The site's configuration: the sections every process shares.

The machine's geometry and limits, the stop ramp, the bus, the OPC-UA
endpoint and PKI, the LiDAR's mount, route planning and the protective
field guard are read by the PLC, navigation, the guard, the MCU simulator
and the bench alike; they live here, below all of them. The PLC-only
sections (watchdogs, E2E, runtime, ...) stay in plc/config.py, whose
``TurnerConfig`` extends ``SiteConfig``: one TOML file holds both, with the
same keys as ever.

``load_site_config`` reads that file's site sections (strict: an unknown key
or a bad value in them names the key) and leaves the PLC's sections to the
PLC, which checks them at its start (``turner config --check`` checks all).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, Field, ValidationError, model_validator

from dbc.contract import BITRATE_BPS
from safety.params import Limits, Machine, Stop, Strict
from siteconf.deploy import Deploy, Metrics
from siteconf.record import Record
from siteconf.sensors import Sensors

# The bench site, the default local ENU origin (lat_deg, lon_deg, h_m) of
# navigation and of the MCU simulator's GNSS.
DEFAULT_ORIGIN = (48.2082, 16.3738, 171.0)


class ConfigError(ValueError):
    """A configuration that must not start the machine."""


class Can(Strict):
    interface: str = Field(default="remote", description="python-can interface")
    channel: str = Field(default="ws://127.0.0.1:54701/", description="python-can channel")
    bitrate: int = Field(
        default=BITRATE_BPS, gt=0, description="the bus bit rate (default: the DBC's BusSpeed)"
    )
    log_dir: str = Field(default="runs/can", description="where each run's CAN log goes")


class OpcUa(Strict):
    endpoint: str = Field(
        default="opc.tcp://127.0.0.1:4840", description="the PLC's OPC-UA server listens here"
    )
    pki_dir: str = Field(default="pki", description="certificates and trust list")
    users_file: str = Field(default="pki/users.toml", description="hashed passwords and roles")


class Identification(Strict):
    """What the machine is, for plant software (OPC 40001-1 MachineIdentification
    under Objects/Machines; the software revision is the installed package's)."""

    manufacturer: str = Field(default="turner", min_length=1, description="Manufacturer")
    model: str = Field(default="electric tracked compost turner", min_length=1, description="Model")
    serial_number: str = Field(
        default="0000", min_length=1, description="SerialNumber: the manufacturer's, per machine"
    )
    product_instance_uri: str = Field(
        default="",
        description="ProductInstanceUri, globally unique ('': urn:<manufacturer>:<model>:<serial>)",
    )
    year_of_construction: int = Field(
        default=2026, ge=1900, le=9999, description="YearOfConstruction"
    )


class Lidar(Strict):
    """The mapping LiDAR's mount on the machine (body frame: x forward, y left,
    z up, origin on the ground between the tracks under the drum)."""

    tilt_deg: float = Field(
        default=15.0, ge=-90, le=90, allow_inf_nan=False, description="pitch, + nose down"
    )
    roll_deg: float = Field(
        default=0.0, ge=-90, le=90, allow_inf_nan=False, description="+ left up"
    )
    yaw_deg: float = Field(default=0.0, ge=-180, le=180, allow_inf_nan=False, description="+ left")
    lever_arm_x_m: float = Field(
        default=2.2, allow_inf_nan=False, description="forward of the drum"
    )
    lever_arm_y_m: float = Field(default=0.0, allow_inf_nan=False, description="to the left")
    lever_arm_z_m: float = Field(
        default=3.0, gt=0, allow_inf_nan=False, description="above the ground"
    )


class Route(Strict):
    """What route planning may ask of the machine and how it lines up on a windrow."""

    min_turn_radius_m: float = Field(
        default=4.0, gt=0, allow_inf_nan=False, description="tightest arc (centre of the machine)"
    )
    lead_in_m: float = Field(
        default=6.0, gt=0, allow_inf_nan=False, description="straight, aligned, before a windrow"
    )
    run_out_m: float = Field(
        default=4.0, gt=0, allow_inf_nan=False, description="straight after it: drum ramps down"
    )
    lead_out_m: float = Field(
        default=1.0,
        ge=0,
        allow_inf_nan=False,
        description="of the run-out: the drum stays on this far past the material's end",
    )
    clearance_m: float = Field(
        default=0.3, ge=0, allow_inf_nan=False, description="kept from obstacles and boundary"
    )
    turning_line_min_radius_m: float = Field(
        default=150.0, gt=0, allow_inf_nan=False, description="a turning line may bend no tighter"
    )
    speed_mps: float = Field(
        default=0.8, gt=0, allow_inf_nan=False, description="cruise speed off the windrows"
    )

    @model_validator(mode="after")
    def _lead_out_inside_run_out(self) -> Route:
        # the drum ramps down on the rest of the run-out: the lead-out cannot take all of it
        if self.lead_out_m >= self.run_out_m:
            raise ValueError(
                f"lead_out_m = {self.lead_out_m} must be shorter than "
                f"run_out_m = {self.run_out_m} (the drum ramps down on the rest)"
            )
        return self


class Guard(Strict):
    """The protective field guard (`turner guard`) and how the PLC treats its
    Guard_Status frame: a safety input like a safety scanner's OSSD."""

    enabled: bool = Field(
        default=False,
        description="the PLC needs a valid, fresh Guard_Status to arm and to stay in AUTO",
    )
    timeout_s: float = Field(
        default=0.2, gt=0, allow_inf_nan=False, description="Guard_Status must arrive within this"
    )
    frame_period_s: float = Field(
        default=0.1, gt=0, le=1.0, allow_inf_nan=False, description="the LiDAR's frame period"
    )
    frame_timeout_s: float = Field(
        default=0.5,
        gt=0,
        allow_inf_nan=False,
        description="guard: its latest LiDAR frame captured longer ago than this: FAULT",
    )
    reaction_time_s: float = Field(
        default=0.5,
        gt=0,
        allow_inf_nan=False,
        description="t_react: object appears -> the stop ramp acts (frames, CAN, scan, drives)",
    )
    margin_m: float = Field(
        default=0.5, ge=0, allow_inf_nan=False, description="added to the stopping distance"
    )
    min_length_m: float = Field(
        default=0.8, gt=0, allow_inf_nan=False, description="protective field length at standstill"
    )
    width_margin_m: float = Field(
        default=0.3,
        ge=0,
        allow_inf_nan=False,
        description="each side, beyond machine.outer_width_m",
    )
    warning_time_s: float = Field(
        default=4.0, gt=0, allow_inf_nan=False, description="warning field: this much travel beyond"
    )
    warning_min_m: float = Field(
        default=3.0, gt=0, allow_inf_nan=False, description="warning field at least this long"
    )
    warning_speed_mps: float = Field(
        default=0.3, gt=0, allow_inf_nan=False, description="PLC speed limit while WARNING"
    )
    min_object_height_m: float = Field(
        default=0.2, gt=0, allow_inf_nan=False, description="above the surface: an object"
    )
    min_points: int = Field(default=4, ge=1, description="returns in one cell that make an object")
    memory_s: float = Field(
        default=30.0, gt=0, allow_inf_nan=False, description="an object seen stays known this long"
    )
    lidar_fov_down_deg: float = Field(
        default=-25.0,
        ge=-90,
        lt=0,
        allow_inf_nan=False,
        description="the LiDAR's lowest beam (the VLP-32C's laser 0: -25)",
    )
    min_range_m: float = Field(
        default=0.3,
        ge=0,
        allow_inf_nan=False,
        description="guard: a LiDAR return nearer the sensor than this is its window (dirt, cover)",
    )
    blocked_share: float = Field(
        default=0.1,
        ge=0,
        lt=1,
        allow_inf_nan=False,
        description="guard: more than this share (0..1) of a frame's returns within "
        "min_range_m: the window is blocked, FAULT",
    )
    clock_tolerance_s: float = Field(
        default=0.05,
        ge=0,
        allow_inf_nan=False,
        description="guard: a LiDAR frame stamped more than this in the future is a bad frame",
    )


class SiteConfig(Strict):
    """The sections every process reads."""

    machine: Machine = Field(default_factory=Machine)
    limits: Limits = Field(default_factory=Limits)
    stop: Stop = Field(default_factory=Stop)
    can: Can = Field(default_factory=Can)
    opcua: OpcUa = Field(default_factory=OpcUa)
    lidar: Lidar = Field(default_factory=Lidar)
    sensors: Sensors = Field(default_factory=Sensors)  # the wire (siteconf/sensors.py)
    route: Route = Field(default_factory=Route)
    guard: Guard = Field(default_factory=Guard)
    identification: Identification = Field(default_factory=Identification)
    deploy: Deploy = Field(default_factory=Deploy)  # systemd units (siteconf/deploy.py)
    metrics: Metrics = Field(default_factory=Metrics)  # the Prometheus endpoints
    record: Record = Field(default_factory=Record)  # MCAP recordings (siteconf/record.py)


def describe(err: ValidationError) -> str:
    """pydantic's errors as one line, each naming its dotted key."""
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{key}: {msg}" if key else msg)  # cross-checks name their keys
    return "; ".join(lines)


def read_toml(path: str | Path) -> dict[str, Any]:
    """The file's tables; ConfigError if it cannot be read or is not TOML."""
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise ConfigError(f"cannot read configuration {path}: {err.strerror}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


Config = TypeVar("Config", bound=BaseModel)


def validated(model: type[Config], data: dict[str, Any]) -> Config:
    """``data`` checked as ``model``; a ConfigError naming the key otherwise."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"invalid configuration: {describe(err)}") from None


def load_with(
    path: str | Path | None, from_dict: Callable[[dict[str, Any]], Config], model: type[Config]
) -> Config:
    """A TOML file read through ``from_dict``, its errors prefixed with the path;
    ``None`` gives ``model``'s defaults."""
    if path is None:
        return model()
    data = read_toml(path)
    try:
        return from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def site_config_from_dict(data: dict[str, Any]) -> SiteConfig:
    """The site sections of a whole configuration; the PLC's are left to it."""
    return validated(SiteConfig, {k: v for k, v in data.items() if k in SiteConfig.model_fields})


def load_site_config(path: str | Path | None) -> SiteConfig:
    """Load the site sections of a TOML file; ``None`` gives the defaults."""
    return load_with(path, site_config_from_dict, SiteConfig)

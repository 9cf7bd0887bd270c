"""A scenario's ``[sensors]`` table: which world the bench simulates around the machine.

``model = "realistic"`` (the default) is every error a compost yard makes:
sim/gnss_errors.py's correlated RTK error with fix changes, multipath
from the ``reflectors`` and the mast's vibration; the IMU's attitude error
and drum vibration; sim/terrain.py's sloping, bumpy ground with soft
patches; slip that grows with the drum's load. ``model = "ideal"`` is the
textbook bench: the same sigmas as white noise, flat ground, no vibration,
no fix changes, no multipath, the slip constant (the scenario's ``[plant]``
only). Sub-tables override the defaults (which come from sensing/sensor_specs.py):

    [sensors]
    model = "realistic"
    seed = 3
    [sensors.gnss]            # sim.gnss_errors.GnssErrorParams fields, and baseline_km
    baseline_km = 2.0
    rtk_loss_rate_per_s = 0.005
    reflectors = [{x0_m = -10, y0_m = 14, x1_m = 10, y1_m = 14, height_m = 6}]
    [sensors.terrain]         # sim.terrain.TerrainParams fields
    slope_east = 0.015
    [sensors.imu]             # sim.sensors.ImuSimParams fields
    [sensors.mounting]        # where the antennas are (navigation reads this too)
    antenna_lever_m = [0.0, 1.5, 2.4]
    heading_offset_deg = -90
    [sensors.slip]
    drum_slip = 0.02          # extra slip of each track with the drum at its nominal speed

Unknown keys and bad values are refused naming the key (``ValueError``).
The runner writes the resolved table as ``sensors.toml`` in the run folder:
the MCU simulator reads all of it (``--sensor-model``), navigation only
``[mounting]`` (``turner nav --sensors``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from sensing.sensor_specs import (
    ANTENNA_LEVER_M,
    DEFAULT_BASELINE_KM,
    HEADING_OFFSET_RAD,
    rtk_budget,
)
from sim.gnss_errors import GnssErrorParams, Reflector
from sim.sensors import GnssSimParams, ImuSimParams
from sim.terrain import Flat, Ground, Terrain, TerrainParams

MODELS = ("realistic", "ideal")

# The realistic yard's ground when a scenario says nothing: a yard that drains
# (1.5 % and 1 %), 2 cm bumps over 2 m, soft patches adding up to ~1 % slip.
DEFAULT_TERRAIN = {
    "slope_east": 0.015,
    "slope_north": -0.01,
    "bump_rms_m": 0.02,
    "bump_length_m": 2.0,
    "soil_slip_rms": 0.008,
    "soil_length_m": 6.0,
}
DEFAULT_DRUM_SLIP = 0.02


def _fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _build(cls: type, where: str, values: dict[str, Any]):
    unknown = sorted(set(values) - _fields(cls))
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key")
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from None


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """The resolved ``[sensors]`` table (see the module docstring)."""

    model: Literal["realistic", "ideal"] = "realistic"
    seed: int = 0
    gnss: dict[str, Any] = dataclasses.field(default_factory=dict)
    terrain: dict[str, Any] = dataclasses.field(default_factory=dict)
    imu: dict[str, Any] = dataclasses.field(default_factory=dict)
    mounting: dict[str, Any] = dataclasses.field(default_factory=dict)
    slip: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(
                f"sensors.model: expected one of {', '.join(MODELS)}, got {self.model!r}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"sensors.seed: expected an integer, got {self.seed!r}")
        # Validate every part now, so a bad file stops the run before anything starts.
        self.gnss_error_params()
        self.ground()
        self.imu_params()
        self.antenna()
        self.drum_slip()

    # -- the parts --------------------------------------------------------------------
    def gnss_error_params(self) -> GnssErrorParams:
        values = dict(self.gnss)
        baseline = values.pop("baseline_km", DEFAULT_BASELINE_KM)
        if isinstance(baseline, bool) or not isinstance(baseline, int | float):
            raise ValueError(f"sensors.gnss.baseline_km: expected a number, got {baseline!r}")
        try:
            h, v = rtk_budget(float(baseline)), rtk_budget(float(baseline), vertical=True)
        except ValueError as err:
            raise ValueError(f"sensors.gnss.baseline_km: {err}") from None
        budget = {
            "white_m": h.white_m,
            "short_m": h.short_m,
            "long_m": h.long_m,
            "vertical_white_m": v.white_m,
            "vertical_short_m": v.short_m,
            "vertical_long_m": v.long_m,
        }
        reflectors = values.pop("reflectors", [])
        if not isinstance(reflectors, list):
            raise ValueError("sensors.gnss.reflectors: expected a list of tables")
        walls = tuple(
            _build(Reflector, f"sensors.gnss.reflectors[{i}]", dict(r))
            for i, r in enumerate(reflectors)
        )
        outages = values.pop("outages", [])
        try:
            outages_t = tuple((float(a), float(b)) for a, b in outages)
        except (TypeError, ValueError):
            raise ValueError("sensors.gnss.outages: expected [[t0_s, t1_s], ...]") from None
        params = _build(
            GnssErrorParams,
            "sensors.gnss",
            {**budget, **values, "reflectors": walls, "outages": outages_t},
        )
        return params.ideal() if self.model == "ideal" else params

    def ground(self) -> Ground:
        if self.model == "ideal":
            _build(TerrainParams, "sensors.terrain", dict(self.terrain))  # still checked
            return Flat()
        values = {**DEFAULT_TERRAIN, "seed": self.seed, **self.terrain}
        return Terrain(_build(TerrainParams, "sensors.terrain", values))

    def imu_params(self) -> ImuSimParams:
        params = _build(ImuSimParams, "sensors.imu", dict(self.imu))
        return params.ideal() if self.model == "ideal" else params

    def antenna(self) -> tuple[tuple[float, float, float], float]:
        """(lever arm fwd, left, up in m; heading offset in rad)."""
        m = dict(self.mounting)
        unknown = sorted(set(m) - {"antenna_lever_m", "heading_offset_deg"})
        if unknown:
            raise ValueError(f"sensors.mounting.{unknown[0]}: unknown key")
        lever = m.get("antenna_lever_m", list(ANTENNA_LEVER_M))
        offset = m.get("heading_offset_deg", math.degrees(HEADING_OFFSET_RAD))
        ok = isinstance(lever, list | tuple) and len(lever) == 3
        if not ok or not all(isinstance(v, int | float) and math.isfinite(v) for v in lever):
            raise ValueError("sensors.mounting.antenna_lever_m: expected [fwd, left, up] in m")
        if lever[2] < 0:
            raise ValueError("sensors.mounting.antenna_lever_m: up must be >= 0")
        if not (isinstance(offset, int | float) and math.isfinite(offset)):
            raise ValueError("sensors.mounting.heading_offset_deg: expected a number")
        return (float(lever[0]), float(lever[1]), float(lever[2])), math.radians(offset)

    def gnss_sim_params(self, **kw: Any) -> GnssSimParams:
        (a, b, h), offset = self.antenna()
        return GnssSimParams(
            antenna_offset_m=(a, b),
            antenna_height_m=h,
            heading_offset_rad=offset,
            errors=self.gnss_error_params(),
            **kw,
        )

    def drum_slip(self) -> float:
        s = dict(self.slip)
        unknown = sorted(set(s) - {"drum_slip"})
        if unknown:
            raise ValueError(f"sensors.slip.{unknown[0]}: unknown key")
        value = s.get("drum_slip", DEFAULT_DRUM_SLIP)
        if not (isinstance(value, int | float) and 0.0 <= value < 0.3):
            raise ValueError(f"sensors.slip.drum_slip: expected 0 <= value < 0.3, got {value!r}")
        return 0.0 if self.model == "ideal" else float(value)

    # -- files ----------------------------------------------------------------------------
    def as_table(self) -> dict[str, Any]:
        """The table as TOML data (what ``from_table`` reads back)."""
        out: dict[str, Any] = {"model": self.model, "seed": self.seed}
        for key in ("gnss", "terrain", "imu", "mounting", "slip"):
            value = getattr(self, key)
            if value:
                out[key] = value
        lever, offset = self.antenna()
        out["mounting"] = {
            "antenna_lever_m": list(lever),
            "heading_offset_deg": math.degrees(offset),
        }
        return out


def from_table(table: dict[str, Any] | None) -> SensorModel:
    """A ``[sensors]`` table (None: the realistic defaults)."""
    table = dict(table or {})
    unknown = sorted(set(table) - _fields(SensorModel))
    if unknown:
        raise ValueError(f"sensors.{unknown[0]}: unknown key")
    for key in ("gnss", "terrain", "imu", "mounting", "slip"):
        if key in table and not isinstance(table[key], dict):
            raise ValueError(f"sensors.{key}: expected a table")
    return SensorModel(**table)


def load(path: str | Path) -> SensorModel:
    """A sensors file (``[sensors]`` at the top or the table itself)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as err:
        raise ValueError(f"cannot read {path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from None
    return from_table(data.get("sensors", data))

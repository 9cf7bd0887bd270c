"""The plant's rules: when a windrow is turned, what proves its hygienisation, when
to raise an alert. The plant server's own configuration (``turner server
--plant-config FILE``, TOML), because these are the plant's regulation and
practice, not the machine's: one file for the server, a section per plant
where a plant differs.

::

    [turning]                      # defaults for every plant
    max_core_temperature_c = 70.0  # hotter: turn to release heat
    max_co2_ppm = 20000.0          # more: the pile needs air
    ch4_present_pct_vol = 0.5      # CH4 at or above: anaerobic, turn
    max_days_since_turning = 10    # never longer than this, whatever the phase
    trigger_window_days = 2        # data triggers read the last days before the night
    min_coverage = 0.8             # a pass covering less is recorded, not a turning
    [[turning.phase]]              # the paper's schedule (days since set-up)
    name = "main rotting"
    from_day = 0
    to_day = 14
    interval_days = 2
    ...
    [hygienisation]
    thresholds_c = [40.0, 55.0, 60.0, 65.0]
    max_gap_h = 3.0                # longer without a reading breaks a stretch
    tolerated_dip_h = 0.0          # hours below a threshold a stretch survives
    [[hygienisation.rule]]
    min_temperature_c = 55.0
    min_days = 14.0
    [alerts]
    overheat_c = 75.0
    ch4_pct_vol = 3.0
    probe_silent_h = 36.0
    webhook_url = ""
    [plants.plantA.turning]        # one plant's differences, same keys
    max_co2_ppm = 25000.0

A wrong key or value stops the server naming it (``PlantConfigError``).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator


class PlantConfigError(ValueError):
    """A plant configuration that cannot be used (the message names the key)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Phase(_Strict):
    """Turn every ``interval_days`` while the windrow's age is in [from_day, to_day)."""

    name: str
    from_day: int = Field(ge=0)
    to_day: int | None = Field(default=None, gt=0)
    interval_days: int = Field(ge=1)


PAPER_PHASES = (
    Phase(name="main rotting", from_day=0, to_day=14, interval_days=2),
    Phase(name="main rotting", from_day=14, to_day=21, interval_days=3),
    Phase(name="main rotting", from_day=21, to_day=35, interval_days=7),
    Phase(name="curing", from_day=35, to_day=None, interval_days=14),
)


class TurningRules(_Strict):
    phase: tuple[Phase, ...] = PAPER_PHASES
    max_core_temperature_c: float = Field(default=70.0, gt=0, le=120)
    max_co2_ppm: float = Field(default=20_000.0, gt=0)
    ch4_present_pct_vol: float = Field(default=0.5, gt=0, le=100)
    max_days_since_turning: int = Field(default=10, ge=1)
    trigger_window_days: int = Field(default=2, ge=1, le=14)
    min_coverage: float = Field(default=0.8, ge=0, le=1)

    @model_validator(mode="after")
    def _phases_cover_every_age(self) -> TurningRules:
        phases = sorted(self.phase, key=lambda p: p.from_day)
        if not phases or phases[0].from_day != 0:
            raise ValueError("phase: the first phase must start at from_day = 0")
        for a, b in zip(phases, phases[1:], strict=False):
            if a.to_day != b.from_day:
                raise ValueError(
                    f"phase: {a.name!r} ends at day {a.to_day} but the next starts at {b.from_day}"
                )
        if phases[-1].to_day is not None:
            raise ValueError("phase: the last phase must be open-ended (no to_day)")
        return self


class HygienisationRule(_Strict):
    min_temperature_c: float = Field(gt=0, le=120)
    min_days: float = Field(gt=0)

    @property
    def label(self) -> str:
        return f">= {self.min_temperature_c:g} °C over {self.min_days:g} days"


class Hygienisation(_Strict):
    rule: tuple[HygienisationRule, ...] = Field(
        default=(
            HygienisationRule(min_temperature_c=55.0, min_days=14.0),
            HygienisationRule(min_temperature_c=65.0, min_days=7.0),
        ),
        min_length=1,
    )
    thresholds_c: tuple[float, ...] = (40.0, 55.0, 60.0, 65.0)
    max_gap_h: float = Field(default=3.0, ge=1.0)
    tolerated_dip_h: float = Field(default=0.0, ge=0.0)


class Alerts(_Strict):
    overheat_c: float = Field(default=75.0, gt=0, le=120)
    ch4_pct_vol: float = Field(default=3.0, gt=0, le=100)
    probe_silent_h: float = Field(default=36.0, gt=0)
    webhook_url: str = ""

    @model_validator(mode="after")
    def _webhook(self) -> Alerts:
        if self.webhook_url and not self.webhook_url.startswith(("http://", "https://")):
            raise ValueError("webhook_url: must be an http:// or https:// URL")
        return self


class PlantRules(_Strict):
    turning: TurningRules = TurningRules()
    hygienisation: Hygienisation = Hygienisation()
    alerts: Alerts = Alerts()


class PlantConfig:
    """The server's rules: the defaults and each plant's differences."""

    def __init__(self, default: PlantRules, plants: dict[str, PlantRules]) -> None:
        self.default = default
        self.plants = plants

    def rules(self, plant_id: str) -> PlantRules:
        return self.plants.get(plant_id, self.default)


def _describe(err: ValidationError, where: str) -> str:
    e = err.errors()[0]
    loc = ".".join(str(p) for p in e["loc"])
    key = ".".join(k for k in (where, loc) if k) or "(top level)"
    return f"{key}: {e['msg']}"


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def config_from_dict(doc: dict[str, Any], source: str = "plant config") -> PlantConfig:
    doc = dict(doc)
    plants_doc = doc.pop("plants", {}) or {}
    try:
        default = PlantRules.model_validate(doc)
    except ValidationError as err:
        raise PlantConfigError(f"{source}: {_describe(err, '')}") from None
    if not isinstance(plants_doc, dict):
        raise PlantConfigError(f"{source}: plants: a table of plant sections")
    plants = {}
    for plant_id, over in plants_doc.items():
        try:
            plants[plant_id] = PlantRules.model_validate(_merge(doc, over))
        except ValidationError as err:
            raise PlantConfigError(f"{source}: {_describe(err, f'plants.{plant_id}')}") from None
    return PlantConfig(default, plants)


def load_plant_config(path: str | Path | None) -> PlantConfig:
    """The rules from a TOML file, or the defaults (the paper's schedule) without one."""
    if path is None:
        return PlantConfig(PlantRules(), {})
    try:
        doc = tomllib.loads(Path(path).read_text())
    except OSError as err:
        raise PlantConfigError(f"--plant-config: {path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise PlantConfigError(f"--plant-config: {path}: {err}") from None
    return config_from_dict(doc, str(path))

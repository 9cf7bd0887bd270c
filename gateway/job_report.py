"""The night's job report: one contract from the turner to the plant server.

When a night's job ends, the turner reports what it turned: per windrow the
pass's start and end (UTC) and its coverage (the share of the windrow's base
the drum went over). The PLC's uplink keeps the report on disk and sends it
(gateway/uplink.py, ``POST /api/jobs``) with the turner's token; the plant
server (server/) validates the same model, records each turning once (the
job id makes a report sent twice land once) and the next night's plan knows
it. Everyone imports this module; nobody copies a field name.
"""

from __future__ import annotations

import datetime as dt

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from gateway.compost_record import BATCH_ID_PATTERN, READING_ID_PATTERN

MAX_WINDROWS_PER_JOB = 500
JOBS_PATH = "/api/jobs"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _utc(v: dt.datetime) -> dt.datetime:
    if v.tzinfo is None:
        raise ValueError("needs a time zone (UTC)")
    return v.astimezone(dt.UTC)


class TurnedWindrow(_Strict):
    """One pass of the drum through a windrow."""

    windrow_id: str = Field(min_length=1, max_length=64)
    start_utc: dt.datetime
    end_utc: dt.datetime
    coverage: float = Field(ge=0.0, le=1.0, description="share of the base turned")

    _start = field_validator("start_utc")(classmethod(lambda cls, v: _utc(v)))
    _end = field_validator("end_utc")(classmethod(lambda cls, v: _utc(v)))

    @model_validator(mode="after")
    def _order(self) -> TurnedWindrow:
        if self.end_utc < self.start_utc:
            raise ValueError("end_utc before start_utc")
        return self


class SkippedWindrow(_Strict):
    """A windrow of the plan the job did not turn, and why (operator's words)."""

    windrow_id: str = Field(min_length=1, max_length=64)
    reason: str = Field(max_length=200)


class JobReport(_Strict):
    turner_id: str = Field(pattern=READING_ID_PATTERN)
    job_id: str = Field(pattern=BATCH_ID_PATTERN)
    plan_day: dt.date = Field(description="the date whose night's plan the job carried out")
    started_utc: dt.datetime
    finished_utc: dt.datetime
    turned: list[TurnedWindrow] = Field(default_factory=list, max_length=MAX_WINDROWS_PER_JOB)
    skipped: list[SkippedWindrow] = Field(default_factory=list, max_length=MAX_WINDROWS_PER_JOB)

    _started = field_validator("started_utc")(classmethod(lambda cls, v: _utc(v)))
    _finished = field_validator("finished_utc")(classmethod(lambda cls, v: _utc(v)))

    def to_json_dict(self) -> dict:
        return self.model_dump(mode="json")

"""The plant's alerts on a date: pure logic, no I/O.

- ``overheating``: a windrow's daily maximum core temperature above
  ``[alerts] overheat_c`` (hotter than the turning trigger: the pile may
  self-ignite or kill its microbes).
- ``ch4``: a daily maximum CH4 at or above ``[alerts] ch4_pct_vol``
  (anaerobic).
- ``not_turned``: a windrow the previous night's plan had due and no
  counting turning after that plan.
- ``probe_silent``: an active windrow without a measurement for longer than
  ``[alerts] probe_silent_h`` (the probe or its link stopped).

Each alert has a key (kind, windrow, day) so that the webhook sends it once.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass

from server.plant_config import Alerts, TurningRules
from server.turning_rules import DayStats, NightPlan, Turning, WindrowLife, night_start

KINDS = ("overheating", "ch4", "not_turned", "probe_silent")


@dataclass(frozen=True)
class Alert:
    kind: str
    windrow_id: str
    day: dt.date
    text: str

    @property
    def key(self) -> str:
        return f"{self.kind}:{self.windrow_id}:{self.day.isoformat()}"

    def to_json(self) -> dict[str, str]:
        return {
            "kind": self.kind,
            "windrow_id": self.windrow_id,
            "day": self.day.isoformat(),
            "text": self.text,
            "key": self.key,
        }


def alerts_on(
    day: dt.date,
    windrows: Sequence[WindrowLife],
    stats: Sequence[DayStats],
    previous_plan: NightPlan | None,
    turnings: Sequence[Turning],
    last_reading_utc: dict[str, dt.datetime],
    cfg: Alerts,
    rules: TurningRules,
    now_utc: dt.datetime | None = None,
) -> list[Alert]:
    """The alerts of ``day`` (data of that day; silence measured at ``now_utc``,
    by default the end of the day)."""
    now = now_utc or night_start(day)
    out: list[Alert] = []
    active = {w.windrow_id: w for w in windrows if w.active_on(day)}
    for s in stats:
        if s.day != day or s.windrow_id not in active or s.n <= 0:
            continue
        if s.temperature_max_c > cfg.overheat_c:
            out.append(
                Alert(
                    "overheating",
                    s.windrow_id,
                    day,
                    f"core temperature {s.temperature_max_c:.1f} °C > {cfg.overheat_c:g} °C",
                )
            )
        if s.ch4_max_pct_vol >= cfg.ch4_pct_vol:
            out.append(
                Alert(
                    "ch4",
                    s.windrow_id,
                    day,
                    f"CH4 {s.ch4_max_pct_vol:.2f} %vol >= {cfg.ch4_pct_vol:g} %vol: anaerobic",
                )
            )
    if previous_plan is not None:
        since = night_start(previous_plan.day) - dt.timedelta(hours=12)
        for d in previous_plan.due:
            turned = any(
                t.windrow_id == d.windrow_id
                and t.time_utc >= since
                and t.coverage >= rules.min_coverage
                for t in turnings
            )
            if not turned and d.windrow_id in active:
                why = ", ".join(r.rule for r in d.reasons)
                out.append(
                    Alert(
                        "not_turned",
                        d.windrow_id,
                        day,
                        f"due on the night of {previous_plan.day} ({why}) and not turned",
                    )
                )
    for wid, life in sorted(active.items()):
        last = last_reading_utc.get(wid)
        ref = last or dt.datetime.combine(life.set_up_day, dt.time(), tzinfo=dt.UTC)
        silent_h = (now - ref).total_seconds() / 3600.0
        if silent_h > cfg.probe_silent_h:
            what = "no measurement since " + (last.isoformat() if last else "set-up")
            out.append(Alert("probe_silent", wid, day, f"{what} ({silent_h:.0f} h)"))
    return sorted(out, key=lambda a: (a.windrow_id, KINDS.index(a.kind)))

"""`turner bench planner --out DIR`: a season of the plant's turning planner, closed loop.

A real `turner server` (HTTPS, SQLite) with the plant's rules; 8 windrows set
up twelve days apart, each broken up at 130 days or at the season's end.
Every simulated day:

1. the probe's daytime readings of each active windrow reach the server as
   zstd batches on ``/api/ingest`` with the turner's token (values from the
   compost bench's windrow model, sim/compost_probe.py: they answer the
   turnings: temperature dips, CO2 builds up between them);
2. the night's plan is read from ``/api/plan`` with a plant viewer's token:
   the due windrows, the rule of each, the order;
3. the turner turns the due windrows in that order and reports the job on
   ``/api/jobs`` (the shape the PLC's uplink sends, gateway/job_report.py);
   the next day's plan knows it.

Scripted on the way: an overheating windrow (W3 +16 degC from day 6 to day 9
of its life), a night the turner breaks down (day 40: nothing turned), a
windrow whose probe stays silent for four days (W6) and a pass with too
little coverage (W2 on one night). At the end each windrow's hygienisation
record (``/api/windrows/{id}/report``) and the batch records.

Written to DIR: ``plan.csv`` (every windrow and day: age, phase, due, the
rules, turned, the days since the last turning, the phase's interval),
``turnings.csv`` (every turning the job reports recorded), ``alerts.csv``,
``verdicts.json``, ``summary.json``, ``summary.md`` and ``season.png``.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
import ssl
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import zstandard

from bench.procs import spawn
from gateway.compost_record import Batch, CompostReading
from gateway.job_report import JOBS_PATH, JobReport, TurnedWindrow
from sim.compost_probe import CompostModel, ProbeSite

PLANT = "plant-1"
SEASON_START = dt.date(2026, 4, 1)
SET_UP_EVERY_DAYS = 12
BREAK_UP_AGE_DAYS = 130
SAMPLES_PER_DAY = 22  # the windrow's probe position: one sample an hour, 00:20 .. 21:20
NIGHT_START = dt.time(22, 0)  # the night's job starts (after the day's last sample)
PLANT_RULES = """\
# The season's plant: the paper's phase schedule (the defaults) and these triggers.
[turning]
max_core_temperature_c = 70.0
max_co2_ppm = 20000.0
ch4_present_pct_vol = 3.0
max_days_since_turning = 10
[alerts]
overheat_c = 75.0
ch4_pct_vol = 5.0
probe_silent_h = 48.0
"""
OVERHEAT = ("W3", range(6, 10), 16.0)  # windrow, ages, degC added
BREAKDOWN_DAY = 40
SILENT = ("W6", range(20, 24))  # windrow, ages without readings
PARTIAL = ("W2", 16, 0.4)  # windrow, age, coverage of that night's pass
# Richer material runs hotter: the even windrows get kitchen waste, +6 degC on the
# bench's windrow model (which alone peaks near 62 degC in the core).
RICH_BOOST_C = 6.0


def _say(msg: str) -> None:
    print(f"bench planner: {msg}", flush=True)


def _cli(db: str, *args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "turner", "server", "--database", db, *args],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return out.stdout.strip().splitlines()[-1]


def _geo(n: int) -> dict[str, Any]:
    return {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[0, 8 * k], [50, 8 * k]]},
                "properties": {"id": f"W{k + 1}", "base_width_m": 2.8},
            }
            for k in range(n)
        ],
    }


def run_planner_season(
    out: Path, days: int = 150, n_windrows: int = 8, seed: int = 3, work: Path | None = None
) -> dict:
    """The season; the small artefacts go to ``out``, the database, the server's
    TLS key and log to ``work`` (a temporary folder unless given)."""
    out.mkdir(parents=True, exist_ok=True)
    tmp = None
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="turner-planner-")
        work = Path(tmp.name)
    try:
        return _run(out, work, days, n_windrows, seed)
    finally:
        if tmp is not None:
            tmp.cleanup()


def _run(out: Path, work: Path, days: int, n_windrows: int, seed: int) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    db = f"sqlite:///{(work / 'plant.sqlite').resolve()}"
    (out / "plant.toml").write_text(PLANT_RULES)
    (out / "windrows.geojson").write_text(json.dumps(_geo(n_windrows)))
    turner_token = _cli(db, "--add-turner", "t1", "--plant", PLANT)
    viewer = _cli(db, "--add-user", "planner-bench", "--role", "operator", "--plant", PLANT)
    args = ["server", "--database", db, "--port", "0", "--tls-dir", str(work / "server-tls")]
    args += ["--plant-config", str(out / "plant.toml")]
    args += ["--windrows", str(out / "windrows.geojson"), "--plant", PLANT]
    proc = spawn(args, work / "server.log", name="server")
    t_wall = time.monotonic()
    try:
        url = proc.wait_for_line(r"READY url=(https://\S+)", 120).group(1).rstrip("/")
        ca = ssl.create_default_context(cafile=work / "server-tls" / "cert.pem")
        with httpx.Client(base_url=url, verify=ca, timeout=60) as http:
            result = _season(http, turner_token, viewer, days, n_windrows, seed, out)
    finally:
        proc.terminate()
    result["summary"]["wall_s"] = round(time.monotonic() - t_wall, 1)
    (out / "summary.json").write_text(json.dumps(result["summary"], indent=2))
    _write_md(out, result)
    _plot(out, result)
    return result["summary"]


def _season(
    http: httpx.Client,
    turner_token: str,
    user_token: str,
    days: int,
    n_windrows: int,
    seed: int,
    out: Path,
) -> dict[str, Any]:
    turner_h = {"Authorization": f"Bearer {turner_token}"}
    user_h = {"Authorization": f"Bearer {user_token}"}
    model = CompostModel(seed)
    rng = np.random.default_rng(seed)
    wids = [f"W{k + 1}" for k in range(n_windrows)]
    set_up = {w: SET_UP_EVERY_DAYS * k for k, w in enumerate(wids)}
    broken = {w: set_up[w] + BREAK_UP_AGE_DAYS for w in wids}
    rich = {w: k % 2 == 1 for k, w in enumerate(wids)}
    for w in wids:
        life = {
            "windrow_id": w,
            "set_up_day": (SEASON_START + dt.timedelta(days=set_up[w])).isoformat(),
            "batch_id": f"B{2026}-{1 + set_up[w] // 30:02d}",
            "material": "green and kitchen waste" if rich[w] else "green waste",
        }
        if broken[w] < days:
            life["broken_up_day"] = (SEASON_START + dt.timedelta(days=broken[w])).isoformat()
        r = http.post("/api/lifecycle", json=life, headers=user_h)
        r.raise_for_status()
    last_turn: dict[str, float] = {}  # windrow -> season day (float) of its last turning
    plan_rows, turning_rows, alert_rows = [], [], []
    n_readings = 0
    t0 = time.monotonic()
    for d in range(days):
        date = SEASON_START + dt.timedelta(days=d)
        active = [w for w in wids if set_up[w] <= d < broken[w]]
        # 1. the day's readings
        readings = []
        for w in active:
            age = d - set_up[w]
            if w == SILENT[0] and age in SILENT[1]:
                continue
            for j in range(SAMPLES_PER_DAY):
                hour, minute = j, 20
                frac = (hour + minute / 60) / 24
                since = d + frac - last_turn.get(w, set_up[w])
                lateral = float(rng.uniform(0.0, 0.4))
                co2, ch4, temp = model.sample(ProbeSite(age + frac, since, lateral))
                if rich[w]:
                    temp += RICH_BOOST_C
                if w == OVERHEAT[0] and age in OVERHEAT[1]:
                    temp += OVERHEAT[2]
                t = dt.datetime.combine(date, dt.time(hour, minute), tzinfo=dt.UTC)
                k = wids.index(w)
                readings.append(
                    CompostReading(
                        reading_id=f"{w}-{d:03d}-{j:02d}",
                        time_utc=t,
                        x_m=5.0 + 40.0 * j / SAMPLES_PER_DAY,
                        y_m=8.0 * k + lateral,
                        yaw_rad=0.0,
                        pose_cov=(1e-4, 0.0, 0.0, 1e-4, 0.0, 1e-5),
                        windrow_id=w,
                        drum_on=False,
                        quality="ok",
                        co2_ppm=min(co2, 1e6),
                        ch4_pct_vol=min(ch4, 100.0),
                        core_temperature_c=temp,
                    )
                )
        if readings:
            batch = Batch(
                turner_id="t1",
                batch_id=f"day-{d:03d}",
                created_utc=dt.datetime.now(dt.UTC),
                readings=readings,
            )
            body = zstandard.ZstdCompressor().compress(batch.model_dump_json().encode())
            r = http.post(
                "/api/ingest", content=body, headers={**turner_h, "Content-Encoding": "zstd"}
            )
            r.raise_for_status()
            n_readings += len(readings)
        # 2. the night's plan
        plan = http.get(f"/api/plan?date={date}", headers=user_h).json()
        alerts = http.get(f"/api/alerts?date={date}", headers=user_h).json()["alerts"]
        for a in alerts:
            alert_rows.append({"season_day": d, **a})
        due = {x["windrow_id"]: x for x in plan["due"]}
        order = [o["windrow_id"] for o in plan["order"]]
        # 3. the night's job and its report
        before_tonight = {w: math.floor(v - 0.5) for w, v in last_turn.items()}
        turned = []
        night = dt.datetime.combine(date, NIGHT_START, tzinfo=dt.UTC)
        if d != BREAKDOWN_DAY and order:
            clock = night
            for w in order:
                coverage = 0.97
                if w == PARTIAL[0] and d - set_up[w] == PARTIAL[1]:
                    coverage = PARTIAL[2]
                turned.append(
                    TurnedWindrow(
                        windrow_id=w,
                        start_utc=clock,
                        end_utc=clock + dt.timedelta(minutes=12),
                        coverage=coverage,
                    )
                )
                clock += dt.timedelta(minutes=20)
            report = JobReport(
                turner_id="t1",
                job_id=f"job-{date}-{uuid.uuid4().hex[:6]}",
                plan_day=date,
                started_utc=night,
                finished_utc=clock,
                turned=turned,
            )
            r = http.post(JOBS_PATH, json=report.to_json_dict(), headers=turner_h)
            r.raise_for_status()
            for t in turned:
                turning_rows.append(
                    {
                        "day": d,
                        "date": date.isoformat(),
                        "windrow_id": t.windrow_id,
                        "start_utc": t.start_utc.isoformat(),
                        "end_utc": t.end_utc.isoformat(),
                        "coverage": t.coverage,
                        "job_id": report.job_id,
                        "counts": t.coverage >= 0.8,
                    }
                )
                if t.coverage >= 0.8:
                    end = t.end_utc - dt.datetime.combine(SEASON_START, dt.time(), tzinfo=dt.UTC)
                    last_turn[t.windrow_id] = end.total_seconds() / 86400.0
        turned_ids = {t.windrow_id for t in turned if t.coverage >= 0.8}
        for w in active:
            x = due.get(w)
            # The bench's own bookkeeping of the rules (not the server's): days
            # since the last counting turning (or set-up) against the phase's
            # interval and the 10-day maximum.
            ref = before_tonight.get(w, set_up[w])
            since = d - ref
            age = d - set_up[w]
            expected = since >= min(_interval(age), 10)
            plan_rows.append(
                {
                    "day": d,
                    "date": date.isoformat(),
                    "windrow_id": w,
                    "age_days": d - set_up[w],
                    "phase": x["phase"] if x else "",
                    "due": bool(x),
                    "rules": ",".join(r["rule"] for r in x["reasons"]) if x else "",
                    "why": "; ".join(r["text"] for r in x["reasons"]) if x else "",
                    "days_since_turning": since,
                    "interval_days": _interval(age),
                    "schedule_says_due": expected,
                    "turned": w in turned_ids,
                }
            )
        if d % 10 == 0:
            _say(
                f"day {d:3d}/{days}: {len(active)} windrows, due {sorted(due)}, "
                f"{n_readings} readings so far ({time.monotonic() - t0:.0f} s)"
            )
    verdicts = {}
    for w in wids:
        rep = http.get(f"/api/windrows/{w}/report", headers=user_h).json()
        verdicts[w] = {
            "batch_id": rep["life"]["batch_id"],
            "set_up_day": rep["life"]["set_up_day"],
            "broken_up_day": rep["life"]["broken_up_day"],
            "met": rep["met"],
            "met_by": rep["met_by"],
            "rules": [
                {
                    "rule": r["rule"],
                    "met": r["met"],
                    "longest_days": (r["longest"] or {}).get("length_days", 0.0),
                    "turnings_inside": len((r["longest"] or {}).get("turnings", [])),
                }
                for r in rep["rules"]
            ],
            "hours_above": {f"{t['threshold_c']:g}": t["hours_above"] for t in rep["thresholds"]},
            "turnings": len(rep["turnings"]),
            "proof_days": len(rep["proof"]),
        }
    met = [w for w, v in verdicts.items() if v["met"]]
    shown = met[0] if met else wids[0]
    page = http.get(f"/windrows/{shown}/report", headers=user_h).text
    (out / f"report-{shown}.html").write_text(page)  # the printable record, as served
    batches = sorted({v["batch_id"] for v in verdicts.values()})
    batch_met = {}
    for b in batches:
        doc = http.get(f"/api/batches/{b}/report", headers=user_h).json()
        batch_met[b] = doc["met"]
    for name, rows in (
        ("plan.csv", plan_rows),
        ("turnings.csv", turning_rows),
        ("alerts.csv", alert_rows),
    ):
        with (out / name).open("w", newline="") as f:
            if rows:
                wr = csv.DictWriter(f, fieldnames=list(rows[0]))
                wr.writeheader()
                wr.writerows(rows)
    (out / "verdicts.json").write_text(
        json.dumps({"windrows": verdicts, "batches": batch_met}, indent=2)
    )
    summary = _summarise(plan_rows, turning_rows, alert_rows, verdicts, batch_met, days, n_readings)
    return {
        "summary": summary,
        "plan": plan_rows,
        "turnings": turning_rows,
        "alerts": alert_rows,
        "verdicts": verdicts,
        "set_up": set_up,
    }


PHASE_INTERVALS = ((0, 14, 2), (14, 21, 3), (21, 35, 7), (35, 10**6, 14))


def _interval(age: int) -> int:
    return next(i for a, b, i in PHASE_INTERVALS if a <= age < b)


def _summarise(plan_rows, turning_rows, alert_rows, verdicts, batch_met, days, n_readings):  # type: ignore[no-untyped-def]
    by_rule: dict[str, int] = {}
    for r in plan_rows:
        for rule in filter(None, r["rules"].split(",")):
            by_rule[rule] = by_rule.get(rule, 0) + 1
    # Against the rules: the longest gap between counting turnings of each windrow,
    # compared with the interval of the phase at the gap's end (and the global max).
    gaps = []
    counted: dict[str, list[int]] = {}
    for t in turning_rows:
        if t["counts"]:
            counted.setdefault(t["windrow_id"], []).append(t["day"])
    violations = []
    for w, ds in counted.items():
        for a, b in zip(ds, ds[1:], strict=False):
            age_b = next(r["age_days"] for r in plan_rows if r["windrow_id"] == w and r["day"] == b)
            gap = b - a
            gaps.append(gap)
            limit = min(_interval(age_b), 10)
            why = []
            if a < BREAKDOWN_DAY <= b:
                why.append("the turner broke down that night")
            if w == PARTIAL[0] and any(
                t["windrow_id"] == w and not t["counts"] and a < t["day"] < b for t in turning_rows
            ):
                why.append("a pass with too little coverage")
            if gap > limit:
                violations.append(
                    {
                        "windrow_id": w,
                        "from_day": a,
                        "to_day": b,
                        "gap": gap,
                        "limit": limit,
                        "why": "; ".join(why) or "unexplained",
                    }
                )
    alerts_by_kind: dict[str, int] = {}
    for a in alert_rows:
        alerts_by_kind[a["kind"]] = alerts_by_kind.get(a["kind"], 0) + 1
    return {
        "benchmark": "planner season",
        "days": days,
        "windrows": len(verdicts),
        "readings": n_readings,
        "plan_rows": len(plan_rows),
        "due_windrow_nights": sum(1 for r in plan_rows if r["due"]),
        "due_by_rule": dict(sorted(by_rule.items())),
        "schedule_due_but_not_planned": sum(
            1 for r in plan_rows if r["schedule_says_due"] and not r["due"]
        ),
        "planned_by_schedule_not_due_by_bookkeeping": sum(
            1
            for r in plan_rows
            if "schedule" in r["rules"].split(",") and not r["schedule_says_due"]
        ),
        "turnings_reported": len(turning_rows),
        "turnings_counting": sum(1 for t in turning_rows if t["counts"]),
        "longest_gap_days": max(gaps, default=0),
        "gaps_over_the_phase_interval": violations,
        "alerts_by_kind": dict(sorted(alerts_by_kind.items())),
        "hygienisation_met": {w: v["met_by"] or "NOT met" for w, v in verdicts.items()},
        "batches_met": batch_met,
    }


def _write_md(out: Path, result: dict[str, Any]) -> None:
    s = result["summary"]
    lines = [
        f"# Planner season: {s['days']} days, {s['windrows']} windrows",
        "",
        f"{s['readings']} readings; {s['due_windrow_nights']} due windrow-nights of "
        f"{s['plan_rows']}; {s['turnings_reported']} turnings reported "
        f"({s['turnings_counting']} counting); longest gap {s['longest_gap_days']} days; "
        f"gaps over the phase interval: {len(s['gaps_over_the_phase_interval'])} "
        f"({'; '.join(g['why'] for g in s['gaps_over_the_phase_interval']) or 'none'}). "
        f"Against the bench's own bookkeeping of the rules: due by the schedule but not "
        f"planned {s['schedule_due_but_not_planned']} times.",
        "",
        "Due by rule (windrow-nights): "
        + ", ".join(f"{k} {v}" for k, v in s["due_by_rule"].items()),
        "",
        "Alerts: " + ", ".join(f"{k} {v}" for k, v in s["alerts_by_kind"].items()),
        "",
        "| windrow | batch | set up | broken up | turnings | h >= 55 | h >= 65 "
        "| longest >= 55 °C (days) | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for w, v in result["verdicts"].items():
        lines.append(
            f"| {w} | {v['batch_id']} | {v['set_up_day']} | {v['broken_up_day'] or '-'} | "
            f"{v['turnings']} | {v['hours_above'].get('55', 0)} | {v['hours_above'].get('65', 0)} "
            f"| {v['rules'][0]['longest_days']:.1f} | {v['met_by'] or 'NOT met'} |"
        )
    lines += ["", "## The plan, week by week (due windrows each night, * = turned)", ""]
    lines += ["| date | " + " | ".join(result["verdicts"]) + " |"]
    lines += ["|---|" + "---|" * len(result["verdicts"])]
    rows: dict[str, dict[str, str]] = {}
    for r in result["plan"]:
        cell = (r["rules"] or "") + ("*" if r["turned"] else "")
        rows.setdefault(r["date"], {})[r["windrow_id"]] = cell or "."
    for date in sorted(rows)[::7]:
        lines.append(
            f"| {date} | " + " | ".join(rows[date].get(w, "") for w in result["verdicts"]) + " |"
        )
    (out / "summary.md").write_text("\n".join(lines) + "\n")


def _plot(out: Path, result: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    wids = list(result["verdicts"])
    fig, ax = plt.subplots(figsize=(11, 5.2), dpi=90)
    for k, w in enumerate(wids):
        rows = [r for r in result["plan"] if r["windrow_id"] == w]
        due = [r["day"] for r in rows if r["due"]]
        turned = [t["day"] for t in result["turnings"] if t["windrow_id"] == w and t["counts"]]
        partial = [t["day"] for t in result["turnings"] if t["windrow_id"] == w and not t["counts"]]
        life = [r["day"] for r in rows]
        ax.plot([min(life), max(life)], [k, k], color="#ccc", lw=6, solid_capstyle="butt")
        ax.scatter(
            due,
            [k + 0.18] * len(due),
            marker="v",
            s=14,
            color="#d7191c",
            label="due" if k == 0 else None,
        )
        ax.scatter(
            turned,
            [k - 0.18] * len(turned),
            marker="|",
            s=60,
            color="#1a9641",
            label="turned" if k == 0 else None,
        )
        if partial:
            ax.scatter(
                partial,
                [k - 0.18] * len(partial),
                marker="x",
                s=30,
                color="#fdae61",
                label="partial pass",
            )
        met = result["verdicts"][w]["met_by"] or "not met"
        ax.text(max(life) + 1, k, met, va="center", fontsize=7)
    for a in result["alerts"]:
        k = wids.index(a["windrow_id"]) if a["windrow_id"] in wids else None
        if k is not None and a["kind"] != "not_turned":
            ax.scatter([a["season_day"]], [k + 0.36], marker="*", s=30, color="#7b3294")
    ax.scatter([], [], marker="*", color="#7b3294", label="alert")
    ax.set_yticks(range(len(wids)), wids)
    ax.set_xlabel("season day")
    ax.set_xlim(-2, max(r["day"] for r in result["plan"]) + 28)
    ax.set_title("The plan night by night (due), the turnings the jobs reported, the verdicts")
    ax.legend(loc="lower right", fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(out / "season.png")
    plt.close(fig)

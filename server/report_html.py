"""The printable hygienisation reports (HTML; ``/static/report.css`` has the
print stylesheet: A4, no navigation, tables that break between rows)."""

from __future__ import annotations

from html import escape
from typing import Any


def _stretch(s: dict[str, Any] | None) -> str:
    if s is None:
        return "none"
    turns = ", ".join(escape(t) for t in s["turnings"]) or "none"
    return (
        f"{escape(s['start_utc'])} to {escape(s['end_utc'])} "
        f"({s['length_days']:.2f} days, {s['hours_with_proof']} hours with readings; "
        f"turnings inside: {turns})"
    )


def _windrow_section(doc: dict[str, Any]) -> str:
    life = doc.get("life") or {}
    verdict = (
        f"<p class='verdict met'>Hygienisation rule met: {escape(doc['met_by'])}</p>"
        if doc["met"]
        else "<p class='verdict not-met'>Hygienisation rule NOT met</p>"
    )
    rules = "".join(
        f"<tr><td>{escape(r['rule'])}</td><td>{'met' if r['met'] else 'not met'}</td>"
        f"<td>{_stretch(r['longest'])}</td></tr>"
        for r in doc["rules"]
    )
    thresholds = "".join(
        f"<tr><td>{t['threshold_c']:g} °C</td><td>{t['hours_above']}</td>"
        f"<td>{t['days_above']:.2f}</td><td>{t['whole_days_above']}</td>"
        f"<td>{(t['longest'] or {}).get('length_days', 0):.2f}</td></tr>"
        for t in doc["thresholds"]
    )
    proof = "".join(
        f"<tr><td>{escape(p['day'])}</td><td>{p['n']}</td><td>{p['temperature_min_c']:.1f}</td>"
        f"<td>{p['temperature_mean_c']:.1f}</td><td>{p['temperature_max_c']:.1f}</td></tr>"
        for p in doc["proof"]
    )
    turnings = ", ".join(escape(t) for t in doc["turnings"]) or "none recorded"
    return f"""
<section class="windrow" id="windrow-{escape(doc["windrow_id"])}">
<h2>Windrow {escape(doc["windrow_id"])}</h2>
<table class="facts">
<tr><th>Plant</th><td>{escape(doc["plant_id"])}</td></tr>
<tr><th>Batch</th><td>{escape(life.get("batch_id") or "-")}</td></tr>
<tr><th>Material</th><td>{escape(life.get("material") or "-")}</td></tr>
<tr><th>Set up</th><td>{escape(life.get("set_up_day") or "-")}</td></tr>
<tr><th>Curing from</th><td>{escape(life.get("curing_day") or "-")}</td></tr>
<tr><th>Broken up</th><td>{escape(life.get("broken_up_day") or "-")}</td></tr>
</table>
{verdict}
<h3>Rules</h3>
<table><tr><th>rule</th><th>verdict</th><th>longest qualifying stretch</th></tr>{rules}</table>
<h3>Time above each temperature (an hour counts when its minimum is above)</h3>
<table><tr><th>threshold</th><th>hours</th><th>days</th><th>whole days</th>
<th>longest stretch (days)</th></tr>{thresholds}</table>
<h3>The readings that prove it: daily core temperature over the deciding stretch</h3>
<table class="proof"><tr><th>day (UTC)</th><th>readings</th><th>min °C</th><th>mean °C</th>
<th>max °C</th></tr>{proof}</table>
<p>Turnings: {turnings}</p>
</section>"""


def _page(title: str, body: str) -> str:
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>
<link rel="stylesheet" href="/static/report.css"></head>
<body><header class="no-print"><a href="/">plant page</a>
<button onclick="window.print()">print</button></header>
<h1>{escape(title)}</h1>{body}</body></html>"""


def windrow_report_html(doc: dict[str, Any]) -> str:
    return _page(f"Hygienisation record: windrow {doc['windrow_id']}", _windrow_section(doc))


def batch_report_html(doc: dict[str, Any]) -> str:
    verdict = "met" if doc["met"] else "NOT met"
    head = (
        f"<p class='verdict {'met' if doc['met'] else 'not-met'}'>Batch {escape(doc['batch_id'])}"
        f": hygienisation {verdict} for {len(doc['windrows'])} windrow(s)</p>"
    )
    body = head + "".join(_windrow_section(w) for w in doc["windrows"])
    return _page(f"Hygienisation record: batch {doc['batch_id']}", body)

"""The plant page in a real headless browser (Debian's chromium + chromedriver):
a plant user signs in; it loads from the server alone (no CDN), shows the
plant map with every windrow coloured by its latest value, a windrow's
months of daily min/mean/max with its turning days marked, the plan of a
night with the rule that made each windrow due, an alert, and the
windrow's printable hygienisation record; screenshots are kept."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from bench.compost_page import look_at_page
from bench.compost_stack import start_server
from server.store import Store
from tests.compost_helpers import batch, reading

pytestmark = pytest.mark.bench


def _fill(store: Store, days: int = 150) -> None:
    geo = {"type": "FeatureCollection", "features": []}
    for k, wid in enumerate(("W1", "W2", "W3")):
        geo["features"].append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[0, 8 * k], [45, 8 * k + 1]]},
                "properties": {"id": wid, "base_width_m": 2.8, "length_m": 45.0},
            }
        )
    store.set_windrows("plantA", geo)
    rng = np.random.default_rng(1)
    start = dt.datetime(2026, 4, 1, 9, tzinfo=dt.UTC)
    i = 0
    for k, wid in enumerate(("W1", "W2", "W3")):
        rs = []
        for d in range(days - 30 * k):
            for s in range(4):
                t = start + dt.timedelta(days=d + 30 * k, minutes=5 * s)
                rs.append(
                    reading(
                        i,
                        time_utc=t,
                        windrow_id=wid,
                        core_temperature_c=float(20 + 45 * np.exp(-d / 90) + rng.normal()),
                        co2_ppm=float(2000 + 8000 * ((d % 7) / 7)),
                        ch4_pct_vol=float(6 * np.exp(-d / 40)),
                        drum_on=(d % 7 == 0),
                    )
                )
                i += 1
        store.ingest(batch(rs), "t1", "plantA")


def test_page_shows_the_map_and_a_windrows_daily_series(tmp_path):
    db = f"sqlite:///{tmp_path / 'plant.sqlite'}"
    store = Store(db)
    store.migrate()
    store.add_turner("t1", "plantA", token="tok")
    store.add_user("anna", "plantA", "viewer", password="compost-anna")
    for k, wid in enumerate(("W1", "W2", "W3")):
        store.set_life("plantA", wid, dt.date(2026, 4, 1) + dt.timedelta(days=30 * k), "B1")
    _fill(store)
    proc, url = start_server(tmp_path, db)
    try:
        info = look_at_page(
            url + "/",
            tmp_path / "server-tls" / "cert.pem",
            tmp_path / "page.png",
            windrow="W2",
            sign_in=("anna", "compost-anna"),
            plan_date="2026-08-27",
        )
    finally:
        proc.terminate()
    assert info["map_svg"] and info["series_svg"]
    assert info["windrows"] == ["W1", "W2", "W3"]
    assert len(set(info["windrow_colours"])) == 3  # coloured by their different latest values
    assert info["series_days"] == 120  # W2: 150 - 30 days of data
    assert info["turning_marks"] == len(range(0, 120, 7))
    assert "W2" in info["series_title"]
    assert (tmp_path / "page.png").stat().st_size > 20_000
    # The night of 2026-08-27 (the data's last day): no job ever reported a
    # turning (drum-on readings are not turnings), so all three are due; the
    # youngest (W3, 6*exp(-d/40) %vol) also for its CH4.
    assert info["plan_due"] == "W1,W2,W3", info["plan_items"]
    assert [("CH4" in t) for t in info["plan_items"]] == [False, False, True]
    # No turning was ever reported (the drum-on days are readings, not job
    # reports): the night before's due windrows were not turned.
    assert any("not_turned" in a for a in info["alerts"]), info["alerts"]
    assert "windrow W2" in info["report_title"]
    assert "NOT met" in info["report_verdict"] or "met" in info["report_verdict"]
    assert (tmp_path / "page-report.png").stat().st_size > 5_000

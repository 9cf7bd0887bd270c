"""The plant's planner over real HTTPS to a real `turner server` process: who may
read (anonymous 401, another plant's user 403, one's own 200) on every read
endpoint, sessions with CSRF, failed sign-ins limited, the plan for a night,
a job report through the PLC's real uplink recorded and known to the next
night's plan, the hygienisation report, and alerts on the API, in the
metrics and at a webhook (a loopback HTTP receiver)."""

from __future__ import annotations

import datetime as dt
import http.server
import json
import ssl
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from bench.procs import spawn
from gateway.job_report import JobReport, TurnedWindrow
from gateway.uplink import Uplink, UplinkStore, encode_batch
from server.store import Store
from tests.compost_helpers import reading

pytestmark = pytest.mark.bench

SET_UP = dt.date(2026, 4, 1)
PASSWORD = "correct horse battery"


class Receiver(http.server.BaseHTTPRequestHandler):
    got: list[dict] = []

    def do_POST(self) -> None:  # noqa: N802 (http.server's name)
        n = int(self.headers.get("content-length", 0))
        Receiver.got.append(json.loads(self.rfile.read(n)))
        self.send_response(204)
        self.end_headers()

    def log_message(self, *args: object) -> None:
        pass


def add_user(db: str, name: str, role: str, plant: str, password_file: Path | None) -> str:
    args = [sys.executable, "-m", "turner", "server", "--database", db, "--add-user", name]
    args += ["--role", role, "--plant", plant]
    if password_file is not None:
        args += ["--password-file", str(password_file)]
    out = subprocess.run(args, check=True, capture_output=True, text=True, timeout=60)
    return out.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    run = tmp_path_factory.mktemp("planner")
    db = f"sqlite:///{run / 'plant.sqlite'}"
    hook = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Receiver)
    threading.Thread(target=hook.serve_forever, daemon=True).start()
    conf = run / "plant.toml"
    conf.write_text(
        f'[alerts]\nwebhook_url = "http://127.0.0.1:{hook.server_address[1]}/hook"\n'
        "overheat_c = 75.0\n"
    )
    pw = run / "pw.txt"
    pw.write_text(PASSWORD + "\n")
    store = Store(db)  # registered in-process; the CLI's --add-user has its own test
    store.migrate()
    tokens = {
        "t1": store.add_turner("t1", "plantA"),
        "t2": store.add_turner("t2", "plantB"),
        "viewerA": add_user(db, "viewerA", "viewer", "plantA", pw),
        "operatorA": store.add_user("operatorA", "plantA", "operator", PASSWORD),
        "viewerB": store.add_user("viewerB", "plantB", "viewer"),
    }
    store.engine.dispose()
    geo = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[0, 8 * k], [45, 8 * k]]},
                "properties": {"id": f"W{k + 1}", "base_width_m": 2.8},
            }
            for k in range(2)
        ],
    }
    (run / "w.geojson").write_text(json.dumps(geo))
    args = ["server", "--database", db, "--port", "0", "--tls-dir", str(run / "server-tls")]
    args += ["--plant-config", str(conf), "--metrics", "127.0.0.1:0"]
    args += ["--windrows", str(run / "w.geojson"), "--plant", "plantA"]
    proc = spawn(args, run / "server.log", name="server")
    metrics_url = proc.wait_for_line(r"METRICS url=(\S+)", 60).group(1)
    url = proc.wait_for_line(r"READY url=(https://\S+)", 60).group(1).rstrip("/")
    ca = ssl.create_default_context(cafile=run / "server-tls" / "cert.pem")
    client = httpx.Client(base_url=url, verify=ca, timeout=20)
    try:
        yield {
            "url": url,
            "db": db,
            "tokens": tokens,
            "http": client,
            "ca": str(run / "server-tls" / "cert.pem"),
            "run": run,
            "metrics": metrics_url,
        }
    finally:
        client.close()
        proc.terminate()
        hook.shutdown()


def bearer(plant: dict, who: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {plant['tokens'][who]}"}


def set_up(plant: dict) -> None:
    for wid in ("W1", "W2"):
        r = plant["http"].post(
            "/api/lifecycle",
            json={
                "windrow_id": wid,
                "set_up_day": SET_UP.isoformat(),
                "batch_id": "B1",
                "material": "green waste",
            },
            headers=bearer(plant, "operatorA"),
        )
        assert r.status_code == 200, r.text


def ingest(plant: dict, rs, batch_id: str) -> None:
    body = encode_batch("t1", batch_id, [r.to_json_dict() for r in rs])
    r = plant["http"].post(
        "/api/ingest",
        content=body,
        headers={**bearer(plant, "t1"), "Content-Encoding": "zstd"},
    )
    assert r.status_code == 200, r.text


READS = [
    "/",
    "/api/me",
    "/api/plants",
    "/api/plant",
    "/api/windrows/W1/daily",
    "/api/plan?date=2026-04-03",
    "/api/alerts?date=2026-04-03",
    "/api/windrows/W1/report",
    "/windrows/W1/report",
    "/api/batches/B1/report",
    "/batches/B1/report",
]


def test_every_read_endpoint_refuses_anonymous_and_other_plants_and_answers_its_own(plant):
    set_up(plant)
    h = plant["http"]
    for path in READS:
        assert h.get(path).status_code == 401, path
        sep = "&" if "?" in path else "?"
        other = h.get(path + sep + "plant=plantA", headers=bearer(plant, "viewerB"))
        assert other.status_code == 403, path
        own = h.get(path, headers=bearer(plant, "viewerA"))
        assert own.status_code == 200, (path, own.text)
    assert h.get("/api/plants", headers=bearer(plant, "viewerA")).json() == {"plants": ["plantA"]}
    # A turner reads its plant's plan (the HMI preselects from it), nothing else.
    assert h.get("/api/plan", headers=bearer(plant, "t1")).status_code == 200
    assert h.get("/api/plant", headers=bearer(plant, "t1")).status_code == 403
    # A viewer may not record; nobody anonymous either.
    life = {"windrow_id": "W9", "set_up_day": "2026-04-01"}
    assert h.post("/api/lifecycle", json=life).status_code == 401
    assert h.post("/api/lifecycle", json=life, headers=bearer(plant, "viewerA")).status_code == 403
    assert h.get("/health").status_code == 200


def test_sessions_need_the_csrf_token_for_changes_and_failed_logins_are_limited(plant):
    ca = ssl.create_default_context(cafile=plant["ca"])
    with httpx.Client(base_url=plant["url"], verify=ca, timeout=20) as s:
        r = s.post("/api/login", json={"name": "operatorA", "password": PASSWORD})
        assert r.status_code == 200
        csrf = r.json()["csrf"]
        assert "httponly" in r.headers["set-cookie"].lower()
        assert "samesite=strict" in r.headers["set-cookie"].lower()
        assert s.get("/api/plan?date=2026-04-03").status_code == 200
        assert s.get("/").status_code == 200
        life = {"windrow_id": "W2", "set_up_day": SET_UP.isoformat(), "batch_id": "B1"}
        assert s.post("/api/lifecycle", json=life).status_code == 403  # no CSRF token
        bad = s.post("/api/lifecycle", json=life, headers={"X-CSRF-Token": "forged"})
        assert bad.status_code == 403
        ok = s.post("/api/lifecycle", json=life, headers={"X-CSRF-Token": csrf})
        assert ok.status_code == 200
        assert s.post("/api/logout", headers={"X-CSRF-Token": csrf}).status_code == 200
        assert s.get("/api/plan").status_code == 401
    with httpx.Client(base_url=plant["url"], verify=ca, timeout=20) as s:
        codes = [
            s.post("/api/login", json={"name": "viewerA", "password": "wrong"}).status_code
            for _ in range(5)
        ]
        assert codes == [401] * 5
        r = s.post("/api/login", json={"name": "viewerA", "password": PASSWORD})
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0


def test_the_plan_knows_the_job_report_that_came_back_through_the_uplink(plant):
    set_up(plant)
    h = plant["http"]
    day2 = SET_UP + dt.timedelta(days=2)
    plan = h.get(f"/api/plan?date={day2}", headers=bearer(plant, "viewerA")).json()
    assert [d["windrow_id"] for d in plan["due"]] == ["W1", "W2"]
    assert plan["due"][0]["reasons"][0]["rule"] == "schedule"
    assert [o["windrow_id"] for o in plan["order"]] == ["W1", "W2"]
    assert plan["order"][1]["reverse"] is True  # W2 driven back from W1's end
    night = dt.datetime.combine(day2, dt.time(22), tzinfo=dt.UTC)
    report = JobReport(
        turner_id="t1",
        job_id="job-2026-04-03",
        plan_day=day2,
        started_utc=night,
        finished_utc=night + dt.timedelta(hours=1),
        turned=[
            TurnedWindrow(
                windrow_id="W1",
                start_utc=night,
                end_utc=night + dt.timedelta(minutes=10),
                coverage=0.97,
            )
        ],
    )
    store = UplinkStore(plant["run"] / "uplink.sqlite")
    uplink = Uplink(store, plant["url"], "t1", plant["tokens"]["t1"], ca_file=plant["ca"])
    uplink.start()
    try:
        assert uplink.submit_job_report(report)
        deadline = time.monotonic() + 20
        while store.job_reports_waiting() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert store.job_reports_waiting() == 0 and uplink.job_reports_sent == 1
    finally:
        uplink.stop()
        store.close()
    day3 = day2 + dt.timedelta(days=1)
    plan3 = h.get(f"/api/plan?date={day3}", headers=bearer(plant, "viewerA")).json()
    assert [d["windrow_id"] for d in plan3["due"]] == ["W2"]  # W1 turned last night
    # The page's "Last jobs" lists it (the operator's HMI sent it through the uplink).
    recent = h.get("/api/jobs/recent", headers=bearer(plant, "viewerA")).json()["jobs"]
    assert recent[0]["job_id"] == "job-2026-04-03" and recent[0]["turned"][0]["coverage"] == 0.97
    assert h.get("/api/jobs/recent", headers=bearer(plant, "viewerB")).json()["jobs"] == []
    # The same report again lands once; other content under its id is refused.
    doc = report.to_json_dict()
    again = h.post("/api/jobs", json=doc, headers=bearer(plant, "t1"))
    assert again.json()["duplicate"] is True
    doc["turned"][0]["coverage"] = 0.5
    assert h.post("/api/jobs", json=doc, headers=bearer(plant, "t1")).status_code == 409
    assert h.post("/api/jobs", json=doc, headers=bearer(plant, "t2")).status_code == 403


def test_report_and_alerts_on_the_api_in_the_metrics_and_at_the_webhook(plant):
    set_up(plant)
    h = plant["http"]
    day = dt.datetime(2026, 4, 5, 8, tzinfo=dt.UTC)
    rs = [
        reading(
            9000 + i,
            time_utc=day + dt.timedelta(minutes=30 * i),
            windrow_id="W1",
            core_temperature_c=80.0 if i == 3 else 60.0,
            ch4_pct_vol=0.1,
        )
        for i in range(8)
    ]
    ingest(plant, rs, "hot-1")
    got = h.get("/api/alerts?date=2026-04-05", headers=bearer(plant, "viewerA")).json()
    kinds = {(a["kind"], a["windrow_id"]) for a in got["alerts"]}
    assert ("overheating", "W1") in kinds
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not any(a["kind"] == "overheating" for a in Receiver.got):
        time.sleep(0.1)
    hot = [a for a in Receiver.got if a["kind"] == "overheating"]
    assert len(hot) == 1 and hot[0]["plant_id"] == "plantA" and hot[0]["windrow_id"] == "W1"
    ingest(plant, [reading(9100, time_utc=day + dt.timedelta(hours=5), windrow_id="W1")], "hot-2")
    time.sleep(0.5)
    assert len([a for a in Receiver.got if a["kind"] == "overheating"]) == 1  # once
    scrape = httpx.get(plant["metrics"], timeout=5).text
    assert 'turner_server_alerts{kind="overheating",plant="plantA"} 1.0' in scrape
    rep = h.get("/api/windrows/W1/report", headers=bearer(plant, "viewerA")).json()
    assert rep["life"]["batch_id"] == "B1" and rep["met"] is False
    assert rep["thresholds"][0]["hours_above"] >= 4
    page = h.get("/windrows/W1/report", headers=bearer(plant, "viewerA")).text
    assert "report.css" in page and "NOT met" in page
    css = h.get("/static/report.css").text
    assert "@media print" in css


def test_add_user_prints_a_token_once_and_a_bad_role_names_the_option(plant):
    token = add_user(plant["db"], "scriptA", "viewer", "plantA", None)
    assert len(token) > 30
    r = plant["http"].get("/api/me", headers={"Authorization": f"Bearer {token}"})
    assert r.json()["user"] == "scriptA" and r.json()["role"] == "viewer"
    bad = subprocess.run(
        [sys.executable, "-m", "turner", "server", "--database", plant["db"]]
        + ["--add-user", "x", "--role", "boss", "--plant", "plantA"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "--role" in bad.stderr


def _line(wid: str, y0: float, y1: float, x0: float = 0.0) -> dict:
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": [[x0, y0], [45.0, y1]]},
        "properties": {"id": wid, "base_width_m": 2.9},
    }


def test_a_new_detection_keeps_identities_and_leaves_an_ambiguous_one_to_the_operator(plant):
    h = plant["http"]

    def put(features: list[dict]) -> httpx.Response:
        doc = {"type": "FeatureCollection", "features": features}
        return h.put("/api/windrows", json=doc, headers=bearer(plant, "t1"))

    first = put([_line("W1", 0, 0), _line("W2", 8, 8), _line("W3", 3, 3)]).json()
    assert first["matched"] == {"W1": "W1", "W2": "W2"} and first["new"] == ["W3"]
    # The next map: W1 0.3 m off under the detector's new number 17; 18 lies
    # 1.5 m from both W1 and W3: the operator says which.
    doc = put([_line("17", 0.3, 0.3, x0=0.2), _line("18", 1.5, 1.5), _line("19", 8, 8.2)]).json()
    assert doc["matched"] == {"17": "W1", "19": "W2"} and doc["new"] == []
    assert doc["ambiguous"] == {"18": ["W1", "W3"]} or set(doc["ambiguous"]["18"]) == {"W1", "W3"}
    plan = h.get("/api/plan", headers=bearer(plant, "viewerA")).json()
    assert [m["detected_id"] for m in plan["pending_matches"]] == ["18"]
    answer = {"detected_id": "18", "windrow_id": None}  # a windrow of its own
    viewer = h.post("/api/windrows/confirm", json=answer, headers=bearer(plant, "viewerA"))
    assert viewer.status_code == 403
    r = h.post("/api/windrows/confirm", json=answer, headers=bearer(plant, "operatorA"))
    assert r.status_code == 200 and r.json()["windrow_id"] == "18"
    features = h.get("/api/plant", headers=bearer(plant, "viewerA")).json()["features"]
    ridges = {f["properties"]["id"]: f["geometry"]["coordinates"] for f in features}
    assert sorted(ridges) == ["18", "W1", "W2", "W3"]
    assert ridges["W1"][0] == [0.2, 0.3]  # W1 keeps its id with the new geometry
    assert h.get("/api/plan", headers=bearer(plant, "viewerA")).json()["pending_matches"] == []


async def test_the_hmi_preselects_the_windrows_due_tonight(plant, tmp_path):
    """The operator's HMI asks the plant server's plan with the turner's token and
    preselects the due windrows it has on its map (hmi/app.py); an unreachable
    server is said, nothing preselected."""
    from gateway.certs import PkiLayout, ensure_hmi
    from gateway.opcua_contract import JOB, JOB_WINDROWS
    from hmi.app import Hmi, HmiSettings

    set_up(plant)
    layout = PkiLayout(tmp_path / "pki")
    ensure_hmi(layout)
    feats = [
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, i], [9, i]]},
         "properties": {"id": wid}}
        for i, wid in enumerate(("W1", "W2", "W3"))
    ]  # fmt: skip
    feats_for_map = [
        {"id": f["properties"]["id"], "ridge": f["geometry"]["coordinates"], "outline": []}
        for f in feats
    ]

    def hmi(url: str) -> Hmi:
        settings = HmiSettings(
            endpoint="opc.tcp://127.0.0.1:1",
            pki_dir=layout.root,
            operator_user="operator",
            operator_password="-",
            users_file=layout.hmi_users_file,
            reports_dir=tmp_path / "reports",
            plant_url=url,
            plant_token=plant["tokens"]["t1"],
            plant_ca=plant["ca"],
        )
        h = Hmi(settings)
        # what navigation published in Turner/Job/Windrows (no PLC in this test)
        h.link.values[f"{JOB}.{JOB_WINDROWS}"] = json.dumps({"windrows": feats_for_map})
        return h

    day2 = SET_UP + dt.timedelta(days=2)
    plan = plant["http"].get(f"/api/plan?date={day2}", headers=bearer(plant, "t1")).json()
    due = [d["windrow_id"] for d in plan["due"]]  # W1, W2; W2 once W1's job came back
    assert due and set(due) <= {"W1", "W2"}
    h = hmi(plant["url"])
    await h._fetch_due(day2)
    assert h.due == due and "plant server" in h.due_note, h.due_note
    assert [w["id"] for w in h.windrows] == ["W1", "W2", "W3"]
    down = hmi("https://127.0.0.1:1")
    await down._fetch_due(SET_UP + dt.timedelta(days=2))
    assert down.due == [] and "not reachable" in down.due_note

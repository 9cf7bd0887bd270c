"""`turner hmi` over HTTP against a real PLC gateway (asyncua, the real program scanning).

Sign-in, roles, CSRF, expiry, the login limiter, the live stream's rate and a
job asked for through the page's API; every refused request leaves the
machine as it was (checked over OPC-UA by an independent viewer session).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
from starlette.testclient import TestClient

from gateway.certs import ensure_hmi
from gateway.opcua_contract import JOB, JOB_NAVIGATION_METHODS, JOB_REQUEST, NAMESPACE_URI, TURNER
from gateway.opcua_job import JobEndpoint
from gateway.opcua_server import OpcUaGateway
from hmi.app import HmiSettings, create_app
from tests.opcua_helpers import FakeClock, Pki, ScanLoop, connect, free_port, make_config

pytest_plugins = ["tests.opcua_fixtures"]


@pytest.fixture(scope="module")
def plc(pki: Pki, windrows_file: Path) -> Any:
    """The gateway with Turner/Job, the real program scanning it every 10 ms, and
    the windrows navigation plans on published by a navigation session (nav/job.py)."""
    clock = FakeClock()
    config = make_config(pki, free_port())
    gw = OpcUaGateway(config, clock=clock)
    gw.extensions.append(JobEndpoint().install)
    gw.start()
    loop = ScanLoop(gw, clock, config)
    stop = threading.Event()

    def scan() -> None:
        while not stop.is_set():
            loop.scan()
            time.sleep(0.01)

    thread = threading.Thread(target=scan, daemon=True)
    thread.start()

    async def publish_windrows() -> None:
        from nav.job import JobFiles, JobRunner

        runner = JobRunner(JobFiles(windrows_file, windrows_file, windrows_file.parent), None)
        nav = await connect(gw, pki, "navigation", app="nav")
        try:
            ns = await nav.get_namespace_index(NAMESPACE_URI)
            job = await nav.nodes.objects.get_child([f"{ns}:{TURNER}", f"{ns}:{JOB}"])
            await job.call_method(
                f"{ns}:{JOB_NAVIGATION_METHODS['windrows']}", "", json.dumps(runner.map_windrows())
            )
        finally:
            await nav.disconnect()

    asyncio.run(publish_windrows())
    try:
        yield gw
    finally:
        stop.set()
        thread.join(2.0)
        gw.stop()


@pytest.fixture(scope="module")
def windrows_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from nav.windrows.geojson import write_windrows
    from sim.plants import generate
    from tests.windrow_truth import windrows_from_truth

    path = tmp_path_factory.mktemp("hmi") / "windrows.geojson"
    write_windrows(path, windrows_from_truth(generate(1, "demo")), [])
    return path


def _hmi_passwords(pki: Pki) -> dict[str, str]:
    layout = pki.layout
    ensure_hmi(layout)
    out = {}
    for user in ("operator", "viewer"):
        out.update(tomllib.loads(layout.hmi_credentials_file(user).read_text())["passwords"])
    return out


def _app(plc: OpcUaGateway, pki: Pki, _windrows: Path, tmp: Path, **kw: Any) -> TestClient:
    settings = HmiSettings(
        endpoint=plc.endpoint,
        pki_dir=pki.root,
        operator_user="operator",
        operator_password=pki.passwords["operator"],
        users_file=pki.layout.hmi_users_file,
        reports_dir=tmp / "reports",
        **kw,
    )
    return TestClient(create_app(settings), base_url="https://hmi.test")


def _wait_link(client: TestClient) -> dict[str, Any]:
    for _ in range(200):
        state = client.get("/api/state").json()
        if state["link"]["connected"] and state["mode"]:
            return state
        time.sleep(0.05)
    raise AssertionError(f"the HMI never reached the PLC: {state}")


def _request_on_machine(plc: OpcUaGateway, pki: Pki) -> str:
    async def read() -> str:
        c = await connect(plc, pki, "viewer", app="hmi")
        try:
            ns = await c.get_namespace_index(NAMESPACE_URI)
            node = await c.nodes.objects.get_child(
                [f"{ns}:{TURNER}", f"{ns}:{JOB}", f"{ns}:{JOB_REQUEST}"]
            )
            return await node.read_value()
        finally:
            await c.disconnect()

    return asyncio.run(read())


def _login(client: TestClient, user: str, password: str) -> dict[str, Any]:
    r = client.post("/api/login", json={"user": user, "password": password})
    assert r.status_code == 200, r.text
    return r.json()


def test_sign_in_roles_csrf_and_a_clear_message_for_each_refusal(
    plc, pki, windrows_file, tmp_path
) -> None:
    pw = _hmi_passwords(pki)
    with _app(plc, pki, windrows_file, tmp_path) as client:
        assert client.get("/api/state").status_code == 401  # not signed in
        r = client.post("/api/login", json={"user": "operator", "password": "wrong"})
        assert r.status_code == 401 and "wrong user name or password" in r.json()["error"]
        # a viewer sees everything and may press nothing
        viewer = _login(client, "viewer", pw["viewer"])
        assert viewer["role"] == "viewer"
        state = _wait_link(client)
        assert state["mode"] == "STOCK"
        before = _request_on_machine(plc, pki)
        headers = {"X-CSRF-Token": viewer["csrf"]}
        for path, body in (
            ("/api/job/plan", {"windrows": ["2"]}),
            ("/api/job/start", {"job_id": "x", "held_s": 2}),
            ("/api/job/stop", {}),
            ("/api/reset", {}),
        ):
            r = client.post(path, json=body, headers=headers)
            assert r.status_code == 403 and "viewer" in r.json()["error"], (path, r.text)
        cookie_viewer = client.cookies.get("turner_hmi_session")
        # the operator: no CSRF token, a wrong one, an unknown windrow
        op = _login(client, "operator", pw["operator"])
        assert client.cookies.get("turner_hmi_session") != cookie_viewer
        r = client.post("/api/job/plan", json={"windrows": ["2"]})
        assert r.status_code == 403 and "CSRF" in r.json()["error"]
        r = client.post("/api/job/plan", json={"windrows": ["2"]}, headers={"X-CSRF-Token": "x"})
        assert r.status_code == 403 and "CSRF" in r.json()["error"]
        good = {"X-CSRF-Token": op["csrf"]}
        r = client.post("/api/job/plan", json={"windrows": ["2", "9"]}, headers=good)
        assert r.status_code == 400, r.text
        assert "windrow 9 does not exist" in r.json()["error"], r.text
        # start without a plan, and without the hold
        r = client.post("/api/job/start", json={"job_id": "nope", "held_s": 3}, headers=good)
        assert r.status_code == 400 and "plan the job first" in r.json()["error"]
        assert _request_on_machine(plc, pki) == before  # nothing changed on the machine
        assert client.get("/api/state").json()["mode"] == "STOCK"
        # a job through known windrows reaches the machine
        r = client.post("/api/job/plan", json={"windrows": ["2", "4"]}, headers=good)
        assert r.status_code == 200, r.text
        request = json.loads(_request_on_machine(plc, pki))
        assert request["windrows"] == ["2", "4"] and request["job_id"] == r.json()["job_id"]
        assert request["user"] == "operator"  # the PLC's operator user, the HMI's session
        # signed out: the session is gone
        client.post("/api/logout", json={}, headers=good)
        assert client.get("/api/state").status_code == 401


def test_expired_session_and_the_login_limiter(plc, pki, windrows_file, tmp_path) -> None:
    pw = _hmi_passwords(pki)
    with _app(plc, pki, windrows_file, tmp_path, idle_s=0.5) as client:
        op = _login(client, "operator", pw["operator"])
        assert client.get("/api/me").status_code == 200
        time.sleep(0.7)
        r = client.post(
            "/api/job/plan", json={"windrows": ["2"]}, headers={"X-CSRF-Token": op["csrf"]}
        )
        assert r.status_code == 401 and "expired" in r.json()["error"]
        for _ in range(5):
            r = client.post("/api/login", json={"user": "viewer", "password": "guess"})
            assert r.status_code == 401
        r = client.post("/api/login", json={"user": "viewer", "password": pw["viewer"]})
        assert r.status_code == 429 and int(r.headers["Retry-After"]) > 0, r.text


def test_the_live_stream_updates_at_least_five_times_a_second(
    plc, pki, windrows_file, tmp_path
) -> None:
    pw = _hmi_passwords(pki)
    with _app(plc, pki, windrows_file, tmp_path) as client:
        _login(client, "viewer", pw["viewer"])
        _wait_link(client)
        times = []
        with client.stream("GET", "/api/stream") as stream:
            for line in stream.iter_lines():
                if line.startswith("data: "):
                    doc = json.loads(line[6:])
                    times.append(time.monotonic())
                    assert doc["mode"] == "STOCK"
                    if len(times) >= 12:
                        break
        rate = (len(times) - 1) / (times[-1] - times[0])
        assert rate >= 5.0, rate
        m = client.get("/api/map").json()
        assert [w["id"] for w in m["windrows"]] == ["1", "2", "3", "4"]
        assert m["due"] == [] and "no plant server" in m["due_note"]


def test_the_job_report_is_written_once_with_the_plcs_reason(tmp_path) -> None:
    """JobBook (the HMI process, not the page): the report of a finished job, the
    safety reaction with the PLC's reason that came a status after the mode."""
    from gateway.job_report import JobReport
    from hmi.app import JobBook

    book = JobBook(tmp_path, "turner-1")
    job = "job-20261225-200000-abcdef"
    plan = {"job_id": job, "length_m": 100.0}

    def see(state: str, cov: dict, mode: str, event: str) -> dict | None:
        progress = {"job_id": job, "state": state, "coverage": cov, "s_m": 50.0}
        return book.observe(progress, plan, mode, event)

    assert see("waiting for arm", {"2": 0.0, "4": 0.0}, "STOCK", "") is None
    assert see("following", {"2": 0.2, "4": 0.0}, "AUTO", "AUTO: MCU acknowledged") is None
    assert see("interrupted", {"2": 0.3, "4": 0.0}, "SAFE_STOP", "AUTO: MCU acknowledged") is None
    assert (
        see("interrupted", {"2": 0.3, "4": 0.0}, "SAFE_STOP", "SAFE_STOP: protective field") is None
    )
    assert see("following", {"2": 1.0, "4": 0.0}, "AUTO", "AUTO: MCU acknowledged") is None
    report = see("stopped", {"2": 1.0, "4": 0.0}, "STOCK", "STOCK: clean disable done")
    assert report is not None
    JobReport.model_validate(report)
    assert [t["windrow_id"] for t in report["turned"]] == ["2"]
    assert report["skipped"] == [{"windrow_id": "4", "reason": "stopped at 0%"}]
    kept = json.loads((tmp_path / f"{job}.json").read_text())
    assert [r["reason"] for r in kept["safety_reactions"]] == ["SAFE_STOP: protective field"]
    assert see("stopped", {"2": 1.0}, "STOCK", "") is None  # once
    assert JobBook(tmp_path, "turner-1").last_turned["2"] == report["turned"][0]["end_utc"]

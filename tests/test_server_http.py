"""Bad input at the plant server, over real HTTPS to a real `turner server`
process: malformed, oversized, unauthenticated, foreign, replayed and
duplicate batches get clear HTTP errors; nothing is stored twice, nothing
valid is lost."""

from __future__ import annotations

import json
import ssl
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zstandard

from bench.compost_stack import register_turner, start_server
from gateway.uplink import encode_batch
from server.app import MAX_BODY_BYTES
from server.store import Store
from tests.compost_helpers import reading

pytestmark = pytest.mark.bench


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    run = tmp_path_factory.mktemp("server")
    db = f"sqlite:///{run / 'compost.sqlite'}"
    token = register_turner(db, "t1", "plantA")
    other = register_turner(db, "t2", "plantB")
    proc, url = start_server(run, db)
    client = httpx.Client(
        base_url=url,
        verify=ssl.create_default_context(cafile=run / "server-tls" / "cert.pem"),
        timeout=10,
    )
    try:
        yield {"url": url, "token": token, "other": other, "db": db, "http": client, "proc": proc}
    finally:
        client.close()
        proc.terminate()


def post(server: dict, body: bytes, token: str | None = "", **headers: str) -> httpx.Response:
    h = {"Content-Type": "application/json", "Content-Encoding": "zstd", **headers}
    tok = server["token"] if token == "" else token
    if tok is not None:
        h["Authorization"] = f"Bearer {tok}"
    return server["http"].post("/api/ingest", content=body, headers=h)


def body_of(rs, turner_id: str = "t1", batch_id: str = "b-1") -> bytes:
    return encode_batch(turner_id, batch_id, [r.to_json_dict() for r in rs])


def stored(server: dict) -> dict[str, int]:
    return Store(server["db"]).counts()


def test_health_and_page(server):
    r = server["http"].get("/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"
    assert server["http"].get("/").status_code == 401  # anonymous: sign in first
    viewer = Store(server["db"]).add_user("viewer-page", "plantA", "viewer")
    page = server["http"].get("/", headers={"Authorization": f"Bearer {viewer}"})
    assert page.status_code == 200 and "plotly.min.js" in page.text
    assert "cdn" not in page.text.lower()
    js = server["http"].get("/static/plotly.min.js")
    assert js.status_code == 200 and len(js.content) > 1_000_000
    assert server["http"].get("/static/../store.py").status_code == 404


def test_bad_batches_are_refused_with_clear_errors_and_store_nothing(server):
    good = [reading(i) for i in range(5)]
    before = stored(server)
    cases = {
        "no token": (post(server, body_of(good), token=None), 401, "bearer"),
        "wrong token": (post(server, body_of(good), token="nope"), 401, "unknown token"),
        "other turner's id": (post(server, body_of(good, turner_id="t2")), 403, "cannot send"),
        "not compressed": (post(server, b"[]", **{"Content-Encoding": "identity"}), 415, "zstd"),
        "not zstd": (post(server, b"garbage"), 400, "zstd"),
        "not JSON": (post(server, zstandard.compress(b"{nope")), 400, "JSON"),
        "not a batch": (post(server, zstandard.compress(b'{"turner_id": "t1"}')), 422, "batch"),
        "bad reading": (
            post(
                server,
                zstandard.compress(
                    json.dumps(
                        {
                            "turner_id": "t1",
                            "batch_id": "x",
                            "created_utc": "2026-01-01T00:00:00Z",
                            "readings": [{**good[0].to_json_dict(), "x_m": "NaN"}],
                        }
                    ).encode()
                ),
            ),
            422,
            "readings.0.x_m",
        ),
        "oversized": (post(server, b"\0" * (MAX_BODY_BYTES + 1)), 413, "larger"),
        "zip bomb": (post(server, zstandard.compress(b" " * (40 * 1024 * 1024))), 413, "larger"),
    }
    for name, (resp, code, words) in cases.items():
        assert resp.status_code == code, (name, resp.status_code, resp.text)
        assert words.lower() in resp.json()["error"].lower(), (name, resp.text)
    assert stored(server) == before


def test_duplicate_and_replayed_batches(server):
    rs = [reading(100 + i) for i in range(20)]
    first = post(server, body_of(rs, batch_id="dup-1"))
    assert first.status_code == 200 and first.json()["stored"] == 20
    again = post(server, body_of(rs, batch_id="dup-1"))  # the uplink's retry after a lost answer
    assert again.status_code == 200 and again.json()["duplicate"] is True
    replay = post(server, body_of(rs[:5], batch_id="dup-1"))  # same id, other content
    assert replay.status_code == 409 and "other content" in replay.json()["error"]
    overlap = post(server, body_of(rs[10:] + [reading(200)], batch_id="dup-2"))
    assert overlap.json() | {"batch_id": None} == {
        "batch_id": None,
        "duplicate": False,
        "readings": 11,
        "stored": 1,
        "marks": 0,
        "already_stored": 10,
    }
    store = Store(server["db"])
    ids = store.reading_ids()
    want = {r.reading_id for r in rs} | {"r0000200"}
    assert want <= set(ids) and len(ids) == len(set(ids))


def test_windrows_upload_needs_a_token(server):
    geo = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": [[0, 0], [30, 0]]},
                "properties": {"id": "W1", "base_width_m": 2.8},
            }
        ],
    }
    assert server["http"].put("/api/windrows", json=geo).status_code == 401
    r = server["http"].put(
        "/api/windrows", json=geo, headers={"Authorization": f"Bearer {server['token']}"}
    )
    assert r.status_code == 200
    assert r.json()["plant_id"] == "plantA" and r.json()["windrows"] == 1
    bad = server["http"].put(
        "/api/windrows",
        json={"type": "Point"},
        headers={"Authorization": f"Bearer {server['token']}"},
    )
    assert bad.status_code == 400
    assert server["http"].get("/api/plant", params={"plant": "plantA"}).status_code == 401
    viewer = Store(server["db"]).add_user("viewer-a", "plantA", "viewer")
    plant = (
        server["http"]
        .get(
            "/api/plant", params={"plant": "plantA"}, headers={"Authorization": f"Bearer {viewer}"}
        )
        .json()
    )
    assert [f["properties"]["id"] for f in plant["features"]] == ["W1"]


def test_cli_errors_are_one_line(tmp_path: Path):
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "turner", "server", "--database", "mysql://nowhere/x"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--database" in r.stderr

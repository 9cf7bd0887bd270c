"""The plant server's ASGI app (Starlette).

Public: ``/health`` (200 when the database answers, else 503), ``/login``
and the static files. A turner's bearer token: ``POST /api/ingest``
(zstd-compressed Batch JSON), ``PUT /api/windrows`` (a detected-windrows
GeoJSON: identity kept by position), ``POST /api/jobs`` (a night's job
report, gateway/job_report.py) and reading its plant's ``/api/plan``. Plant
staff (a session from ``POST /api/login``, or a user's bearer token; see
server/auth.py), their own plant only: ``/`` the page, ``/api/me``,
``/api/plants``, ``/api/plant``, ``/api/windrows/{id}/daily``,
``/api/plan?date=``, ``/api/alerts?date=``, the hygienisation reports
(``/api/windrows/{id}/report``, ``/windrows/{id}/report`` printable HTML,
``/api/batches/{id}/report``, ``/batches/{id}/report``); operators also
``POST /api/lifecycle`` and ``POST /api/windrows/confirm`` (with the CSRF
token when signed in). Every refusal is a clear HTTP error with a JSON
``{"error": ...}`` body; nothing of a refused batch is stored, and a batch
or job report that arrives twice is stored once.
"""

from __future__ import annotations

import datetime as dt
import io
import json
import logging
from pathlib import Path
from typing import Any

import zstandard
from pydantic import ValidationError
from starlette.applications import Starlette
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    Response,
)
from starlette.routing import Route

from gateway.compost_record import Batch, describe
from gateway.job_report import JOBS_PATH, JobReport
from server.alerts import Alert
from server.auth import CSRF_HEADER, SESSION_COOKIE, LoginLimiter, Principal
from server.planner import Planner
from server.plant_config import PlantConfig, load_plant_config
from server.report_html import batch_report_html, windrow_report_html
from server.store import ReplayError, Store

_log = logging.getLogger("turner.server")

STATIC = Path(__file__).with_name("static")
MAX_BODY_BYTES = 2 * 1024 * 1024  # compressed
MAX_JSON_BYTES = 32 * 1024 * 1024  # after decompression (zip bombs stop here)
SIGN_IN_FIRST = (
    '<!doctype html><html><head><meta http-equiv="refresh" content="0; url=/login">'
    '<title>sign in</title></head><body><a href="/login">sign in</a></body></html>'
)


def plotly_js() -> Path:
    """plotly.js as the plotly package ships it (no CDN: plant PCs are often offline)."""
    import plotly

    return Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


def _error(status: int, message: str, **headers: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status, headers=headers or None)


async def _read_body(request: Request, limit: int) -> bytes | None:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        return None
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
    return b"".join(chunks)


def _day_param(request: Request, name: str = "date") -> dt.date | JSONResponse:
    raw = request.query_params.get(name)
    if not raw:
        return dt.datetime.now(dt.UTC).date()
    try:
        return dt.date.fromisoformat(raw)
    except ValueError:
        return _error(400, f"{name} must be YYYY-MM-DD, got {raw!r}")


async def _json_body(request: Request) -> dict[str, Any] | JSONResponse:
    body = await _read_body(request, MAX_BODY_BYTES)
    if body is None:
        return _error(413, "body too large")
    try:
        doc = json.loads(body)
    except (ValueError, UnicodeDecodeError) as err:
        return _error(400, f"not JSON: {err}")
    if not isinstance(doc, dict):
        return _error(400, "expected a JSON object")
    return doc


class AlertSink:
    """Where new alerts go: the metrics (current count per plant and kind) and the
    plant's webhook (each alert once; a failed POST is tried again next time)."""

    def __init__(self, store: Store, config: PlantConfig, metrics: Any = None) -> None:
        self.store = store
        self.config = config
        self.metrics = metrics
        self.webhook_failures = 0

    def publish(self, plant_id: str, alerts: list[Alert]) -> int:
        if self.metrics is not None:
            self.metrics.set_alerts(plant_id, alerts)
        url = self.config.rules(plant_id).alerts.webhook_url
        if not url:
            return 0
        import httpx

        sent = 0
        for a in alerts:
            key = f"webhook:{a.key}"
            if not self.store.mark_alert_sent(plant_id, key):
                continue
            try:
                r = httpx.post(url, json={"plant_id": plant_id, **a.to_json()}, timeout=5.0)
                ok = r.status_code < 300
            except httpx.HTTPError:
                ok = False
            if ok:
                sent += 1
            else:
                self.webhook_failures += 1
                self.store.unmark_alert_sent(plant_id, key)
                _log.warning("alert webhook %s failed for %s", url, a.key)
                break
        return sent


def create_app(store: Store, config: PlantConfig | None = None, metrics: Any = None) -> Starlette:
    config = config or load_plant_config(None)
    planner = Planner(store, config)
    sink = AlertSink(store, config, metrics)
    limiter = LoginLimiter()

    async def principal(request: Request) -> Principal | None:
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        token = token.strip()
        if scheme.lower() == "bearer" and token:
            user = await run_in_threadpool(store.user_by_token, token)
            if user is not None:
                return Principal("user", user[0], user[1], user[2])
            turner = await run_in_threadpool(store.authenticate, token)
            if turner is not None:
                return Principal("turner", turner[0], turner[1], "turner")
            return None
        sid = request.cookies.get(SESSION_COOKIE)
        if sid:
            sess = await run_in_threadpool(store.session, sid)
            if sess is not None:
                return Principal("user", sess[0], sess[1], sess[2], csrf=sess[3])
        return None

    def _unauthorized() -> JSONResponse:
        return _error(401, "sign in or send a bearer token", **{"WWW-Authenticate": "Bearer"})

    async def reader(request: Request, turner_ok: bool = False) -> tuple[Principal, str] | Response:
        """The signed-in reader and the plant asked for (their own by default)."""
        who = await principal(request)
        if who is None:
            return _unauthorized()
        if who.kind == "turner" and not turner_ok:
            return _error(403, "a turner's token is for ingest and the plan only")
        plant_id = request.query_params.get("plant") or who.plant_id
        if plant_id != who.plant_id:
            return _error(403, f"{who.name} may not read plant {plant_id}")
        return who, plant_id

    async def changer(request: Request, role: str = "operator") -> Principal | Response:
        who = await principal(request)
        if who is None:
            return _unauthorized()
        if not who.at_least(role):
            return _error(403, f"needs the {role} role")
        if who.csrf is not None and request.headers.get(CSRF_HEADER) != who.csrf:
            return _error(403, "missing or wrong CSRF token (X-CSRF-Token)")
        return who

    async def authenticate(request: Request) -> tuple[str, str] | JSONResponse:
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            return _error(401, "missing bearer token", **{"WWW-Authenticate": "Bearer"})
        who = await run_in_threadpool(store.authenticate, token.strip())
        if who is None:
            return _error(401, "unknown token", **{"WWW-Authenticate": "Bearer"})
        return who

    def check_alerts(plant_id: str, day: dt.date) -> None:
        try:
            sink.publish(plant_id, planner.alerts(plant_id, day))
        except Exception:  # an alert check never takes the ingest down
            _log.exception("alert check failed")

    async def page(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            if r.status_code == 401:  # a browser goes on to the sign-in page
                return HTMLResponse(SIGN_IN_FIRST, status_code=401)
            return r
        return HTMLResponse((STATIC / "index.html").read_text())

    async def login_page(request: Request) -> Response:
        return HTMLResponse((STATIC / "login.html").read_text())

    async def login(request: Request) -> Response:
        doc = await _json_body(request)
        if isinstance(doc, Response):
            return doc
        name, password = str(doc.get("name", "")), str(doc.get("password", ""))
        client = request.client.host if request.client else "?"
        keys = [f"ip:{client}", f"name:{name}"]
        wait = limiter.blocked_for_s(keys)
        if wait > 0:
            return _error(429, "too many failed sign-ins", **{"Retry-After": str(int(wait) + 1)})
        user = await run_in_threadpool(store.check_login, name, password)
        if user is None:
            limiter.failed(keys)
            return _error(401, "wrong name or password")
        limiter.succeeded(f"name:{name}")
        sid, csrf = await run_in_threadpool(store.new_session, user[0])
        resp = JSONResponse({"user": user[0], "plant_id": user[1], "role": user[2], "csrf": csrf})
        resp.set_cookie(
            SESSION_COOKIE, sid, max_age=12 * 3600, httponly=True, secure=True, samesite="strict"
        )
        return resp

    async def logout(request: Request) -> Response:
        who = await changer(request, "viewer")
        if isinstance(who, Response):
            return who
        sid = request.cookies.get(SESSION_COOKIE)
        if sid:
            await run_in_threadpool(store.end_session, sid)
        resp = JSONResponse({"signed_out": who.name})
        resp.delete_cookie(SESSION_COOKIE)
        return resp

    async def me(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        who, _ = r
        return JSONResponse(
            {"user": who.name, "plant_id": who.plant_id, "role": who.role, "csrf": who.csrf}
        )

    async def static(request: Request) -> Response:
        name = request.path_params["name"]
        if name == "plotly.min.js":
            return FileResponse(plotly_js(), media_type="text/javascript")
        path = STATIC / name
        if name not in {p.name for p in STATIC.iterdir()} or not path.is_file():
            return _error(404, "no such file")
        return FileResponse(path)

    async def health(request: Request) -> Response:
        ok = await run_in_threadpool(store.healthy)
        return JSONResponse(
            {"status": "ok" if ok else "database unreachable", "database": store.dialect},
            status_code=200 if ok else 503,
        )

    async def ingest(request: Request) -> Response:
        who = await authenticate(request)
        if isinstance(who, Response):
            return who
        turner_id, plant_id = who
        if request.headers.get("content-encoding", "").lower() != "zstd":
            return _error(415, "body must be zstd-compressed JSON (Content-Encoding: zstd)")
        body = await _read_body(request, MAX_BODY_BYTES)
        if body is None:
            return _error(413, f"batch larger than {MAX_BODY_BYTES} bytes compressed")
        try:
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(body)) as reader_:
                raw = reader_.read(MAX_JSON_BYTES + 1)
        except zstandard.ZstdError as err:
            return _error(400, f"not a zstd frame: {err}")
        if len(raw) > MAX_JSON_BYTES:
            return _error(413, f"batch larger than {MAX_JSON_BYTES} bytes uncompressed")
        try:
            doc = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as err:
            return _error(400, f"not JSON: {err}")
        try:
            batch = Batch.model_validate(doc)
        except ValidationError as err:
            return _error(422, f"not a batch: {describe(err)}")
        if batch.turner_id != turner_id:
            return _error(403, f"token of {turner_id} cannot send for {batch.turner_id}")
        try:
            result = await run_in_threadpool(store.ingest, batch, turner_id, plant_id)
        except ReplayError as err:
            return _error(409, str(err))
        except Exception as err:  # database down: the uplink keeps the batch and retries
            _log.exception("ingest failed")
            return _error(503, f"database error: {type(err).__name__}")
        day = max(r.time_utc for r in batch.readings).date()
        task = BackgroundTask(check_alerts, plant_id, day) if result.stored else None
        return JSONResponse(result.to_json(), background=task)

    async def post_job(request: Request) -> Response:
        who = await authenticate(request)
        if isinstance(who, Response):
            return who
        turner_id, plant_id = who
        doc = await _json_body(request)
        if isinstance(doc, Response):
            return doc
        try:
            report = JobReport.model_validate(doc)
        except ValidationError as err:
            return _error(422, f"not a job report: {describe(err)}")
        if report.turner_id != turner_id:
            return _error(403, f"token of {turner_id} cannot report for {report.turner_id}")
        try:
            result = await run_in_threadpool(store.record_job, report, plant_id)
        except ReplayError as err:
            return _error(409, str(err))
        except Exception as err:
            _log.exception("job report failed")
            return _error(503, f"database error: {type(err).__name__}")
        task = BackgroundTask(check_alerts, plant_id, report.plan_day + dt.timedelta(days=1))
        return JSONResponse(result, background=task)

    async def put_windrows(request: Request) -> Response:
        who = await authenticate(request)
        if isinstance(who, Response):
            return who
        body = await _read_body(request, MAX_JSON_BYTES)
        if body is None:
            return _error(413, "GeoJSON too large")
        try:
            doc = json.loads(body)
            check_windrows(doc)
        except (ValueError, KeyError, TypeError) as err:
            return _error(400, f"not a windrows FeatureCollection: {err}")
        result = await run_in_threadpool(store.detect_windrows, who[1], doc)
        return JSONResponse({"plant_id": who[1], **result})

    async def confirm(request: Request) -> Response:
        who = await changer(request)
        if isinstance(who, Response):
            return who
        doc = await _json_body(request)
        if isinstance(doc, Response):
            return doc
        det, wid = doc.get("detected_id"), doc.get("windrow_id")
        if not isinstance(det, str) or not (wid is None or isinstance(wid, str)):
            return _error(400, "detected_id (string) and windrow_id (string or null)")
        ok = await run_in_threadpool(store.confirm_match, who.plant_id, det, wid)
        if not ok:
            return _error(404, f"no pending match {det!r}")
        return JSONResponse({"detected_id": det, "windrow_id": wid or det})

    async def lifecycle(request: Request) -> Response:
        who = await changer(request)
        if isinstance(who, Response):
            return who
        doc = await _json_body(request)
        if isinstance(doc, Response):
            return doc
        try:
            wid = str(doc["windrow_id"])
            days = {
                k: (dt.date.fromisoformat(doc[k]) if doc.get(k) else None)
                for k in ("set_up_day", "curing_day", "broken_up_day")
            }
            if days["set_up_day"] is None:
                raise KeyError("set_up_day")
        except (KeyError, ValueError, TypeError) as err:
            return _error(400, f"lifecycle: windrow_id and set_up_day (YYYY-MM-DD) needed: {err}")
        await run_in_threadpool(
            store.set_life,
            who.plant_id,
            wid,
            days["set_up_day"],
            str(doc.get("batch_id", "")),
            str(doc.get("material", "")),
            days["curing_day"],
            days["broken_up_day"],
        )
        return JSONResponse({"plant_id": who.plant_id, "windrow_id": wid, "recorded": True})

    async def plants(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        return JSONResponse({"plants": [r[1]]})

    async def plant(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        return JSONResponse(await run_in_threadpool(store.plant_map, r[1]))

    async def windrow_daily(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        q = request.query_params
        try:
            start = dt.date.fromisoformat(q["from"]) if "from" in q else None
            end = dt.date.fromisoformat(q["to"]) if "to" in q else None
        except ValueError as err:
            return _error(400, f"from/to must be YYYY-MM-DD: {err}")
        series = await run_in_threadpool(
            store.daily_series, r[1], request.path_params["windrow_id"], start, end
        )
        return JSONResponse({"windrow_id": request.path_params["windrow_id"], "days": series})

    async def plan(request: Request) -> Response:
        r = await reader(request, turner_ok=True)
        if isinstance(r, Response):
            return r
        day = _day_param(request)
        if isinstance(day, Response):
            return day
        return JSONResponse(await run_in_threadpool(planner.plan, r[1], day))

    async def recent_jobs(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        return JSONResponse({"jobs": await run_in_threadpool(store.recent_jobs, r[1])})

    async def alerts(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        day = _day_param(request)
        if isinstance(day, Response):
            return day
        found = await run_in_threadpool(planner.alerts, r[1], day)
        if metrics is not None:
            metrics.set_alerts(r[1], found)
        return JSONResponse(
            {"plant_id": r[1], "day": day.isoformat(), "alerts": [a.to_json() for a in found]}
        )

    async def windrow_report(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        wid = request.path_params["windrow_id"]
        doc = await run_in_threadpool(planner.report_json, r[1], wid)
        if doc is None:
            return _error(404, f"no windrow {wid} in plant {r[1]}")
        if request.url.path.startswith("/api/"):
            return JSONResponse(doc)
        return HTMLResponse(windrow_report_html(doc))

    async def batch_report(request: Request) -> Response:
        r = await reader(request)
        if isinstance(r, Response):
            return r
        bid = request.path_params["batch_id"]
        doc = await run_in_threadpool(planner.batch_report, r[1], bid)
        if not doc["windrows"]:
            return _error(404, f"no windrow of batch {bid} in plant {r[1]}")
        if request.url.path.startswith("/api/"):
            return JSONResponse(doc)
        return HTMLResponse(batch_report_html(doc))

    return Starlette(
        routes=[
            Route("/", page),
            Route("/login", login_page),
            Route("/static/{name}", static),
            Route("/health", health),
            Route("/api/login", login, methods=["POST"]),
            Route("/api/logout", logout, methods=["POST"]),
            Route("/api/me", me),
            Route("/api/ingest", ingest, methods=["POST"]),
            Route(JOBS_PATH, post_job, methods=["POST"]),
            Route("/api/windrows", put_windrows, methods=["PUT"]),
            Route("/api/windrows/confirm", confirm, methods=["POST"]),
            Route("/api/lifecycle", lifecycle, methods=["POST"]),
            Route("/api/plants", plants),
            Route("/api/plant", plant),
            Route("/api/plan", plan),
            Route("/api/alerts", alerts),
            Route("/api/jobs/recent", recent_jobs),
            Route("/api/windrows/{windrow_id}/daily", windrow_daily),
            Route("/api/windrows/{windrow_id}/report", windrow_report),
            Route("/windrows/{windrow_id}/report", windrow_report),
            Route("/api/batches/{batch_id}/report", batch_report),
            Route("/batches/{batch_id}/report", batch_report),
        ]
    )


def check_windrows(doc: Any) -> None:
    """A detected-windrows FeatureCollection: LineString ridges with an ``id``."""
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise ValueError("type must be FeatureCollection")
    for i, f in enumerate(doc["features"]):
        geom = f["geometry"]
        if geom.get("type") != "LineString" or len(geom.get("coordinates", [])) < 2:
            raise ValueError(f"feature {i}: geometry must be a LineString of 2+ points")
        if (f.get("properties") or {}).get("id") is None:
            raise ValueError(f"feature {i}: properties.id is missing")

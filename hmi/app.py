"""`turner hmi`: the operator's tablet page on the machine's Wi-Fi (Starlette, HTTPS).

- Sign-in (``POST /api/login``) against the HMI's own users file (scrypt,
  gateway/users.py; `turner certs` makes it): roles ``operator`` (may act) and
  ``viewer`` (sees everything, may press nothing: 403). Server-side sessions
  (websec/auth.py: idle timeout, absolute lifetime; the cookie is HttpOnly,
  Secure, SameSite=Strict), the session's CSRF token in ``X-CSRF-Token`` on every
  action, failed sign-ins limited per address and per name (429).
- Live view: ``GET /api/state`` (one snapshot) and ``GET /api/stream``
  (server-sent events: each change of the PLC's Status or Job, at most every
  50 ms, and at least every 150 ms: over 5 updates per second when nothing moves);
  the page shows a banner when its data is older than 1 s.
- Map: ``GET /api/map`` (the windrows navigation plans on, from Job/Windrows;
  when each was last turned from the job reports kept here; the ones the plant
  server says are due tonight)
  and ``GET /map.png`` (the plant's top view from the LiDAR map).
- The job: ``POST /api/job/plan`` (windrows) -> ``/api/job/start`` (the
  operator's arm: the PLC in STOCK at measured standstill; the PLC checks it
  again, and the panel confirms where the site asks) -> ``/api/job/stop``
  (stop following and a disable back to stock) and ``/api/reset``. The job
  report is written here when a job ends (whether or not a tablet is open)
  and handed to the PLC's uplink for the plant server.

Everything the page loads is served from hmi/static/ (no internet on a plant).
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Route

from gateway.job_report import JobReport
from gateway.opcua_contract import (
    JOB,
    JOB_OPERATOR_METHODS,
    JOB_PLAN,
    JOB_PROGRESS,
    JOB_REQUEST,
    JOB_WINDROWS,
    LAST_EVENT,
    LAST_EVENT_TIME,
    LAST_REFUSAL,
    LAST_REFUSAL_TIME,
)
from hmi.plc_link import PlcLink, PlcLinkError
from websec.auth import CSRF_HEADER, LoginLimiter, SessionTable, csrf_ok

_log = logging.getLogger(__name__)
STATIC = Path(__file__).parent / "static"
SESSION_COOKIE = "turner_hmi_session"
STREAM_MIN_S = 0.05  # at most 20 updates per second ...
STREAM_MAX_S = 0.15  # ... and at least 6 (5 asked for, with room)
STANDSTILL_MPS = 0.02  # measured track speed below this: standing (the PLC checks too)
TRAIL_POINTS = 2000
_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
}
_SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; "
    "style-src 'self'; script-src 'self'; connect-src 'self'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


@dataclass
class HmiSettings:
    """What `turner hmi` is given (turner/hmi.py has the options)."""

    endpoint: str
    pki_dir: Path
    operator_user: str
    operator_password: str
    users_file: Path
    map_image: Path | None = None  # the top view (PNG) and its bounds in map coordinates
    map_bounds: tuple[float, float, float, float] | None = None
    reports_dir: Path = Path("hmi-reports")
    turner_id: str = "turner-1"
    plant_url: str = ""  # the plant server, for tonight's plan (GET /api/plan)
    plant_token: str = ""
    plant_ca: str | None = None
    idle_s: float = 1800.0
    lifetime_s: float = 12 * 3600.0
    hold_s: float = 1.5  # the page's hold-to-confirm on Start


def _iso(v: Any) -> Any:
    if isinstance(v, dt.datetime):
        if v.year < 1700:
            return None  # OPC UA's "never"
        return v.astimezone(dt.UTC).isoformat()
    return v


def _json_var(text: Any) -> dict[str, Any]:
    try:
        doc = json.loads(text) if text else {}
    except (TypeError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


@dataclass
class JobBook:
    """The jobs this HMI saw run: their report, kept on the machine and sent on."""

    folder: Path
    turner_id: str
    current: dict[str, Any] = field(default_factory=dict)
    reported: set[str] = field(default_factory=set)
    last_turned: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        for path in sorted(self.folder.glob("job-*.json")):
            with contextlib.suppress(ValueError, OSError, KeyError, TypeError):
                doc = json.loads(path.read_text())
                self.reported.add(doc["job_id"])
                for t in doc.get("turned", []):
                    self.last_turned[str(t["windrow_id"])] = t["end_utc"]

    def observe(
        self, progress: dict[str, Any], plan: dict[str, Any], mode: str, event: str
    ) -> dict[str, Any] | None:
        """Follow one progress snapshot; the finished job's report once, else None."""
        job_id = progress.get("job_id") or ""
        if not job_id or job_id in self.reported:
            return None
        cur = self.current
        if cur.get("job_id") != job_id:
            cur.clear()
            cur.update(job_id=job_id, started=None, windrows={}, reactions=[], last_mode=mode)
        state = progress.get("state", "")
        now = dt.datetime.now(dt.UTC).isoformat()
        if state == "following" and cur["started"] is None:
            cur["started"] = now
        if cur["last_mode"] == "AUTO" and mode not in ("AUTO", "") and state != "stopped":
            # the PLC's reason comes with the slower part of its Status: filled in below
            cur["reactions"].append({"time_utc": now, "mode": mode, "reason": ""})
            cur["event_before"] = event
        if (
            cur["reactions"]
            and not cur["reactions"][-1]["reason"]
            and event != cur.get("event_before")
        ):
            cur["reactions"][-1]["reason"] = event
        cur["last_mode"] = mode
        for wid, share in (progress.get("coverage") or {}).items():
            w = cur["windrows"].setdefault(wid, {"start_utc": None, "end_utc": None, "cov": 0.0})
            if share > 0 and w["start_utc"] is None:
                w["start_utc"] = now
            if share > w["cov"]:
                w["cov"], w["end_utc"] = share, now
        cur["distance_m"] = progress.get("s_m", 0.0)
        if state not in ("done", "stopped") or cur["started"] is None:
            return None
        self.reported.add(job_id)
        turned = [
            {
                "windrow_id": wid,
                "start_utc": w["start_utc"],
                "end_utc": w["end_utc"],
                "coverage": round(min(max(w["cov"], 0.0), 1.0), 3),
            }
            for wid, w in cur["windrows"].items()
            if w["start_utc"] is not None
        ]
        skipped = [
            {"windrow_id": wid, "reason": f"stopped at {w['cov']:.0%}"}
            for wid, w in cur["windrows"].items()
            if w["start_utc"] is None
        ]
        report = {
            "turner_id": self.turner_id,
            "job_id": job_id,
            "plan_day": dt.date.today().isoformat(),
            "started_utc": cur["started"],
            "finished_utc": now,
            "turned": turned,
            "skipped": skipped,
        }
        full = {
            **report,
            "state": state,
            "distance_m": cur.get("distance_m", 0.0),
            "planned_length_m": plan.get("length_m"),
            "duration_s": round(
                (
                    dt.datetime.fromisoformat(now) - dt.datetime.fromisoformat(cur["started"])
                ).total_seconds(),
                1,
            ),
            "safety_reactions": cur["reactions"],  # the PLC's (navigation's: "navigation")
            "navigation": list(progress.get("reactions") or []),
        }
        (self.folder / f"{job_id}.json").write_text(json.dumps(full, indent=1) + "\n")
        for t in turned:
            self.last_turned[t["windrow_id"]] = t["end_utc"]
        return report


class Hmi:
    """The HMI process's state: the PLC link, sessions, the job book, the map."""

    def __init__(self, settings: HmiSettings) -> None:
        from gateway.users import UserStore

        self.settings = settings
        self.users = UserStore.load(settings.users_file)
        self.sessions = SessionTable(settings.idle_s, settings.lifetime_s)
        self.limiter = LoginLimiter()
        self.changed = asyncio.Event()
        self.link = PlcLink(
            settings.endpoint,
            settings.pki_dir,
            settings.operator_user,
            settings.operator_password,
            on_change=self._on_change,
        )
        self.book = JobBook(settings.reports_dir, settings.turner_id)
        self.trail: list[list[float]] = []
        self.due: list[str] = []
        self.due_note = ""
        self.messages: list[str] = []
        self._tasks: list[asyncio.Task] = []
        self._last_pose: Any = None

    def _on_change(self) -> None:
        self.changed.set()

    @property
    def windrows(self) -> list[dict[str, Any]]:
        """The windrows navigation plans on (Job/Windrows): the map's and the only
        ones a job may name."""
        doc = _json_var(self.link.values.get(f"{JOB}.{JOB_WINDROWS}"))
        return [w for w in doc.get("windrows", []) if isinstance(w, dict) and "id" in w]

    async def start(self) -> None:
        self._tasks = [
            asyncio.create_task(self.link.run(), name="hmi-plc-link"),
            asyncio.create_task(self._watch_jobs(), name="hmi-jobs"),
            asyncio.create_task(self._fetch_due(), name="hmi-due"),
        ]

    async def stop(self) -> None:
        self.link.stop()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t

    # ------------------------------------------------------------ the view
    def snapshot(self) -> dict[str, Any]:
        v = self.link.values
        now = time.time()
        progress = _json_var(v.get(f"{JOB}.{JOB_PROGRESS}"))
        plan = _json_var(v.get(f"{JOB}.{JOB_PLAN}"))
        request = _json_var(v.get(f"{JOB}.{JOB_REQUEST}"))
        pose = progress.get("pose")
        if pose and pose != self._last_pose:
            self._last_pose = pose
            self.trail.append([pose[0], pose[1]])
            del self.trail[:-TRAIL_POINTS]
        left, right = v.get("LeftTrackSpeed_mps", 0.0), v.get("RightTrackSpeed_mps", 0.0)
        return {
            "time_s": round(now, 3),
            "data_s": round(self.link.last_data_s, 3),
            "link": {"connected": self.link.connected, "error": self.link.last_error},
            "mode": v.get("Mode", ""),
            "last_event": v.get(LAST_EVENT, ""),
            "last_event_time": _iso(v.get(LAST_EVENT_TIME)),
            "last_refusal": v.get(LAST_REFUSAL, ""),
            "last_refusal_time": _iso(v.get(LAST_REFUSAL_TIME)),
            "cause": v.get("Cause", ""),
            "faults": list(v.get("Faults") or []),
            "clears": v.get("Clears", ""),
            "tracks": {
                "left_setpoint_mps": v.get("LeftTrackSetpoint", 0.0),
                "right_setpoint_mps": v.get("RightTrackSetpoint", 0.0),
                "left_mps": left,
                "right_mps": right,
            },
            "drum": {
                "setpoint_rps": v.get("DrumSetpoint", 0.0),
                "rps": v.get("DrumSpeed_rps", 0.0),
            },
            "standstill": abs(left) < STANDSTILL_MPS and abs(right) < STANDSTILL_MPS,
            "gnss": {"fix": progress.get("fix", ""), "sigma_m": progress.get("sigma_m")},
            "guard": {
                "state": v.get("GuardState", ""),
                "nearest_m": v.get("GuardObjectDistance_m"),
                "field_m": v.get("GuardFieldLength_m"),
                "off": bool(v.get("ProtectiveFieldOff", False)),
            },
            "links": {
                "nav_command_age_s": v.get("NavCommandAge_s"),
                "mcu_status_age_s": v.get("McuStatusAge_s"),
                "guard_status_age_s": v.get("GuardStatusAge_s"),
                "panel_age_s": v.get("PanelAge_s"),
                "comm": self.link.connected,
                "mcu_mode": v.get("McuMode", ""),
            },
            "maintenance": v.get("MaintenanceSwitch", ""),
            "panel_confirmation": not bool(v.get("PanelConfirmationOff", False)),
            "job": {"request": request, "plan": plan, "progress": progress},
            "pose": pose,
            "trail": self.trail[-400:],
            "messages": self.messages[-5:],
        }

    async def _watch_jobs(self) -> None:
        """Reports are written here, by the process: a closed tablet misses nothing."""
        while True:
            await asyncio.sleep(0.2)
            v = self.link.values
            progress = _json_var(v.get(f"{JOB}.{JOB_PROGRESS}"))
            plan = _json_var(v.get(f"{JOB}.{JOB_PLAN}"))
            report = self.book.observe(
                progress, plan, str(v.get("Mode", "")), str(v.get(LAST_EVENT, ""))
            )
            if report is None:
                continue
            try:
                JobReport.model_validate(report)
                await self.link.call(
                    JOB_OPERATOR_METHODS["report"], json.dumps(report), on_job=True
                )
                self.messages.append(f"job report {report['job_id']} sent to the uplink")
            except (PlcLinkError, ValueError) as err:
                self.messages.append(f"job report {report['job_id']} kept here, not sent: {err}")
            _log.info(self.messages[-1])

    async def _fetch_due(self, day: dt.date | None = None) -> None:
        """Tonight's due windrows from the plant server (preselected on the map)."""
        s = self.settings
        if not s.plant_url:
            self.due_note = "no plant server configured"
            return
        import httpx

        day = (day or dt.date.today()).isoformat()
        import ssl

        try:
            verify = ssl.create_default_context(cafile=s.plant_ca) if s.plant_ca else True
            async with httpx.AsyncClient(verify=verify, timeout=5.0) as http:
                resp = await http.get(
                    f"{s.plant_url.rstrip('/')}/api/plan",
                    params={"date": day},
                    headers={"Authorization": f"Bearer {s.plant_token}"},
                )
            if resp.status_code != 200:
                self.due_note = f"plant server: HTTP {resp.status_code}"
                return
            # all of them: the map shows (and preselects) those navigation has
            self.due = [str(d["windrow_id"]) for d in resp.json().get("due", [])]
            self.due_note = f"tonight's plan from the plant server ({day})"
        except (httpx.HTTPError, OSError, ValueError, KeyError, TypeError) as err:
            self.due_note = f"plant server not reachable ({type(err).__name__})"


def create_app(settings: HmiSettings, hmi: Hmi | None = None) -> Starlette:
    """The HMI's routes; ``hmi`` is made at start-up when not given."""
    state: dict[str, Hmi] = {}

    def the() -> Hmi:
        return state["hmi"]

    def _error(status: int, message: str, **headers: str) -> JSONResponse:
        return JSONResponse({"error": message}, status, headers=headers or None)

    def session_of(request: Request):  # -> websec.auth.Session | None
        return the().sessions.get(request.cookies.get(SESSION_COOKIE))

    def signed_in(request: Request) -> Any:
        s = session_of(request)
        if s is None:
            return _error(401, "sign in first (or your session expired)")
        return s

    def acting(request: Request) -> Any:
        """The operator's session with its CSRF token, or the refusal."""
        s = signed_in(request)
        if isinstance(s, Response):
            return s
        if not csrf_ok(s, request.headers.get(CSRF_HEADER)):
            return _error(403, "missing or wrong CSRF token: reload the page")
        if s.role != "operator":
            return _error(403, f"{s.user} is a viewer: viewers may look, not act")
        return s

    async def body(request: Request) -> dict[str, Any]:
        raw = await request.body()
        if len(raw) > 16384:
            return {}
        try:
            doc = json.loads(raw or b"{}")
        except ValueError:
            return {}
        return doc if isinstance(doc, dict) else {}

    async def page(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers=_SECURITY_HEADERS)

    async def static(request: Request) -> Response:
        name = request.path_params["name"]
        path = (STATIC / name).resolve()
        if path.parent != STATIC.resolve() or not path.is_file():
            return _error(404, "no such file")
        headers = dict(_SECURITY_HEADERS)
        headers["Cache-Control"] = "max-age=3600"
        return FileResponse(path, media_type=_TYPES.get(path.suffix), headers=headers)

    async def login(request: Request) -> Response:
        h = the()
        doc = await body(request)
        user, password = str(doc.get("user", "")), str(doc.get("password", ""))
        addr = request.client.host if request.client else "-"
        keys = [f"addr:{addr}", f"name:{user}"]
        wait = h.limiter.blocked_for_s(keys)
        if wait > 0:
            return _error(
                429,
                f"too many failed sign-ins: wait {wait:.0f} s",
                **{"Retry-After": str(int(wait) + 1)},
            )
        found = await run_in_threadpool(h.users.authenticate, user, password, f"web:{addr}")
        role = getattr(found, "turner_role", "")
        if found is None or role not in ("operator", "viewer"):
            h.limiter.failed(keys)
            return _error(401, "wrong user name or password")
        h.limiter.succeeded(f"name:{user}")
        sid, session = h.sessions.new(user, role)
        resp = JSONResponse({"user": user, "role": role, "csrf": session.csrf})
        resp.set_cookie(
            SESSION_COOKIE, sid, httponly=True, secure=True, samesite="strict", path="/"
        )
        return resp

    async def logout(request: Request) -> Response:
        the().sessions.end(request.cookies.get(SESSION_COOKIE))
        resp = JSONResponse({"ok": True})
        resp.delete_cookie(SESSION_COOKIE, path="/")
        return resp

    async def me(request: Request) -> Response:
        s = signed_in(request)
        if isinstance(s, Response):
            return s
        return JSONResponse(
            {"user": s.user, "role": s.role, "csrf": s.csrf, "hold_s": settings.hold_s}
        )

    async def state_view(request: Request) -> Response:
        s = signed_in(request)
        if isinstance(s, Response):
            return s
        return JSONResponse(the().snapshot())

    async def stream(request: Request) -> Response:
        s = signed_in(request)
        if isinstance(s, Response):
            return s
        h = the()

        async def events():
            last_sent = 0.0
            while True:
                if (
                    await request.is_disconnected()
                    or h.sessions.get(request.cookies.get(SESSION_COOKIE)) is None
                ):
                    break
                wait = max(STREAM_MIN_S - (time.monotonic() - last_sent), 0.0)
                if wait:
                    await asyncio.sleep(wait)
                h.changed.clear()
                yield f"data: {json.dumps(h.snapshot(), separators=(',', ':'))}\n\n"
                last_sent = time.monotonic()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(h.changed.wait(), STREAM_MAX_S)

        headers = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
        return StreamingResponse(events(), media_type="text/event-stream", headers=headers)

    async def map_view(request: Request) -> Response:
        s = signed_in(request)
        if isinstance(s, Response):
            return s
        h = the()
        windrows = [
            {**w, "last_turned": h.book.last_turned.get(w["id"]), "due": w["id"] in h.due}
            for w in h.windrows
        ]
        due = [w["id"] for w in windrows if w["due"]]
        xs = [p[0] for w in windrows for p in w.get("outline") or w.get("ridge") or []]
        ys = [p[1] for w in windrows for p in w.get("outline") or w.get("ridge") or []]
        bounds = settings.map_bounds or (
            (min(xs) - 15, min(ys) - 15, max(xs) + 15, max(ys) + 15) if xs else (0, 0, 100, 100)
        )
        return JSONResponse(
            {
                "windrows": windrows,
                "bounds": list(bounds),
                "image": "/map.png" if settings.map_image else None,
                "due": due,
                "due_note": h.due_note,
            }
        )

    async def map_png(request: Request) -> Response:
        s = signed_in(request)
        if isinstance(s, Response):
            return s
        if settings.map_image is None or not settings.map_image.is_file():
            return _error(404, "no map image")
        return FileResponse(settings.map_image, media_type="image/png")

    def _refuse_machine(message: str) -> JSONResponse:
        return _error(409, message)

    async def job_plan(request: Request) -> Response:
        s = acting(request)
        if isinstance(s, Response):
            return s
        h = the()
        doc = await body(request)
        ids = [str(w).strip() for w in doc.get("windrows") or [] if str(w).strip()]
        if not ids:
            return _error(400, "pick at least one windrow")
        known = {w["id"] for w in h.windrows}
        unknown = [w for w in ids if w not in known]
        if not known:
            return _refuse_machine("navigation has not told its windrows yet: wait for it")
        if unknown:
            return _error(
                400,
                f"windrow {', '.join(unknown)} does not exist on this plant's map "
                f"(it has {', '.join(sorted(known, key=_natural))}): nothing was sent",
            )
        try:
            (job_id,) = await h.link.call(JOB_OPERATOR_METHODS["plan"], ",".join(ids), on_job=True)
        except PlcLinkError as err:
            return _refuse_machine(str(err))
        return JSONResponse({"job_id": job_id, "windrows": ids})

    async def job_start(request: Request) -> Response:
        s = acting(request)
        if isinstance(s, Response):
            return s
        h = the()
        doc = await body(request)
        snap = h.snapshot()
        plan = snap["job"]["plan"]
        job_id = str(doc.get("job_id", ""))
        if not plan or plan.get("job_id") != job_id:
            return _error(400, "plan the job first (no plan for this job)")
        if not plan.get("drivable"):
            return _error(400, f"this plan cannot be driven: {plan.get('why', '')}")
        if float(doc.get("held_s", 0.0)) < settings.hold_s:
            return _error(400, f"hold Start for {settings.hold_s:g} s to confirm")
        if snap["mode"] != "STOCK":
            return _refuse_machine(f"the PLC is in {snap['mode'] or 'no mode'}: Start needs STOCK")
        if not snap["standstill"]:
            return _refuse_machine("the machine is moving: Start needs it standing")
        progress = snap["job"]["progress"]
        try:
            if progress.get("job_id") != job_id or progress.get("state") != "waiting for arm":
                await h.link.call(JOB_OPERATOR_METHODS["start"], job_id, on_job=True)
            await h.link.operator("arm")
        except PlcLinkError as err:
            return _refuse_machine(str(err))
        confirm = " confirm at the panel" if snap["panel_confirmation"] else ""
        return JSONResponse({"ok": True, "message": f"arm sent;{confirm}".rstrip(";")})

    async def job_stop(request: Request) -> Response:
        s = acting(request)
        if isinstance(s, Response):
            return s
        h = the()
        doc = await body(request)
        errors = []
        job_id = str(doc.get("job_id", ""))
        if job_id:
            try:
                await h.link.call(JOB_OPERATOR_METHODS["stop"], job_id, on_job=True)
            except PlcLinkError as err:
                errors.append(str(err))
        try:
            await h.link.operator("disable")
        except PlcLinkError as err:
            errors.append(str(err))
        if errors:
            return _refuse_machine("; ".join(errors))
        return JSONResponse({"ok": True})

    async def operator_act(request: Request) -> Response:
        s = acting(request)
        if isinstance(s, Response):
            return s
        action = request.path_params["action"]
        if action not in ("reset", "disable"):
            return _error(404, "no such act")
        try:
            await the().link.operator(action)
        except PlcLinkError as err:
            return _refuse_machine(str(err))
        return JSONResponse({"ok": True})

    async def startup() -> None:
        h = hmi or Hmi(settings)
        state["hmi"] = h
        await h.start()

    async def shutdown() -> None:
        await state["hmi"].stop()

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette):
        await startup()
        try:
            yield
        finally:
            await shutdown()

    return Starlette(
        routes=[
            Route("/", page),
            Route("/static/{name}", static),
            Route("/map.png", map_png),
            Route("/api/login", login, methods=["POST"]),
            Route("/api/logout", logout, methods=["POST"]),
            Route("/api/me", me),
            Route("/api/state", state_view),
            Route("/api/stream", stream),
            Route("/api/map", map_view),
            Route("/api/job/plan", job_plan, methods=["POST"]),
            Route("/api/job/start", job_start, methods=["POST"]),
            Route("/api/job/stop", job_stop, methods=["POST"]),
            Route("/api/{action}", operator_act, methods=["POST"]),
        ],
        lifespan=lifespan,
    )


def _natural(text: str) -> tuple[int, str]:
    return (int(text), "") if text.isdigit() else (1 << 30, text)

"""Navigation's side of the operator's job: plan it, follow it, say how it goes.

The HMI asks through the PLC's OPC-UA server (Turner/Job, gateway/opcua_job.py:
the operator's Plan, Start and Stop land in ``Job/Request``); navigation reads
the request over its own session (navigation's credentials: it never gets the
operator's), plans the route through the named windrows from where the machine
stands (nav/route), answers with ``PublishPlan`` (length, time, turns, the route
itself for the map, or why it cannot be driven) and, five times a second, with
``PublishProgress`` (windrow i of n, coverage of the current one, lateral error,
time left, the pose and the fix).

A Start loads the plan into the follower; the follower still waits for the PLC
in AUTO (the operator's Arm, the PLC's own checks): the job cannot move the
machine. When the PLC leaves AUTO (a protective stop, a fault) the follower
stops; once the PLC is back in STOCK (the operator's reset) the rest of the
route is loaded and waits for the next Arm. A Stop (the HMI also disables)
ends the job. Closing the tablet changes nothing here: the job is navigation's
and the PLC's.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from gateway.opcua_contract import (
    JOB,
    JOB_NAVIGATION_METHODS,
    JOB_REQUEST,
    NAMESPACE_URI,
    TURNER,
)
from nav.follow_plan import FollowPlan
from nav.path import Path

_log = logging.getLogger(__name__)
PROGRESS_PERIOD_S = 0.2  # 5 Hz: the HMI's live view
ROUTE_POINTS_MAX = 600  # the route drawn on the HMI's map (downsampled)


@dataclass(frozen=True)
class JobFiles:
    """Where navigation finds the plant (`turner nav --job-windrows/--job-site`)."""

    windrows: FilePath  # windrows.geojson (turner windrows detect)
    site: FilePath  # the site's boundary, obstacles and park pose
    workdir: FilePath  # each job's route.geojson goes here
    offset_xy_m: tuple[float, float] = (0.0, 0.0)  # map coordinates of the local origin
    order: str = "given"
    park: bool = True


def idle_plan() -> FollowPlan:
    """What the follower holds while no job runs: never started, it commands zero."""
    return FollowPlan("idle", Path([[0.0, 0.0], [1.0, 0.0]]), 0.1)


@dataclass
class PlannedJob:
    job_id: str
    plan: FollowPlan
    windrow_s: tuple[tuple[str, float, float], ...]  # (id, s0, s1) along the plan's path
    doc: dict[str, Any]


def plan_job(
    files: JobFiles,
    job_id: str,
    windrow_ids: list[str],
    start_local: tuple[float, float, float],
    config: Any,
    speed_mps: float | None = None,
) -> tuple[dict[str, Any], PlannedJob | None]:
    """(the plan document, the job) or (the document saying why not, None)."""
    import shapely

    from nav.follow_plan import route_from_spec
    from nav.route.geojson import read_route, write_route
    from nav.route.planner import RouteParams, check_route, plan_route
    from nav.route.site import RouteError, read_site
    from nav.windrows.geojson import read_windrows
    from nav.windrows.model import WindrowError

    t0 = time.perf_counter()
    ox, oy = files.offset_xy_m
    try:
        ids = [int(w) for w in windrow_ids]
    except ValueError:
        return {"drivable": False, "why": f"windrow ids are numbers, got {windrow_ids}"}, None
    try:
        windrows, detected = read_windrows(files.windrows)
        known = sorted(w.id for w in windrows)
        missing = [i for i in ids if i not in known]
        if missing:
            return {
                "drivable": False,
                "why": f"windrow {', '.join(map(str, missing))} does not exist "
                f"(the map has {', '.join(map(str, known))})",
            }, None
        site = read_site(files.site)
        obstacles = list(site.obstacles) + [
            (f"obstacle {k + 1}", shapely.Polygon(o.outline)) for k, o in enumerate(detected)
        ]
        m, r = config.machine, config.route
        params = RouteParams(
            min_turn_radius_m=r.min_turn_radius_m,
            lead_in_m=r.lead_in_m,
            run_out_m=r.run_out_m,
            lead_out_m=r.lead_out_m,
            clearance_m=r.clearance_m,
            length_m=m.length_m,
            outer_width_m=m.outer_width_m,
            clear_width_m=m.clear_width_m,
        )
        x, y, yaw = start_local
        route = plan_route(
            windrows,
            ids,
            (x + ox, y + oy, yaw),
            site.boundary,
            obstacles,
            site.park if files.park else None,
            files.order,
            params,
        )
        checks = check_route(route, windrows, site.boundary, obstacles)
        if checks["violations"]:
            raise RouteError("the route fails its exact check: " + "; ".join(checks["violations"]))
    except (RouteError, WindrowError, ValueError, OSError) as err:
        return {"drivable": False, "why": str(err).replace("--select: ", "")}, None
    files.workdir.mkdir(parents=True, exist_ok=True)
    route_file = files.workdir / f"{job_id}.route.geojson"
    write_route(route_file, route, checks)
    speed = speed_mps or config.route.speed_mps
    # the file relative to the plan's own place (here: the route file itself)
    spec = {"kind": "route", "file": route_file.name, "offset_xy_m": [ox, oy], "speed_mps": speed}
    path, speed, drum_s = route_from_spec(spec, route_file)
    plan = FollowPlan(job_id, path, speed, None, None, "tracker", drum_s)
    follow = read_route(route_file)
    windrow_s = tuple((str(w), a, b) for w, a, b in follow.windrow_s)
    pts = follow.points
    step = max(1, len(pts) // ROUTE_POINTS_MAX)
    shown = np.vstack([pts[::step], pts[-1:]])
    turns = sum(1 for s in route.segments if s.kind == "turn")
    doc = {
        "drivable": True,
        "windrows": [str(w) for w, _rev in route.order],
        "order": [{"windrow_id": str(w), "reverse": rev} for w, rev in route.order],
        "length_m": round(route.length_m, 1),
        "time_s": round(route.length_m / speed, 0),
        "turns": turns,
        "speed_mps": speed,
        "windrow_s": [[w, round(a, 2), round(b, 2)] for w, a, b in windrow_s],
        "route_xy": [[round(float(px), 2), round(float(py), 2)] for px, py in shown],
        "planned_in_s": round(time.perf_counter() - t0, 2),
    }
    return doc, PlannedJob(job_id, plan, windrow_s, doc)


def rest_of(plan: FollowPlan, s_m: float) -> tuple[FollowPlan, float]:
    """The plan from arc length ``s_m`` on (after an interruption): (plan, offset)."""
    pts, s = plan.path.points, plan.path.s
    k = int(np.clip(np.searchsorted(s, s_m), 0, len(s) - 2))
    sub = Path(pts[k:])
    offset = float(s[k])
    drum = tuple((max(a - offset, 0.0), b - offset) for a, b in plan.drum_s if b > offset)
    return replace(plan, path=sub, drum_s=drum), offset


class JobRunner:
    """The job's state machine over navigation's session (see the module's doc)."""

    def __init__(
        self,
        files: JobFiles,
        config: Any,
        out: Callable[..., None] = print,
        planner: Callable[..., tuple[dict[str, Any], PlannedJob | None]] = plan_job,
    ) -> None:
        self.files = files
        self.config = config
        self.out = out
        self.planner = planner
        self.seq_seen = 0
        self.job: PlannedJob | None = None
        self.state = "idle"
        self.reason = ""
        self.offset_m = 0.0  # where the loaded (rest of the) plan starts on the job's path
        self.s_max_m = 0.0
        self.started_unix: float | None = None
        self.reactions: list[dict[str, Any]] = []
        self._nodes: tuple[Any, ...] | None = None
        self._client: Any = None
        self._first = True
        self.job_id_asked = ""

    async def _resolve(self, client: Any) -> tuple[Any, ...]:
        if self._client is not client or self._nodes is None:
            ns = await client.get_namespace_index(NAMESPACE_URI)
            job = await client.nodes.objects.get_child([f"{ns}:{TURNER}", f"{ns}:{JOB}"])
            request = await job.get_child(f"{ns}:{JOB_REQUEST}")
            plan = await job.get_child(f"{ns}:{JOB_NAVIGATION_METHODS['plan']}")
            progress = await job.get_child(f"{ns}:{JOB_NAVIGATION_METHODS['progress']}")
            self._nodes = (job, request, plan.nodeid, progress.nodeid)
            self._client = client
            windrows = await job.get_child(f"{ns}:{JOB_NAVIGATION_METHODS['windrows']}")
            await job.call_method(windrows.nodeid, "", json.dumps(self.map_windrows()))
            if self._first:  # a request from before this process started is not ours
                self._first = False
                self.seq_seen = _seq(await request.read_value())
        return self._nodes

    def map_windrows(self) -> dict[str, Any]:
        """The windrows navigation plans on, for the HMI's map (map coordinates,
        thinned to a few dozen vertices each)."""
        from nav.windrows.geojson import read_windrows

        try:
            windrows, _obstacles = read_windrows(self.files.windrows)
        except Exception as err:  # noqa: BLE001 - the map says why it is empty
            return {"windrows": [], "error": str(err)}

        def thin(a: Any, n: int) -> list[list[float]]:
            a = np.asarray(a)[:, :2]
            return [[round(float(x), 2), round(float(y), 2)] for x, y in a[:: max(1, len(a) // n)]]

        return {
            "windrows": [
                {"id": str(w.id), "ridge": thin(w.ridge, 40), "outline": thin(w.base_outline, 60)}
                for w in windrows
            ]
        }

    async def run(self, follower: Any, nav: Any, stop: asyncio.Event) -> None:
        """Until ``stop``: read the request, act, publish the progress at 5 Hz."""
        planning: asyncio.Future | None = None
        while not stop.is_set():
            client = getattr(nav, "client", None)
            if client is not None and nav.connected:
                try:
                    job_node, request, plan_id, progress_id = await self._resolve(client)
                    doc = _parse(await request.read_value())
                    if doc and int(doc.get("seq", 0)) > self.seq_seen and planning is None:
                        self.seq_seen = int(doc["seq"])
                        planning = await self._request(doc, follower, job_node, plan_id)
                    if planning is not None and planning.done():
                        try:
                            planned_doc, job_id = planning.result()
                        except Exception as err:  # noqa: BLE001 - a plan that failed says why
                            job_id = self.job_id_asked
                            planned_doc = {"drivable": False, "why": f"planning failed: {err}"}
                            self.state, self.reason, self.job = "not drivable", str(err), None
                            _log.exception("planning failed")
                        planning = None
                        await job_node.call_method(
                            plan_id, job_id, json.dumps(planned_doc, separators=(",", ":"))
                        )
                    self._track(follower, nav)
                    await job_node.call_method(
                        progress_id,
                        self.job.job_id if self.job else "",
                        json.dumps(self.progress(follower, nav), separators=(",", ":")),
                    )
                except Exception as err:  # noqa: BLE001 - a lost link: the next connect resolves again
                    self._nodes = None
                    _log.warning("job link: %s: %s", type(err).__name__, err)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), PROGRESS_PERIOD_S)

    async def _request(
        self, doc: dict[str, Any], follower: Any, job_node: Any, plan_id: Any
    ) -> asyncio.Future | None:
        action, job_id = doc.get("action"), str(doc.get("job_id", ""))
        if action == "plan":
            self.job_id_asked = job_id
            self._unload(follower, "idle")
            self.job = None
            self.state = "planning"
            windrows = [str(w) for w in doc.get("windrows", [])]
            pose = self._pose_local(follower)
            if pose is None:
                self.state = "idle"
                fut = asyncio.get_running_loop().create_future()
                fut.set_result(({"drivable": False, "why": "no position yet (GNSS)"}, job_id))
                return fut
            self.out(f"JOB {job_id}: planning through windrows {','.join(windrows)}")
            loop = asyncio.get_running_loop()

            def work() -> tuple[dict[str, Any], str]:
                plan_doc, job = self.planner(self.files, job_id, windrows, pose, self.config)
                self._planned = job
                return plan_doc, job_id

            self._planned = None
            fut = loop.run_in_executor(None, work)

            async def finish() -> tuple[dict[str, Any], str]:
                plan_doc, jid = await fut
                self.job = self._planned
                self.state = "planned" if self.job is not None else "not drivable"
                self.reason = "" if self.job is not None else str(plan_doc.get("why", ""))
                self.out(f"JOB {jid}: {self.state} {self.reason}".rstrip())
                return plan_doc, jid

            return asyncio.ensure_future(finish())
        if self.job is None or job_id != self.job.job_id:
            return None
        if action == "start" and self.state in ("planned", "stopped"):
            self.offset_m = 0.0
            self.s_max_m = 0.0
            self.reactions = []
            follower.load(self.job.plan)
            follower.start_requested = True
            self.started_unix = time.time()
            self.state = "waiting for arm"
            self.out(f"JOB {job_id}: start: waiting for the operator's arm")
        elif action == "stop":
            self._unload(follower, "stopped")
            self.reason = f"stopped by {doc.get('user', 'the operator')}"
            self.out(f"JOB {job_id}: stopped")
        return None

    def _unload(self, follower: Any, state: str) -> None:
        if follower.plan.name != "idle":
            follower.load(idle_plan())
        self.state = state

    def _pose_local(self, follower: Any) -> tuple[float, float, float] | None:
        f = follower.fusion
        if not f.ready:
            return None
        p = f.pose_at(time.time())
        return (p.x_m, p.y_m, p.yaw_rad)

    def _track(self, follower: Any, nav: Any) -> None:
        """The job's state from the follower's phase and the PLC's mode."""
        if self.job is None or self.state in ("idle", "planned", "stopped", "done"):
            return
        mode = str(nav.status.get("Mode", ""))
        st = follower.status
        if st is not None and follower.start_unix is not None:
            self.s_max_m = max(self.s_max_m, self.offset_m + float(getattr(st, "s_m", 0.0)))
        if follower.phase == "follow":
            self.state = "following"
        elif follower.phase == "done":
            self.state = "done"
            self.out(f"JOB {self.job.job_id}: done")
            self._unload(follower, "done")
        elif follower.phase == "aborted" and self.state != "interrupted":
            self.state = "interrupted"
            self.reason = follower.reason
            self.reactions.append(
                {"time_s": round(time.time(), 3), "mode": mode, "reason": follower.reason}
            )
            self.out(f"JOB {self.job.job_id}: interrupted: {follower.reason}")
        elif self.state == "interrupted" and mode == "STOCK":
            # The operator reset the PLC: the rest of the route waits for the next arm.
            rest, offset = rest_of(self.job.plan, max(self.s_max_m - 0.5, 0.0))
            self.offset_m = offset
            follower.load(rest)
            follower.start_requested = True
            self.state = "waiting for arm"
            self.reason = ""  # the interruption stays in the reactions
            self.out(f"JOB {self.job.job_id}: the rest from {offset:.1f} m waits for the arm")

    def progress(self, follower: Any, nav: Any) -> dict[str, Any]:
        """What the HMI shows (JSON): the job's progress, the pose, the fix."""
        f = follower.fusion
        now = time.time()
        doc: dict[str, Any] = {
            "state": self.state,
            "reason": self.reason,
            "phase": follower.phase,
            "time_s": round(now, 3),
            "fix": f.fix_quality.name,
        }
        if f.ready:
            p = f.pose_at(now)
            est = f.ekf.estimate()
            ox, oy = self.files.offset_xy_m
            doc["pose"] = [round(p.x_m + ox, 3), round(p.y_m + oy, 3), round(p.yaw_rad, 4)]
            doc["sigma_m"] = round(math.hypot(est.sigma_x_m, est.sigma_y_m), 4)
        job = self.job
        if job is None:
            return doc
        st = follower.status
        lateral = getattr(st, "cross_track_m", None) if follower.start_unix is not None else None
        s = self.s_max_m
        length = float(job.plan.path.length_m)
        coverage = {w: _share(s, a, b) for w, a, b in job.windrow_s}
        index = next((i for i, (_w, _a, b) in enumerate(job.windrow_s) if s < b), None)
        n = len(job.windrow_s)
        doc.update(
            windrows=[w for w, _a, _b in job.windrow_s],
            windrow_index=(index + 1) if index is not None else n,
            windrows_n=n,
            coverage=coverage,
            lateral_error_m=None if lateral is None else round(float(lateral), 4),
            s_m=round(s, 2),
            length_m=round(length, 1),
            time_left_s=round(max(length - s, 0.0) / job.plan.speed_mps, 0),
            started_unix=self.started_unix,
            reactions=self.reactions,
        )
        return doc


def _share(s: float, a: float, b: float) -> float:
    return round(float(np.clip((s - a) / max(b - a, 1e-9), 0.0, 1.0)), 3)


def _parse(text: Any) -> dict[str, Any] | None:
    try:
        doc = json.loads(text) if text else None
    except (TypeError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _seq(text: Any) -> int:
    doc = _parse(text)
    try:
        return int(doc.get("seq", 0)) if doc else 0
    except (TypeError, ValueError):
        return 0

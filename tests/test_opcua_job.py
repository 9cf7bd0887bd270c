"""The operator's job over the wire: Turner/Job on a real gateway, real clients.

The HMI asks (operator, the hmi certificate), navigation answers (navigation,
the nav certificate), a viewer reads; each role is refused what is not its
own. Then navigation's JobRunner (nav/job.py) on a real NavClient session plans
a real route on the demo plant's windrows and publishes plan and progress; the
follower is a stand-in (its fused pose comes from sensors the test has not got).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
from asyncua import ua

from gateway.opcua_contract import (
    JOB,
    JOB_NAVIGATION_METHODS,
    JOB_OPERATOR_METHODS,
    JOB_PLAN,
    JOB_PROGRESS,
    JOB_REQUEST,
    NAMESPACE_URI,
    TURNER,
)
from gateway.opcua_job import JobEndpoint
from gateway.opcua_server import OpcUaGateway
from tests.opcua_helpers import FakeClock, Pki, connect, free_port, make_config

pytest_plugins = ["tests.opcua_fixtures"]


@pytest.fixture(scope="module")
def job_gateway(pki: Pki) -> Any:
    gw = OpcUaGateway(make_config(pki, free_port()), clock=FakeClock())
    reports: list[Any] = []
    endpoint = JobEndpoint(lambda r: reports.append(r) or True)
    gw.extensions.append(endpoint.install)
    gw.start()
    try:
        yield gw, endpoint, reports
    finally:
        gw.stop()


async def _job(client: Any) -> tuple[Any, int]:
    ns = await client.get_namespace_index(NAMESPACE_URI)
    return await client.nodes.objects.get_child([f"{ns}:{TURNER}", f"{ns}:{JOB}"]), ns


async def _read(client: Any, name: str) -> dict[str, Any]:
    job, ns = await _job(client)
    text = await (await job.get_child(f"{ns}:{name}")).read_value()
    return json.loads(text) if text else {}


async def _call(client: Any, method: str, *args: Any) -> Any:
    job, ns = await _job(client)
    return await job.call_method(f"{ns}:{method}", *args)


def _code(err: ua.UaStatusCodeError) -> int:
    return err.code


async def test_the_operator_asks_navigation_answers_a_viewer_reads(job_gateway, pki) -> None:
    gw, _endpoint, reports = job_gateway
    op = await connect(gw, pki, "operator", app="hmi")
    nav = await connect(gw, pki, "navigation", app="nav")
    viewer = await connect(gw, pki, "viewer", app="hmi")
    try:
        job_id = await _call(op, JOB_OPERATOR_METHODS["plan"], "2,4")
        request = await _read(viewer, JOB_REQUEST)
        assert request["action"] == "plan" and request["windrows"] == ["2", "4"], request
        assert request["job_id"] == job_id and request["user"] == "operator"
        plan = {"drivable": True, "length_m": 120.5, "turns": 2}
        await _call(nav, JOB_NAVIGATION_METHODS["plan"], job_id, json.dumps(plan))
        await _call(nav, JOB_NAVIGATION_METHODS["progress"], job_id, '{"state": "planned"}')
        seen = await _read(viewer, JOB_PLAN)
        assert seen["length_m"] == 120.5 and seen["job_id"] == job_id
        assert (await _read(viewer, JOB_PROGRESS))["state"] == "planned"
        await _call(op, JOB_OPERATOR_METHODS["start"], job_id)
        start = await _read(viewer, JOB_REQUEST)
        assert start["action"] == "start" and start["seq"] == request["seq"] + 1
        assert start["windrows"] == ["2", "4"]
        await _call(op, JOB_OPERATOR_METHODS["stop"], job_id)
        assert (await _read(viewer, JOB_REQUEST))["action"] == "stop"
        report = {
            "turner_id": "turner-1",
            "job_id": job_id,
            "plan_day": "2026-12-25",
            "started_utc": "2026-12-25T20:00:00Z",
            "finished_utc": "2026-12-25T20:30:00Z",
            "turned": [
                {
                    "windrow_id": "2",
                    "start_utc": "2026-12-25T20:01:00Z",
                    "end_utc": "2026-12-25T20:10:00Z",
                    "coverage": 0.99,
                }
            ],
        }
        await _call(op, JOB_OPERATOR_METHODS["report"], json.dumps(report))
        assert reports and reports[-1].job_id == job_id
    finally:
        for c in (op, nav, viewer):
            await c.disconnect()


async def test_each_role_is_refused_what_is_not_its_own(job_gateway, pki) -> None:
    gw, endpoint, _reports = job_gateway
    op = await connect(gw, pki, "operator", app="hmi")
    nav = await connect(gw, pki, "navigation", app="nav")
    viewer = await connect(gw, pki, "viewer", app="hmi")
    denied = ua.StatusCodes.BadUserAccessDenied
    invalid = ua.StatusCodes.BadInvalidArgument
    try:
        job_id = await _call(op, JOB_OPERATOR_METHODS["plan"], "1")
        before = await _read(viewer, JOB_REQUEST)
        cases = [
            (viewer, JOB_OPERATOR_METHODS["plan"], ("2",), denied),
            (nav, JOB_OPERATOR_METHODS["plan"], ("2",), denied),  # navigation is no operator
            (nav, JOB_OPERATOR_METHODS["start"], (job_id,), denied),
            (viewer, JOB_OPERATOR_METHODS["stop"], (job_id,), denied),
            (op, JOB_NAVIGATION_METHODS["plan"], (job_id, "{}"), denied),
            (viewer, JOB_NAVIGATION_METHODS["progress"], (job_id, "{}"), denied),
            (op, JOB_OPERATOR_METHODS["start"], ("job-not-this-one",), invalid),
            (op, JOB_OPERATOR_METHODS["plan"], ("",), invalid),
            (op, JOB_OPERATOR_METHODS["plan"], ("2,2",), invalid),
            (op, JOB_OPERATOR_METHODS["plan"], ("2;DROP",), invalid),
            (nav, JOB_NAVIGATION_METHODS["plan"], (job_id, "not json"), invalid),
            (op, JOB_OPERATOR_METHODS["report"], ('{"job_id": 1}',), invalid),
        ]
        for client, method, args, code in cases:
            with pytest.raises(ua.UaStatusCodeError) as err:
                await _call(client, method, *args)
            assert _code(err.value) == code, (method, args, err.value)
        assert await _read(viewer, JOB_REQUEST) == before  # nothing changed
        assert endpoint.counters["refused"] >= len(cases)
    finally:
        for c in (op, nav, viewer):
            await c.disconnect()


class StandInFollower:
    """What JobRunner reads of navigation's follower (nav/follow.py Follower): the
    phases, the loaded plan and a fused pose standing at the plant's start."""

    def __init__(self, pose: tuple[float, float, float]) -> None:
        from nav.job import idle_plan

        class Est:
            sigma_x_m = sigma_y_m = 0.01

        class Pose:
            x_m, y_m, yaw_rad = pose

        class Fusion:
            ready = True
            fix_quality = type("Q", (), {"name": "RTK_FIXED"})()
            ekf = type("E", (), {"estimate": staticmethod(lambda: Est())})()

            @staticmethod
            def pose_at(_t: float) -> Any:
                return Pose()

        self.fusion = Fusion()
        self.plan = idle_plan()
        self.phase = "settle"
        self.status = None
        self.start_unix = None
        self.start_requested = False
        self.reason = ""
        self.loaded: list[str] = []

    def load(self, plan: Any) -> None:
        self.plan = plan
        self.loaded.append(plan.name)
        self.phase, self.start_requested, self.start_unix = "settle", False, None


async def test_navigation_plans_a_real_route_and_publishes_progress(
    job_gateway, pki, tmp_path: Path
) -> None:
    """Plan 2,4 on the demo plant (the real route planner) -> PublishPlan with its
    length, time and turns; Start loads it into the follower, which waits for the
    arm; an unknown windrow comes back as a plan saying why, nothing loaded."""
    from nav.client import NavClient
    from nav.job import JobFiles, JobRunner
    from nav.windrows.geojson import write_windrows
    from sim.plants import generate
    from siteconf.config import load_site_config
    from tests.windrow_truth import windrows_from_truth

    gw, _endpoint, _reports = job_gateway
    plant = generate(1, "demo")
    files = plant.write(tmp_path / "plant")
    write_windrows(tmp_path / "windrows.geojson", windrows_from_truth(plant), [])
    job_files = JobFiles(
        tmp_path / "windrows.geojson", files["site"], tmp_path / "jobs", plant.origin_xy
    )
    runner = JobRunner(job_files, load_site_config(None), out=lambda *a: None)
    follower = StandInFollower(plant.start_pose)
    nav = NavClient(gw.endpoint, pki.root, "navigation", pki.passwords["navigation"])
    nav.start()
    stop = asyncio.Event()
    op = await connect(gw, pki, "operator", app="hmi")
    try:
        assert await nav.wait_connected(20.0)
        task = asyncio.create_task(runner.run(follower, nav, stop))
        await asyncio.sleep(0.5)
        job_id = await _call(op, JOB_OPERATOR_METHODS["plan"], "2,4")
        plan: dict[str, Any] = {}
        for _ in range(300):
            plan = await _read(op, JOB_PLAN)
            if plan.get("job_id") == job_id:
                break
            await asyncio.sleep(0.1)
        assert plan.get("drivable") is True, plan
        assert plan["windrows"] == ["2", "4"] and plan["turns"] >= 1
        assert 60 < plan["length_m"] < 400 and plan["time_s"] > 0
        assert len(plan["route_xy"]) > 10
        await _call(op, JOB_OPERATOR_METHODS["start"], job_id)
        for _ in range(50):
            progress = await _read(op, JOB_PROGRESS)
            if progress.get("state") == "waiting for arm":
                break
            await asyncio.sleep(0.1)
        assert progress["state"] == "waiting for arm", progress
        assert progress["windrows_n"] == 2 and progress["windrow_index"] == 1
        assert progress["pose"][0] == pytest.approx(plant.start_pose[0] + plant.origin_xy[0])
        assert follower.loaded[-1] == job_id and follower.start_requested
        await _call(op, JOB_OPERATOR_METHODS["stop"], job_id)
        for _ in range(50):
            if (await _read(op, JOB_PROGRESS)).get("state") == "stopped":
                break
            await asyncio.sleep(0.1)
        assert follower.plan.name == "idle"

        bad = await _call(op, JOB_OPERATOR_METHODS["plan"], "2,9")
        for _ in range(100):
            plan = await _read(op, JOB_PLAN)
            if plan.get("job_id") == bad:
                break
            await asyncio.sleep(0.1)
        assert plan["drivable"] is False and "windrow 9 does not exist" in plan["why"], plan
        assert follower.plan.name == "idle"
    finally:
        stop.set()
        await asyncio.wait_for(task, 5.0)
        await op.disconnect()
        await nav.stop()

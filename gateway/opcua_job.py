"""The operator's job on the PLC's OPC-UA server: a mailbox, not a safety function.

::

    Turner/Job                          (namespace urn:turner:plc)
      Request, Plan, Progress, Windrows String JSON, read-only for everyone
      PlanJob(Windrows) -> (JobId)      operator: plan a job through these windrows
      StartJob(JobId), StopJob(JobId)   operator: follow the plan / stop following it
      SubmitReport(Report)              operator: the finished job's report -> uplink
      PublishPlan(JobId, Plan)          navigation: the route it planned (or why not)
      PublishProgress(JobId, Progress)  navigation: where it is on it, pose and fix
      PublishWindrows("", Windrows)     navigation: the windrows it plans on (the map)

The HMI asks (operator role, never navigation's certificate), navigation
answers (navigation role). Nothing here reaches the scan: starting to move is
still the operator's Arm with the PLC's own checks (STOCK, measured
standstill, the panel's confirmation where the site asks for it), stopping is
still Disable. A Start only tells navigation which plan to follow once the PLC
is in AUTO. The request carries a sequence number, so navigation sees every
request once even when two arrive between its reads.

Refusals: BadUserAccessDenied (wrong role or certificate), BadInvalidArgument
(not the contract: bad JSON, an unknown job id, no windrows), BadRequestTooLarge,
BadNotSupported (SubmitReport without an uplink).
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

from asyncua import Server, ua

from gateway.opcua_contract import (
    CLIENT_APPS,
    JOB,
    JOB_NAVIGATION_METHODS,
    JOB_OPERATOR_METHODS,
    JOB_PLAN,
    JOB_PROGRESS,
    JOB_REQUEST,
    JOB_VARIABLES,
    JOB_WINDROWS,
    MAX_JOB_JSON_BYTES,
)
from gateway.opcua_security import CURRENT_CALLER
from gateway.opcua_space import TurnerSpace

_log = logging.getLogger(__name__)
_NAV_APP_URI = CLIENT_APPS["nav"]
MAX_WINDROWS = 500

_DOC = {
    JOB_REQUEST: "the operator's last job request (JSON: seq, job_id, action, windrows, user)",
    JOB_PLAN: "navigation's plan for the job (JSON: route length, time, turns, or why not)",
    JOB_PROGRESS: "navigation's progress (JSON: windrow i of n, coverage, lateral error, "
    "time left, pose and fix)",
    JOB_WINDROWS: "the windrows navigation plans on (JSON: id, ridge, base outline; map "
    "coordinates), for the HMI's map",
}


def _text(arg: Any) -> Any:
    return arg.Value if isinstance(arg, ua.Variant) else arg


def _status(code: int) -> ua.StatusCode:
    return ua.StatusCode(code)


def parse_windrows(text: str) -> list[str]:
    """ "2,4" -> ["2", "4"]; ValueError says what is wrong."""
    ids = [p.strip() for p in str(text).split(",") if p.strip()]
    if not ids:
        raise ValueError("no windrows named")
    if len(ids) > MAX_WINDROWS:
        raise ValueError(f"more than {MAX_WINDROWS} windrows")
    for wid in ids:
        if len(wid) > 64 or not all(c.isalnum() or c in "-_." for c in wid):
            raise ValueError(f"windrow id {wid[:64]!r}: letters, digits, - _ . only")
    if len(set(ids)) != len(ids):
        raise ValueError("a windrow named twice")
    return ids


class JobEndpoint:
    """Turner/Job: holds the last request, plan and progress; ``report_sink`` queues a
    job report for the plant server (the uplink's ``submit_job_report``), or None."""

    def __init__(
        self,
        report_sink: Callable[[Any], bool] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._sink = report_sink
        self._clock = clock
        self._lock = threading.Lock()
        self.values: dict[str, str] = dict.fromkeys(JOB_VARIABLES, "")
        self._seq = 0
        self._job_id = ""
        self._server: Server | None = None
        self._nodes: dict[str, ua.NodeId] = {}
        self.counters = {"requests": 0, "refused": 0, "reports": 0, "published": 0}
        self.reports: list[dict[str, Any]] = []

    async def install(self, server: Server, space: TurnerSpace) -> None:
        """Add Turner/Job, its variables and methods (the gateway calls this at start)."""
        ns = space.ns
        self._server = server
        obj = await space.turner.add_object(
            ua.NodeId(f"Turner.{JOB}", ns), ua.QualifiedName(JOB, ns)
        )
        for name in JOB_VARIABLES:
            node = await obj.add_variable(
                ua.NodeId(f"Turner.{JOB}.{name}", ns),
                ua.QualifiedName(name, ns),
                "",
                ua.VariantType.String,
            )
            await node.write_attribute(
                ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(_DOC[name])))
            )
            self._nodes[name] = node.nodeid

        def arg(name: str, doc: str) -> ua.Argument:
            return ua.Argument(
                Name=name,
                DataType=ua.NodeId(ua.ObjectIds.String),
                ValueRank=-1,
                Description=ua.LocalizedText(doc),
            )

        job_id = arg("JobId", "the job's id, as Plan returned it")
        methods: dict[str, tuple[Any, list[ua.Argument], list[ua.Argument]]] = {
            JOB_OPERATOR_METHODS["plan"]: (
                self._plan,
                [arg("Windrows", "the windrows' ids, comma-separated: 2,4")],
                [job_id],
            ),
            JOB_OPERATOR_METHODS["start"]: (self._start, [job_id], []),
            JOB_OPERATOR_METHODS["stop"]: (self._stop, [job_id], []),
            JOB_OPERATOR_METHODS["report"]: (
                self._report,
                [arg("Report", "the job report (JSON, gateway/job_report.py JobReport)")],
                [],
            ),
            JOB_NAVIGATION_METHODS["plan"]: (
                self._publish(JOB_PLAN),
                [job_id, arg("Plan", "JSON")],
                [],
            ),
            JOB_NAVIGATION_METHODS["progress"]: (
                self._publish(JOB_PROGRESS),
                [job_id, arg("Progress", "JSON")],
                [],
            ),
            JOB_NAVIGATION_METHODS["windrows"]: (
                self._publish(JOB_WINDROWS),
                [job_id, arg("Windrows", "JSON")],
                [],
            ),
        }
        for name, (callback, ins, outs) in methods.items():
            await obj.add_method(
                ua.NodeId(f"Turner.{JOB}.{name}", ns),
                ua.QualifiedName(name, ns),
                callback,
                ins,
                outs,
            )

    # ------------------------------------------------------------- checks
    def _refuse(self, why: str, code: int) -> ua.StatusCode:
        self.counters["refused"] += 1
        caller = CURRENT_CALLER.get()
        who = caller.describe() if caller is not None else "-"
        _log.warning("job call refused (%s): %s", who, why)
        return _status(code)

    def _operator(self) -> Any:
        caller = CURRENT_CALLER.get()
        if caller is None or caller.role != "operator":
            return None
        if caller.app_uri == _NAV_APP_URI:  # navigation's certificate never acts as operator
            return None
        return caller

    async def _write(self, name: str, text: str) -> None:
        self.values[name] = text
        if self._server is not None:
            await self._server.write_attribute_value(
                self._nodes[name], ua.DataValue(ua.Variant(text, ua.VariantType.String))
            )

    async def _request(self, action: str, job_id: str, windrows: list[str], user: str) -> None:
        self._seq += 1
        self.counters["requests"] += 1
        doc = {
            "seq": self._seq,
            "job_id": job_id,
            "action": action,
            "windrows": windrows,
            "user": user,
            "time_s": round(self._clock(), 3),
        }
        await self._write(JOB_REQUEST, json.dumps(doc, separators=(",", ":")))

    def _current_windrows(self) -> list[str]:
        try:
            return list(json.loads(self.values[JOB_REQUEST])["windrows"])
        except (ValueError, KeyError, TypeError):
            return []

    # ------------------------------------------------------------ methods
    async def _plan(self, parent: ua.NodeId, *args: Any) -> Any:
        caller = self._operator()
        if caller is None:
            return self._refuse("Plan: operator role only", ua.StatusCodes.BadUserAccessDenied)
        if len(args) != 1 or not isinstance(_text(args[0]), str):
            return self._refuse("Plan: one String", ua.StatusCodes.BadInvalidArgument)
        try:
            windrows = parse_windrows(_text(args[0]))
        except ValueError as err:
            return self._refuse(f"Plan: {err}", ua.StatusCodes.BadInvalidArgument)
        job_id = time.strftime("job-%Y%m%d-%H%M%S-", time.gmtime()) + uuid.uuid4().hex[:6]
        self._job_id = job_id
        await self._write(JOB_PLAN, "")
        await self._write(JOB_PROGRESS, "")
        await self._request("plan", job_id, windrows, caller.user)
        _log.info("operator %s asked for a job through windrows %s", caller.user, windrows)
        return [ua.Variant(job_id, ua.VariantType.String)]

    def _job_call(self, name: str, args: tuple[Any, ...]) -> tuple[Any, ua.StatusCode | None]:
        caller = self._operator()
        if caller is None:
            return None, self._refuse(
                f"{name}: operator role only", ua.StatusCodes.BadUserAccessDenied
            )
        if len(args) != 1 or _text(args[0]) != self._job_id or not self._job_id:
            return None, self._refuse(
                f"{name}: not the current job", ua.StatusCodes.BadInvalidArgument
            )
        return caller, None

    async def _start(self, parent: ua.NodeId, *args: Any) -> Any:
        caller, refused = self._job_call("Start", args)
        if refused is not None:
            return refused
        await self._request("start", self._job_id, self._current_windrows(), caller.user)
        return []

    async def _stop(self, parent: ua.NodeId, *args: Any) -> Any:
        caller, refused = self._job_call("Stop", args)
        if refused is not None:
            return refused
        await self._request("stop", self._job_id, self._current_windrows(), caller.user)
        return []

    async def _report(self, parent: ua.NodeId, *args: Any) -> Any:
        from gateway.job_report import JobReport

        caller = self._operator()
        if caller is None:
            return self._refuse("Report: operator role only", ua.StatusCodes.BadUserAccessDenied)
        text = _text(args[0]) if len(args) == 1 else None
        if not isinstance(text, str):
            return self._refuse("Report: one String", ua.StatusCodes.BadInvalidArgument)
        if len(text) > MAX_JOB_JSON_BYTES:
            return self._refuse("Report: too large", ua.StatusCodes.BadRequestTooLarge)
        try:
            report = JobReport.model_validate_json(text)
        except ValueError as err:
            return self._refuse(f"Report: {err}", ua.StatusCodes.BadInvalidArgument)
        if self._sink is None:
            return self._refuse("Report: no uplink configured", ua.StatusCodes.BadNotSupported)
        try:
            await asyncio.get_running_loop().run_in_executor(None, self._sink, report)
        except Exception:  # a broken store must not take the server down
            _log.exception("queueing the job report failed")
            return _status(ua.StatusCodes.BadResourceUnavailable)
        self.counters["reports"] += 1
        _log.info("job report %s queued for the plant server", report.job_id)
        return []

    def _publish(self, name: str) -> Callable[..., Any]:
        async def call(parent: ua.NodeId, *args: Any) -> Any:
            caller = CURRENT_CALLER.get()
            if caller is None or caller.role != "navigation":
                return self._refuse(f"{name}: navigation only", ua.StatusCodes.BadUserAccessDenied)
            if len(args) != 2 or not all(isinstance(_text(a), str) for a in args):
                return self._refuse(f"{name}: (JobId, JSON)", ua.StatusCodes.BadInvalidArgument)
            job_id, text = _text(args[0]), _text(args[1])
            if len(text) > MAX_JOB_JSON_BYTES:
                return self._refuse(f"{name}: too large", ua.StatusCodes.BadRequestTooLarge)
            if job_id != self._job_id and job_id != "":
                return self._refuse(
                    f"{name}: not the current job", ua.StatusCodes.BadInvalidArgument
                )
            try:
                doc = json.loads(text)
            except ValueError:
                return self._refuse(f"{name}: not JSON", ua.StatusCodes.BadInvalidArgument)
            if not isinstance(doc, dict):
                return self._refuse(f"{name}: not a JSON object", ua.StatusCodes.BadInvalidArgument)
            doc["job_id"] = job_id
            self.counters["published"] += 1
            await self._write(name, json.dumps(doc, separators=(",", ":")))
            return []

        return call

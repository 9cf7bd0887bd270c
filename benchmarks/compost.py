"""`turner perf compost --json`: the compost chain's figures.

1. ``ingest``: readings per second into the plant server's store (the real
   idempotent ``Store.ingest`` with its daily aggregation) on SQLite and on a
   private PostgreSQL cluster, batches of ``--batch`` readings.
2. ``query``: a year of data from 10 turners (``--windrows-per-turner``
   windrows each, ``--readings-per-day`` per windrow and day) on both
   databases; then the time to read one windrow's 6 months of daily
   min/mean/max (what the page asks), against computing the same from the
   raw readings.
3. ``scan``: the PLC scan's jitter with the compost chain running against
   without it, laid out as `turner plc` runs (``--layout process``, the
   default): the real program in the real ScanTask under the configured
   SCHED_FIFO priority, behind the shared-memory process image, and the
   supervised communication process (`turner plc-comm`): without, its OPC-UA
   server only; with, its OPC-UA server with the SubmitReadings method and
   the uplink sending zstd batches over HTTPS to a real `turner server`,
   while navigation submits readings from another process (navigation and
   the server run at nice 19 here: on the machine they are other computers).
   ``--layout thread`` measures the single-process layout (the OPC-UA server
   and the uplink threads in the scan's process). Phases interleave (floor,
   without, with, without, with, ..., floor); the floor is an empty cycle in
   the same run, and the result is given as ratios.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import multiprocessing
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.compost_record import Batch, CompostReading


@dataclass
class CompostBenchSettings:
    """What `turner perf compost` measures (turner/perf_compost.py has the options)."""

    json: bool = False
    ingest_readings: int = 20_000
    batch: int = 500  # readings per ingested batch
    turners: int = 10
    windrows_per_turner: int = 4
    readings_per_day: int = 24  # per windrow and day
    queries: int = 30  # repetitions of each query
    phase_s: float = 10.0  # each scan phase
    rounds: int = 2  # without/with pairs of scan phases
    submit_rate_hz: float = 200.0
    no_sender: bool = False  # scan: readings only into the queue, to split the cost
    layout: str = "process"  # scan: process (as `turner plc` runs) | thread (one process)
    only: str = "ingest,query,scan"


def _log(msg: str) -> None:
    print(f"perf compost: {msg}", file=sys.stderr, flush=True)


def _readings(start: int, n: int, t0: dt.datetime, windrows: list[str], step_s: float, rng):
    out = []
    for k in range(n):
        i = start + k
        out.append(
            CompostReading(
                reading_id=f"r{i:09d}",
                time_utc=t0 + dt.timedelta(seconds=step_s * k),
                x_m=float(rng.uniform(0, 50)),
                y_m=float(rng.uniform(0, 30)),
                yaw_rad=0.0,
                pose_cov=(1e-4, 0.0, 0.0, 1e-4, 0.0, 1e-5),
                windrow_id=windrows[k % len(windrows)],
                drum_on=False,
                quality="ok",
                co2_ppm=float(rng.uniform(1000, 30000)),
                ch4_pct_vol=float(rng.uniform(0, 6)),
                core_temperature_c=float(rng.uniform(20, 70)),
            )
        )
    return out


def _batch(turner: str, bid: str, rs: list[CompostReading]) -> Batch:
    return Batch(turner_id=turner, batch_id=bid, created_utc=dt.datetime.now(dt.UTC), readings=rs)


def measure_ingest(url: str, n: int, batch_size: int) -> dict[str, Any]:
    from server.store import Store

    store = Store(url)
    store.migrate()
    store.add_turner("t1", "plant", token="t1")
    rng = np.random.default_rng(1)
    t0 = dt.datetime(2026, 4, 1, tzinfo=dt.UTC)
    batches = [
        _batch(
            "t1",
            f"b{k}",
            _readings(
                k,
                min(batch_size, n - k),
                t0 + dt.timedelta(hours=k / 60),
                ["W1", "W2", "W3", "W4"],
                30.0,
                rng,
            ),
        )
        for k in range(0, n, batch_size)
    ]
    start = time.perf_counter()
    for b in batches:
        store.ingest(b, "t1", "plant")
    elapsed = time.perf_counter() - start
    dup_start = time.perf_counter()
    for b in batches[:10]:
        assert store.ingest(b, "t1", "plant").duplicate
    dup_s = (time.perf_counter() - dup_start) / min(10, len(batches))
    assert store.counts()["readings"] == n
    store.engine.dispose()
    return {
        "readings": n,
        "batch": batch_size,
        "seconds": round(elapsed, 2),
        "readings_per_s": round(n / elapsed, 1),
        "duplicate_batch_ms": round(dup_s * 1e3, 2),
    }


def measure_query(url: str, args: CompostBenchSettings) -> dict[str, Any]:
    from server.store import Store

    store = Store(url)
    store.migrate()
    rng = np.random.default_rng(2)
    t0 = dt.datetime(2026, 1, 1, 6, tzinfo=dt.UTC)
    per_day = args.readings_per_day
    total = 0
    load_start = time.perf_counter()
    for t in range(args.turners):
        turner = f"t{t}"
        store.add_turner(turner, "plant", token=f"tok{t}")
        windrows = [f"W{t}-{w}" for w in range(args.windrows_per_turner)]
        chunk_days = max(1, 4000 // (per_day * len(windrows)))
        for d0 in range(0, 365, chunk_days):
            days = range(d0, min(365, d0 + chunk_days))
            rs = []
            for d in days:
                day_t0 = t0 + dt.timedelta(days=d)
                rs += _readings(
                    total + len(rs),
                    per_day * len(windrows),
                    day_t0,
                    windrows,
                    8 * 3600 / (per_day * len(windrows)),
                    rng,
                )
            for k, r in enumerate(rs):  # reading ids unique per turner
                rs[k] = r.model_copy(update={"reading_id": f"{turner}-{total + k}"})
            store.ingest(_batch(turner, f"{turner}-{d0}", rs), turner, "plant")
            total += len(rs)
        _log(f"query data: turner {t + 1}/{args.turners}, {total} readings")
    load_s = time.perf_counter() - load_start
    windrow = f"W{args.turners - 1}-{min(1, args.windrows_per_turner - 1)}"
    start_day, end_day = dt.date(2026, 3, 1), dt.date(2026, 8, 28)  # 181 days
    times = []
    for _ in range(args.queries):
        q0 = time.perf_counter()
        days = store.daily_series("plant", windrow, start_day, end_day)
        times.append(time.perf_counter() - q0)
    raw_times = []
    import sqlalchemy as sa

    from server.schema import readings

    c = readings.c
    day_expr = (
        sa.func.date(c.time_utc) if store.dialect == "sqlite" else sa.cast(c.time_utc, sa.Date)
    )
    raw_q = (
        sa.select(
            day_expr,
            sa.func.min(c.core_temperature_c),
            sa.func.avg(c.core_temperature_c),
            sa.func.max(c.core_temperature_c),
            sa.func.avg(c.co2_ppm),
            sa.func.avg(c.ch4_pct_vol),
        )
        .where(
            c.plant_id == "plant",
            c.windrow_id == windrow,
            c.time_utc >= dt.datetime(2026, 3, 1, tzinfo=dt.UTC),
            c.time_utc < dt.datetime(2026, 8, 29, tzinfo=dt.UTC),
        )
        .group_by(day_expr)
    )
    for _ in range(max(3, args.queries // 5)):
        q0 = time.perf_counter()
        with store.engine.connect() as conn:
            raw_rows = conn.execute(raw_q).all()
        raw_times.append(time.perf_counter() - q0)
    counts = store.counts()
    store.engine.dispose()
    return {
        "turners": args.turners,
        "windrows": args.turners * args.windrows_per_turner,
        "readings": counts["readings"],
        "daily_rows": counts["daily"],
        "load_s": round(load_s, 1),
        "days_returned": len(days),
        "daily_table_ms": {
            "p50": round(float(np.median(times)) * 1e3, 2),
            "max": round(max(times) * 1e3, 2),
        },
        "from_raw_readings_ms": {
            "p50": round(float(np.median(raw_times)) * 1e3, 2),
            "days": len(raw_rows),
        },
    }


# -- scan jitter with the chain running ----------------------------------------------


def _submitter(endpoint: str, pki_dir: str, password: str, rate_hz: float, stop_path: str) -> None:
    """Another process: navigation's forwarder submitting readings at rate_hz."""
    from nav.compost import ReadingForwarder
    from plc.runtime import set_normal_priority

    set_normal_priority()  # never the PLC's SCHED_FIFO, inherited through fork
    os.nice(19)  # navigation runs on its own computer: here it must not take the PLC's CPU
    rng = np.random.default_rng(os.getpid())
    fwd = ReadingForwarder(endpoint, pki_dir, "navigation", password, batch_size=50, flush_s=0.1)

    async def main() -> None:
        task = asyncio.create_task(fwd.run())
        i = 0
        t0 = dt.datetime.now(dt.UTC)
        while not os.path.exists(stop_path):
            for r in _readings(i, 10, t0, ["W1", "W2"], 1.0, rng):
                fwd.put(r.model_copy(update={"reading_id": f"p{os.getpid()}-{r.reading_id}"}))
            i += 10
            await asyncio.sleep(10 / rate_hz)
        fwd.stop()
        await task

    asyncio.run(main())


def measure_scan(args: CompostBenchSettings) -> dict[str, Any]:
    if args.layout == "process":
        return measure_scan_process(args)
    return measure_scan_thread(args)


def _scan_summary(name: str, args: CompostBenchSettings, phases: list[dict[str, Any]]):
    def p99(label: str) -> float:
        return float(np.mean([p["jitter_us"]["p99"] for p in phases if p["phase"] == label]))

    floor, without, with_ = p99("floor"), p99("without"), p99("with")
    return {
        "layout": args.layout,
        "program": name,
        "phase_s": args.phase_s,
        "phases": phases,
        "jitter_p99_us": {
            "floor": round(floor, 1),
            "without": round(without, 1),
            "with": round(with_, 1),
        },
        "ratio_with_to_without": round(with_ / without, 2) if without else None,
        "ratio_without_to_floor": round(without / floor, 2) if floor else None,
        "ratio_with_to_floor": round(with_ / floor, 2) if floor else None,
        "overruns_without": sum(p["overruns"] for p in phases if p["phase"] == "without"),
        "overruns_with": sum(p["overruns"] for p in phases if p["phase"] == "with"),
        "readings_sent_during_with": sum(
            p.get("readings_sent_during", 0) for p in phases if p["phase"] == "with"
        ),
    }


def measure_scan_process(args: CompostBenchSettings) -> dict[str, Any]:
    """The scan in this process (as `turner plc`'s scan process), the compost chain in
    the supervised communication process."""
    import subprocess

    from bench.compost_stack import register_turner, start_server
    from bench.procs import free_port
    from benchmarks.scan import ScriptedCycle, _program_factory, measure_runtime
    from gateway.certs import PkiLayout, create_pki
    from gateway.comm_image import ScanSide
    from gateway.comm_supervisor import CommSupervisor
    from gateway.users import read_password
    from plc.config import config_from_dict
    from plc.image import InputImage
    from plc.runtime import MonotonicClock, apply_switch_interval, set_realtime_priority

    work = Path(tempfile.mkdtemp(prefix="turner-perf-compost-"))
    pki = work / "pki"
    create_pki(pki, pki / "users.toml")
    db = f"sqlite:///{work / 'plant.sqlite'}"
    token = register_turner(db, "t1", "plant")
    (work / "token").write_text(token + "\n")
    server, url = start_server(work, db)
    os.setpriority(os.PRIO_PROCESS, server.pid, 19)  # the plant server is another machine
    opcua = {
        "endpoint": f"opc.tcp://127.0.0.1:{free_port()}",
        "pki_dir": str(pki),
        "users_file": str(pki / "users.toml"),
    }
    uplink = {
        "enabled": True,
        "url": url,
        "turner_id": "t1",
        "token_file": str(work / "token"),
        "ca_file": str(work / "server-tls" / "cert.pem"),
        "queue_path": str(work / "queue.sqlite"),
    }
    without_cfg = config_from_dict({"opcua": opcua})
    with_cfg = config_from_dict({"opcua": opcua, "uplink": uplink})
    config = without_cfg
    apply_switch_interval(config.runtime.switch_interval_s)
    rt = config.runtime.rt_priority
    if rt > 1:
        set_realtime_priority(rt - 1)  # as `turner plc`: its main thread one below the scan
    side = ScanSide()
    scratch = InputImage()
    clock = MonotonicClock()
    name, factory = _program_factory("auto")
    phases: list[dict[str, Any]] = []
    comm_log: list[str] = []
    nav_password = read_password(PkiLayout(pki).credentials_file("navigation"), "navigation")

    def scan_cycle() -> Any:
        scripted = ScriptedCycle(factory(config))

        def cycle(now_s: float) -> None:
            side.update_inputs(scratch)  # the command record, read every scan as the PLC does
            scripted(now_s)
            side.publish(scripted.last, now_s)  # type: ignore[arg-type]

        return cycle

    def phase(label: str, cycle) -> None:
        _log(f"scan phase {label} ({args.phase_s:.0f} s)")
        result, _floor, applied = measure_runtime(cycle, config, args.phase_s, clock, rt, label)
        phases.append(
            {
                "phase": label,
                "jitter_us": result["jitter_us"],
                "overruns": result["overruns"],
                "exec_us": result["exec_us"],
                "rt_priority_applied": applied,
            }
        )

    # One supervisor for the whole run: each start is the next generation, so the
    # command record's "ready" of the process before is never taken for the new one's.
    supervisor = CommSupervisor(
        without_cfg,
        side,
        lambda _t, text: comm_log.append(text),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )

    def comm(cfg: Any) -> CommSupervisor:
        supervisor.config = cfg
        supervisor.stopping = False
        supervisor.start()
        return supervisor

    def uplink_status() -> dict[str, Any]:
        return _uplink_status(opcua["endpoint"], str(pki), nav_password)

    try:
        phase("floor", lambda now_s: None)
        for _ in range(args.rounds):
            sup = comm(without_cfg)
            time.sleep(3.0)  # as long as the with phase waits below
            phase("without", scan_cycle())
            sup.stop()
            sup = comm(with_cfg)
            stop_path = str(work / "stop")
            if os.path.exists(stop_path):
                os.unlink(stop_path)
            ctx = multiprocessing.get_context("spawn")
            sub = ctx.Process(
                target=_submitter,
                args=(opcua["endpoint"], str(pki), nav_password, args.submit_rate_hz, stop_path),
                daemon=True,
            )
            sub.start()
            time.sleep(3.0)  # connected and flowing
            before = uplink_status()
            phase("with", scan_cycle())
            after = uplink_status()
            phases[-1]["readings_sent_during"] = after.get("ReadingsSent", 0) - before.get(
                "ReadingsSent", 0
            )
            phases[-1]["uplink"] = {k: after.get(k) for k in ("QueueDepth", "BatchesSent")}
            Path(stop_path).touch()
            sub.join(15)
            sup.stop()
        phase("floor", lambda now_s: None)
    finally:
        supervisor.stop()
        server.terminate()
        side.close()
    summary = _scan_summary(name, args, phases)
    summary["comm_restarts"] = sum("started" in line for line in comm_log) - 2 * args.rounds
    return summary


def _uplink_status(endpoint: str, pki_dir: str, password: str) -> dict[str, Any]:
    """Status/Uplink.* of the PLC's OPC-UA server, read as a client would."""
    from gateway.opcua_contract import STATUS
    from nav.client import connect_client, turner_node

    async def read() -> dict[str, Any]:
        client = await connect_client(endpoint, pki_dir, "navigation", password)
        try:
            out: dict[str, Any] = {}
            for key in ("ReadingsSent", "QueueDepth", "BatchesSent"):
                node = await turner_node(client, STATUS, "Uplink", key)
                out[key] = await node.read_value()
            return out
        finally:
            await client.disconnect()

    return asyncio.run(read())


def measure_scan_thread(args: CompostBenchSettings) -> dict[str, Any]:
    from bench.compost_stack import register_turner, start_server
    from bench.procs import free_port
    from benchmarks.scan import ScriptedCycle, _program_factory, measure_runtime
    from gateway.certs import PkiLayout, create_pki
    from gateway.opcua_compost import CompostEndpoint
    from gateway.opcua_server import OpcUaGateway
    from gateway.uplink import Uplink, UplinkStore
    from gateway.users import read_password
    from plc.config import config_from_dict
    from plc.runtime import MonotonicClock, apply_switch_interval

    work = Path(tempfile.mkdtemp(prefix="turner-perf-compost-"))
    pki = work / "pki"
    create_pki(pki, pki / "users.toml")
    db = f"sqlite:///{work / 'plant.sqlite'}"
    token = register_turner(db, "t1", "plant")
    server, url = start_server(work, db)
    os.setpriority(os.PRIO_PROCESS, server.pid, 19)  # the plant server is another machine
    config = config_from_dict(
        {
            "opcua": {
                "endpoint": f"opc.tcp://127.0.0.1:{free_port()}",
                "pki_dir": str(pki),
                "users_file": str(pki / "users.toml"),
            }
        }
    )
    apply_switch_interval(config.runtime.switch_interval_s)
    store = UplinkStore(work / "queue.sqlite")
    clock = MonotonicClock()
    name, factory = _program_factory("auto")
    phases: list[dict[str, Any]] = []
    try:

        def phase(label: str, cycle) -> None:
            _log(f"scan phase {label} ({args.phase_s:.0f} s)")
            result, _floor, _ = measure_runtime(cycle, config, args.phase_s, clock, 0, label)
            phases.append(
                {
                    "phase": label,
                    "jitter_us": result["jitter_us"],
                    "overruns": result["overruns"],
                    "exec_us": result["exec_us"],
                }
            )

        phase("floor", lambda now_s: None)
        for _ in range(args.rounds):
            phase("without", ScriptedCycle(factory(config)))
            uplink = Uplink(store, url, "t1", token, ca_file=str(work / "server-tls" / "cert.pem"))
            endpoint = CompostEndpoint(uplink.submit)
            gw = OpcUaGateway(config)
            gw.extensions.append(endpoint.install)
            gw.start(timeout_s=60.0)  # a loaded host: asyncua's start alone can take seconds
            if not args.no_sender:
                uplink.start()
            stop_path = str(work / "stop")
            if os.path.exists(stop_path):
                os.unlink(stop_path)
            ctx = multiprocessing.get_context("spawn")
            sub = ctx.Process(
                target=_submitter,
                args=(
                    gw.endpoint,
                    str(pki),
                    read_password(PkiLayout(pki).credentials_file("navigation"), "navigation"),
                    args.submit_rate_hz,
                    stop_path,
                ),
            )
            sub.start()
            time.sleep(3.0)  # connected and flowing
            before = uplink.status()["ReadingsSent"]
            phase("with", ScriptedCycle(factory(config)))
            phases[-1]["readings_sent_during"] = uplink.status()["ReadingsSent"] - before
            phases[-1]["uplink"] = {k: uplink.status()[k] for k in ("QueueDepth", "BatchesSent")}
            Path(stop_path).touch()
            sub.join(15)
            uplink.stop()
            gw.stop()
        phase("floor", lambda now_s: None)
    finally:
        server.terminate()

    return _scan_summary(name, args, phases)


def measure(args: CompostBenchSettings) -> dict[str, Any]:
    """Run the chosen parts; their JSON object (ValueError on an unknown part)."""
    from bench.pg_cluster import fresh_database, pg_cluster

    only = {s.strip() for s in args.only.split(",") if s.strip()}
    if not only <= {"ingest", "query", "scan"}:
        raise ValueError(f"--only takes ingest, query, scan; got {args.only}")
    result: dict[str, Any] = {"benchmark": "compost", "load_average_start": os.getloadavg()}
    work = Path(tempfile.mkdtemp(prefix="turner-perf-compost-"))
    if only & {"ingest", "query"}:
        with pg_cluster() as pg:
            for kind in ("ingest", "query"):
                if kind not in only:
                    continue
                result[kind] = {}
                for backend in ("sqlite", "postgresql"):
                    url = (
                        f"sqlite:///{work / f'{kind}.sqlite'}"
                        if backend == "sqlite"
                        else fresh_database(pg)
                    )
                    _log(f"{kind} on {backend}")
                    if kind == "ingest":
                        result[kind][backend] = measure_ingest(
                            url, args.ingest_readings, args.batch
                        )
                    else:
                        result[kind][backend] = measure_query(url, args)
    if "scan" in only:
        result["scan"] = measure_scan(args)
        _log(f"scan: {json.dumps(result['scan']['jitter_p99_us'])}")
    result["host"] = {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "kernel": platform.release(),
    }
    return result

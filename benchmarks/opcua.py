"""`turner perf opcua`: OPC-UA command -> program input latency, and the scan's jitter
while navigation commands at 50 Hz and a second client storms the server.

In this process: the real 10 ms ScanTask (MonotonicClock) running the PLC
program (plc.program.TurnerProgram) and, by ``--layout``, its north side as
`turner plc` has it: ``process`` (default) the communication process
(`turner plc-comm`, OPC-UA server) behind the shared-memory process image,
supervised as in the PLC; ``thread`` the OpcUaGateway in this process, the
single-process layout. In real subprocesses: a NavClient calling SetCommand
at 50 Hz (it holds the command authority) and a storm client (a second
navigation session calling SetCommand with NaN arguments, which the gateway
must decrypt, decode, check and refuse, several requests in flight, as fast
as the server answers).

Phases, interleaved in short blocks (``--rounds`` x floor, idle, nav,
nav_storm, ``--block-s`` each after ``--settle-s`` unmeasured): ``floor`` the
same task with an empty cycle and both clients stopped (SIGSTOP): the jitter
the machine itself gives at those minutes; ``idle`` the full cycle, clients
stopped; ``nav`` with the 50 Hz commands; ``nav_storm`` with the storm too.
``ratio_to_floor`` is each phase's jitter p99 over the floor's; ``targets``
checks 1.5x floor and 0 overruns under nav and nav_storm (the floor's and idle's own
overruns, the host's, beside them) and write -> program p99 <= period + 2 ms.

Latency: the nav process stamps time.monotonic() just before each SetCommand
call and writes the sequence -> send-time map to a file (CLOCK_MONOTONIC is
system-wide on Linux); the scan records the first scan start at which the
program saw each sequence (``write_to_program``: what the program waits,
including up to one period until the next scan) and the gateway's accept time
from ``accepted_s`` (``write_to_gateway``: wire, decrypt, decode, check,
authority)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from array import array
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class OpcuaBenchSettings:
    """What `turner perf opcua` measures (turner/perf_opcua.py has the options);
    None: as the configuration says, as `turner plc` runs."""

    json: bool = False
    config: str | None = None
    layout: str = "process"  # process | thread (the gateway in the scan's process)
    rounds: int = 4
    block_s: float = 5.0
    settle_s: float = 0.5
    scan_cpu: int | None = None
    rt_priority: int | None = None
    comm_rt_priority: int | None = None
    nav_rt_priority: int = 0
    gc_freeze: bool | None = None
    rate_hz: float = 50.0
    rate_limit: float | None = None
    storm_inflight: int = 4
    switch_interval_s: float | None = None


@dataclass
class ClientRole:
    """One client process of the benchmark (``python -m benchmarks.opcua ROLE JSON``)."""

    role: str  # nav | storm
    endpoint: str
    pki_dir: str
    out: str
    rate_hz: float = 50.0
    storm_inflight: int = 4
    nav_rt_priority: int = 0


# --------------------------------------------------------------- client roles


def _password(pki_dir: str, user: str) -> str:
    from gateway.certs import PkiLayout
    from gateway.users import read_password

    return read_password(PkiLayout(Path(pki_dir)).credentials_file(user), user)


async def _nav_role(args: ClientRole) -> None:
    from nav.client import NavClient
    from plc.runtime import set_realtime_priority

    if args.nav_rt_priority > 0:
        set_realtime_priority(args.nav_rt_priority)

    sent_hb = array("q")
    sent_t = array("d")

    def on_sent(hb: int, t: float) -> None:
        sent_hb.append(hb)
        sent_t.append(t)

    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    nav = NavClient(
        args.endpoint,
        args.pki_dir,
        "navigation",
        _password(args.pki_dir, "navigation"),
        args.rate_hz,
        on_sent=on_sent,
        subscribe_status=False,
    )
    nav.set_command(0.1, 0.0, False)
    nav.start()
    await stop.wait()
    await nav.stop()
    Path(args.out).write_text(
        json.dumps({"hb": sent_hb.tolist(), "t": sent_t.tolist(), "stats": nav.stats})
    )


async def _storm_role(args: ClientRole) -> None:
    from asyncua import ua

    from gateway.opcua_contract import COMMAND, NAMESPACE_URI, SET_COMMAND
    from nav.client import connect_client, turner_node

    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    client = await connect_client(
        args.endpoint, args.pki_dir, "navigation", _password(args.pki_dir, "navigation"), "hmi"
    )
    command = await turner_node(client, COMMAND)
    ns = await client.get_namespace_index(NAMESPACE_URI)
    method = await command.get_child(f"{ns}:{SET_COMMAND}")
    nan = ua.Variant(float("nan"), ua.VariantType.Double)
    request = ua.CallMethodRequest(
        ObjectId=command.nodeid,
        MethodId=method.nodeid,
        InputArguments=[
            nan,
            nan,
            ua.Variant(False, ua.VariantType.Boolean),
            ua.Variant(1, ua.VariantType.UInt64),
        ],
    )
    count = 0
    t0 = time.monotonic()
    ready = Path(args.out + ".ready")

    async def worker() -> None:
        nonlocal count
        while not stop.is_set():
            await client.uaclient.call([request])
            count += 1
            if count == 10:
                ready.write_text("storming\n")

    tasks = [asyncio.create_task(worker()) for _ in range(args.storm_inflight)]
    await stop.wait()
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    elapsed = time.monotonic() - t0
    Path(args.out).write_text(json.dumps({"requests": count, "elapsed_s": elapsed}))
    with contextlib.suppress(Exception):  # measurement done
        await asyncio.wait_for(client.disconnect(), 2.0)


# ---------------------------------------------------------------- the bench


def pool_phase(
    phase_blocks: list, jitter: list[float], execs: list[float], offset: int
) -> tuple[list[float], list[float], list[float]]:
    """One phase's interleaved blocks pooled: its scans' jitter and execution
    times, and each block's own p99 jitter (the blocks are (first scan, end scan,
    t0, t1, overruns), the scan indices ``offset`` ahead of the lists)."""
    js: list[float] = []
    es: list[float] = []
    p99s: list[float] = []
    for s0, s1, _t0, _t1, _o in phase_blocks:
        lo, hi = max(s0 - offset, 0), max(s1 - offset, 0)
        js += jitter[lo:hi]
        es += execs[lo:hi]
        if hi > lo:
            p99s.append(float(np.percentile(jitter[lo:hi], 99)))
    return js, es, p99s


def phase_entry(
    name: str, phase_blocks: list, jitter: list[float], execs: list[float], offset: int
) -> dict[str, Any]:
    """A phase's JSON entry: scans, overruns, pooled jitter and execution time (none
    for the empty floor task), each block's p99 jitter."""
    js, es, p99s = pool_phase(phase_blocks, jitter, execs, offset)
    return {
        "scans": sum(b[1] - b[0] for b in phase_blocks),
        "overruns": sum(b[4] for b in phase_blocks),
        "jitter_s": _pct(js),
        "jitter_p99_per_block_s": p99s,
        "exec_s": _pct(es) if name != "floor" else None,
    }


def _pct(values: Any) -> dict[str, float] | None:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return None
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)),
        "p90": float(np.percentile(a, 90)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        # VM pauses give a few huge outliers; GIL contention gives many small delays.
        "frac_over_0.5ms": float(np.mean(a > 0.5e-3)),
    }


def _log(quiet: bool, msg: str) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


PHASES = ("floor", "idle", "nav", "nav_storm")


def _pin(cpu: int | None) -> bool:
    """Pin the calling thread to ``cpu`` (Linux: pid 0 is the calling thread)."""
    if cpu is None or cpu < 0:
        return False
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as err:
        print(f"perf opcua: affinity to CPU {cpu} refused: {err}", file=sys.stderr)
        return False
    return True


class _North:
    """The north side of the scan as `turner plc` has it: the OpcUaGateway in this
    process (layout "thread", the single-process layout) or the communication
    process behind shared memory (layout "process")."""

    def __init__(self, layout: str, config: Any, rate_limit: float | None) -> None:
        self.layout = layout
        self.gw = None
        self.side = None
        self.supervisor = None
        self.comm_lines: list[str] = []
        if layout == "thread":
            from gateway.opcua_server import OpcUaGateway

            self.gw = OpcUaGateway(config, clock=time.monotonic)
            if rate_limit is not None:
                self.gw.client_rate_per_s = rate_limit if rate_limit > 0 else 1e12
        else:
            from gateway.comm_image import ScanSide
            from gateway.comm_supervisor import CommSupervisor

            if rate_limit is not None:
                raise SystemExit("perf opcua: --rate-limit needs --layout thread")
            self.side = ScanSide()
            self.supervisor = CommSupervisor(
                config,
                self.side,
                lambda t, text: self.comm_lines.append(text),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )

    def start(self) -> None:
        if self.gw is not None:
            self.gw.start()
        else:
            self.supervisor.start()  # type: ignore[union-attr]

    def stop(self) -> dict[str, int]:
        if self.gw is not None:
            counters = self.gw.counters
            self.gw.stop()
            return counters
        self.supervisor.stop()  # type: ignore[union-attr]
        return {}

    @property
    def client_rate_per_s(self) -> float | None:
        return self.gw.client_rate_per_s if self.gw is not None else None

    def sequence(self) -> int:
        if self.gw is not None:
            return self.gw.counters["commands_accepted"]
        rec = self.side.read_command()  # type: ignore[union-attr]
        return 0 if rec is None else rec[3]


def measure(args: OpcuaBenchSettings) -> dict[str, Any]:
    """Run the benchmark; its JSON object."""
    import gc

    from gateway.certs import create_pki
    from plc.config import load_config
    from plc.image import InputImage
    from plc.program import TurnerProgram
    from plc.runtime import MonotonicClock, ScanTask, apply_switch_interval

    quiet = args.json
    base = load_config(args.config)
    # Unset options measure the PLC as `turner plc` runs with this configuration.
    if args.rt_priority is None:
        args.rt_priority = base.runtime.rt_priority
    if args.comm_rt_priority is None:
        args.comm_rt_priority = base.comm.rt_priority
    if args.gc_freeze is None:
        args.gc_freeze = base.comm.gc_freeze
    if args.scan_cpu is None and base.comm.scan_cpu >= 0:
        args.scan_cpu = base.comm.scan_cpu
    work = Path(tempfile.mkdtemp(prefix="turner-perf-opcua-"))
    pki = work / "pki"
    create_pki(pki, pki / "users.toml")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = base.model_copy(
        update={
            "opcua": base.opcua.model_copy(
                update={
                    "endpoint": f"opc.tcp://127.0.0.1:{port}",
                    "pki_dir": str(pki),
                    "users_file": str(pki / "users.toml"),
                }
            )
        }
    )
    config = config.model_copy(
        update={"comm": config.comm.model_copy(update={"rt_priority": args.comm_rt_priority})}
    )
    interval = args.switch_interval_s or config.runtime.switch_interval_s
    apply_switch_interval(interval)

    from plc.runtime import set_normal_priority, set_realtime_priority

    if args.rt_priority > 1 and args.layout == "process":
        # As `turner plc` does: this process's other threads one below the scan.
        set_realtime_priority(args.rt_priority - 1)
    north = _North(args.layout, config, args.rate_limit)
    north.start()
    # The floor's empty cycle does not scan the program: after it, a program that
    # had run before would see a scan gap and FAULT (refusing new authority), so
    # each block after a floor starts a fresh one, as a PLC restart would.
    programs = [TurnerProgram(config)]
    image = InputImage()
    period = config.runtime.period_s
    block_scans = int(args.block_s / period) + 50
    n_max = args.rounds * len(PHASES) * block_scans + 2000
    seen_hb = array("q", bytes(8 * n_max))
    seen_scan = array("d", bytes(8 * n_max))
    seen_recv = array("d", bytes(8 * n_max))
    n_seen = 0
    last_hb = -1
    task: ScanTask | None = None
    empty = [True]  # the floor: the same task with an empty cycle
    status: dict[str, Any] = {}
    gw, side = north.gw, north.side

    def cycle(now_s: float) -> None:
        nonlocal n_seen, last_hb, status
        if empty[0]:
            return
        if gw is not None:
            gw.update_inputs(image)
        else:
            side.update_inputs(image)  # type: ignore[union-attr]
        hb = image.nav.sequence
        if hb != last_hb and n_seen < n_max:
            last_hb = hb
            seen_hb[n_seen] = hb
            seen_scan[n_seen] = now_s
            seen_recv[n_seen] = image.nav.accepted_s or 0.0
            n_seen += 1
        out = programs[0].scan(image, now_s)
        st = task.stats  # type: ignore[union-attr]
        if gw is not None:
            gw.publish(
                out,
                {
                    "cycle.scans": st.scans,
                    "cycle.last_exec_s": st.last_exec_s,
                    "cycle.max_jitter_s": st.max_jitter_s,
                    "cycle.overruns": st.overruns,
                },
            )
        else:
            side.publish(out, now_s)  # type: ignore[union-attr]
            if st.scans % 5 == 0:
                status = {
                    "cycle.scans": st.scans,
                    "cycle.last_exec_s": st.last_exec_s,
                    "cycle.max_jitter_s": st.max_jitter_s,
                    "cycle.overruns": st.overruns,
                }

    task = ScanTask(
        period,
        cycle,
        MonotonicClock(),
        config.runtime.overrun_fault_count,
        history=n_max,
        rt_priority=args.rt_priority,
    )
    procs: list[subprocess.Popen[bytes]] = []
    # per phase: list of (scan index from, to, t0, t1, overruns) blocks
    blocks: dict[str, list[tuple[int, int, float, float, int]]] = {p: [] for p in PHASES}

    def child(role: str, out: Path) -> subprocess.Popen[bytes]:
        spec = ClientRole(
            role,
            config.opcua.endpoint,
            str(pki),
            str(out),
            args.rate_hz,
            args.storm_inflight,
            args.nav_rt_priority if role == "nav" else 0,
        )
        cmd = [sys.executable, "-m", "benchmarks.opcua", role, json.dumps(asdict(spec))]
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
        set_normal_priority(p.pid)  # the clients never inherit this process's SCHED_FIFO
        procs.append(p)
        return p

    def wait_for(what: str, ok: Any, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not ok():
            if time.monotonic() > deadline:
                raise RuntimeError(f"perf opcua: {what} did not start within {timeout_s} s")
            time.sleep(0.05)

    def publish_for(seconds: float) -> None:
        """Sleep, sending the slow status on at 20 Hz as the PLC's main thread does."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(0.05, left))
            if side is not None:
                side.publish_status(program_out[0], status)

    from plc.image import OutputImage

    program_out = [OutputImage()]
    nav_out, storm_out = work / "nav.json", work / "storm.json"
    if args.gc_freeze:
        gc.collect()
        gc.freeze()

    def scan_thread_main(stop: Any) -> None:
        _pin(args.scan_cpu)
        task.run(stop=stop)  # type: ignore[union-attr]

    import threading

    stop_scan = threading.Event()
    thread = threading.Thread(target=scan_thread_main, args=(stop_scan,), name="scan", daemon=True)
    try:
        thread.start()
        nav = child("nav", nav_out)
        wait_for("navigation", lambda: north.sequence() >= 10)
        storm = child("storm", storm_out)
        wait_for("the storm", lambda: Path(str(storm_out) + ".ready").exists())
        clients = {"nav": nav, "storm": storm}
        running = {"nav": True, "storm": True}

        def clients_for(phase: str) -> None:
            want = {"nav": phase in ("nav", "nav_storm"), "storm": phase == "nav_storm"}
            for name, p in clients.items():
                if want[name] != running[name]:
                    p.send_signal(signal.SIGCONT if want[name] else signal.SIGSTOP)
                    running[name] = want[name]

        for r in range(args.rounds):
            for phase in PHASES:
                _log(quiet, f"round {r + 1}/{args.rounds}: {phase} {args.block_s:.1f} s")
                clients_for(phase)
                if empty[0] and phase != "floor":
                    programs[0] = TurnerProgram(config)
                empty[0] = phase == "floor"
                publish_for(args.settle_s)  # the switch itself is not measured
                s0, o0, t0 = task.stats.scans, task.stats.overruns, time.monotonic()
                publish_for(args.block_s)
                st = task.stats
                blocks[phase].append((s0, st.scans, t0, time.monotonic(), st.overruns - o0))
        clients_for("nav_storm")
        for p in (storm, nav):
            p.send_signal(signal.SIGTERM)
        for p in (storm, nav):
            p.wait(30)
    finally:
        stop_scan.set()
        thread.join(5.0)
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait()
        counters = north.stop()

    jitter = task.recent_jitter_s()
    execs = task.recent_exec_s()
    total = task.stats.scans
    offset = total - len(jitter)  # ring start in absolute scan index
    nav_data = json.loads(nav_out.read_text())
    storm_data = json.loads(storm_out.read_text())
    shutil.rmtree(work, ignore_errors=True)
    sent = dict(zip(nav_data["hb"], nav_data["t"], strict=True))
    seen = {seen_hb[i]: (seen_scan[i], seen_recv[i]) for i in range(n_seen) if seen_hb[i] in sent}

    result: dict[str, Any] = {
        "benchmark": "opcua",
        "platform": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
        },
        "config": {
            "layout": args.layout,
            "period_s": period,
            "switch_interval_s": interval,
            "rounds": args.rounds,
            "block_s": args.block_s,
            "settle_s": args.settle_s,
            "order": list(PHASES),
            "nav_rate_hz": args.rate_hz,
            "storm_inflight": args.storm_inflight,
            "client_rate_limit_per_s": north.client_rate_per_s,
            "scan_cpu": args.scan_cpu,
            "rt_priority": args.rt_priority
            if task.rt_applied or not args.rt_priority
            else f"{args.rt_priority} (refused)",
            "gc_freeze": bool(args.gc_freeze),
            "comm_rt_priority": args.comm_rt_priority,
            "nav_rt_priority": args.nav_rt_priority,
            "program": "plc.program.TurnerProgram",
        },
        "phases": {},
        "gateway_counters": counters,
        "nav_client": nav_data["stats"],
        "storm_requests": storm_data["requests"],
    }

    for name in PHASES:
        entry: dict[str, Any] = phase_entry(name, blocks[name], jitter, execs, offset)
        if name in ("nav", "nav_storm"):
            sends = [
                (hb, t)
                for hb, t in sent.items()
                if any(t0 <= t < t1 for _a, _b, t0, t1, _o in blocks[name])
            ]
            to_prog = [seen[hb][0] - t for hb, t in sends if hb in seen]
            to_gw = [seen[hb][1] - t for hb, t in sends if hb in seen]
            entry["writes"] = len(sends)
            entry["writes_superseded_before_a_scan"] = len(sends) - len(to_prog)
            entry["latency_write_to_program_s"] = _pct(to_prog)
            entry["latency_write_to_gateway_s"] = _pct(to_gw)
        if name == "nav_storm":
            secs = sum(b[3] - b[2] for b in blocks[name])
            entry["storm_seconds"] = round(secs, 1)
        result["phases"][name] = entry
    floor_p99 = (result["phases"]["floor"]["jitter_s"] or {}).get("p99") or float("nan")
    result["floor_jitter_p99_s"] = floor_p99
    result["ratio_to_floor"] = {
        name: round(result["phases"][name]["jitter_s"]["p99"] / floor_p99, 3)
        for name in ("idle", "nav", "nav_storm")
        if result["phases"][name]["jitter_s"]
    }
    lat = result["phases"]["nav"].get("latency_write_to_program_s") or {}
    lat_s = result["phases"]["nav_storm"].get("latency_write_to_program_s") or {}
    result["targets"] = {
        "jitter_p99_within_1.5x_floor": all(
            result["ratio_to_floor"].get(k, math.inf) <= 1.5 for k in ("nav", "nav_storm")
        ),
        # Under navigation's writes and the storm (the target); the floor's and
        # idle's own overruns are the host's, given beside them.
        "overruns": sum(result["phases"][k]["overruns"] for k in ("nav", "nav_storm")),
        "overruns_floor_idle": sum(result["phases"][k]["overruns"] for k in ("floor", "idle")),
        "write_to_program_p99_s": max(lat.get("p99", math.inf), lat_s.get("p99", math.inf)),
        "write_to_program_p99_within_period_plus_2ms": max(
            lat.get("p99", math.inf), lat_s.get("p99", math.inf)
        )
        <= period + 0.002,
        # Without this the nav phases would measure a refused client, not a command path.
        "nav_commands_refused": result["nav_client"].get("commands_refused", 0),
    }
    return result


def human(result: dict[str, Any]) -> str:
    """The JSON's phases, one line each, for the console."""
    lines = []
    for name, ph in result["phases"].items():
        j = ph["jitter_s"] or {}
        line = (
            f"{name:10s} scans={ph['scans']:5d} overruns={ph['overruns']} "
            f"jitter p50={j.get('p50', 0) * 1e3:.3f} p90={j.get('p90', 0) * 1e3:.3f} "
            f"p99={j.get('p99', 0) * 1e3:.3f} >0.5ms={j.get('frac_over_0.5ms', 0) * 100:.1f}% "
            f"max={j.get('max', 0) * 1e3:.3f} ms"
        )
        lat = ph.get("latency_write_to_program_s")
        if lat:
            line += (
                f" | write->program p50={lat['p50'] * 1e3:.2f} p99={lat['p99'] * 1e3:.2f} "
                f"max={lat['max'] * 1e3:.2f} ms"
            )
        lines.append(line)
    lines.append(f"ratio_to_floor {result['ratio_to_floor']}  targets {result['targets']}")
    return "\n".join(lines)


if __name__ == "__main__":
    # A client process of `measure` (not a command line of its own).
    _spec = ClientRole(**json.loads(sys.argv[2]))
    asyncio.run(_nav_role(_spec) if _spec.role == "nav" else _storm_role(_spec))

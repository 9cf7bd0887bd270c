"""`turner perf metrics`: the scan's jitter while Prometheus scrapes the communication
process's /metrics at 10 Hz, interleaved with the same scan unscraped and with the
empty task's floor (the style of benchmarks/opcua.py).

In this process: the real 10 ms ScanTask running the PLC program behind the
shared-memory process image, as `turner plc` runs it; the communication process
(`turner plc-comm`, supervised as in the PLC) serves OPC-UA and /metrics
(``metrics.comm_address``). In a real subprocess: a scraper (standing for
Prometheus on another computer) that GETs /metrics every 100 ms and checks each
answer parses (prometheus-client's parser).

Phases in short blocks, ``--rounds`` x (floor, idle, scrape), ``--block-s`` each
after ``--settle-s`` unmeasured: ``floor`` the task with an empty cycle, the scraper
stopped (SIGSTOP); ``idle`` the full cycle, the scraper stopped; ``scrape`` the full
cycle, scraped at ``--scrape-hz``. Target (perf opcua's bound): the scrape phase's
jitter p99 at most 1.5 x the floor's, and no overrun while scraped.
"""

from __future__ import annotations

import gc
import json
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.opcua import _North, _pct, _pin, phase_entry

PHASES = ("floor", "idle", "scrape")


def _scraper(url: str, out: str, rate_hz: float) -> None:
    """The scraper process: GET, parse, record (t, latency, ok) until SIGTERM."""
    from prometheus_client.parser import text_string_to_metric_families

    rows: list[tuple[float, float, bool]] = []
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    period = 1.0 / rate_hz
    nxt = time.monotonic()
    Path(out + ".ready").write_text("")
    while not done.is_set():
        t0 = time.monotonic()
        ok = False
        try:
            text = urllib.request.urlopen(url, timeout=2.0).read().decode()
            ok = any(f.name == "turner_scans" for f in text_string_to_metric_families(text))
        except Exception:  # noqa: BLE001 - counted as a failed scrape
            ok = False
        rows.append((t0, time.monotonic() - t0, ok))
        nxt += period
        if nxt < time.monotonic():  # resumed after a SIGSTOP: no burst to catch up
            nxt = time.monotonic() + period
        done.wait(max(0.0, nxt - time.monotonic()))
    Path(out).write_text(json.dumps(rows))


def measure(
    rounds: int = 4,
    block_s: float = 5.0,
    settle_s: float = 0.5,
    scrape_hz: float = 10.0,
    config_path: str | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run the benchmark; its JSON object."""
    from gateway.certs import create_pki
    from plc.config import load_config
    from plc.image import InputImage, OutputImage
    from plc.program import TurnerProgram
    from plc.runtime import (
        MonotonicClock,
        ScanTask,
        apply_switch_interval,
        set_normal_priority,
        set_realtime_priority,
    )

    base = load_config(config_path)
    work = Path(tempfile.mkdtemp(prefix="turner-perf-metrics-"))
    pki = work / "pki"
    create_pki(pki, pki / "users.toml")
    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    config = base.model_copy(
        update={
            "opcua": base.opcua.model_copy(
                update={
                    "endpoint": f"opc.tcp://127.0.0.1:{ports[0]}",
                    "pki_dir": str(pki),
                    "users_file": str(pki / "users.toml"),
                }
            ),
            "metrics": base.metrics.model_copy(update={"comm_address": f"127.0.0.1:{ports[1]}"}),
        }
    )
    url = f"http://127.0.0.1:{ports[1]}/metrics"
    apply_switch_interval(config.runtime.switch_interval_s)
    rt = config.runtime.rt_priority
    if rt > 1:
        set_realtime_priority(rt - 1)  # as `turner plc`: the other threads one below the scan
    north = _North("process", config, None)
    north.start()
    side = north.side
    programs = [TurnerProgram(config)]
    image = InputImage()
    period = config.runtime.period_s
    n_max = rounds * len(PHASES) * (int(block_s / period) + 50) + 2000
    empty = [True]
    status: dict[str, Any] = {}
    out_box = [OutputImage()]
    task: ScanTask | None = None

    def cycle(now_s: float) -> None:
        nonlocal status
        if empty[0]:
            return
        side.update_inputs(image)  # type: ignore[union-attr]
        out = programs[0].scan(image, now_s)
        side.publish(out, now_s)  # type: ignore[union-attr]
        out_box[0] = out
        st = task.stats  # type: ignore[union-attr]
        if st.scans % 5 == 0:  # as the PLC's status rebuild
            status = {
                "Scans": st.scans,
                "JitterLast_us": st.last_jitter_s * 1e6,
                "Overruns": st.overruns,
            }

    task = ScanTask(
        period,
        cycle,
        MonotonicClock(),
        config.runtime.overrun_fault_count,
        history=n_max,
        rt_priority=rt,
    )

    def publish_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            time.sleep(min(0.05, left))
            side.publish_status(out_box[0], status)  # type: ignore[union-attr]

    blocks: dict[str, list[tuple[int, int, float, float, int]]] = {p: [] for p in PHASES}
    scrape_out = work / "scrapes.json"
    stop_scan = threading.Event()

    def scan_main() -> None:
        _pin(config.comm.scan_cpu if config.comm.scan_cpu >= 0 else None)
        task.run(stop=stop_scan)  # type: ignore[union-attr]

    if config.comm.gc_freeze:
        gc.collect()
        gc.freeze()
    thread = threading.Thread(target=scan_main, name="scan", daemon=True)
    scraper = None
    try:
        thread.start()
        deadline = time.monotonic() + 60
        while True:  # the communication process listens (OPC-UA, /metrics)
            try:
                urllib.request.urlopen(url, timeout=1.0).read()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"perf metrics: {url} did not answer") from None
                time.sleep(0.1)
        cmd = [sys.executable, "-m", "benchmarks.metrics", url, str(scrape_out), str(scrape_hz)]
        scraper = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
        set_normal_priority(scraper.pid)
        while not Path(str(scrape_out) + ".ready").exists():
            time.sleep(0.05)
        running = True
        for r in range(rounds):
            for phase in PHASES:
                if not quiet:
                    print(f"round {r + 1}/{rounds}: {phase} {block_s:.1f} s", file=sys.stderr)
                want = phase == "scrape"
                if want != running:
                    scraper.send_signal(signal.SIGCONT if want else signal.SIGSTOP)
                    running = want
                if empty[0] and phase != "floor":
                    programs[0] = TurnerProgram(config)  # fresh after the floor's gap
                empty[0] = phase == "floor"
                publish_for(settle_s)
                s0, o0, t0 = task.stats.scans, task.stats.overruns, time.monotonic()
                publish_for(block_s)
                st = task.stats
                blocks[phase].append((s0, st.scans, t0, time.monotonic(), st.overruns - o0))
        if not running:
            scraper.send_signal(signal.SIGCONT)
        scraper.send_signal(signal.SIGTERM)
        scraper.wait(30)
    finally:
        stop_scan.set()
        thread.join(5.0)
        if scraper is not None and scraper.poll() is None:
            scraper.send_signal(signal.SIGCONT)
            scraper.kill()
            scraper.wait()
        north.stop()

    jitter = task.recent_jitter_s()
    execs = task.recent_exec_s()
    offset = task.stats.scans - len(jitter)
    scrapes = json.loads(scrape_out.read_text()) if scrape_out.exists() else []
    result: dict[str, Any] = {
        "benchmark": "metrics",
        "platform": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
        },
        "config": {
            "period_s": period,
            "rounds": rounds,
            "block_s": block_s,
            "settle_s": settle_s,
            "order": list(PHASES),
            "scrape_hz": scrape_hz,
            "rt_priority": rt if task.rt_applied or not rt else f"{rt} (refused)",
            "layout": "process (metrics in the communication process)",
        },
        "phases": {},
    }
    for name in PHASES:
        entry: dict[str, Any] = phase_entry(name, blocks[name], jitter, execs, offset)
        if name == "scrape":
            inside = [
                row
                for row in scrapes
                if any(t0 <= row[0] < t1 for _a, _b, t0, t1, _o in blocks[name])
            ]
            secs = sum(b[3] - b[2] for b in blocks[name])
            entry["scrapes"] = len(inside)
            entry["scrapes_per_s"] = round(len(inside) / secs, 2) if secs else 0.0
            entry["scrapes_failed"] = sum(1 for row in inside if not row[2])
            entry["scrape_latency_s"] = _pct([row[1] for row in inside])
        result["phases"][name] = entry
    floor_p99 = (result["phases"]["floor"]["jitter_s"] or {}).get("p99") or math.nan
    result["floor_jitter_p99_s"] = floor_p99
    result["ratio_to_floor"] = {
        name: round(result["phases"][name]["jitter_s"]["p99"] / floor_p99, 3)
        for name in ("idle", "scrape")
        if result["phases"][name]["jitter_s"]
    }
    # Per block, the median p99: one stall of the shared host in one block moves the
    # pooled p99 of a phase; the median of the blocks' p99s shows the typical block.
    med = {
        n: float(np.median(result["phases"][n]["jitter_p99_per_block_s"] or [math.nan]))
        for n in PHASES
    }
    result["ratio_to_floor_median_block"] = {
        n: round(med[n] / med["floor"], 3) for n in ("idle", "scrape")
    }
    # The scraping's own share: the same full cycle, scraped against unscraped.
    idle_p99 = (result["phases"]["idle"]["jitter_s"] or {}).get("p99") or math.nan
    scrape_p99 = (result["phases"]["scrape"]["jitter_s"] or {}).get("p99") or math.nan
    result["ratio_scrape_to_idle"] = round(scrape_p99 / idle_p99, 3)
    result["targets"] = {
        "jitter_p99_within_1.5x_floor": result["ratio_to_floor"].get("scrape", math.inf) <= 1.5,
        "jitter_p99_within_1.5x_idle": result["ratio_scrape_to_idle"] <= 1.5,
        "overruns": result["phases"]["scrape"]["overruns"],
        "overruns_floor_idle": sum(result["phases"][k]["overruns"] for k in ("floor", "idle")),
        "scrapes_failed": result["phases"]["scrape"].get("scrapes_failed", 0),
    }
    return result


def human(result: dict[str, Any]) -> str:
    lines = []
    for name, ph in result["phases"].items():
        j = ph["jitter_s"] or {}
        extra = f", {ph['scrapes_per_s']} scrapes/s" if "scrapes_per_s" in ph else ""
        lines.append(
            f"{name:>7}: jitter p99 {j.get('p99', math.nan) * 1e6:7.0f} us, "
            f"max {j.get('max', math.nan) * 1e6:7.0f} us, overruns {ph['overruns']}{extra}"
        )
    lines.append(f"ratio to floor: {result['ratio_to_floor']}; targets: {result['targets']}")
    return "\n".join(lines)


if __name__ == "__main__":  # the scraper role: python -m benchmarks.metrics URL OUT HZ
    _scraper(sys.argv[1], sys.argv[2], float(sys.argv[3]))

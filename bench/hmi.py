"""The operator's HMI on the bench: a real browser runs the night's job.

`HmiBench` starts the whole stack as processes (bench/stack.py: hub, MCU
simulator with the plant and its sensors, panel, PLC, guard) plus navigation in
job mode (`turner nav --job-windrows`, nav/job.py) and `turner hmi`, and
playwright drives the system's chromium against the HMI's HTTPS page (the
browser pins the HMI's certificate by its key: no certificate error is
ignored). `BrowserOperator` is the person with the tablet: signs in, taps
windrows on the map, plans, holds Start, reads the page; the bench stands in
for the person at the machine (the panel's confirmation, ``confirm_at_panel``)
and for the world (the guard's scripted person, who leaves on ``lidar clear``).

`turner bench hmi` (``run_hmi``) is the long run: the demo plant, windrows 2
and 4 to the end, a person in the way on the way (the protective stop shown on
the page, reset at the panel, re-armed), the job report, then the mode-change
latency over 100 PLC mode changes and the page's weight on first load, with a
small screenshot of each step; the short browser test (tests/test_hmi_browser.py)
runs the same steps on the short plant's first windrow.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.procs import ManagedProcess, spawn
from bench.vm import time_scale

AXE = Path(os.environ.get("TURNER_NPM_CACHE", Path.home() / ".cache/turner/npm")) / (
    "node_modules/axe-core/axe.min.js"
)
CHROMIUM = "/usr/bin/chromium"
HOLD_S = 1.0  # the page's hold-to-confirm on the bench (the site default is 1.5 s)


def spki_pin(cert_pem: Path) -> str:
    """Chromium's --ignore-certificate-errors-spki-list value: this one key only."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    cert = x509.load_pem_x509_certificate(cert_pem.read_bytes())
    der = cert.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    return base64.b64encode(hashlib.sha256(der).digest()).decode()


def write_map_cloud(plant: Any, path: Path, cell_m: float = 0.3) -> Path:
    """The plant's surface as a gridded cloud (map coordinates): the top view's source
    where no survey ran (the long run can use the survey's map instead)."""
    from sensing.cloud_io import write_cloud

    x0, y0, x1, y1 = plant.boundary().bounds
    xs, ys = np.meshgrid(np.arange(x0, x1, cell_m), np.arange(y0, y1, cell_m))
    x, y = xs.ravel(), ys.ravel()
    z = plant.surface_height_m(x, y)
    ox, oy = plant.origin_xy
    return write_cloud(path, np.column_stack([x + ox, y + oy, z]))


@dataclass
class HmiBenchSettings:
    layout: str = "demo"
    seed: int = 1
    guard: str | None = "person"  # the guard's script (None: no guard)
    out: Path = Path("runs/hmi")
    no_park: bool = False
    config: dict[str, Any] | None = None
    survey: bool = False  # survey the plant and detect its windrows (else: the truth's)
    plant_server: bool = False  # a plant server, the PLC's uplink to it, the HMI's plan
    turner_id: str = "turner-1"
    plant_id: str = "plant-1"


class HmiBench:
    """The stack + navigation's jobs + `turner hmi`; ``with HmiBench(...) as b:``."""

    def __init__(self, settings: HmiBenchSettings) -> None:
        from sim.plants import generate

        self.s = settings
        self.out = Path(settings.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.plant = generate(settings.seed, settings.layout)
        self.stack: Any = None
        self.nav: ManagedProcess | None = None
        self.hmi: ManagedProcess | None = None
        self.url = ""

    def __enter__(self) -> HmiBench:
        from bench.observe import BENCH_PROFILE, PAUSE_TOLERANT_MCU_ARGS
        from bench.stack import Stack, _merge
        from bench.truth_windrows import windrows_from_truth
        from nav.windrows.geojson import write_windrows

        plant = self.plant
        files = plant.write(self.out / "plant")
        if self.s.survey:  # the machine's own map: the tilted LiDAR driven round the plant
            from bench.windrow import _detect_live, _survey
            from siteconf.config import load_site_config

            site = load_site_config(None)
            say = lambda m: print(f"  {m}", flush=True)  # noqa: E731
            survey, counters, live = _survey(plant, self.out / "survey", site, 1.0, say)
            self.detection = _detect_live(self.out, plant, site, live, counters, survey, say)
            self.windrows_file, self.cloud = self.out / "windrows.geojson", self.out / "plant.ply"
        else:
            self.windrows_file = write_windrows(
                self.out / "windrows.geojson", windrows_from_truth(plant), []
            )
            self.cloud = write_map_cloud(plant, self.out / "plant-surface.ply")
        config = _merge(BENCH_PROFILE, self.s.config or {})
        hmi_plant: list[str] = []
        if self.s.plant_server:
            config, hmi_plant = self._plant_server(config)
        self.stack = Stack(
            self.out,
            config=config,
            start_pose=plant.start_pose,
            mcu_args=list(PAUSE_TOLERANT_MCU_ARGS),
            gnss=True,
            guard=self.s.guard,
            guard_plant=f"{plant.layout}:{plant.seed}",
        )
        self.stack.__enter__()
        try:
            st = self.stack
            ox, oy = plant.origin_xy
            args = [
                "nav",
                "--job-windrows", str(self.windrows_file), "--job-site", str(files["site"]),
                "--job-offset-xy", f"{ox!r},{oy!r}", "--job-dir", str(self.out / "jobs"),
                "--config", str(st.config_path), "--gnss-url", st.gnss_url,
                "--log", str(self.out / "nav-follow.csv"),
                *(["--job-no-park"] if self.s.no_park else []),
            ]  # fmt: skip
            if st.imu_port is not None:
                args += ["--imu-port", st.imu_port]
            self.nav = spawn(args, self.out / "nav.log", name="nav")
            st.group.add(self.nav)
            st.procs["nav"] = self.nav
            self.hmi = spawn(
                [
                    "hmi", "--config", str(st.config_path), "--port", "0",
                    "--map-cloud", str(self.cloud),
                    "--reports-dir", str(self.out / "hmi-reports"), "--hold-s", str(HOLD_S),
                    "--turner-id", self.s.turner_id, *hmi_plant,
                ],
                self.out / "hmi.log",
                name="hmi",
            )  # fmt: skip
            st.group.add(self.hmi)
            st.procs["hmi"] = self.hmi
            m = self.hmi.wait_for_line(r"READY url=(\S+)", 60.0 * time_scale())
            self.url = m.group(1)
            self.nav.wait_for_line(r"^JOB waiting", 60.0 * time_scale())
        except BaseException:
            self.stack.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for proc in (self.hmi, self.nav):
            if proc is not None:
                proc.terminate(timeout_s=8.0)
        self.stack.__exit__(*exc)
        if getattr(self, "server", None) is not None:
            self.server.terminate(timeout_s=8.0)

    def _plant_server(self, config: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
        """`turner server` with this plant's windrows, the turner registered, a staff
        user for its page; the PLC's [uplink] to it; the HMI's options to read the plan."""
        import secrets
        import subprocess
        import sys

        from bench.compost_stack import register_turner, start_server
        from bench.stack import _merge

        db = str(self.out / "server.sqlite")
        token = register_turner(db, self.s.turner_id, self.s.plant_id)
        token_file = self.out / "uplink" / "token"
        token_file.parent.mkdir(parents=True, exist_ok=True)
        token_file.write_text(token + "\n")
        token_file.chmod(0o600)
        self.staff = ("staff", secrets.token_urlsafe(12))
        pw_file = self.out / "staff-password"
        pw_file.write_text(self.staff[1] + "\n")
        pw_file.chmod(0o600)
        subprocess.run(
            [sys.executable, "-m", "turner", "server", "--database", db, "--add-user", "staff",
             "--role", "viewer", "--plant", self.s.plant_id, "--password-file", str(pw_file)],
            check=True, capture_output=True, timeout=120,
        )  # fmt: skip
        self.server, self.server_url = start_server(
            self.out, db, windrows=self.windrows_file, plant_id=self.s.plant_id
        )
        self.server_cert = self.out / "server-tls" / "cert.pem"
        uplink = {
            "uplink": {
                "enabled": True,
                "url": self.server_url,
                "turner_id": self.s.turner_id,
                "token_file": str(token_file),
                "ca_file": str(self.server_cert),
                "queue_path": str(self.out / "uplink" / "queue.sqlite"),
                "retry_max_s": 2.0,
                "timeout_s": 5.0,
            }
        }
        hmi = ["--plant-url", self.server_url, "--plant-token-file", str(token_file)]
        hmi += ["--plant-ca", str(self.server_cert)]
        return _merge(config, uplink), hmi

    def hmi_password(self, user: str) -> str:
        import tomllib

        from gateway.certs import PkiLayout

        path = PkiLayout(self.stack.pki_dir).hmi_credentials_file(user)
        return tomllib.loads(path.read_text())["passwords"][user]

    def spki(self) -> str:
        from gateway.certs import PkiLayout

        return spki_pin(PkiLayout(self.stack.pki_dir).hmi_https_cert)


class BrowserOperator:
    """The person with the tablet: a playwright page on the HMI."""

    def __init__(self, page: Any, url: str, shots: Path | None = None) -> None:
        self.page = page
        self.url = url
        self.shots = shots
        self.steps: list[dict[str, Any]] = []

    def shot(self, name: str) -> None:
        if self.shots is None:
            return
        self.shots.mkdir(parents=True, exist_ok=True)
        path = self.shots / f"{len(self.steps) + 1:02d}-{name}.png"
        self.page.screenshot(path=str(path), type="png", scale="css")
        _shrink(path)
        self.steps.append({"step": name, "png": path.name, "t_s": round(time.time(), 2)})

    def sign_in(self, user: str, password: str) -> None:
        p = self.page
        p.goto(self.url)
        p.fill("#user", user)
        p.fill("#password", password)
        p.click("#login-form button[type=submit]")
        p.wait_for_selector("#app:not([hidden])", timeout=15_000)
        p.wait_for_function(
            "() => document.querySelector('#mode').textContent !== '-'", timeout=30_000
        )

    def pick(self, ids: list[str]) -> None:
        for wid in ids:
            self.page.click(f"#map polygon.wr[data-id='{wid}']")
        for wid in ids:
            assert self.page.is_checked(f"#pick-{wid}"), wid

    def plan(self, timeout_s: float = 60.0) -> str:
        p = self.page
        p.click("#plan")
        p.wait_for_function(
            "() => /Route|Cannot be driven/.test(document.querySelector('#plan-info').textContent)",
            timeout=timeout_s * 1000,
        )
        return p.inner_text("#plan-info")

    def hold_start(self, hold_s: float = HOLD_S) -> str:
        p = self.page
        box = p.locator("#start").bounding_box()
        p.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        p.mouse.down()
        p.wait_for_timeout(int((hold_s + 0.4) * 1000))
        p.mouse.up()
        p.wait_for_function(
            "() => document.querySelector('#job-msg').textContent.length > 0", timeout=15_000
        )
        return p.inner_text("#job-msg")

    def mode(self) -> str:
        return self.page.inner_text("#mode")

    def wait_mode(self, modes: tuple[str, ...], timeout_s: float = 30.0) -> str:
        self.page.wait_for_function(
            "(modes) => modes.includes(document.querySelector('#mode').textContent)",
            arg=list(modes),
            timeout=timeout_s * 1000,
        )
        return self.mode()

    def progress(self) -> dict[str, Any]:
        el = self.page.locator("#progress")
        cov = el.get_attribute("data-coverage")
        return {
            "text": el.inner_text(),
            "state": el.get_attribute("data-state") or "",
            "coverage": json.loads(cov) if cov else {},
        }

    def wait_progress(self, predicate: str, timeout_s: float) -> dict[str, Any]:
        """Wait for a JS predicate on (state, coverage) of the page's progress."""
        self.page.wait_for_function(
            "() => { const el = document.querySelector('#progress');"
            " const state = el.dataset.state || '';"
            " const coverage = JSON.parse(el.dataset.coverage || '{}');"
            f" return {predicate}; }}",
            timeout=timeout_s * 1000,
            polling=200,
        )
        return self.progress()

    def mode_log(self) -> list[dict[str, Any]]:
        return self.page.evaluate("() => window.__modeLog")

    def axe(self) -> list[dict[str, Any]]:
        """axe-core's serious and critical violations on the page as it is."""
        # Evaluated over the DevTools protocol: the page's CSP (script-src 'self') stays on.
        if not self.page.evaluate("() => typeof axe !== 'undefined'"):
            self.page.evaluate(AXE.read_text())
        result = self.page.evaluate("async () => await axe.run(document)")
        return [
            {"id": v["id"], "impact": v["impact"], "nodes": len(v["nodes"]), "help": v["help"]}
            for v in result["violations"]
            if v["impact"] in ("serious", "critical")
        ]


def _shrink(path: Path, width: int = 640) -> None:
    """A small PNG for the results (the page at 640 px wide, 64 colours)."""
    from PIL import Image

    img = Image.open(path)
    if img.width > width:
        img = img.resize((width, round(img.height * width / img.width)))
    img.convert("RGB").quantize(64).save(path, optimize=True)


def launch(playwright: Any, spki: str, width: int = 1280, height: int = 800) -> tuple[Any, Any]:
    """(browser, context): the system's chromium, the HMI's key pinned."""
    browser = playwright.chromium.launch(
        executable_path=CHROMIUM,
        args=["--no-sandbox", f"--ignore-certificate-errors-spki-list={spki}"],
    )
    context = browser.new_context(viewport={"width": width, "height": height}, has_touch=True)
    return browser, context


def latencies_ms(log: list[dict[str, Any]]) -> list[float]:
    """Mode change -> page: for each mode the page showed, the time it showed it minus
    the PLC's time of that transition (its LastEventTime: the latest at or before)."""
    import datetime as dt

    events = sorted(
        {
            dt.datetime.fromisoformat(e["event_time"]).timestamp() * 1000
            for e in log
            if e.get("event_time")
        }
    )
    out = []
    for e in log[1:]:
        if not e.get("mode_changed"):
            continue
        before = [t for t in events if t <= e["shown_ms"]]
        if before:
            out.append(e["shown_ms"] - before[-1])
    return out


def page_weight(page: Any, url: str) -> dict[str, Any]:
    """Bytes on the wire for a first load of the signed-in page (no cache)."""
    sizes: dict[str, int] = {}

    def seen(resp: Any) -> None:
        if "/api/stream" in resp.url:
            return
        try:
            sizes[resp.url] = len(resp.body())
        except Exception:  # noqa: BLE001 - a response without a body
            sizes[resp.url] = 0

    page.on("response", seen)
    page.goto(url)
    page.wait_for_function("() => document.querySelector('#mode').textContent !== '-'")
    page.wait_for_timeout(1500)
    page.remove_listener("response", seen)
    return {"bytes": sum(sizes.values()), "files": dict(sorted(sizes.items()))}


def run_hmi(
    out: Path,
    windrows: list[str],
    layout: str = "demo",
    seed: int = 1,
    changes: int = 100,
    survey: bool = True,
) -> int:
    """`turner bench hmi`: the long run (see the module's doc). The stack runs in a
    work folder under runs/ (logs, bus log, PCAP: large); ``out`` gets the small
    evidence: summary.json, the job report, the screenshots."""
    from playwright.sync_api import sync_playwright

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path("runs") / time.strftime("hmi-%Y%m%d-%H%M%S")
    shots = out / "screens"
    summary: dict[str, Any] = {"plant": f"{layout}:{seed}", "windrows": windrows, "work": str(work)}
    t0 = time.monotonic()

    def stage(msg: str) -> None:
        print(f"[{time.monotonic() - t0:6.1f} s] {msg}", flush=True)

    stage(
        f"the {layout} plant: {'survey and detection' if survey else 'true windrows'}; "
        "plant server, stack, navigation's jobs, the HMI"
    )
    settings = HmiBenchSettings(
        layout=layout, seed=seed, out=work, guard="none", survey=survey, plant_server=True
    )
    with HmiBench(settings) as bench, sync_playwright() as pw:
        stage(f"HMI at {bench.url}")
        browser, context = launch(pw, bench.spki())
        page = context.new_page()
        op = BrowserOperator(page, bench.url, shots)
        page.goto(bench.url)
        op.shot("sign-in")
        summary["axe_sign_in"] = op.axe()
        op.sign_in("operator", bench.hmi_password("operator"))
        summary["preselected"] = page.evaluate(
            "() => [...document.querySelectorAll('#pick-list input:checked')].map((b) => b.value)"
        )
        summary["due_note"] = page.inner_text("#due-note")
        op.shot("signed-in")
        # the signed-in page's first load, in a fresh context (no cache) with the session
        fresh = browser.new_context(viewport={"width": 1280, "height": 800})
        fresh.add_cookies(context.cookies())
        summary["page_weight"] = page_weight(fresh.new_page(), bench.url)
        fresh.close()
        stage(f"page weight {summary['page_weight']['bytes'] / 1000:.0f} kB")
        for wid in summary["preselected"]:
            if wid not in windrows:
                page.click(f"#pick-{wid}")
        op.pick([w for w in windrows if w not in summary["preselected"]])
        op.shot("windrows-picked")
        summary["plan"] = op.plan()
        op.shot("planned")
        stage(f"plan: {summary['plan']!r}")
        summary["axe_app"] = op.axe()
        bench.stack.procs["plc"].wait_for_latest(r"^MCU_STREAM (\w+)", "proven", 60.0)
        summary["start"] = op.hold_start()
        bench.stack.confirm_at_panel()
        op.wait_mode(("AUTO",), 30.0)
        op.wait_progress("state === 'following'", 60.0)
        op.shot("following")
        stage("following; a person steps in front on the way to the first windrow")
        t_follow = time.monotonic()
        reactions: list[dict[str, Any]] = []
        person_sent = False
        deadline = time.monotonic() + 1800.0
        next_shot = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            prog = op.progress()
            if prog["state"] == "done":
                break
            # On the approach: a restart on a windrow met a second stop on its own (the
            # guard's, not the HMI's: see results/2026-12-25/hmi-job/README.md).
            if not person_sent and time.monotonic() - t_follow >= 5.0:
                bench.stack.control("mcu-sim", "lidar person 4")
                person_sent = True
            if op.mode() in ("SAFE_STOP", "FAULT"):
                reactions.append(protective_stop(bench, op, stage))
            if time.monotonic() > next_shot:
                op.shot("progress")
                next_shot = time.monotonic() + 120.0
            time.sleep(0.3)
        summary["reactions"] = reactions
        summary["final_progress"] = op.progress()
        op.shot("done")
        stage(f"job: {summary['final_progress']['text']}")
        page.click("#stop")
        op.wait_mode(("STOCK",), 30.0)
        time.sleep(3.0)
        op.shot("stopped")
        # the same page on a 10-inch tablet held upright (portrait), signed in as the viewer
        portrait = browser.new_context(viewport={"width": 800, "height": 1280}, has_touch=True)
        viewer = BrowserOperator(portrait.new_page(), bench.url, shots)
        viewer.steps = op.steps
        viewer.sign_in("viewer", bench.hmi_password("viewer"))
        summary["viewer_buttons_disabled"] = all(
            viewer.page.is_disabled(b) for b in ("#plan", "#start", "#stop", "#reset")
        )
        viewer.shot("portrait-viewer")
        portrait.close()
        reports = sorted((work / "hmi-reports").glob("job-*.json"))
        summary["report"] = json.loads(reports[-1].read_text()) if reports else None
        if reports:
            (out / "job-report.json").write_text(reports[-1].read_text())
        summary["plant_server_page"] = server_page(bench, windrows, out, stage)
        stage(f"mode-change latency over {changes} changes (arm / disable by the bench)")
        summary["latency_ms"] = mode_latency(bench, op, changes)
        summary["steps"] = op.steps
        browser.close()
    summary["seconds"] = round(time.monotonic() - t0, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    lat, w = summary["latency_ms"], summary["page_weight"]
    print(
        f"mode change -> page: p50 {lat['p50']} ms, p95 {lat['p95']} ms over {lat['n']} "
        f"changes; first load {w['bytes'] / 1000:.0f} kB; report: {summary['report'] is not None}"
    )
    return 0


def protective_stop(bench: HmiBench, op: BrowserOperator, stage: Any) -> dict[str, Any]:
    """The page shows a stop: its reason; the person walks on; reset, re-arm."""
    page = op.page
    mode = op.mode()
    with contextlib.suppress(Exception):
        page.wait_for_function(
            "() => /protective|guard|field/i.test(document.querySelector('#why').textContent)",
            timeout=3000,
        )
    seen = {"mode": mode, "why": page.inner_text("#why"), "time_unix": time.time()}
    op.shot("protective-stop")
    stage(f"stopped: {seen['why']}")
    bench.stack.control("mcu-sim", "lidar clear")
    # Standing, the field is short and the guard says CLEAR at once; it still remembers
    # the person who left through its blind zone for guard.memory_s after it last saw
    # them: the person's 10 s walk, then that long (the operator waits too).
    from siteconf.config import load_site_config

    memory_s = load_site_config(bench.stack.config_path).guard.memory_s
    time.sleep(10.0 + memory_s + 2.0)
    page.wait_for_function(
        "() => document.querySelector('#guard').textContent.startsWith('CLEAR')",
        timeout=60_000,
    )
    if op.mode() == "FAULT":
        page.click("#reset")
        time.sleep(0.5)
        bench.stack.confirm_at_panel()
    op.wait_mode(("STOCK",), 60.0)
    op.wait_progress("state === 'waiting for arm'", 30.0)
    op.shot("reset")
    seen["rearm"] = op.hold_start()
    bench.stack.confirm_at_panel()
    op.wait_mode(("AUTO",), 30.0)
    op.shot("re-armed")
    stage("re-armed: following the rest")
    return seen


def server_page(bench: HmiBench, windrows: list[str], out: Path, stage: Any) -> dict[str, Any]:
    """The job report on the plant server's page (its windrow view shows the turning)."""
    from bench.compost_page import look_at_page

    deadline = time.monotonic() + 60.0
    info: dict[str, Any] = {}
    while time.monotonic() < deadline:
        try:
            info = look_at_page(
                bench.server_url + "/",
                bench.server_cert,
                out / "screens" / "plant-server.png",
                windrow=windrows[0],
                sign_in=bench.staff,
            )
        except Exception as err:  # noqa: BLE001 - the page without data yet: retry
            info = {"error": f"{type(err).__name__}: {err}"[:300]}
        if info.get("jobs"):
            break
        time.sleep(5.0)
    shot = out / "screens" / "plant-server.png"
    if shot.exists():
        _shrink(shot)
    stage(f"plant server page: last jobs {info.get('jobs')}")
    return {k: v for k, v in info.items() if k != "screenshot"}


def _operator(bench: HmiBench, action: str) -> None:
    """Stack.operator in a thread of its own: playwright's sync API holds this thread's
    event loop, and the OPC-UA call runs its own."""
    import concurrent.futures

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        pool.submit(bench.stack.operator, action).result()


def mode_latency(bench: HmiBench, op: BrowserOperator, changes: int) -> dict[str, Any]:
    """Arm and disable from the bench (not the page) until ``changes`` mode changes
    reached the page; the latency of each (``latencies_ms``)."""
    start = len(op.mode_log())
    deadline = time.monotonic() + 600.0

    def seen() -> int:
        return sum(1 for e in op.mode_log()[start:] if e.get("mode_changed"))

    while seen() < changes and time.monotonic() < deadline:
        if op.mode() == "STOCK":
            _operator(bench, "arm")
            op.wait_mode(("AUTO", "FAULT", "SAFE_STOP"), 30.0)
        elif op.mode() == "FAULT":
            _operator(bench, "reset")
        else:
            _operator(bench, "disable")
        with contextlib.suppress(Exception):  # the next round deals with what it finds
            op.wait_mode(("STOCK", "AUTO"), 30.0)
        time.sleep(0.3)
    log = op.mode_log()[start:]
    values = latencies_ms(log)[:changes]
    q = statistics.quantiles(values, n=100) if len(values) > 2 else [float("nan")] * 99
    return {
        "n": len(values),
        "p50": round(statistics.median(values), 1) if values else None,
        "p95": round(q[94], 1),
        "max": round(max(values), 1) if values else None,
        "values_ms": [round(v, 1) for v in values],
    }

"""The operator's HMI in a real browser against the real stack (a short job).

playwright drives /usr/bin/chromium (the HMI's key pinned, no certificate
error ignored) against `turner hmi` on the bench: hub, MCU simulator with the
plant and its sensors, panel, PLC, guard, navigation in job mode (bench/hmi.py).
The operator signs in, taps the short plant's windrow 1 on the map, plans,
holds Start; the bench confirms at the panel; the page shows the job following;
a person steps in front (the guard's scene, ``lidar person``) and the page shows the protective
stop with its reason within a second of the PLC's transition; the person
leaves, the operator resets with the panel and re-arms; the tablet is closed
and reopened (the job runs on, the page shows it); then stops. A viewer's
buttons are disabled. axe-core (injected) finds no serious or critical
violation on the sign-in page or the app. The long run on the demo plant
(windrows 2 and 4 to the end, the latency over 100 changes, the page weight)
is `turner bench hmi`.
"""

from __future__ import annotations

import datetime as dt
import re
import shutil
import time
from pathlib import Path

import pytest

from bench.hmi import (
    AXE,
    CHROMIUM,
    BrowserOperator,
    HmiBench,
    HmiBenchSettings,
    launch,
)

pytestmark = [
    pytest.mark.bench,
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and AXE.is_file() and shutil.which("node") is not None),
        reason=f"needs {CHROMIUM} and axe-core in {AXE.parent} (.ci/setup.sh)",
    ),
]


def test_a_short_job_in_the_browser(tmp_path: Path) -> None:
    playwright = pytest.importorskip("playwright.sync_api")
    t0 = time.monotonic()
    marks: list[str] = []

    def mark(what: str) -> None:
        marks.append(f"{what} {time.monotonic() - t0:.1f} s")

    settings = HmiBenchSettings(
        layout="short",
        seed=1,
        guard="none",
        out=tmp_path,
        no_park=True,
        # the guard remembers an object that left through its blind zone for memory_s
        # (30 s by default): the person walks off right in front of the machine
        config={"guard": {"memory_s": 3.0}},
    )
    with HmiBench(settings) as bench, playwright.sync_playwright() as pw:
        mark("stack up")
        browser, context = launch(pw, bench.spki())
        page = context.new_page()
        page.goto(bench.url)
        op = BrowserOperator(page, bench.url)
        assert op.axe() == [], "sign-in page"
        mark("sign-in page checked")
        op.sign_in("operator", bench.hmi_password("operator"))
        assert op.mode() == "STOCK"
        op.pick(["1"])
        plan = op.plan()
        mark("planned")
        assert "Route" in plan and "turns" in plan, plan
        assert op.axe() == [], "the app, planned"
        bench.stack.procs["plc"].wait_for_latest(r"^MCU_STREAM (\w+)", "proven", 30.0)
        said = op.hold_start()
        assert "arm sent" in said and "panel" in said, said
        bench.stack.confirm_at_panel()
        assert op.wait_mode(("AUTO",), 30.0) == "AUTO"
        op.wait_progress("state === 'following'", 30.0)
        mark("following")
        # a person steps in front of the machine: the protective stop, with its reason
        bench.stack.control("mcu-sim", "lidar person 4")
        mode = op.wait_mode(("SAFE_STOP", "FAULT"), 60.0)
        mark("protective stop")
        # its reason (the PLC's cause and event) comes with the slower part of the Status
        page.wait_for_function(
            "() => window.__modeLog.some((e) => /^SAFE_STOP: .*protective/.test(e.event))",
            timeout=3000,
        )
        log = op.mode_log()
        shown = next(e for e in log if re.match("SAFE_STOP: .*protective", e["event"]))
        event_ms = dt.datetime.fromisoformat(shown["event_time"]).timestamp() * 1000
        change = next(e for e in log if e["mode_changed"] and e["mode"] == mode)
        stop_shown_ms = change["shown_ms"] - event_ms  # the mode on the page
        reason_shown_ms = shown["shown_ms"] - event_ms  # and its reason
        why = shown["event"]
        assert 0 <= stop_shown_ms <= 1000 and 0 <= reason_shown_ms <= 1000, log[-6:]
        # the person walks on, out of the way; reset with the panel (a FAULT); re-arm
        bench.stack.control("mcu-sim", "lidar clear")
        page.wait_for_function(
            "() => document.querySelector('#guard').textContent.startsWith('CLEAR')",
            timeout=30_000,
        )
        mark("field clear")
        if op.mode() == "FAULT":
            page.click("#reset")
            time.sleep(0.3)
            bench.stack.confirm_at_panel()
        op.wait_mode(("STOCK",), 40.0)
        op.wait_progress("state === 'waiting for arm'", 20.0)
        # Standing, the field is short and says CLEAR while the person is still walking
        # off; the PLC checks the arm against the field it will drive with and refuses
        # while they are in it. The operator reads the refusal on the page and retries.
        refusals = []
        for _attempt in range(8):
            said = op.hold_start()
            assert "arm sent" in said, said
            bench.stack.confirm_at_panel()
            try:
                op.wait_mode(("AUTO",), 6.0)
                break
            except playwright.TimeoutError:
                refusals.append(page.inner_text("#refusal"))
                assert "arm refused" in refusals[-1], refusals
                time.sleep(2.0)
        assert op.mode() == "AUTO", refusals
        mark(f"re-armed ({len(refusals)} refused)")
        op.wait_progress("state === 'following'", 30.0)
        # the tablet closed while the job runs: nothing stops; reopened, the page shows it
        page.close()
        time.sleep(1.5)
        page = context.new_page()
        op = BrowserOperator(page, bench.url)
        page.goto(bench.url)
        page.wait_for_selector("#app:not([hidden])", timeout=15_000)  # the session cookie
        assert op.wait_mode(("AUTO",), 10.0) == "AUTO"
        op.wait_progress("state === 'following'", 10.0)
        mark("reopened")
        # stop: back to stock
        page.click("#stop")
        op.wait_mode(("STOCK",), 30.0)
        op.wait_progress("state === 'stopped'", 10.0)
        mark("stopped")
        # a viewer sees the same page and can press nothing
        page.click("#logout")
        page.wait_for_selector("#signin:not([hidden])", timeout=10_000)
        op.sign_in("viewer", bench.hmi_password("viewer"))
        assert "viewer" in page.inner_text("#who")
        for button in ("#plan", "#start", "#stop", "#reset"):
            assert page.is_disabled(button), button
        mark("viewer checked")
        browser.close()
    mark("done")
    print(
        "\nhmi browser test: "
        + ", ".join(marks)
        + f"; the protective stop on the page {stop_shown_ms:.0f} ms after the PLC's "
        f"transition, its reason ({why!r}) {reason_shown_ms:.0f} ms after"
    )

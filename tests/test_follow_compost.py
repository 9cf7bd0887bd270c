"""Compost readings tagged inside navigation, across processes.

hub + MCU simulator (sensors) + panel + PLC (uplink on) + `turner nav --follow
--compost-probe --compost-windrows`, each its own process; the probe is a real
CANopen node (sim/compost_probe.py) on the same bus, run by the test. Every
reading the PLC queues for the plant server carries navigation's fused pose (on
the driven arc, with its covariance), the windrow it was taken in (by position,
from the detected-windrows GeoJSON) and the drum state the MCU measured; the drive
commands went on unaffected (the run followed its path to the end).
"""

from __future__ import annotations

import json
import math
import sqlite3
import time

import can
import pytest

from bench.observe import BENCH_PROFILE, TOLERANT_STACK
from bench.stack import Stack
from sim.compost_probe import ProbeNode, ProbeSite

pytestmark = pytest.mark.bench

# A 6.3 m arc of the bench's 5 m circle (centre (0, 5), start at the origin heading
# east), the drum on from 4 s to 12 s of it.
PLAN = """\
name = "compost_follow"
driver = "follower"
duration_s = 24
path = {kind = "circle", radius_m = 5.0, speed_mps = 0.4, laps = 0.2, direction = "left"}
drum = {on_s = 4.0, off_s = 12.0}
"""
CENTRE = (0.0, 5.0)
# A windrow across the arc's middle: the readings there name it, the others none.
WINDROWS = {
    "type": "FeatureCollection",
    "features": [
        {
            "type": "Feature",
            "id": "W7",
            "properties": {"id": "W7", "base_width_m": 2.0},
            "geometry": {"type": "LineString", "coordinates": [[1.2, -2.0], [4.2, 4.0]]},
        }
    ],
}


# A machine pause that trips a link watchdog (the safety layer working, tested
# elsewhere) only means this tagging run is repeated once.
STALL_TRIPS = ("SAFE_STOP: MCU status lost", "SAFE_STOP: MCU left remote", "FAULT: scan overrun",
               "SAFE_STOP: navigation command stale")  # fmt: skip


def _run(tmp_path, plan, windrows):  # type: ignore[no-untyped-def]
    run = tmp_path
    (run / "uplink").mkdir(parents=True)
    (run / "uplink" / "token").write_text("t0ken\n")
    queue = run / "uplink" / "queue.sqlite"
    config = {
        **BENCH_PROFILE,  # the bench's pause-tolerant link timeouts (heartbeat 0.5 s)
        # The plant server is unreachable: readings wait in the uplink's queue.
        "uplink": {
            "enabled": True,
            "url": "https://127.0.0.1:9",
            "token_file": str(run / "uplink" / "token"),
            "queue_path": str(queue),
            "retry_max_s": 30.0,
        },
    }
    with Stack(run, config=config, mcu_args=TOLERANT_STACK["mcu_args"], gnss=True) as st:
        bus = can.Bus(interface="remote", channel=st.channel, receive_own_messages=False)
        probe = ProbeNode(
            bus, lambda: ProbeSite(age_days=10.0, days_since_turning=2.0, lateral=0.2)
        )
        probe.start()
        try:
            nav = st.start_nav(
                follow=plan,
                arm=True,
                extra=["--compost-probe", "--compost-windrows", str(windrows)],
            )
            nav.wait_for_line("FOLLOW (DONE|ABORTED)", 150.0)
            time.sleep(2.0)  # the last samples on their way
            nav.terminate(timeout_s=15.0)  # SIGTERM: the forwarder drains, then nav exits
        finally:
            probe.close()
            bus.shutdown()
    plc_log = (run / "plc.log").read_text()
    return nav, queue, any(trip in plc_log for trip in STALL_TRIPS)


@pytest.mark.timeout(420)
def test_nav_tags_probe_readings_with_its_fused_pose_and_forwards_them(tmp_path):
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    windrows = tmp_path / "windrows.geojson"
    windrows.write_text(json.dumps(WINDROWS))
    nav, queue, stalled = _run(tmp_path / "run", plan, windrows)
    if stalled and not any("FOLLOW DONE" in ln for ln in nav.lines):
        print("\nthe machine paused and a watchdog tripped: running once more")
        nav, queue, stalled = _run(tmp_path / "run2", plan, windrows)
    lines = "\n".join(nav.lines)
    assert nav.poll() == 0, lines[-3000:]
    assert "FOLLOW DONE" in lines
    summary = [ln for ln in nav.lines if ln.startswith("compost:")]
    assert summary, lines[-2000:]
    print("\n" + summary[-1])
    db = sqlite3.connect(queue)
    bodies = [json.loads(b) for (b,) in db.execute("SELECT body FROM readings ORDER BY seq")]
    db.close()
    assert len(bodies) >= 10, summary
    ok = [b for b in bodies if b["quality"] == "ok"]
    assert len(ok) >= 10
    moving = 0
    for b in ok:
        r = math.hypot(b["x_m"] - CENTRE[0], b["y_m"] - CENTRE[1])
        on_arc = abs(r - 5.0) < 0.1
        at_start = math.hypot(b["x_m"], b["y_m"]) < 0.1
        assert on_arc or at_start, b  # the fused pose, on the driven path
        moving += on_arc and not at_start
        xx, _xy, _xyaw, yy, _yyaw, yawyaw = b["pose_cov"]
        assert 0 < xx < 0.05**2 and 0 < yy < 0.05**2 and yawyaw > 0  # RTK-fixed covariance
        assert b["co2_ppm"] > 0 and b["core_temperature_c"] > 0
    assert moving >= 5
    in_w7 = [b for b in ok if b["windrow_id"] == "W7"]
    assert in_w7 and len(in_w7) < len(ok)  # named by position, not by default
    for b in in_w7:
        assert 0.2 < b["x_m"] < 5.2  # within the windrow's base around its ridge line
    assert any(b["drum_on"] for b in ok) and not all(b["drum_on"] for b in ok)
    times = [b["time_utc"] for b in bodies]
    assert times == sorted(times) and len({b["reading_id"] for b in bodies}) == len(bodies)

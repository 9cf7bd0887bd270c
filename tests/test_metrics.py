"""Prometheus metrics of the communication process and of the plant server, scraped
over HTTP from real processes and parsed with prometheus-client's own parser.

The communication process: a real bench stack (hub, MCU simulator, panel, PLC
with its communication process, navigation) driving in AUTO. The plant server: a
real `turner server` on SQLite, fed good and bad batches over HTTPS.
"""

from __future__ import annotations

import re
import ssl
import time
import urllib.request

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from bench.compost_stack import register_turner
from bench.observe import TOLERANT_STACK, _merge, cruise_script, start_driving
from bench.procs import spawn
from bench.stack import Stack
from dbc.contract import Mode
from gateway.metrics import E2E_PREFIX, CommMetrics, e2e_status
from gateway.uplink import encode_batch
from plc.image import OutputImage
from tests.compost_helpers import reading
from tests.opcua_helpers import free_port


def scrape(url: str) -> dict[str, object]:
    text = urllib.request.urlopen(url, timeout=10).read().decode()
    return {f.name: f for f in text_string_to_metric_families(text)}, text


def value(families: dict, name: str, **labels: str) -> float:
    """A sample by its exposed name (a counter's with or without ``_total``)."""
    for family in families.values():
        for s in family.samples:
            if s.name in (name, f"{name}_total") and all(
                s.labels.get(k) == v for k, v in labels.items()
            ):
                return s.value
    raise KeyError(f"{name} {labels}")


def test_reactions_faults_and_e2e_by_frame_counted_from_the_images():
    """Entries into SAFE_STOP/FAULT count once per entry with the program's cause;
    a fault counts at its onset; per-frame E2E keys reach /metrics and never the
    OPC-UA status."""
    published = []

    class Gateway:
        counters = {"refused_authority": 2, "commands_accepted": 7}

        def publish(self, out, status):
            published.append(status)

    m = CommMetrics()
    m.attach(Gateway(), clock=iter(range(100)).__next__)
    e2e = e2e_status({"MCU_Status": {"wrong_crc": 3, "repeated": 0}, "Guard_Status": {}})
    assert e2e == {f"{E2E_PREFIX}MCU_Status.wrong_crc": 3}
    gw = m.gateway
    auto = OutputImage(mode=Mode.AUTO)
    stop = OutputImage(mode=Mode.SAFE_STOP, faults=frozenset({"mcu_status_lost"}))
    for i, out in enumerate([auto, auto, stop, stop, auto, stop]):
        gw.publish(out, {"Scans": 5 * (i + 1), "JitterLast_us": 80, "Cause": "mcu lost", **e2e})
    assert all(not k.startswith(E2E_PREFIX) for s in published for k in s)
    from prometheus_client import generate_latest

    fams = {f.name: f for f in text_string_to_metric_families(generate_latest(m.registry).decode())}
    assert value(fams, "turner_safety_reactions", mode="SAFE_STOP", cause="mcu lost") == 2
    assert value(fams, "turner_plc_faults", fault="mcu_status_lost") == 2
    assert value(fams, "turner_e2e_errors", frame="MCU_Status", kind="wrong_crc") == 3
    assert value(fams, "turner_opcua_refused", reason="authority") == 2
    assert value(fams, "turner_plc_mode", mode="SAFE_STOP") == 1
    assert value(fams, "turner_scan_jitter_seconds_count") == 6
    assert value(fams, "turner_scan_period_seconds_count") == 5  # 5 scans per clock tick


@pytest.mark.bench
def test_the_communication_process_serves_metrics_while_the_machine_drives(tmp_path):
    port = free_port()
    cfg = _merge(TOLERANT_STACK["config"], {"metrics": {"comm_address": f"127.0.0.1:{port}"}})
    run = tmp_path / "run"
    with Stack(run, config=cfg, mcu_args=TOLERANT_STACK["mcu_args"]) as stack:
        start_driving(stack, cruise_script(tmp_path / "cruise.toml"))
        first, _ = scrape(f"http://127.0.0.1:{port}/metrics")
        time.sleep(1.0)
        fams, text = scrape(f"http://127.0.0.1:{port}/metrics")
        plc_log = (run / "plc.log").read_text()
    (tmp_path / "comm-scrape.txt").write_text(text)
    assert f"METRICS url=http://127.0.0.1:{port}/metrics" in plc_log
    assert value(fams, "turner_plc_mode", mode="AUTO") == 1
    assert value(fams, "turner_scans") > value(first, "turner_scans") + 50  # ~100 scans/s
    assert value(fams, "turner_can_frames", direction="rx") > 0
    assert value(fams, "turner_can_frames", direction="tx") > 0
    assert value(fams, "turner_scan_jitter_seconds_count") > 10
    assert value(fams, "turner_scan_period_seconds_count") > 10
    assert value(fams, "turner_opcua_sessions") >= 1  # navigation's
    assert value(fams, "turner_opcua_commands_accepted") > 0
    for name in (
        "turner_scan_overruns",
        "turner_can_bus_errors",
        "turner_e2e_errors",
        "turner_opcua_refused",
        "turner_uplink_queue_depth",
        "turner_uplink_retries",
        "turner_safety_reactions",
        "turner_plc_faults",
    ):
        assert name in fams, name
    assert "M.e2e" not in plc_log  # the metrics-only keys never reach the OPC-UA status


@pytest.mark.bench
def test_the_plant_server_serves_ingest_and_database_metrics(tmp_path):
    db = f"sqlite:///{tmp_path / 'compost.sqlite'}"
    token = register_turner(db, "t1", "plantA")
    mport = free_port()
    args = ["server", "--database", db, "--port", "0", "--tls-dir", str(tmp_path / "tls")]
    proc = spawn([*args, "--metrics", f"127.0.0.1:{mport}"], tmp_path / "server.log", name="server")
    try:
        url = proc.wait_for_line(r"READY url=(\S+)", 60.0).group(1).rstrip("/")
        http = httpx.Client(
            base_url=url,
            verify=ssl.create_default_context(cafile=tmp_path / "tls" / "cert.pem"),
            timeout=10,
        )
        h = {"Content-Encoding": "zstd", "Authorization": f"Bearer {token}"}
        good = encode_batch("t1", "b-1", [reading(i).to_json_dict() for i in range(3)])
        assert http.post("/api/ingest", content=good, headers=h).status_code == 200
        assert http.post("/api/ingest", content=good, headers=h).status_code == 200  # duplicate
        assert http.post("/api/ingest", content=b"not zstd", headers=h).status_code == 400
        bad = {**h, "Authorization": "Bearer nope"}
        assert http.post("/api/ingest", content=good, headers=bad).status_code == 401
        assert http.get("/health").status_code == 200
        fams, text = scrape(f"http://127.0.0.1:{mport}/metrics")
    finally:
        proc.terminate()
    (tmp_path / "server-scrape.txt").write_text(text)
    assert value(fams, "turner_server_ingest_batches", code="200") == 2
    assert value(fams, "turner_server_ingest_batches", code="400") == 1
    assert value(fams, "turner_server_ingest_batches", code="401") == 1
    assert value(fams, "turner_server_rejected_batches") == 2
    assert value(fams, "turner_server_readings_received") == 6
    assert value(fams, "turner_server_readings_stored") == 3  # the duplicate stored nothing
    assert value(fams, "turner_server_database_seconds_count", operation="ingest") == 2
    assert value(fams, "turner_server_database_seconds_count", operation="health") >= 1
    assert re.search(r'turner_server_database_seconds_bucket\{.*le="0.5"', text)


def test_metrics_addresses_are_checked_naming_the_key():
    from plc.config import ConfigError, TurnerConfig
    from siteconf.config import validated

    with pytest.raises(ConfigError, match="metrics.comm_address"):
        validated(TurnerConfig, {"metrics": {"comm_address": "no-port"}})

"""The bench's timeouts under software emulation (the vcan VM's TCG guest).

Run in a fresh interpreter with the guest's environment variable, as bench/vm.py
sets it, because the profile is fixed when bench.observe is imported.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from plc.config import config_from_dict

ROOT = Path(__file__).resolve().parents[1]

_PRINT_PROFILES = (
    "import json; from bench import observe as o; "
    "print(json.dumps({'bench': o.BENCH_PROFILE, 'stack': o.TOLERANT_STACK}))"
)


def _profiles(accel: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "TURNER_VM_ACCEL"}
    if accel:
        env["TURNER_VM_ACCEL"] = accel
    out = subprocess.run(
        [sys.executable, "-c", _PRINT_PROFILES],
        cwd=ROOT,
        env={**env, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout
    return json.loads(out)


def test_under_tcg_the_link_timeouts_tolerate_the_emulation_and_still_validate():
    from bench.observe import EMULATION_MCU_STATUS_TIMEOUT_S, EMULATION_TIMEOUT_S

    tcg = _profiles("tcg")
    for profile in (tcg["bench"], tcg["stack"]["config"]):
        wd = profile["watchdog"]
        assert wd["mcu_status_timeout_s"] == EMULATION_MCU_STATUS_TIMEOUT_S == 4.0
        assert wd["heartbeat_timeout_s"] == EMULATION_TIMEOUT_S
        assert wd["max_scan_gap_s"] == EMULATION_TIMEOUT_S
        assert profile["comm"]["hang_timeout_s"] > EMULATION_TIMEOUT_S
        assert profile["supervision"]["track_time_s"] == EMULATION_TIMEOUT_S
        config_from_dict(profile)  # a configuration the PLC accepts
    assert tcg["stack"]["mcu_args"] == ["--plc-timeout-s", str(EMULATION_TIMEOUT_S)]


def test_on_a_real_cpu_the_pause_tolerant_timeouts_stay():
    from bench.observe import TOLERANT_MCU_STATUS_TIMEOUT_S

    native = _profiles(None)
    assert native["bench"]["watchdog"]["mcu_status_timeout_s"] == TOLERANT_MCU_STATUS_TIMEOUT_S
    assert native["bench"]["watchdog"]["heartbeat_timeout_s"] == 0.5
    assert "comm" not in native["bench"]
    config_from_dict(native["bench"])


def test_navigations_link_check_waits_longer_only_under_emulation(monkeypatch):
    """asyncua drops the link when one probe read of the server's state takes
    longer than its interval: under TCG a read waited more than 1 s and
    navigation lost its link right after connecting."""
    from nav.client import HEALTH_PROBE_S, health_probe_s
    from plc.emulation import TCG_SCALE

    monkeypatch.delenv("TURNER_VM_ACCEL", raising=False)
    assert health_probe_s() == HEALTH_PROBE_S == 1.0  # asyncua's default
    monkeypatch.setenv("TURNER_VM_ACCEL", "tcg")
    assert health_probe_s() == HEALTH_PROBE_S * TCG_SCALE

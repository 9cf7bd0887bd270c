"""The bench on a real kernel CAN stack: vcan0 in the VM of bench/vm.py.

One VM boot (TCG on this machine kind: KVM guests hang here) runs two things:
the CAN link's SocketCAN-only checks (bench/socketcan_checks.py: kernel
filters, receive buffer, foreign sender through the filters, bus-off error
frame, ENOBUFS on a full transmit queue, kernel timestamps) and `turner bench
run short` on socketcan/vcan0 with can-utils' `candump -L vcan0` as the bus's
witness; the host then decodes that log with `cantools decode`.

Real components throughout: qemu, Debian's kernel, vcan, python-can's socketcan
backend, candump, cantools. The certificates are made on the host first
(`turner certs`: RSA keys under TCG cost minutes).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench import vm

pytestmark = [pytest.mark.vm, pytest.mark.timeout(2400)]

ROOT = Path(__file__).resolve().parents[1]
# A generous safety bound only: the run takes a few minutes on an idle 2-core machine,
# far longer when other jobs starve the emulation (see the CPU time it reports).
VM_TIMEOUT_S = 2000.0


@pytest.fixture(scope="module")
def vm_run(tmp_path_factory):
    why = vm.available()
    if why and not os.environ.get("CI"):
        pytest.skip(f"the VM cannot run here ({why}); .ci/setup.sh installs it as root")
    out = tmp_path_factory.mktemp("vm")
    subprocess.run(
        [sys.executable, "-m", "turner", "certs", "--pki-dir", str(out / "pki")],
        check=True,
        capture_output=True,
        timeout=120,
    )
    script = out / "job.sh"
    py = sys.executable
    script.write_text(
        f"{py} -m turner vm checks --out {out}/checks.json > {out}/checks.txt 2>&1\n"
        f"echo checks_rc=$? >> {out}/times.txt\n"
        f"date +start_short=%s.%N >> {out}/times.txt\n"
        # the run's logs go to the guest's tmpfs (each write to a 9p share is a
        # round trip through qemu), then to the share
        f"{py} -m turner bench run short --can-interface socketcan --can-channel vcan0 "
        f"--out /tmp/short --pki-dir {out}/pki > {out}/short.txt 2>&1\n"
        f"rc=$?\necho short_rc=$rc >> {out}/times.txt\ncp -r /tmp/short {out}/short\n"
        f"date +end_short=%s.%N >> {out}/times.txt\nexit $rc\n"
    )
    t0 = time.monotonic()
    proc = subprocess.run(
        [py, "-m", "turner", "vm", "run", "--writable", str(out), "--timeout-s", str(VM_TIMEOUT_S)]
        + ["--", "sh", str(script)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=VM_TIMEOUT_S + 60,
    )
    wall_s = time.monotonic() - t0
    times = (
        dict(line.split("=", 1) for line in (out / "times.txt").read_text().split() if "=" in line)
        if (out / "times.txt").exists()
        else {}
    )
    print(f"VM run: {wall_s:.0f} s wall; {times}")
    return out, proc, wall_s, times


def test_socketcan_paths_of_the_can_link(vm_run):
    out, proc, _, _ = vm_run
    assert (out / "checks.json").exists(), proc.stderr[-3000:] + _text(out / "checks.txt")
    checks = json.loads((out / "checks.json").read_text())
    failed = {k: v for k, v in checks.items() if k != "passed" and not v["passed"]}
    assert not failed, failed
    assert checks["kernel_filters"]["unknown_id"] == 0
    assert checks["enobufs"]["send_failures"] >= 8


def test_short_scenario_on_vcan0_with_candump_witness(vm_run):
    out, proc, wall_s, times = vm_run
    run = out / "short"
    assert proc.returncode == 0, proc.stderr[-3000:] + _text(out / "short.txt")[-3000:]
    assert "booted (tcg)" in proc.stderr or "booted (kvm)" in proc.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["limit_violations"] == 0
    assert summary["final_mcu_mode"] == "STOCK"
    assert summary["plc_frames_after_disable"] == 0  # clean disable: PLC silent after it
    # ... and it was the operator's disable that ended AUTO: no safe stop on the way
    assert summary["plc_modes"] == ["ARMING", "AUTO", "DISABLING"], summary["plc_modes"]
    assert summary["max_2d_error_m"] < 0.05
    assert summary["passed"]
    # the witness is candump (not the project's own recorder)
    assert "candump -L vcan0" in (run / "canlog.log").read_text()
    bus_log = (run / "bus.log").read_text().splitlines()
    assert len(bus_log) > 500
    assert all(re.fullmatch(r"\(\d+\.\d{6}\) vcan0 [0-9A-F]{3}#[0-9A-F]*", ln) for ln in bus_log)
    # cantools decodes candump's log with the project's DBC
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(ROOT / "dbc/turner.dbc")],
        input="\n".join(bus_log) + "\n",
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    drive = [ln for ln in decoded.splitlines() if "PLC_DriveCommand(" in ln]
    status = [ln for ln in decoded.splitlines() if "MCU_Status(" in ln]
    assert len(drive) > 100 and len(status) > 100
    assert any("McuMode: REMOTE" in ln for ln in status)
    assert any("RemoteRequest: REQUEST_REMOTE" in ln for ln in drive)
    # the PLC's last frame withdraws the remote request (clean disable)
    assert "RemoteRequest: NO_REQUEST" in drive[-1]
    print(f"short scenario in the VM: {wall_s:.0f} s wall for the whole VM run; {times}")


def _text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""

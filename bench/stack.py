"""The whole stack as real processes on a loopback CAN bus, in one run folder.

hub (python-can-remote, virtual backend, candump log of every frame) ->
MCU simulator with the plant (truth CSV; with ``gnss=True`` also the sensor
simulator: the RTK receiver's NMEA on a TCP port, its fix following the RTCM
that navigation forwards from the bench's NTRIP caster, a thread here on
loopback with a credentials file written for it; and the IMU with bias) -> IO/operator
panel -> PLC (CAN link + OPC-UA server) -> navigation (`turner nav --script`,
or `--follow` closed loop on the simulated sensors). Each process
logs to `<run_dir>/<name>.log`; `bus.log` is the hub's record of the bus,
written by a listener that is not the PLC, so "no frame from the PLC after
the disable" is checked on an independent log.

Used by `turner bench`, the fault campaign and the cross-process tests. The
stack talks to its processes only through their stdin control lines, CAN
(via the processes) and OPC-UA (operator methods): never through Python
state.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tomli_w

from bench.procs import ManagedProcess, ProcessGroup, free_port, free_udp_port, spawn, start_hub
from bench.vm import time_scale

READY_TIMEOUT_S = 30.0
# The MCU status stream proven for an arm: e2e.arm_sequence_frames at the DBC cycle
# (2.4 s at 100 Hz), with room for a slow start.
ARM_PROOF_TIMEOUT_S = 15.0
GUARD_BENCH = {"frame_timeout_s": 1.0, "timeout_s": 0.5, "reaction_time_s": 0.8}
_GNSS_LINE = re.compile(r"GNSS NMEA on tcp://127\.0\.0\.1:(\d+)")
_GNSS_PTY_LINE = re.compile(r"GNSS NMEA on pty (\S+)")
_IMU_LINE = re.compile(r"IMU XBUS on (\S+)")
_LIDAR_LINE = re.compile(r"LIDAR VLP-32C packets to udp://")


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(dict(out[key]), value)
        else:
            out[key] = value
    return out


def ensure_pki(pki_dir: Path, log_path: Path) -> None:
    """Certificates, trust list, users and their credential files, created once per folder."""
    from gateway.certs import PkiLayout
    from gateway.users import ROLES

    layout = PkiLayout(pki_dir)
    if (pki_dir / "users.toml").exists() and all(
        layout.credentials_file(u).exists() for u in ROLES
    ):
        return
    with open(log_path, "ab") as log:
        subprocess.run(
            [sys.executable, "-m", "turner", "certs", "--pki-dir", str(pki_dir)],
            check=True,
            stdout=log,
            stderr=log,
            timeout=120 * time_scale(),
        )


class Stack:
    """Start with `with Stack(run_dir) as stack:`; everything stops on exit."""

    def __init__(
        self,
        run_dir: str | Path,
        config: Mapping[str, Any] | None = None,
        start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        mcu_args: list[str] | None = None,
        pki_dir: str | Path | None = None,
        maintenance: str = "off",
        plc_args: list[str] | None = None,
        gnss: bool = False,
        gnss_args: list[str] | None = None,
        can_bus: tuple[str, str] | None = None,
        guard: str | None = None,
        guard_plant: str = "demo:1",
        gnss_pty: bool = False,
    ) -> None:
        self.run_dir = Path(run_dir)
        # (interface, channel) of a bus that exists already, e.g. ("socketcan",
        # "vcan0"); None: start a python-can-remote hub on loopback.
        self.can_bus = can_bus
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.pki_dir = Path(pki_dir) if pki_dir else self.run_dir / "pki"
        self.extra_config = dict(config or {})
        self.start_pose = start_pose
        self.mcu_args = list(mcu_args or [])
        self.maintenance = maintenance
        self.plc_args = list(plc_args or [])  # appended: later options win
        self.gnss = gnss  # the MCU simulator also runs the sensor simulator
        self.gnss_args = list(gnss_args or [])  # more mcu-sim --gnss-* options
        self.gnss_port: int | None = None  # its NMEA port, once started
        self.gnss_pty = gnss_pty  # the receiver's line on a pty (a real tty) instead of TCP
        self.gnss_url = ""  # what navigation opens (socket://... or the pty's path)
        self.caster = None  # the NTRIP caster (sim/ntrip_caster.py) with gnss=True
        self.ntrip_credentials_file = self.run_dir / "ntrip.toml"
        # The IMU: Xbus on a pty (the default, [sensors.imu] kind = "xbus") or CAN frames.
        imu = dict(dict(self.extra_config.get("sensors", {})).get("imu", {}))
        self.imu_kind = str(imu.get("kind", "xbus"))
        self.imu_port: str | None = None  # the pty's path, once started
        self.imu_log = self.run_dir / "imu-xbus.bin"  # the bytes navigation read
        # The protective field guard: None, or the LiDAR scene's
        # script ("none", "person", ...): mcu-sim streams frames of the plant
        # ``guard_plant`` (LAYOUT:SEED), `turner guard` judges them, the PLC
        # needs its Guard_Status ([guard] enabled).
        self.guard = guard
        self.guard_plant = guard_plant
        self.objects_log = self.run_dir / "objects.csv"
        self.guard_log = self.run_dir / "guard.csv"
        # The VLP-32C's packets as a PCAP, 30 s from the script's object on (about
        # 55 MB, in the run folder); none for a scene without an object.
        self.lidar_pcap = self.run_dir / "lidar.pcap" if guard not in (None, "none") else None
        self.group = ProcessGroup()
        self.procs: dict[str, ManagedProcess] = {}
        self._ready: dict[str, tuple[str, float]] = {}  # name -> (READY regex, timeout)
        self.channel = ""
        self.endpoint = ""
        self.config_path = self.run_dir / "turner.toml"
        self.record_dir = self.run_dir / "record"  # the nodes' MCAP files
        self.bus_log = self.run_dir / "bus.log"
        self.truth_log = self.run_dir / "truth.csv"
        self.t0_monotonic = 0.0

    # -- lifecycle ------------------------------------------------------------------

    def __enter__(self) -> Stack:
        self.group.__enter__()
        try:
            self.start()
        except BaseException:
            self.group.__exit__(*sys.exc_info())
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.group.__exit__(*exc)

    def start(self) -> None:
        ensure_pki(self.pki_dir, self.run_dir / "certs.log")
        # The operator's OPC-UA client now, while the nodes start, not at the first
        # operator call: under an emulated CPU (bench/vm.py) importing asyncua takes
        # many seconds of CPU, and at the end-of-run disable that starved the MCU
        # stand-in until the PLC saw its status lost and safe-stopped.
        import gateway.users  # noqa: F401
        import nav.client  # noqa: F401

        if self.can_bus is None:
            hub, self.channel = start_hub(
                self.run_dir / "hub.log", can_log_path=self.bus_log, record_dir=self.record_dir
            )
            self.group.add(hub)
            self.procs["hub"] = hub
            interface = "remote"
        else:
            interface, self.channel = self.can_bus
            # No hub to witness the bus: an independent listen-only recorder does;
            # on SocketCAN can-utils' candump -L, where it is installed.
            witness = ["--candump"] if interface == "socketcan" and shutil.which("candump") else []
            self._spawn(
                "canlog",
                [
                    "canlog",
                    "--can-interface",
                    interface,
                    "--can-channel",
                    self.channel,
                    "--log",
                    str(self.bus_log),
                    *witness,
                    *([] if witness else ["--record", str(self.record_dir)]),
                ],
                ready_timeout_s=READY_TIMEOUT_S * time_scale(),
            )
        port = free_port()
        self.endpoint = f"opc.tcp://127.0.0.1:{port}"
        config = _merge(
            {
                "can": {
                    "interface": interface,
                    "channel": self.channel,
                    "log_dir": str(self.run_dir),
                },
                "opcua": {
                    "endpoint": self.endpoint,
                    "pki_dir": str(self.pki_dir),
                    "users_file": str(self.pki_dir / "users.toml"),
                },
                # Every node that reads a sensor or a bus records its run into the run
                # folder (record/; `turner record merge` joins the files).
                "record": {"dir": str(self.record_dir)},
            },
            self.extra_config,
        )
        if self.gnss:
            config = _merge(config, self._start_caster())
        if self.guard is not None:
            # Pause-tolerant like the rest of the bench profile: on a loaded
            # 2-core VM the ray-cast frames come up to 0.5 s apart and late;
            # a longer reaction time gives the field the length those delays need.
            config = _merge({"guard": dict(GUARD_BENCH)}, config)
            config = _merge(config, {"guard": {"enabled": True}})
            # The VLP-32C's ports: free ones, so that stacks side by side do not share a sensor.
            data_port, position_port = free_udp_port(), free_udp_port()
            while position_port == data_port:
                position_port = free_udp_port()
            wire = {"host": "127.0.0.1", "data_port": data_port, "position_port": position_port}
            config = _merge({"sensors": {"lidar": wire}}, config)
        self.config_path.write_text(tomli_w.dumps(config))
        can = ["--can-interface", interface, "--can-channel", self.channel]
        x0, y0, yaw0 = self.start_pose
        sensors = (
            ["--gnss-port", "0", "--gnss-rtcm", "--imu-sim", *self.gnss_args] if self.gnss else []
        )
        sensors += ["--gnss-pty"] if self.gnss and self.gnss_pty else []
        if self.gnss and self.imu_kind == "xbus":
            sensors += ["--imu-xbus", "pty"]
        # The nodes start together and are then awaited one by one: their imports
        # overlap (on two cores, and a lot under an emulated CPU, bench/vm.py).
        if self.guard is not None:
            sensors += [
                "--lidar-port", "0", "--lidar-plant", self.guard_plant,
                "--lidar-script", self.guard, "--lidar-objects-log", str(self.objects_log),
                *(["--lidar-pcap", str(self.lidar_pcap), "--lidar-pcap-s", "30"]
                  if self.lidar_pcap else []),
            ]  # fmt: skip
        mcu = self._spawn(
            "mcu-sim",
            [
                "mcu-sim",
                *can,
                "--config",
                str(self.config_path),
                "--truth-log",
                str(self.truth_log),
                "--x0",
                repr(x0),
                "--y0",
                repr(y0),
                "--yaw0",
                repr(yaw0),
                *self.mcu_args,
                *sensors,
            ],
            wait=False,
        )
        self._spawn(
            "panel",
            ["panel", *can, "--config", str(self.config_path), "--maintenance", self.maintenance],
            wait=False,
        )
        self._spawn(
            "plc",
            [
                "plc",
                "--config",
                str(self.config_path),
                "--can-log",
                str(self.run_dir / "plc-can.log"),
                *self.plc_args,
            ],
            wait=False,
        )
        together = ("mcu-sim", "panel", "plc")
        for name in together:
            self._wait_ready(name, share=len(together))  # they share the CPU
        if self.gnss:
            pty = [m for m in map(_GNSS_PTY_LINE.search, mcu.lines) if m]
            found = [m for m in map(_GNSS_LINE.search, mcu.lines) if m]
            if pty:
                self.gnss_url, self.gnss_port = pty[0].group(1), 0
            elif found:
                self.gnss_port = int(found[0].group(1))
                self.gnss_url = f"socket://127.0.0.1:{self.gnss_port}"
            else:
                raise RuntimeError(f"mcu-sim did not report its GNSS port:\n{mcu.tail()}")
            imu = [m for m in map(_IMU_LINE.search, mcu.lines) if m]
            if self.imu_kind == "xbus" and not imu:
                raise RuntimeError(f"mcu-sim did not report its Xbus IMU port:\n{mcu.tail()}")
            self.imu_port = imu[0].group(1) if imu else None
        if self.guard is not None:
            if not any(map(_LIDAR_LINE.search, mcu.lines)):
                raise RuntimeError(f"mcu-sim did not start its LiDAR:\n{mcu.tail()}")
            self._spawn(
                "guard",
                ["guard", *can, "--config", str(self.config_path), "--log", str(self.guard_log)],
            )
        self.t0_monotonic = time.monotonic()

    def _start_caster(self) -> dict[str, Any]:
        """The NTRIP caster on loopback and navigation's credentials for it: the config."""
        from sensing.ntrip import NtripCredentials, write_credentials
        from sim.ntrip_caster import NtripCaster
        from siteconf.config import DEFAULT_ORIGIN

        credentials = NtripCredentials("turner-bench", "rtk-" + os.urandom(6).hex())
        write_credentials(self.ntrip_credentials_file, credentials)
        self.caster = caster = NtripCaster(credentials, station_llh=DEFAULT_ORIGIN)
        caster.start()
        return {
            "sensors": {
                "gnss": {
                    "ntrip": {
                        "enabled": True,
                        "url": caster.url,
                        "mountpoint": caster.mountpoint,
                        "credentials_file": str(self.ntrip_credentials_file),
                    }
                }
            }
        }

    def _scheduled_outage(self, nav: ManagedProcess) -> None:
        """TURNER_BENCH_NTRIP_OUTAGE=AFTER_S:FOR_S: the caster gone for a while."""
        spec = os.environ.get("TURNER_BENCH_NTRIP_OUTAGE", "")
        if not spec or self.caster is None:
            return
        after_s, for_s = (float(v) for v in spec.split(":"))
        caster = self.caster

        def run() -> None:
            # A copy of the lines, not wait_for_line: its cursor is the caller's.
            deadline = time.monotonic() + 300.0 * time_scale()
            while not any(ln.startswith("SCRIPT START") for ln in nav.lines):
                if time.monotonic() > deadline or not nav.running:
                    return
                time.sleep(0.1)
            time.sleep(after_s)
            t0 = time.time()
            caster.stop()
            time.sleep(for_s)
            caster.start()
            record = {"stopped_unix_s": t0, "restarted_unix_s": time.time(), "port": caster.port}
            (self.run_dir / "ntrip_outage.json").write_text(json.dumps(record) + "\n")

        threading.Thread(target=run, name="ntrip-outage", daemon=True).start()

    def _spawn(
        self,
        name: str,
        args: list[str],
        ready: str = r"READY",
        ready_timeout_s: float | None = None,
        wait: bool = True,
    ) -> ManagedProcess:
        proc = spawn(args, self.run_dir / f"{name}.log", name=name)
        self.group.add(proc)
        self.procs[name] = proc
        self._ready[name] = (ready, ready_timeout_s or READY_TIMEOUT_S * time_scale())
        if wait:
            self._wait_ready(name)
        return proc

    def _wait_ready(self, name: str, share: int = 1) -> None:
        proc = self.procs[name]
        ready, timeout_s = self._ready[name]
        try:
            proc.wait_for_line(ready, timeout_s * share)
        except Exception as err:
            raise RuntimeError(f"{name} did not start: {err}; log tail:\n{proc.tail()}") from err

    def stop(self) -> None:
        """Stop in the order a person would: nav, PLC (clean disable), panel, MCU, hub."""
        for name in ("nav", "plc", "panel", "guard", "mcu-sim", "canlog", "hub"):
            proc = self.procs.get(name)
            if proc is not None:
                proc.terminate(timeout_s=8.0)
        if self.caster is not None:
            self.caster.stop()

    # -- actions ----------------------------------------------------------------------

    def start_nav(
        self,
        script: str | Path | None = None,
        arm: bool = True,
        extra: list[str] | None = None,
        ready: str | None = None,
        follow: str | Path | None = None,
    ) -> ManagedProcess:
        """`turner nav --script SCRIPT`, or with ``follow`` (a plan file) the closed
        loop on this stack's simulated sensors (needs ``gnss=True``), logging
        every control tick to ``nav-follow.csv`` in the run folder."""
        if (script is None) == (follow is None):
            raise ValueError("start_nav needs a script or a plan to follow (not both)")
        if follow is not None:
            if self.gnss_port is None:
                raise RuntimeError("start_nav(follow=...) needs Stack(..., gnss=True)")
            args = [
                "nav",
                "--follow",
                str(follow),
                "--config",
                str(self.config_path),
                "--gnss-url",
                self.gnss_url,
                "--log",
                str(self.run_dir / "nav-follow.csv"),
            ]
            if self.imu_port is not None:
                args += ["--imu-port", self.imu_port, "--imu-raw-log", str(self.imu_log)]
        else:
            args = ["nav", "--script", str(script), "--config", str(self.config_path)]
        if arm:
            # The bench acts for the operator: with the operator's own credentials,
            # given explicitly (navigation's never include them). Like a person who
            # waits for the HMI to offer the Arm, it waits for the PLC to have proven
            # the MCU's status stream (an arm before is refused; if the proof does
            # not come, the arm goes anyway and the PLC's refusal says why).
            plc = self.procs.get("plc")
            if plc is not None:
                plc.wait_for_latest(
                    r"^MCU_STREAM (\w+)", "proven", ARM_PROOF_TIMEOUT_S * time_scale()
                )
            args += ["--arm", "--operator-password-file", str(self.credentials("operator"))]
        proc = spawn([*args, *(extra or [])], self.run_dir / "nav.log", name="nav")
        self.group.add(proc)
        self.procs["nav"] = proc
        if arm and self.confirms_at_panel():
            threading.Thread(
                target=self._confirm_nav_arm, args=(proc,), name="panel-confirm", daemon=True
            ).start()
        if follow is not None:
            self._scheduled_outage(proc)
        if ready:
            proc.wait_for_line(ready, READY_TIMEOUT_S * time_scale())
        return proc

    def credentials(self, user: str) -> Path:
        """The file with ``user``'s password only (`turner certs` writes one per user)."""
        from gateway.certs import PkiLayout

        return PkiLayout(self.pki_dir).credentials_file(user)

    def confirms_at_panel(self) -> bool:
        """The PLC wants an Arm and a ResetFault confirmed at the panel (the default)."""
        op = self.extra_config.get("operator", {})
        return bool(op.get("require_panel_confirmation", op.get("require_panel_arm", True)))

    def confirm_at_panel(self) -> None:
        """A person at the machine presses the panel's reset button (a 0.2 s pulse):
        its release confirms the Arm or ResetFault just called. Not while the
        panel's process is gone (a fault row killed it): nobody can press it."""
        panel = self.procs.get("panel")
        if panel is not None and panel.running:
            panel.send("reset")

    def _confirm_nav_arm(self, nav: ManagedProcess) -> None:
        """`turner nav --arm` calls Arm itself: confirm once it says the call went
        through (read off a copy of its lines: its reader's cursor is the caller's)."""
        deadline = time.monotonic() + 120.0 * time_scale()
        while time.monotonic() < deadline and nav.running:
            if any(line.startswith("operator arm: ok") for line in nav.lines):
                self.confirm_at_panel()
                return
            time.sleep(0.02)

    def operator(self, action: str, timeout_s: float = 15.0) -> None:
        """Operator method over OPC-UA: "arm", "disable" or "reset"; an arm or a
        reset is then confirmed at the panel, as a person would (the PLC's default)."""
        from gateway.users import read_password
        from nav.client import call_operator

        password = read_password(self.credentials("operator"), "operator")
        t0 = time.monotonic()
        asyncio.run(
            asyncio.wait_for(
                call_operator(self.endpoint, self.pki_dir, "operator", password, action),
                timeout_s * time_scale(),
            )
        )
        print(f"  operator {action}: {time.monotonic() - t0:.2f} s", flush=True)
        if action in ("arm", "reset") and self.confirms_at_panel():
            self.confirm_at_panel()

    def control(self, name: str, line: str) -> None:
        """A stdin control line to the MCU simulator or the panel."""
        self.procs[name].send(line)

    def kill(self, name: str) -> None:
        self.procs[name].kill()

    def elapsed_s(self) -> float:
        return time.monotonic() - self.t0_monotonic

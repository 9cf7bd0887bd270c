"""The PLC's scan process (`turner plc`, turner/plc.py): scan task, CAN link (south), and the
supervisor of its communication process (OPC-UA server and uplink, north).

The scan thread owns the program; the CAN link runs its own threads and meets
the scan only in `update_inputs` / `transmit`, which copy under a lock and
never wait on the bus. The OPC-UA server and the uplink run in another
process (`turner plc-comm`, gateway/comm_process.py) and meet the scan only in
the shared-memory process image (gateway/comm_image.py): nothing they do,
die of or hang on takes the scan's interpreter lock (freedom from
interference). The main thread publishes the slow status, supervises and
restarts the communication process (gateway/comm_supervisor.py) and prints
the event log. With ``comm.process = false`` the server runs as a thread
here instead, the single-process layout.

SIGTERM or Ctrl-C first performs a clean disable (ramp to zero, withdraw the
remote request, wait for the MCU to report stock) and then exits; SIGKILL
leaves the MCU to stop the drives by itself when the PLC's frames stop (the
communication process dies with it).
"""

from __future__ import annotations

import gc
import logging
import os
import queue
import sys
import threading
import time
from pathlib import Path

from dbc.contract import Mode
from gateway.comm_image import EventHold
from gateway.opcua_contract import CONFIG_WARNING_FLAGS
from plc.config import TurnerConfig, startup_warnings
from plc.emulation import startup_scale
from plc.image import InputImage, OutputImage
from plc.program import TurnerProgram

log = logging.getLogger("turner.plc")

QUIET_MODES = (Mode.STOCK, Mode.MAINTENANCE, Mode.FAULT)
STATUS_EVERY = 5  # scans between rebuilds of the extra OPC-UA status


class PlcProcess:
    def __init__(
        self,
        config: TurnerConfig,
        can_interface: str | None = None,
        can_channel: str | None = None,
        opcua: bool = True,
        can_log_path: str | Path | None = None,
    ) -> None:
        from gateway.can_bus import open_bus
        from gateway.can_link import CanLink
        from plc.runtime import MonotonicClock, ScanTask, apply_switch_interval

        self.config = config
        # What the site turned off is said at every start, and shown in Status.
        self.config_warnings = startup_warnings(config)
        for key, why in self.config_warnings.items():
            log.warning("configuration: %s = %s", key, why)
        self.program = TurnerProgram(config)
        self.image = InputImage()
        self.last_output = OutputImage()
        self._lock = threading.Lock()
        self._disable_pulse = 0
        self._mcu_stream_proven = False
        apply_switch_interval(config.runtime.switch_interval_s)
        from dbc import receive_filters

        # The PLC also receives its own identifier (PLC_DriveCommand): a frame
        # there that it did not send is a foreign sender (bus integrity).
        self.bus = open_bus(
            config.can,
            interface=can_interface,
            channel=can_channel,
            can_filters=receive_filters("PLC", own=True),
        )
        self.can = CanLink(self.bus, config, clock=time.monotonic, log_path=can_log_path)
        self.opcua = None
        self.north = None  # the shared process image with the communication process
        self.supervisor = None
        self.uplink = self.compost = None
        self._comm_lines: queue.SimpleQueue[tuple[float, str]] = queue.SimpleQueue()
        if opcua:
            from gateway.certs import create_pki
            from gateway.opcua_server import OpcUaGateway

            users_file = Path(config.opcua.users_file)
            if not users_file.exists():
                # First run: certificates, trust list and users, as `turner certs` makes them.
                create_pki(config.opcua.pki_dir, users_file)
                log.info(
                    "first run: created the PKI in %s (one password file per user in "
                    "%s/credentials/)",
                    config.opcua.pki_dir,
                    config.opcua.pki_dir,
                )
            from gateway.pki_modes import check_pki_modes

            check_pki_modes(config.opcua.pki_dir, users_file)  # refuses, naming the file

            if config.comm.process:
                # Freedom from interference: OPC-UA and the uplink in a process of
                # their own; the scan meets them only in shared memory.
                from gateway.comm_image import ScanSide
                from gateway.comm_supervisor import CommSupervisor

                self.north = ScanSide()
                self.supervisor = CommSupervisor(
                    config, self.north, lambda t, text: self._comm_lines.put((t, text))
                )
            else:
                self.opcua = OpcUaGateway(config, clock=time.monotonic)
        if self.north is None:
            # Compost readings: OPC-UA method -> uplink queue on disk -> plant server
            # (in the communication process when there is one).
            from gateway.compost_setup import compost_for

            self.uplink, self.compost = compost_for(config, self.opcua)
        self.task = ScanTask(
            config.runtime.period_s,
            self.cycle,
            MonotonicClock(),
            config.runtime.overrun_fault_count,
            rt_priority=config.runtime.rt_priority,
        )
        # Mode events leave the scan thread through a queue: the scan never
        # blocks on a terminal, a pipe or a log file.
        self._scan_count = 0
        self._status: dict[str, float | int | str | bool] = {}
        self._held = EventHold()  # the last event and refusal, for the Status
        self.events: queue.SimpleQueue[tuple[float, str, str]] = queue.SimpleQueue()
        # systemd (gateway/sd_notify.py): READY after the first scan, WATCHDOG=1 from
        # the scan itself while it is healthy; no-ops outside systemd.
        from gateway.sd_notify import Notifier, Watchdog

        self.notifier = Notifier()
        self.watchdog = Watchdog(self.notifier)

    def cycle(self, now_s: float) -> None:
        image = self.image
        self.can.update_inputs(image)
        north = self.north
        if north is not None:
            north.update_inputs(image)
        elif self.opcua is not None:
            self.opcua.update_inputs(image)
        if self._disable_pulse:
            image.operator.disable = self._disable_pulse % 2 == 1
            self._disable_pulse -= 1
        image.health.runtime_overrun_fault = self.task.overrun_fault
        out = self.program.scan(image, now_s)
        if out.reset_runtime_fault:
            # Once per accepted reset (release edge, in FAULT): a held or stuck
            # reset, or ResetFault called every scan, clears nothing more.
            self.task.reset_overrun_fault()
        self.can.transmit(out, now_s)
        if north is not None:
            north.publish(out, now_s)
            self._scan_count += 1
            if self._scan_count % STATUS_EVERY == 1:
                self._status = self.status(out)  # the main thread sends it on
        elif self.opcua is not None:
            # The status beyond the output image changes slowly: rebuild it
            # every STATUS_EVERY scans, not in every 10 ms cycle.
            self._scan_count += 1
            if self._scan_count % STATUS_EVERY == 1:
                self._status = self.status(out)
            self.opcua.publish(out, self._status)
        if out.last_event:
            self.events.put((now_s, out.mode.name, out.last_event))
            self._held.update(out.last_event)  # shown from the next status rebuild on
        self.last_output = out
        self.watchdog.beat(not self.task.overrun_fault)  # a starved or hung scan: no ping

    def status(self, out: OutputImage) -> dict[str, float | int | str | bool]:
        """What the OPC-UA Status shows beyond the output image (which the
        gateway publishes itself); unit suffixes give the variables units."""
        stats = self.task.stats
        mcu, enc = self.image.mcu, self.image.encoders
        status: dict[str, float | int | str | bool] = {
            "Cause": self.program.cause,
            "McuMode": mcu.mode.name,
            "LeftTrackSpeed_mps": mcu.left_track_speed_mps,
            "RightTrackSpeed_mps": mcu.right_track_speed_mps,
            "DrumSpeed_rps": mcu.drum_speed_rps,
            "LeftEncoderCount": enc.left_count,
            "RightEncoderCount": enc.right_count,
            "NavSequence": self.image.nav.sequence,
            "NavCommandFresh": "nav_command_lost" not in out.faults,
            "McuStatusFresh": "mcu_status_lost" not in out.faults,
            "Scans": stats.scans,
            "ExecLast_us": stats.last_exec_s * 1e6,
            "ExecMax_us": stats.max_exec_s * 1e6,
            "ExecMean_us": stats.mean_exec_s * 1e6,
            "JitterLast_us": stats.last_jitter_s * 1e6,
            "JitterMax_us": stats.max_jitter_s * 1e6,
            "Overruns": stats.overruns,
            # What the operator's HMI shows (hmi/): the panel, the protective field,
            # the age of each input (s; -1: never), what clears the present stop.
            "MaintenanceSwitch": self.image.panel.maintenance_switch.name,
            "PanelEStop": self.image.panel.estop.name,
            "GuardState": self.image.guard.state.name,
            "GuardObjectDistance_m": self.image.guard.object_distance_m,
            "GuardFieldLength_m": self.image.guard.field_length_m,
            "NavCommandAge_s": _age(self.image.nav.accepted_s),
            "McuStatusAge_s": _age(mcu.received_s),
            "GuardStatusAge_s": _age(self.image.guard.received_s),
            "PanelAge_s": _age(self.image.panel.received_s),
            "Clears": clears(out),
        }
        for key, flag in CONFIG_WARNING_FLAGS.items():
            status[flag] = key in self.config_warnings
        for key, value in self.can.counters.items():
            status[f"Can_{key}"] = value
        if self.north is not None and self.config.metrics.comm_address:
            from gateway.metrics import e2e_status  # per frame, for /metrics only

            status.update(e2e_status(self.can.counters_by_message))
        if self.uplink is not None:
            status.update({f"Uplink.{k}": v for k, v in self.uplink.status().items()})
        if self.compost is not None:
            status.update({f"Compost.{k}": v for k, v in self.compost.counters.items()})
        status.update(self._held.values())
        return status

    def request_clean_disable(self) -> None:
        """Operator disable as a one-scan pulse (used on SIGTERM)."""
        self._disable_pulse = 2

    def run(
        self,
        shutdown: threading.Event,
        duration_s: float | None = None,
        stats_every_s: float = 0.0,
    ) -> int:
        """Scan until `shutdown` is set (or duration_s passes), then stop cleanly.

        ``stats_every_s > 0`` prints a ``STATS`` line that often (the scan's jitter
        over that window, for the fault campaign)."""
        next_stats = time.monotonic() + stats_every_s
        self._stats_mark = 0
        stop = threading.Event()
        self.can.start()
        if self.supervisor is not None:
            from gateway.comm_supervisor import CommStartError

            try:
                self.supervisor.start()
            except CommStartError as err:
                self._report_events()
                print(f"turner plc: cannot start: {err}", file=sys.stderr)
                self.can.close()
                return 2
        if self.opcua is not None:
            self.opcua.start(timeout_s=30.0 * startup_scale())
        if self.uplink is not None:
            self.uplink.start()
        thread = threading.Thread(target=self._scan_thread, args=(stop,), name="scan", daemon=True)
        if self.config.comm.gc_freeze:
            # Everything built so far (DBC, program, CAN link) is permanent: no
            # collection needs to walk it again while the scan runs.
            gc.collect()
            gc.freeze()
        thread.start()
        from gateway.sd_notify import ready_when

        ready_when(
            self.notifier, lambda: self.task.stats.scans > 0, f"mode={self.program.mode.name}"
        )
        print(f"READY mode={self.program.mode.name}", flush=True)
        deadline = None if duration_s is None else time.monotonic() + duration_s
        try:
            while not shutdown.wait(0.05):
                if self.north is not None:
                    self.north.publish_status(self.last_output, self._status)
                    self.supervisor.check()  # type: ignore[union-attr]
                self._report_events()
                self._report_mcu_stream()
                if stats_every_s and time.monotonic() >= next_stats:
                    next_stats += stats_every_s
                    self._print_stats()
                if deadline is not None and time.monotonic() >= deadline:
                    break
        except KeyboardInterrupt:
            pass
        finally:
            self._shutdown(stop, thread)
            self._report_events()
        # A PLC that stops latched in FAULT tells its supervisor (systemd) so.
        return 1 if self.last_output.mode is Mode.FAULT else 0

    def _scan_thread(self, stop: threading.Event) -> None:
        cpu = self.config.comm.scan_cpu
        if cpu >= 0:
            try:
                os.sched_setaffinity(0, {cpu})  # this thread only (Linux: 0 = caller)
            except (OSError, ValueError) as err:
                log.warning("comm.scan_cpu %d refused: %s", cpu, err)
        self.task.run(stop=stop)

    def _print_stats(self) -> None:
        """``STATS t=.. scans=.. jitter_p99_us=.. jitter_max_us=.. overruns=..`` over the
        scans since the last line (at most the task's history)."""
        stats = self.task.stats
        n = stats.scans - self._stats_mark
        self._stats_mark = stats.scans
        window = sorted(self.task.recent_jitter_s()[-n:]) if n > 0 else []
        p99 = window[min(len(window) - 1, int(0.99 * len(window)))] if window else 0.0
        top = window[-1] if window else 0.0
        print(
            f"STATS t={time.monotonic():.3f} scans={n} jitter_p99_us={p99 * 1e6:.0f} "
            f"jitter_max_us={top * 1e6:.0f} overruns={stats.overruns} "
            f"plc={self.last_output.mode.name}",
            flush=True,
        )

    def _report_mcu_stream(self) -> None:
        """``MCU_STREAM proven|unproven frames=N`` when the MCU status stream's proof
        for an arm changes, so that whoever arms (a person at the HMI, the bench)
        can see that an arm now would be refused for a stream too young or broken."""
        health = self.image.health
        proven = not health.mcu_sequence_unproven and health.mcu_in_sequence_frames > 0
        if proven != self._mcu_stream_proven:
            self._mcu_stream_proven = proven
            state = "proven" if proven else "unproven"
            log.info(
                "MCU status stream %s (%d frames in sequence)", state, health.mcu_in_sequence_frames
            )
            print(f"MCU_STREAM {state} frames={health.mcu_in_sequence_frames}", flush=True)

    def _report_events(self) -> None:
        """Print mode events and the OPC-UA audit trail in time order, on stdout for
        people and the bench: ``EVENT t=.. mode=.. <event>`` and ``EVENT t=.. audit:
        <what> user=.. app=.. session=.. peer=.. plc=<mode>`` (no ``mode=`` key, so
        what reads modes off the log never mistakes an audit line for a mode change)."""
        lines: list[tuple[float, str]] = []
        if self.opcua is not None:
            for rec in self.opcua.drain_audit():
                log.info("audit: %s %s (PLC %s)", rec.text, rec.who, rec.mode)
                lines.append((rec.t_s, f"EVENT t={rec.t_s:.3f} {rec.line()} plc={rec.mode}"))
        while True:
            try:
                t, text = self._comm_lines.get_nowait()
            except queue.Empty:
                break
            log.info("%s", text)
            lines.append((t, f"EVENT t={t:.3f} {text}"))
        while True:
            try:
                t, mode, text = self.events.get_nowait()
            except queue.Empty:
                break
            log.info("%s (mode %s)", text, mode)
            lines.append((t, f"EVENT t={t:.3f} mode={mode} {text}"))
        lines.sort(key=lambda item: item[0])
        for _t, line in lines:
            print(line, flush=True)

    def _shutdown(self, stop: threading.Event, thread: threading.Thread) -> None:
        if thread.is_alive() and self.last_output.mode not in QUIET_MODES:
            log.info("stopping: clean disable first")
            self.request_clean_disable()
            limit = time.monotonic() + 5.0
            while time.monotonic() < limit and self.last_output.mode not in QUIET_MODES:
                time.sleep(0.02)
                self._report_events()
        stop.set()
        thread.join(timeout=2.0)
        if self.supervisor is not None:
            self.supervisor.stop()
        if self.north is not None:
            self.north.close()
        if self.opcua is not None:
            self.opcua.stop()
        if self.uplink is not None:
            self.uplink.stop()
        self.can.close()
        log.info("PLC stopped in mode %s", self.last_output.mode.name)


def _age(received_s: float | None) -> float:
    """Seconds since an input last came (the PLC's monotonic clock); -1: never."""
    return -1.0 if received_s is None else round(max(time.monotonic() - received_s, 0.0), 3)


# What clears each latched or stopping condition, in the operator's words (the HMI).
_CLEARS = {
    "maintenance_switch_on": "switch the maintenance switch off, then reset at the panel",
    "nav_command_lost": "navigation's commands back (check the navigation computer)",
    "mcu_status_lost": "the MCU's status back on the bus (check the CAN cable and the MCU)",
    "guard_warning_field": "clears by itself when the warning field is free (slower meanwhile)",
}


def clears(out: OutputImage) -> str:
    """What the operator does to leave the present mode (empty when nothing is wrong)."""
    mode = out.mode
    parts = [_CLEARS[f] for f in sorted(out.faults) if f in _CLEARS]
    if any(f.startswith("guard") and f != "guard_warning_field" for f in out.faults):
        parts.append("the protective field free (nobody in front of the machine)")
    if mode is Mode.FAULT:
        parts.append("a latched fault: remove its cause, then ResetFault with the panel's reset")
    elif mode is Mode.SAFE_STOP:
        parts.append("the machine ramps to a stop; once the cause is gone, reset and arm again")
    elif mode is Mode.MAINTENANCE:
        parts.append("maintenance switch off, then an operator reset")
    return "; ".join(dict.fromkeys(parts))

"""The PLC's communication process (OPC-UA server, uplink): `turner plc-comm`.

Started and supervised by `turner plc` (gateway/comm_supervisor.py), never by
hand: it inherits the three shared-memory records of the process image
(gateway/comm_image.py) as file descriptors (the command record read-write,
output and status read-only; all sealed) and reads its configuration as
JSON on stdin. Its stdout and stderr are the PLC's: audit lines appear there
as ``EVENT t=.. audit: ...`` as before. A bridge thread copies the scan's
output and status to the gateway at 50 Hz and writes the heartbeat; commands
and operator acts go to the scan at once, from the server's loop.

If the scan process dies, this process gets SIGKILL from the kernel
(PR_SET_PDEATHSIG): no OPC-UA server without a PLC behind it.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
import time

log = logging.getLogger("turner.plc-comm")

BRIDGE_PERIOD_S = 0.02
AUDIT_PERIOD_S = 0.05
_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
    except OSError:
        return
    if parent_pid and os.getppid() != parent_pid:
        os._exit(3)  # the parent died before the death signal was armed


def run_comm(fds: str, generation: int = 1, parent_pid: int = 0) -> int:
    """The communication process until its parent or a signal ends it; ``fds``:
    "command,output,status" record descriptors as the supervisor passes them."""
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    _die_with_parent(parent_pid)
    from plc.runtime import set_normal_priority

    set_normal_priority()  # never the scan process's SCHED_FIFO (comm.rt_priority below)
    from gateway.comm_image import CommSide
    from gateway.compost_setup import compost_for
    from gateway.opcua_server import GatewayError, OpcUaGateway
    from plc.config import ConfigError, TurnerConfig
    from plc.emulation import startup_scale

    try:
        config = TurnerConfig.model_validate_json(sys.stdin.read())
        descriptors = tuple(int(x) for x in fds.split(","))
        if len(descriptors) != 3:
            raise ValueError(f"--fds needs three descriptors, got {fds!r}")
        gateway = OpcUaGateway(config, clock=time.monotonic)
        uplink, compost = compost_for(config, gateway)
        side = CommSide(descriptors, generation, gateway)  # type: ignore[arg-type]
    except (ConfigError, GatewayError, ValueError, OSError) as err:
        print(f"turner plc: cannot start the communication process: {err}", file=sys.stderr)
        return 2

    def extra_status() -> dict[str, object]:
        extra: dict[str, object] = {}
        if uplink is not None:
            extra.update({f"Uplink.{k}": v for k, v in uplink.status().items()})
        if compost is not None:
            extra.update({f"Compost.{k}": v for k, v in compost.counters.items()})
        return extra

    side.extra_status = extra_status
    try:  # Prometheus /metrics here, off the scan's process (gateway/metrics.py)
        from gateway.metrics import start_comm_metrics

        start_comm_metrics(config, gateway, time.monotonic)
    except OSError as err:
        print(f"turner plc: metrics.comm_address: cannot listen: {err}", file=sys.stderr)
    if config.comm.rt_priority > 0:
        from plc.runtime import set_realtime_priority

        # Before any thread starts: they all inherit it.
        set_realtime_priority(config.comm.rt_priority)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    gateway.on_input = side.push
    side.push()  # heartbeat while starting (not ready yet)
    beat = threading.Thread(target=_bridge, args=(side, stop), name="bridge", daemon=True)
    beat.start()
    try:
        # The supervisor waits as long for it to listen (a start-up wait: longer in the VM).
        gateway.start(timeout_s=config.comm.start_timeout_s * startup_scale())
    except GatewayError as err:
        print(f"turner plc: cannot start: {err}", file=sys.stderr)
        stop.set()
        return 2
    if uplink is not None:
        uplink.start()
    side.ready = True
    side.push()
    log.info("communication process ready (generation %d, pid %d)", generation, os.getpid())
    try:
        while not stop.wait(AUDIT_PERIOD_S):
            _report_audit(gateway)
    finally:
        stop.set()
        beat.join(1.0)
        gateway.stop()
        if uplink is not None:
            uplink.stop()
        _report_audit(gateway)
    return 0


def _bridge(side: object, stop: threading.Event) -> None:
    """Status to the gateway and the heartbeat to the scan, every BRIDGE_PERIOD_S."""
    while not stop.wait(BRIDGE_PERIOD_S):
        try:
            side.tick()  # type: ignore[attr-defined]
        except Exception:  # a bad status must not stop the heartbeat for good
            log.exception("bridge tick failed")


def _report_audit(gateway: object) -> None:
    """The audit trail on stdout, as the PLC printed it in one process."""
    for rec in gateway.drain_audit():  # type: ignore[attr-defined]
        log.info("audit: %s %s (PLC %s)", rec.text, rec.who, rec.mode)
        print(f"EVENT t={rec.t_s:.3f} {rec.line()} plc={rec.mode}", flush=True)

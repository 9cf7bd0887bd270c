"""The PLC process's reset path: the panel's button clears the runtime's latch
on its release, over a real (virtual, in-process) python-can bus with real
IO_Panel frames from the panel node."""

from __future__ import annotations

import logging
import time
import uuid

import can
import pytest

from dbc.contract import Mode
from gateway.opcua_contract import CONFIG_WARNING_FLAGS
from gateway.plc_process import PlcProcess
from plc.config import config_from_dict
from sim.panel import PanelNode


def _wait_panel(
    process: PlcProcess, sender: can.BusABC, panel: PanelNode, pressed: bool, timeout_s: float = 5.0
) -> None:
    """Send panel frames until the PLC has a valid one (the E2E state machine
    needs e2e.sync_counter frames in sequence first) showing the button."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sender.send(panel.frame(time.monotonic()))
        process.can.update_inputs(process.image)
        if process.image.panel.received_s is not None and (
            process.image.panel.reset_button is pressed
        ):
            return
        time.sleep(0.01)
    raise AssertionError(f"panel frame with reset_button={pressed} not received")


@pytest.mark.hazard("H14")
def test_a_held_panel_button_does_not_clear_the_runtime_latch_until_released(tmp_path):
    channel = f"reset-{uuid.uuid4().hex}"
    config = config_from_dict({"can": {"interface": "virtual", "channel": channel}})
    process = PlcProcess(config, opcua=False, can_log_path=tmp_path / "plc.log")
    panel = PanelNode()
    sender = can.Bus(interface="virtual", channel=channel)
    process.can.start()
    try:
        # The runtime's latch as N consecutive overruns (or a raising cycle) leave it.
        process.task._fault = True
        t = time.monotonic()
        panel.control("reset", t)
        panel.reset_until_s = float("inf")  # the button held down
        _wait_panel(process, sender, panel, pressed=True)
        for _ in range(5):
            process.cycle(time.monotonic())
            sender.send(panel.frame(time.monotonic()))
        assert process.task.overrun_fault  # held: nothing reset
        assert process.last_output.mode is Mode.FAULT
        panel.reset_until_s = float("-inf")  # released
        sender.send(panel.frame(time.monotonic()))
        deadline = time.monotonic() + 5.0
        while process.task.overrun_fault and time.monotonic() < deadline:
            process.cycle(time.monotonic())
            time.sleep(0.01)
        assert not process.task.overrun_fault
    finally:
        sender.shutdown()
        process.can.close()


def test_a_plc_that_stops_in_fault_exits_non_zero(tmp_path):
    """systemd (or the bench) sees a PLC that ended latched in FAULT by its exit code;
    one that ends quietly in STOCK/MAINTENANCE exits 0."""
    import threading

    for fault, expected in ((True, 1), (False, 0)):
        channel = f"exit-{uuid.uuid4().hex}"
        config = config_from_dict({"can": {"interface": "virtual", "channel": channel}})
        process = PlcProcess(config, opcua=False, can_log_path=tmp_path / f"plc-{fault}.log")
        process.task._fault = fault  # the runtime's latch (N consecutive overruns)
        assert process.run(threading.Event(), duration_s=0.5) == expected
        assert (process.last_output.mode is Mode.FAULT) is fault


@pytest.mark.hazard("H17")
def test_a_site_without_the_panels_confirmation_is_warned_at_start_and_in_status(tmp_path, caplog):
    """Turning the panel's confirmation (or the protective field) off is a site's
    choice, said at every start in the PLC's log and kept visible in Status."""
    channel = f"warn-{uuid.uuid4().hex}"
    can_cfg = {"interface": "virtual", "channel": channel}
    for operator, guard, expected in (
        ({}, {"enabled": True}, set()),
        ({"require_panel_confirmation": False}, {"enabled": True}, {"PanelConfirmationOff"}),
        ({}, {}, {"ProtectiveFieldOff"}),
    ):
        caplog.clear()
        config = config_from_dict({"can": can_cfg, "operator": operator, "guard": guard})
        with caplog.at_level(logging.WARNING, logger="turner.plc"):
            process = PlcProcess(config, opcua=False, can_log_path=tmp_path / "plc.log")
        try:
            status = process.status(process.last_output)
            flags = {name for name in CONFIG_WARNING_FLAGS.values() if status[name]}
            assert flags == expected
            logged = " ".join(r.getMessage() for r in caplog.records)
            for key, name in CONFIG_WARNING_FLAGS.items():
                assert (key in logged) == (name in expected), logged
        finally:
            process.can.close()
            process.bus.shutdown()

"""The IO/operator panel node: IO_Panel frames at 50 ms with valid E2E, and
the operator's stdin actions on the wire."""

from __future__ import annotations

import time

import can
import pytest

from bench.procs import ProcessGroup, start_hub
from dbc import e2e_profile, load_database
from dbc.contract import SwitchState
from safety.e2e import E2EReceiver, E2EStatus
from sim.panel import RESET_PULSE_S, PanelNode

DB = load_database()
PANEL = DB.get_message_by_name("IO_Panel")


def decode(msg: can.Message) -> dict:
    return PANEL.decode(msg.data, decode_choices=False)


def test_panel_node_frames_are_protected_and_follow_the_state():
    node = PanelNode(db=DB)
    rx = E2EReceiver(**e2e_profile(PANEL), max_counter_delta=1)
    assert node.period_s == pytest.approx(0.050)
    frames = [node.frame(k * 0.05) for k in range(40)]
    statuses = [rx.check(bytes(f.data)) for f in frames]
    assert statuses == [E2EStatus.SYNC] * 15 + [E2EStatus.OK] * 25
    assert all(f.arbitration_id == PANEL.frame_id and not f.is_extended_id for f in frames)
    sig = decode(frames[-1])
    assert sig["MaintenanceSwitch"] == SwitchState.OFF and sig["EStop"] == SwitchState.OFF
    assert node.control("maintenance on", 1.0) == "OK maintenance on"
    assert node.control("estop on", 1.0) == "OK estop on"
    sig = decode(node.frame(1.0))
    assert sig["MaintenanceSwitch"] == SwitchState.ON and sig["EStop"] == SwitchState.ON
    assert node.control("reset", 2.0) == "OK reset"
    assert decode(node.frame(2.0))["ResetButton"] == 1
    assert decode(node.frame(2.0 + RESET_PULSE_S - 0.01))["ResetButton"] == 1
    assert decode(node.frame(2.0 + RESET_PULSE_S))["ResetButton"] == 0
    node.control("silent on", 3.0)
    assert node.frame(3.0) is None
    for line in ("", "maintenance", "estop maybe", "reset now", "open"):
        with pytest.raises(ValueError):
            node.control(line, 0.0)


@pytest.mark.bench
def test_panel_process_on_the_hub(tmp_path):
    with ProcessGroup() as group:
        hub, channel = start_hub(tmp_path / "hub.log")
        group.add(hub)
        panel = group.spawn(
            ["panel", "--can-interface", "remote", "--can-channel", channel, "--estop", "on"],
            tmp_path / "panel.log",
            name="panel",
        )
        panel.wait_for_line(r"^READY", 15.0)
        bus = can.Bus(interface="remote", channel=channel)
        rx = E2EReceiver(**e2e_profile(PANEL), max_counter_delta=1, sync_counter=1)
        frames: list[tuple[float, dict]] = []

        def collect(duration_s: float) -> list[tuple[float, dict]]:
            got = []
            end = time.monotonic() + duration_s
            while time.monotonic() < end:
                msg = bus.recv(0.01)
                if msg is None or msg.arbitration_id != PANEL.frame_id:
                    continue
                assert rx.check(bytes(msg.data)) in (E2EStatus.OK, E2EStatus.SYNC)
                got.append((time.monotonic(), decode(msg)))
            frames.extend(got)
            return got

        def after(line: str) -> None:
            panel.send(line)
            panel.wait_for_line(rf"^OK {line}$", 5.0)
            collect(0.12)  # frames sent before the change may still be in flight

        try:
            got = collect(1.0)
            # 50 ms cycle: about 20 frames in a second (a generous band for a busy CI box).
            assert 12 <= len(got) <= 24, len(got)
            intervals = [b[0] - a[0] for a, b in zip(got, got[1:], strict=False)]
            mean_s = sum(intervals) / len(intervals)
            print(f"\npanel: {len(got)} frames in 1 s, mean interval {mean_s * 1000:.1f} ms")
            assert all(s["EStop"] == SwitchState.ON for _, s in got)  # --estop on
            assert all(s["MaintenanceSwitch"] == SwitchState.OFF for _, s in got)

            after("estop off")
            after("maintenance on")
            got = collect(0.3)
            assert got and all(
                s["EStop"] == SwitchState.OFF and s["MaintenanceSwitch"] == SwitchState.ON
                for _, s in got
            )

            panel.send("reset")
            panel.wait_for_line(r"^OK reset$", 5.0)
            got = collect(0.6)
            pressed = [t for t, s in got if s["ResetButton"] == 1]
            assert 2 <= len(pressed) <= 6  # 0.2 s pulse at 50 ms
            assert got[-1][1]["ResetButton"] == 0

            after("silent on")
            assert collect(0.4) == []  # the IO node is lost
            after("silent off")
            assert len(collect(0.3)) >= 3  # back, and its counter still checks out

            panel.send("quit")
            panel.wait_for_line(r"^OK quit$", 5.0)
            assert panel.popen.wait(5.0) == 0
        finally:
            bus.shutdown()
    assert not panel.group_alive() and not hub.group_alive()

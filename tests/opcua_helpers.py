"""Helpers for the OPC-UA tests (plain functions; the fixtures are in opcua_fixtures)."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asyncua import Client, ua

from gateway.certs import PkiLayout
from gateway.opcua_contract import COMMAND_VARIABLES, NAMESPACE_URI, SET_COMMAND, node_id
from gateway.opcua_server import OpcUaGateway
from nav.client import connect_client
from plc.config import TurnerConfig, config_from_dict

COMMAND = COMMAND_VARIABLES  # the read-only mirror of the last accepted command


@dataclass(frozen=True)
class Pki:
    root: Path
    users_file: Path
    passwords: dict[str, str]

    @property
    def layout(self) -> PkiLayout:
        return PkiLayout(self.root)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_config(pki: Pki, port: int, **sections: dict[str, Any]) -> TurnerConfig:
    data: dict[str, Any] = {
        "opcua": {
            "endpoint": f"opc.tcp://127.0.0.1:{port}",
            "pki_dir": str(pki.root),
            "users_file": str(pki.users_file),
        }
    }
    data.update(sections)
    return config_from_dict(data)


class FakeClock:
    """A clock the test sets (the gateway stamps received_s with it)."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def delta(gw: OpcUaGateway, before: dict[str, int]) -> dict[str, int]:
    """Counters that changed since ``before``."""
    return {k: v - before[k] for k, v in gw.counters.items() if v != before[k]}


async def connect(gw: OpcUaGateway, pki: Pki, user: str = "navigation", app: str = "nav") -> Client:
    return await connect_client(gw.endpoint, pki.root, user, pki.passwords[user], app=app)


async def command_ids(client: Client) -> list[ua.NodeId]:
    """The Command variables (LinearVelocity, AngularVelocity, DrumRequest, Sequence)."""
    ns = await client.get_namespace_index(NAMESPACE_URI)
    return [ua.NodeId(node_id("Command", name), ns) for name in COMMAND]


def dv(value: Any, vtype: ua.VariantType) -> ua.DataValue:
    return ua.DataValue(ua.Variant(value, vtype))


def command_args(
    linear: Any = 0.0, angular: Any = 0.0, drum: Any = False, sequence: Any = 1
) -> list[ua.Variant]:
    """SetCommand's four arguments with the contract's types."""
    return [
        ua.Variant(linear, ua.VariantType.Double),
        ua.Variant(angular, ua.VariantType.Double),
        ua.Variant(drum, ua.VariantType.Boolean),
        ua.Variant(sequence, ua.VariantType.UInt64),
    ]


async def call_command(client: Client, args: list[ua.Variant]) -> tuple[int, list[int]]:
    """One SetCommand call: (status code, per-argument result codes)."""
    ns = await client.get_namespace_index(NAMESPACE_URI)
    request = ua.CallMethodRequest(
        ObjectId=ua.NodeId(node_id("Command"), ns),
        MethodId=ua.NodeId(node_id("Command", SET_COMMAND), ns),
        InputArguments=args,
    )
    result = (await client.uaclient.call([request]))[0]
    return result.StatusCode.value, [r.value for r in result.InputArgumentResults or []]


async def command(client: Client, *values: Any) -> int:
    """SetCommand(linear, angular, drum, sequence); the status code."""
    code, _ = await call_command(client, command_args(*values))
    return code


async def write(client: Client, ids: list[ua.NodeId], dvs: list[ua.DataValue]) -> list[int]:
    """One Write request; returns the raw status code values."""
    results = await client.uaclient.write_attributes(ids, dvs, ua.AttributeIds.Value)
    return [r.value for r in results]


async def wait_for(predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.02)
    return predicate()


class ScanLoop:
    """The PLC's scan against a real gateway, under the test's clock.

    The real TurnerProgram scans the image the gateway fills (command, authority,
    operator pulses) at ``period_s`` of the FakeClock, which also stamps the
    gateway's accepted commands, so the watchdog's bound is checked exactly.
    The MCU and the panel are stand-ins at the level of the process image (an
    honest MCU that is ready for remote, acknowledges a zero-setpoint request
    and measures what it was told, without lag), as in tests/program_harness.py.
    The person at the panel confirms each Arm and ResetFault request that arrives
    over OPC-UA (the site default, operator.require_panel_confirmation): the
    panel's reset button pressed on the next scan and released on the one after.
    """

    def __init__(self, gw: OpcUaGateway, clock: FakeClock, config: TurnerConfig) -> None:
        from dbc.contract import McuMode, SwitchState
        from plc.image import InputImage, OutputImage
        from plc.program import TurnerProgram

        self.gw, self.clock, self.config = gw, clock, config
        self.program = TurnerProgram(config)
        self.image = InputImage()
        self.image.panel.maintenance_switch = SwitchState.OFF
        self.image.panel.estop = SwitchState.OFF
        self.image.mcu.mode = McuMode.STOCK
        self.image.mcu.remote_ready = True
        self.out = OutputImage()
        self._mcu_mode = McuMode
        self._requested = False  # an Arm or ResetFault request seen last scan
        self._press_scans = 0  # scans the panel's reset button is still held

    def scan(self) -> Any:
        img, out, McuMode = self.image, self.out, self._mcu_mode
        now = self.clock.t
        if not out.transmit_drive_command or not out.remote_request:
            img.mcu.mode = McuMode.STOCK
        elif out.left_track_setpoint_mps == out.right_track_setpoint_mps == 0.0:
            img.mcu.mode = McuMode.REMOTE
        img.mcu.left_track_speed_mps = out.left_track_setpoint_mps
        img.mcu.right_track_speed_mps = out.right_track_setpoint_mps
        img.mcu.drum_speed_rps = out.drum_setpoint_rps
        img.mcu.received_s = img.panel.received_s = now
        img.panel.reset_button = self._press_scans > 0
        self._press_scans = max(0, self._press_scans - 1)
        self.gw.update_inputs(img)
        requested = img.operator.arm or img.operator.reset
        if requested and not self._requested:
            self._press_scans = 1  # pressed next scan, released the scan after
        self._requested = requested
        self.out = self.program.scan(img, now)
        self.gw.publish(self.out, {})
        self.clock.t = now + self.config.runtime.period_s
        return self.out

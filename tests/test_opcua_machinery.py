"""The turner as an OPC 40001-1 Machinery machine, seen by a real secure client.

Real components: the asyncua server (OpcUaGateway) with the vendored DI, IA and
Machinery NodeSet2 files on loopback, a real asyncua client (viewer role).
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest
from asyncua import Client, ua

from dbc.contract import Mode
from gateway.opcua_contract import (
    DI_URI,
    MACHINE,
    MACHINE_BUILDING_BLOCKS,
    MACHINE_IDENTIFICATION,
    MACHINE_ITEM_STATE,
    MACHINE_OPERATION_MODE,
    MACHINERY_URI,
    MACHINES,
    NAMESPACE_URI,
    TURNER,
)
from gateway.opcua_machinery import MODE_STATES, NODESET_DIR, NODESETS, software_revision
from gateway.opcua_server import OpcUaGateway
from plc.image import OutputImage
from tests.opcua_helpers import Pki, connect

pytest_plugins = ["tests.opcua_fixtures"]


async def machine_view(client: Client) -> dict[str, Any]:
    """Objects/Machines/<machine>: identification values and the two CurrentStates."""
    mns = await client.get_namespace_index(MACHINERY_URI)
    dns = await client.get_namespace_index(DI_URI)
    ns = await client.get_namespace_index(NAMESPACE_URI)
    machines = await client.nodes.objects.get_child(f"{mns}:{MACHINES}")
    machine = await machines.get_child(f"{ns}:{MACHINE}")
    ident = await machine.get_child(f"{dns}:{MACHINE_IDENTIFICATION}")
    view: dict[str, Any] = {}
    for child in await ident.get_children():
        value = await child.read_value()
        view[(await child.read_browse_name()).Name] = getattr(value, "Text", value)
    blocks = await machine.get_child(f"{mns}:{MACHINE_BUILDING_BLOCKS}")
    for name in (MACHINE_ITEM_STATE, MACHINE_OPERATION_MODE):
        current = await (await blocks.get_child(f"{mns}:{name}")).get_child("0:CurrentState")
        state_id = await (await current.get_child("0:Id")).read_value()
        state_name = (await client.get_node(state_id).read_browse_name()).Name
        view[name] = ((await current.read_value()).Text, state_name)
    organized = await machine.get_referenced_nodes(
        ua.ObjectIds.Organizes, direction=ua.BrowseDirection.Forward
    )
    view["organizes"] = [(await n.read_browse_name()).Name for n in organized]
    return view


def test_the_vendored_nodesets_are_small_and_carry_their_licence() -> None:
    total = sum((NODESET_DIR / name).stat().st_size for name in NODESETS)
    assert total < 700_000
    assert "MIT" in (NODESET_DIR / "LICENSE.md").read_text()
    for name in NODESETS:
        assert "OPC Foundation MIT License" in (NODESET_DIR / name).read_text()[:2000]


async def test_the_machine_is_found_under_machines_with_its_identification(
    gateway: OpcUaGateway, pki: Pki
) -> None:
    ident = gateway.config.identification
    client = await connect(gateway, pki, user="viewer", app="hmi")
    try:
        view = await machine_view(client)
    finally:
        await client.disconnect()
    assert view["Manufacturer"] == ident.manufacturer
    assert view["Model"] == ident.model
    assert view["SerialNumber"] == ident.serial_number
    assert view["ProductInstanceUri"].startswith("urn:")
    assert view["SoftwareRevision"] == software_revision()
    assert view["YearOfConstruction"] == ident.year_of_construction
    assert view["organizes"] == [TURNER]
    assert view[MACHINE_ITEM_STATE] == ("NotExecuting", "NotExecuting")
    assert view[MACHINE_OPERATION_MODE] == ("None", "None")


async def test_the_state_machines_follow_the_plc_mode(
    shared_gateway: OpcUaGateway, pki: Pki
) -> None:
    """Every PLC mode shows its MachineryItemState and MachineryOperationMode, the
    CurrentState's text and its Id (the type's state object) agreeing."""
    gw = shared_gateway
    client = await connect(gw, pki, user="viewer", app="hmi")
    try:
        for mode in Mode:
            gw.publish(OutputImage(mode=mode), {})
            want = MODE_STATES[mode]
            deadline = time.monotonic() + 5
            while True:
                view = await machine_view(client)
                got = (view[MACHINE_ITEM_STATE], view[MACHINE_OPERATION_MODE])
                if got == ((want[0], want[0]), (want[1], want[1])):
                    break
                assert time.monotonic() < deadline, (mode, got)
                await asyncio.sleep(0.05)
    finally:
        gw.publish(OutputImage(mode=Mode.STOCK), {})
        await client.disconnect()


def test_a_bad_identification_stops_start_up_naming_the_key(pki: Pki) -> None:
    from plc.config import ConfigError
    from tests.opcua_helpers import free_port, make_config

    with pytest.raises(ConfigError, match="identification.year_of_construction"):
        make_config(pki, free_port(), identification={"year_of_construction": 12})

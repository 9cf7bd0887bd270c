"""What a generic OPC-UA client sees of the types, over the wire.

A client that trusts browse results (UaExpert, node-opcua, plant software)
must find the same type definition in the parent's reference description as
in the node's own HasTypeDefinition; every analog value with units is an
AnalogItem with the EURange the configuration allows; a method called on an
object it does not belong to is Bad_MethodInvalid (OPC 10000-4 5.11.2); the
last event and the last refused operator act stay readable until the next.

Real components: the asyncua server (OpcUaGateway) on loopback with its PKI,
real secure asyncua clients, and for the refused arm the real `turner plc`
scan process with its communication process on a python-can virtual bus.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from typing import Any

from asyncua import Client, Node, ua

from dbc.contract import Mode
from gateway.opcua_contract import (
    LAST_EVENT,
    LAST_EVENT_TIME,
    LAST_REFUSAL,
    LAST_REFUSAL_TIME,
    NAMESPACE_URI,
    OPERATOR_METHODS,
    SET_COMMAND,
    node_id,
)
from gateway.opcua_server import OpcUaGateway
from gateway.opcua_space import status_ranges
from nav.client import call_operator, connect_client
from plc.image import OutputImage
from tests.opcua_helpers import Pki, command_args, connect, delta, free_port, make_config

pytest_plugins = ["tests.opcua_fixtures"]

_HAS_TYPE = ua.NodeId(ua.ObjectIds.HasTypeDefinition)
_ANALOG = ua.NodeId(ua.ObjectIds.AnalogItemType)
_BASE_ANALOG = ua.NodeId(ua.ObjectIds.BaseAnalogType)

# What the PLC process publishes beyond the image (gateway/plc_process.py status()),
# the analog ones by their unit suffix.
_HOST_STATUS: dict[str, Any] = {
    "LeftTrackSpeed_mps": 0.1,
    "RightTrackSpeed_mps": 0.1,
    "DrumSpeed_rps": 0.0,
    "ExecLast_us": 50.0,
    "ExecMax_us": 90.0,
    "ExecMean_us": 40.0,
    "JitterLast_us": 10.0,
    "JitterMax_us": 70.0,
    "Scans": 3,
}


async def _variables(node: Node, out: list[tuple[Node, ua.ReferenceDescription]]) -> None:
    """Every variable below ``node`` with the reference description Browse gave."""
    for desc in await node.get_children_descriptions():
        child = Node(node.session, desc.NodeId)
        if desc.NodeClass == ua.NodeClass.Variable:
            out.append((child, desc))
        if desc.NodeClass in (ua.NodeClass.Object, ua.NodeClass.Variable):
            await _variables(child, out)


async def _own_type(node: Node) -> ua.NodeId:
    refs = await node.get_references(refs=ua.ObjectIds.HasTypeDefinition)
    return refs[0].NodeId


async def _turner_variables(client: Client) -> list[tuple[Node, ua.ReferenceDescription]]:
    ns = await client.get_namespace_index(NAMESPACE_URI)
    found: list[tuple[Node, ua.ReferenceDescription]] = []
    await _variables(client.get_node(ua.NodeId(node_id(), ns)), found)
    return found


async def _published(gw: OpcUaGateway, client: Client, key: str) -> Node:
    ns = await client.get_namespace_index(NAMESPACE_URI)
    node = client.get_node(ua.NodeId(node_id("Status", *key.split(".")), ns))
    deadline = time.monotonic() + 10
    while True:
        try:
            await node.read_browse_name()
            return node
        except ua.UaStatusCodeError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)


async def test_browse_results_and_each_variables_own_type_definition_agree(
    gateway: OpcUaGateway, pki: Pki
) -> None:
    """Every variable under Turner: the TypeDefinition Browse reports is the node's
    own HasTypeDefinition target (Command's velocities are AnalogItems in both)."""
    gateway.publish(OutputImage(mode=Mode.STOCK), _HOST_STATUS)
    client = await connect(gateway, pki, user="viewer", app="hmi")
    try:
        await _published(gateway, client, "JitterMax_us")
        found = await _turner_variables(client)
        assert len(found) > 30
        wrong = {}
        for node, desc in found:
            own = await _own_type(node)
            if own != desc.TypeDefinition:
                wrong[desc.BrowseName.Name] = (desc.TypeDefinition, own)
        assert wrong == {}
        by_name = {desc.BrowseName.Name: desc for _, desc in found}
        for name in ("LinearVelocity", "AngularVelocity"):
            assert by_name[name].TypeDefinition == _ANALOG, name
    finally:
        await client.disconnect()


async def test_every_analog_status_value_is_an_analog_item_with_the_configured_eu_range(
    gateway: OpcUaGateway, pki: Pki
) -> None:
    """The setpoints, measured speeds and scan times: AnalogItemType with
    EngineeringUnits and the EURange from the configuration's limits; nothing with
    units is left a BaseDataVariable."""
    ranges = status_ranges(gateway.config)
    assert len(ranges) == 13
    gateway.publish(OutputImage(mode=Mode.STOCK), _HOST_STATUS)
    client = await connect(gateway, pki, user="viewer", app="hmi")
    try:
        await _published(gateway, client, "JitterMax_us")
        ns = await client.get_namespace_index(NAMESPACE_URI)
        shown = {}
        for key in ranges:
            node = client.get_node(ua.NodeId(node_id("Status", key), ns))
            eu = await node.get_child("0:EURange")
            units = await node.get_child("0:EngineeringUnits")
            rng = await eu.read_value()
            assert (await units.read_value()).DisplayName.Text
            shown[key] = (await _own_type(node), (rng.Low, rng.High))
        assert shown == {key: (_ANALOG, rng) for key, rng in ranges.items()}
        # Any other variable with units is at least a BaseAnalogType, never i=63.
        for node, desc in await _turner_variables(client):
            names = {d.BrowseName.Name for d in await node.get_children_descriptions()}
            if "EngineeringUnits" in names:
                assert desc.TypeDefinition in (_ANALOG, _BASE_ANALOG), desc.BrowseName.Name
                if desc.TypeDefinition == _ANALOG:
                    assert "EURange" in names, desc.BrowseName.Name
    finally:
        await client.disconnect()


async def test_a_method_called_on_an_object_it_does_not_belong_to_is_bad_method_invalid(
    shared_gateway: OpcUaGateway, pki: Pki
) -> None:
    """SetCommand on the Turner object (its parent is Command), Arm on Command (its
    parent is Turner): Bad_MethodInvalid, and nothing reaches the image."""
    gw = shared_gateway
    before = gw.counters
    nav = await connect(gw, pki)
    op = await connect(gw, pki, user="operator", app="hmi")
    try:
        ns = await nav.get_namespace_index(NAMESPACE_URI)
        set_command = ua.NodeId(node_id("Command", SET_COMMAND), ns)
        arm = ua.NodeId(node_id(OPERATOR_METHODS["arm"]), ns)
        calls = {
            "SetCommand on Turner": (nav, node_id(), set_command, command_args(0.1, 0.0, False, 1)),
            "SetCommand on Status": (nav, node_id("Status"), set_command, command_args()),
            "Arm on Command": (op, node_id("Command"), arm, []),
        }
        codes = {}
        for what, (client, obj, method, args) in calls.items():
            request = ua.CallMethodRequest(
                ObjectId=ua.NodeId(obj, ns), MethodId=method, InputArguments=args
            )
            (result,) = await client.uaclient.call([request])
            codes[what] = result.StatusCode.value
        assert codes == dict.fromkeys(calls, ua.StatusCodes.BadMethodInvalid)
        # The right object still works.
        request = ua.CallMethodRequest(
            ObjectId=ua.NodeId(node_id("Command"), ns),
            MethodId=set_command,
            InputArguments=command_args(0.0, 0.0, False, 1),
        )
        (result,) = await nav.uaclient.call([request])
        assert result.StatusCode.is_good()
    finally:
        await nav.disconnect()
        await op.disconnect()
    assert delta(gw, before).get("calls_arm", 0) == 0
    assert delta(gw, before).get("commands_accepted") == 1


def test_the_reason_of_a_refused_arm_stays_readable_in_status(pki: Pki) -> None:
    """The real `turner plc` (scan process + communication process): the operator
    arms with no MCU on the bus; the program emits "arm refused: ..." for one scan;
    a viewer reading Status a second later still sees it in LastRefusal and
    LastEvent, each with its time."""
    from gateway.plc_process import PlcProcess

    # No panel on this bus: the arm is refused at once only where the site does not
    # ask the panel to confirm it (with the confirmation the call is a request).
    config = make_config(
        pki,
        free_port(),
        can={"interface": "virtual", "channel": f"refuse-{uuid.uuid4().hex}"},
        operator={"require_panel_confirmation": False},
    )
    process = PlcProcess(config)
    shutdown = threading.Event()
    runner = threading.Thread(target=process.run, args=(shutdown,), daemon=True)
    runner.start()
    sup = process.supervisor
    try:
        deadline = time.monotonic() + 90
        while not (sup is not None and sup._ready) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sup is not None and sup._ready, "the communication process did not listen"
        endpoint = config.opcua.endpoint
        operator = (endpoint, pki.root, "operator", pki.passwords["operator"])

        async def read() -> dict[str, Any]:
            client = await connect_client(
                endpoint, pki.root, "viewer", pki.passwords["viewer"], app="hmi"
            )
            try:
                ns = await client.get_namespace_index(NAMESPACE_URI)
                out = {}
                for key in (LAST_EVENT, LAST_EVENT_TIME, LAST_REFUSAL, LAST_REFUSAL_TIME):
                    node = client.get_node(ua.NodeId(node_id("Status", key), ns))
                    out[key] = await node.read_value()
                return out
            finally:
                await client.disconnect()

        # A loaded host may starve the scan (a latched scan-gap FAULT, which ignores
        # Arm rather than refusing it): reset it to STOCK and arm again.
        deadline = time.monotonic() + 60
        while True:
            while process.last_output.mode is not Mode.STOCK:
                assert time.monotonic() < deadline, process.last_output
                if process.last_output.mode is Mode.FAULT:
                    asyncio.run(call_operator(*operator, "reset"))
                time.sleep(0.5)
            t_arm = time.time()
            asyncio.run(call_operator(*operator, "arm"))
            time.sleep(1.0)  # twenty status publishes after the one-scan event
            seen = asyncio.run(read())
            if seen[LAST_REFUSAL] or time.monotonic() > deadline:
                break
    finally:
        shutdown.set()
        runner.join(30.0)
    assert seen[LAST_REFUSAL].startswith("arm refused: "), seen
    assert abs(seen[LAST_REFUSAL_TIME].timestamp() - t_arm) < 5.0, seen
    # LastEvent holds it too, unless a later event came (a loaded host's scan-gap FAULT).
    if seen[LAST_EVENT] == seen[LAST_REFUSAL]:
        assert seen[LAST_EVENT_TIME] == seen[LAST_REFUSAL_TIME]
    else:
        assert seen[LAST_EVENT_TIME] > seen[LAST_REFUSAL_TIME], seen

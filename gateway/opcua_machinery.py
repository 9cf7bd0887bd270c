"""The turner as an OPC 40001-1 Machinery machine (on OPC 10000-100 DI).

Plant software finds machines under ``Objects/Machines`` and reads what each
is and what it does from the Machinery building blocks::

    Machines                                (Machinery's MachinesFolder)
      CompostTurner                         the machine (node ids "Machine.<path>")
        Identification                      MachineIdentificationType (HasAddIn): from
                                            [identification] and the package version
        MachineryBuildingBlocks             FolderType
          MachineryItemState                MachineryItemState_StateMachineType
          MachineryOperationMode            MachineryOperationModeStateMachineType
        -> Turner                           Organizes: the Command/Status object

The two CurrentStates follow the PLC's mode by ``MODE_STATES`` (documented in
docs/opcua-clients.md with the reasons). The information models are the OPC
Foundation's NodeSet2 files (MIT), vendored under gateway/nodesets/: DI,
IA (Machinery 1.04 requires it for its stacklight types) and Machinery.
"""

from __future__ import annotations

import importlib.metadata
import logging
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asyncua import Node, Server, ua
from asyncua.common.instantiate_util import _instantiate_node

from dbc.contract import Mode
from gateway.opcua_contract import (
    DI_URI,
    MACHINE,
    MACHINE_BUILDING_BLOCKS,
    MACHINE_IDENTIFICATION,
    MACHINE_ITEM_STATE,
    MACHINE_OPERATION_MODE,
    MACHINERY_URI,
)

_log = logging.getLogger(__name__)

NODESET_DIR = Path(__file__).parent / "nodesets"
# In dependency order: DI, IA (Machinery needs its stacklight types), Machinery.
NODESETS: tuple[str, ...] = (
    "Opc.Ua.Di.NodeSet2.xml",
    "Opc.Ua.IA.NodeSet2.xml",
    "Opc.Ua.Machinery.NodeSet2.xml",
)
# Machinery's type ids (Opc.Ua.Machinery.NodeSet2.xml, namespace MACHINERY_URI).
_MACHINES_FOLDER = 1001
_ITEM_STATE_TYPE = 1002
_OPERATION_MODE_TYPE = 1008
_IDENTIFICATION_TYPE = 1012

# PLC mode -> (MachineryItemState, MachineryOperationMode): the state names of the
# two state machine types; the reasons are in docs/opcua-clients.md.
MODE_STATES: dict[Mode, tuple[str, str]] = {
    Mode.STOCK: ("NotExecuting", "None"),
    Mode.ARMING: ("NotExecuting", "Processing"),
    Mode.AUTO: ("Executing", "Processing"),
    Mode.SAFE_STOP: ("NotExecuting", "Processing"),
    Mode.DISABLING: ("NotExecuting", "None"),
    Mode.MAINTENANCE: ("OutOfService", "Maintenance"),
    Mode.FAULT: ("OutOfService", "None"),
}

_DESIGN_TOOL_ONLY = re.compile(r'<UAObject [^>]*DesignToolOnly="true".*?</UAObject>', re.S)


async def import_nodesets(server: Server) -> float:
    """Import DI, IA and Machinery; returns the seconds it took.

    DI's nodes marked DesignToolOnly (type-design examples without a parent)
    are for modelling tools, not servers: they are left out, and the rest is
    imported strictly (any other error stops start-up). asyncua warns about
    DI's nodes with two parents ("overwriting parent target") and structures it
    cannot classify: harmless, and quieted to errors only while importing."""
    t0 = time.perf_counter()
    importer_log = logging.getLogger("asyncua.common.xmlimporter")
    level = importer_log.level
    importer_log.setLevel(logging.ERROR)
    try:
        for name in NODESETS:
            text = (NODESET_DIR / name).read_text(encoding="utf-8")
            await server.import_xml(xmlstring=_DESIGN_TOOL_ONLY.sub("", text), strict_mode=True)
    finally:
        importer_log.setLevel(level)
    return time.perf_counter() - t0


def software_revision() -> str:
    """The installed turner package's version (the PLC's software revision)."""
    try:
        return importlib.metadata.version("turner")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


@dataclass
class Machinery:
    """The two CurrentState variables and their Ids, set when the PLC's mode changes."""

    item_state: tuple[ua.NodeId, ua.NodeId]  # CurrentState, CurrentState/Id
    operation_mode: tuple[ua.NodeId, ua.NodeId]
    states: dict[str, ua.NodeId]  # "<machine>.<state>" -> the type's state object
    machine: ua.NodeId
    shown: Mode | None = None

    async def show(self, server: Server, mode: Mode) -> None:
        if mode is self.shown:
            return
        item, op = MODE_STATES[mode]
        for (current, current_id), kind, state in (
            (self.item_state, "item", item),
            (self.operation_mode, "op", op),
        ):
            await server.write_attribute_value(
                current, ua.DataValue(ua.Variant(ua.LocalizedText(state, "en")))
            )
            await server.write_attribute_value(
                current_id, ua.DataValue(ua.Variant(self.states[f"{kind}.{state}"]))
            )
        self.shown = mode


async def _add_in(
    server: Server,
    parent: Node,
    type_id: ua.NodeId,
    nodeid: ua.NodeId,
    name: ua.QualifiedName,
    reference: int = ua.ObjectIds.HasAddIn,
) -> Node:
    """An instance of ``type_id`` (mandatory children only), referenced from ``parent``
    by ``reference`` from the start (asyncua's ``instantiate`` always uses the
    reference it finds in the type, HasComponent)."""
    rdesc = ua.ReferenceDescription(
        ReferenceTypeId=ua.NodeId(reference),
        NodeId=type_id,
        BrowseName=name,
        NodeClass=ua.NodeClass.ObjectType,
        TypeDefinition=type_id,
    )
    session = server.iserver.isession
    ids = await _instantiate_node(
        session,
        server.get_node(type_id),
        parent.nodeid,
        rdesc,
        nodeid,
        name,
        dname=ua.LocalizedText(name.Name),
        instantiate_optional=False,
    )
    return server.get_node(ids[0])


async def _set(node: Node, value: Any, vtype: ua.VariantType) -> None:
    await node.write_value(ua.DataValue(ua.Variant(value, vtype)))


async def build_machinery(
    server: Server, ns: int, turner: Node, identification: Any
) -> tuple[Machinery, dict[str, Any]]:
    """Objects/Machines/CompostTurner with its Identification and the two state
    machines, linked to the Turner object; returns it with the identification
    values shown (for the log and the tests)."""
    mns = await server.get_namespace_index(MACHINERY_URI)
    dns = await server.get_namespace_index(DI_URI)
    machines = server.get_node(ua.NodeId(_MACHINES_FOLDER, mns))

    def nid(path: str) -> ua.NodeId:
        return ua.NodeId(f"Machine.{path}" if path else "Machine", ns)

    attrs = ua.ObjectAttributes(
        DisplayName=ua.LocalizedText(MACHINE),
        Description=ua.LocalizedText("the electric tracked compost turner (OPC 40001-1 machine)"),
    )
    (added,) = await server.iserver.isession.add_nodes(
        [
            ua.AddNodesItem(
                RequestedNewNodeId=nid(""),
                BrowseName=ua.QualifiedName(MACHINE, ns),
                NodeClass=ua.NodeClass.Object,
                ParentNodeId=machines.nodeid,
                ReferenceTypeId=ua.NodeId(ua.ObjectIds.Organizes),
                TypeDefinition=ua.NodeId(ua.ObjectIds.BaseObjectType),
                NodeAttributes=attrs,
            )
        ]
    )
    added.StatusCode.check()
    machine = server.get_node(added.AddedNodeId)

    ident = await _add_in(
        server,
        machine,
        ua.NodeId(_IDENTIFICATION_TYPE, mns),
        nid(MACHINE_IDENTIFICATION),
        ua.QualifiedName(MACHINE_IDENTIFICATION, dns),
    )
    uri = identification.product_instance_uri or (
        f"urn:{identification.manufacturer}:{identification.model}:{identification.serial_number}"
    ).replace(" ", "-")
    shown: dict[str, Any] = {
        "Manufacturer": identification.manufacturer,
        "Model": identification.model,
        "SerialNumber": identification.serial_number,
        "ProductInstanceUri": uri,
        "SoftwareRevision": software_revision(),
        "YearOfConstruction": identification.year_of_construction,
    }
    mandatory = {"Manufacturer", "SerialNumber", "ProductInstanceUri"}
    kinds = {
        "Manufacturer": (ua.VariantType.LocalizedText, ua.ObjectIds.LocalizedText),
        "Model": (ua.VariantType.LocalizedText, ua.ObjectIds.LocalizedText),
        "SerialNumber": (ua.VariantType.String, ua.ObjectIds.String),
        "ProductInstanceUri": (ua.VariantType.String, ua.ObjectIds.String),
        "SoftwareRevision": (ua.VariantType.String, ua.ObjectIds.String),
        "YearOfConstruction": (ua.VariantType.UInt16, ua.ObjectIds.UInt16),
    }
    for name, value in shown.items():
        vtype, dtype = kinds[name]
        v = ua.LocalizedText(value, "en") if vtype == ua.VariantType.LocalizedText else value
        if name in mandatory:
            await _set(await ident.get_child(f"{dns}:{name}"), v, vtype)
        else:
            await ident.add_property(
                nid(f"{MACHINE_IDENTIFICATION}.{name}"),
                ua.QualifiedName(name, dns),
                ua.Variant(v, vtype),
                datatype=ua.NodeId(dtype),
            )

    blocks = await machine.add_folder(
        nid(MACHINE_BUILDING_BLOCKS), ua.QualifiedName(MACHINE_BUILDING_BLOCKS, mns)
    )
    await blocks.add_reference(ident.nodeid, ua.ObjectIds.HasAddIn, bidirectional=False)
    states: dict[str, ua.NodeId] = {}
    machines_of: dict[str, tuple[ua.NodeId, ua.NodeId]] = {}
    for kind, name, type_num in (
        ("item", MACHINE_ITEM_STATE, _ITEM_STATE_TYPE),
        ("op", MACHINE_OPERATION_MODE, _OPERATION_MODE_TYPE),
    ):
        type_id = ua.NodeId(type_num, mns)
        sm = await _add_in(server, blocks, type_id, nid(name), ua.QualifiedName(name, mns))
        current = await sm.get_child("0:CurrentState")
        current_id = await current.get_child("0:Id")
        machines_of[kind] = (current.nodeid, current_id.nodeid)
        for desc in await server.get_node(type_id).get_children_descriptions():
            if desc.TypeDefinition == ua.NodeId(ua.ObjectIds.StateType) or (
                desc.TypeDefinition == ua.NodeId(ua.ObjectIds.InitialStateType)
            ):
                states[f"{kind}.{desc.BrowseName.Name}"] = desc.NodeId
    await machine.add_reference(turner.nodeid, ua.ObjectIds.Organizes, bidirectional=False)
    machinery = Machinery(machines_of["item"], machines_of["op"], states, machine.nodeid)
    await machinery.show(server, Mode.STOCK)
    return machinery, shown

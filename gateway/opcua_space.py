"""The PLC's OPC-UA address space under Objects/Turner.

::

    Turner                       (namespace urn:turner:plc; node ids "Turner.<path>")
      Command
        SetCommand(LinearVelocity, AngularVelocity, DrumRequest, Sequence)
                                 the whole command, from the authority's session only
        LinearVelocity           Double, m/s, AnalogItemType with EURange   } read-only:
        AngularVelocity          Double, rad/s, AnalogItemType with EURange } the last
        DrumRequest              Boolean                                    } accepted
        Sequence                 UInt64, strictly increasing per authority  } command
      Status                     read-only for everyone
        Mode, ModeCode           PLC mode as text and as Int32 (EnumStrings)
        Faults, LastEvent, ...   from the output image
        Authority/...            who holds the command authority (Holder = application URI)
        OpcUa/...                this gateway's counters
        <key>                    whatever the PLC host publishes ("a.b" -> folder a)
      Arm(), Disable(), ResetFault()   operator methods (role operator only)

Units are UNECE codes in EUInformation (OPC 10000-8), so a generic client
such as UaExpert shows m/s, rad/s, rev/s. Naming follows PackML/Machinery
loosely: a Command and a Status object, the state as text and as a code.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass, field
from typing import Any

from asyncua import Node, Server, ua

from dbc.contract import Mode
from gateway.opcua_contract import (
    COMMAND,
    CONFIG_WARNING_FLAGS,
    LAST_EVENT,
    LAST_EVENT_TIME,
    LAST_REFUSAL,
    LAST_REFUSAL_TIME,
    NAMESPACE_URI,
    SET_COMMAND,
    STATUS,
    TURNER,
    node_id,
)
from gateway.opcua_validation import CommandField

UNECE_NAMESPACE = "http://www.opcfoundation.org/UA/units/un/cefact"

# UNECE Recommendation 20 common codes: (code, display, description)
UNITS: dict[str, tuple[str, str, str]] = {
    "mps": ("MTS", "m/s", "metre per second"),
    "radps": ("2A", "rad/s", "radian per second"),
    "rps": ("RPS", "r/s", "revolutions per second"),
    "s": ("SEC", "s", "second"),
    "ms": ("C26", "ms", "millisecond"),
    "us": ("B98", "µs", "microsecond"),
    "m": ("MTR", "m", "metre"),
    "rad": ("C81", "rad", "radian"),
    "hz": ("HTZ", "Hz", "hertz"),
    "ppm": ("59", "ppm", "part per million"),
    "pct": ("P1", "%", "percent"),
    "c": ("CEL", "°C", "degree Celsius"),
}


def unece_unit_id(code: str) -> int:
    """OPC 10000-8 5.6.3: the UnitId packs the code's ASCII bytes, big-endian."""
    value = 0
    for ch in code:
        value = (value << 8) | ord(ch)
    return value


def eu_information(unit: str) -> ua.EUInformation:
    code, display, description = UNITS[unit]
    return ua.EUInformation(
        NamespaceUri=UNECE_NAMESPACE,
        UnitId=unece_unit_id(code),
        DisplayName=ua.LocalizedText(display),
        Description=ua.LocalizedText(description),
    )


def unit_from_key(key: str) -> str | None:
    """The unit a status key names by its suffix (speed_mps -> m/s), if any."""
    suffix = key.rsplit("_", 1)[-1].lower() if "_" in key else ""
    return suffix if suffix in UNITS else None


# OPC UA's null DateTime (Part 6 5.2.2.5): "never".
NEVER = datetime.datetime(1601, 1, 1, tzinfo=datetime.UTC)


def variant_type_of(value: Any) -> ua.VariantType:
    if isinstance(value, datetime.datetime):
        return ua.VariantType.DateTime
    if isinstance(value, bool):
        return ua.VariantType.Boolean
    if isinstance(value, int):
        return ua.VariantType.Int64
    if isinstance(value, float):
        return ua.VariantType.Double
    return ua.VariantType.String


def coerce(value: Any, vtype: ua.VariantType) -> Any:
    """A host value in the type its variable was created with (types never change)."""
    try:
        if vtype == ua.VariantType.Boolean:
            return bool(value)
        if vtype == ua.VariantType.Int64:
            return int(value)
        if vtype == ua.VariantType.Double:
            return float(value)
        if vtype == ua.VariantType.DateTime:
            # The host publishes times as Unix seconds (JSON has no dates); 0: never.
            if isinstance(value, datetime.datetime):
                return value
            t = float(value)
            return NEVER if t <= 0 else datetime.datetime.fromtimestamp(t, datetime.UTC)
    except (TypeError, ValueError, OverflowError):
        return None
    return str(value)


@dataclass
class StatusVar:
    nodeid: ua.NodeId
    vtype: ua.VariantType
    last: Any = None


@dataclass
class TurnerSpace:
    """Node ids the gateway needs at run time."""

    ns: int
    turner: Node
    status: Node
    command_object: Node | None = None
    command: dict[ua.NodeId, CommandField] = field(default_factory=dict)
    command_ids: dict[str, ua.NodeId] = field(default_factory=dict)
    status_vars: dict[str, StatusVar] = field(default_factory=dict)
    folders: dict[str, Node] = field(default_factory=dict)
    # Status key -> EURange (low, high) from the configuration (status_ranges).
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)


def _nid(ns: int, path: str) -> ua.NodeId:
    return ua.NodeId(node_id(path), ns)


async def add_typed_variable(
    server: Server,
    parent: Node,
    nodeid: ua.NodeId,
    name: ua.QualifiedName,
    value: Any,
    vtype: ua.VariantType,
    type_id: int = ua.ObjectIds.BaseDataVariableType,
    datatype: ua.NodeId | None = None,
) -> Node:
    """A read-only variable created with its type definition from the start.

    asyncua 2.1's ``add_variable`` always says BaseDataVariableType, and the
    parent's reference description (what Browse returns) keeps the type it was
    created with: re-pointing HasTypeDefinition afterwards leaves browse results
    and the node's own reference disagreeing."""
    attrs = ua.VariableAttributes()
    attrs.Description = ua.LocalizedText(name.Name)
    attrs.DisplayName = ua.LocalizedText(name.Name)
    attrs.DataType = datatype if datatype is not None else ua.NodeId(vtype.value)
    attrs.Value = ua.Variant(value, vtype)
    if isinstance(value, list | tuple):
        attrs.ValueRank = ua.ValueRank.OneDimension
        attrs.ArrayDimensions = [0]
    else:
        attrs.ValueRank = ua.ValueRank.Scalar
    attrs.WriteMask = 0
    attrs.UserWriteMask = 0
    attrs.Historizing = False
    attrs.AccessLevel = ua.AccessLevel.CurrentRead.mask
    attrs.UserAccessLevel = ua.AccessLevel.CurrentRead.mask
    item = ua.AddNodesItem(
        RequestedNewNodeId=nodeid,
        BrowseName=name,
        NodeClass=ua.NodeClass.Variable,
        ParentNodeId=parent.nodeid,
        ReferenceTypeId=ua.NodeId(ua.ObjectIds.HasComponent),
        TypeDefinition=ua.NodeId(type_id),
        NodeAttributes=attrs,
    )
    (result,) = await server.iserver.isession.add_nodes([item])
    result.StatusCode.check()
    return server.get_node(result.AddedNodeId)


async def _analog(
    server: Server,
    parent: Node,
    ns: int,
    path: str,
    name: str,
    value: float,
    unit: str,
    eu_range: tuple[float, float] | None,
    description: str,
) -> Node:
    # AnalogItemType needs an EURange; a value without one is a BaseAnalogType
    # (OPC 10000-8 5.3.2: EURange optional there).
    type_id = ua.ObjectIds.AnalogItemType if eu_range is not None else ua.ObjectIds.BaseAnalogType
    node = await add_typed_variable(
        server,
        parent,
        _nid(ns, path),
        ua.QualifiedName(name, ns),
        value,
        ua.VariantType.Double,
        type_id,
    )
    await node.write_attribute(
        ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(description)))
    )
    await node.add_property(
        ua.NodeId(f"Turner.{path}.EngineeringUnits", ns),
        ua.QualifiedName("EngineeringUnits", 0),
        eu_information(unit),
        ua.VariantType.ExtensionObject,
        datatype=ua.NodeId(ua.ObjectIds.EUInformation),
    )
    if eu_range is not None:
        await node.add_property(
            ua.NodeId(f"Turner.{path}.EURange", ns),
            ua.QualifiedName("EURange", 0),
            ua.Range(Low=eu_range[0], High=eu_range[1]),
            ua.VariantType.ExtensionObject,
            datatype=ua.NodeId(ua.ObjectIds.Range),
        )
    return node


_COMMAND_DOC: dict[str, tuple[str | None, str]] = {
    "LinearVelocity": ("mps", "body speed V along the track direction, + forward"),
    "AngularVelocity": ("radps", "yaw rate omega, + counter-clockwise seen from above"),
    "DrumRequest": (None, "true: turn the drum at the configured speed"),
    "Sequence": (
        None,
        "strictly increasing per command authority; the command's age is the watchdog's",
    ),
}
_READ_ONLY = " (the last accepted command; read-only: send commands with SetCommand)"

# Fixed status variables from the output image: name -> (initial, unit, description)
_IMAGE_STATUS: dict[str, tuple[Any, str | None, str]] = {
    "Mode": (
        "STOCK",
        None,
        "PLC mode (STOCK, ARMING, AUTO, SAFE_STOP, DISABLING, MAINTENANCE, FAULT)",
    ),
    "ModeCode": (0, None, "PLC mode as a number (EnumStrings)"),
    "Faults": ([], None, "active fault names"),
    LAST_EVENT: ("", None, "the last mode-machine event, held until the next one"),
    LAST_EVENT_TIME: (NEVER, None, "when the PLC emitted LastEvent (UTC)"),
    LAST_REFUSAL: (
        "",
        None,
        "the last refused operator act (e.g. arm refused: ...), held until the next refusal",
    ),
    LAST_REFUSAL_TIME: (NEVER, None, "when the PLC refused it (UTC)"),
    "TransmitDriveCommand": (False, None, "false: the PLC is silent on CAN (stock operation)"),
    "RemoteRequest": (False, None, "remote control requested from the MCU"),
    "LeftTrackSetpoint": (0.0, "mps", "left track speed setpoint sent to the MCU"),
    "RightTrackSetpoint": (0.0, "mps", "right track speed setpoint sent to the MCU"),
    "DrumSetpoint": (0.0, "rps", "drum speed setpoint sent to the MCU"),
    "LinearSetpoint": (0.0, "mps", "limited body speed the setpoints realise"),
    "AngularSetpoint": (0.0, "radps", "limited yaw rate the setpoints realise"),
}


def status_ranges(config: Any) -> dict[str, tuple[float, float]]:
    """EURange of each analog Status value, from the configuration's limits.

    Setpoints: the widest the PLC ever sends (the drum-off limits); measured
    track speeds: limit + the supervision band (beyond it the PLC faults);
    execution time and jitter: one scan period (beyond it, an overrun)."""
    lim = config.limits
    off = lim.drum_off
    track = (-off.max_track_speed_mps, off.max_track_speed_mps)
    band = config.supervision.track_band_mps
    measured = (track[0] - band, track[1] + band)
    drum = (0.0, lim.max_drum_speed_rps)
    period_us = (0.0, config.runtime.period_s * 1e6)
    return {
        "LeftTrackSetpoint": track,
        "RightTrackSetpoint": track,
        "DrumSetpoint": drum,
        "LinearSetpoint": (-off.max_reverse_mps, off.max_linear_mps),
        "AngularSetpoint": (-off.max_angular_radps, off.max_angular_radps),
        "LeftTrackSpeed_mps": measured,
        "RightTrackSpeed_mps": measured,
        "DrumSpeed_rps": drum,
        **{key: period_us for key in _PERIOD_KEYS},
    }


_PERIOD_KEYS = ("ExecLast_us", "ExecMax_us", "ExecMean_us", "JitterLast_us", "JitterMax_us")


# Configuration warnings (opcua_contract.CONFIG_WARNING_FLAGS): name -> description
_WARNING_STATUS: dict[str, str] = {
    "PanelConfirmationOff": "true: Arm and ResetFault over OPC-UA act without the panel's "
    "confirmation (operator.require_panel_confirmation = false)",
    "ProtectiveFieldOff": "true: AUTO is possible without the protective field "
    "(guard.enabled = false): no person detection",
}


async def build_space(
    server: Server,
    fields: tuple[CommandField, ...],
    ranges: dict[str, tuple[float, float]] | None = None,
) -> TurnerSpace:
    ns = await server.register_namespace(NAMESPACE_URI)
    objects = server.nodes.objects
    turner = await objects.add_object(ua.NodeId(TURNER, ns), ua.QualifiedName(TURNER, ns))
    command = await turner.add_object(_nid(ns, COMMAND), ua.QualifiedName(COMMAND, ns))
    status = await turner.add_object(_nid(ns, STATUS), ua.QualifiedName(STATUS, ns))
    space = TurnerSpace(
        ns=ns, turner=turner, status=status, command_object=command, ranges=dict(ranges or {})
    )

    for spec in fields:
        path = f"{COMMAND}.{spec.browse_name}"
        unit, doc = _COMMAND_DOC[spec.browse_name]
        if spec.variant == ua.VariantType.Double:
            node = await _analog(
                server,
                command,
                ns,
                path,
                spec.browse_name,
                0.0,
                unit or "mps",
                (spec.low, spec.high),
                doc + _READ_ONLY,
            )
        else:
            initial: Any = False if spec.variant == ua.VariantType.Boolean else 0
            node = await command.add_variable(
                _nid(ns, path), ua.QualifiedName(spec.browse_name, ns), initial, spec.variant
            )
            await node.write_attribute(
                ua.AttributeIds.Description,
                ua.DataValue(ua.Variant(ua.LocalizedText(doc + _READ_ONLY))),
            )
        space.command[node.nodeid] = spec
        space.command_ids[spec.field] = node.nodeid

    for name, (initial, unit, doc) in _IMAGE_STATUS.items():
        await add_status_var(server, space, name, initial, unit=unit, description=doc)
    for name in CONFIG_WARNING_FLAGS.values():
        await add_status_var(server, space, name, False, description=_WARNING_STATUS[name])
    mode_code = space.status_vars["ModeCode"]
    await server.get_node(mode_code.nodeid).add_property(
        ua.NodeId("Turner.Status.ModeCode.EnumStrings", ns),
        ua.QualifiedName("EnumStrings", 0),
        [ua.LocalizedText(m.name) for m in Mode],
        ua.VariantType.LocalizedText,
    )
    return space


async def add_set_command(
    space: TurnerSpace, fields: tuple[CommandField, ...], callback: Any
) -> ua.NodeId:
    """Command/SetCommand with its input arguments declared (UaExpert shows them)."""
    assert space.command_object is not None
    args = []
    for spec in fields:
        unit, doc = _COMMAND_DOC[spec.browse_name]
        if spec.low is not None:
            doc = f"{doc}; {spec.low:g} .. {spec.high:g} {UNITS[unit or 'mps'][1]}"
        args.append(
            ua.Argument(
                Name=spec.browse_name,
                DataType=ua.NodeId(spec.variant.value),
                ValueRank=-1,
                ArrayDimensions=[],
                Description=ua.LocalizedText(doc),
            )
        )
    node = await space.command_object.add_method(
        _nid(space.ns, f"{COMMAND}.{SET_COMMAND}"),
        ua.QualifiedName(SET_COMMAND, space.ns),
        callback,
        args,
        [],
    )
    await node.write_attribute(
        ua.AttributeIds.Description,
        ua.DataValue(
            ua.Variant(
                ua.LocalizedText(
                    "the whole command, its arguments checked together; only from the "
                    "session holding the command authority"
                )
            )
        ),
    )
    return node.nodeid


async def add_status_var(
    server: Server,
    space: TurnerSpace,
    key: str,
    value: Any,
    unit: str | None = None,
    description: str | None = None,
) -> StatusVar | None:
    """Create Status/<key> (``a.b`` nests under a folder ``a``) with a type from ``value``."""
    parts = [p for p in key.replace("/", ".").split(".") if p]
    if not parts:
        return None
    parent = space.status
    for depth in range(1, len(parts)):
        folder_key = ".".join(parts[:depth])
        folder = space.folders.get(folder_key)
        if folder is None:
            folder = await parent.add_object(
                _nid(space.ns, f"Status.{folder_key}"), ua.QualifiedName(parts[depth - 1], space.ns)
            )
            space.folders[folder_key] = folder
        parent = folder
    path = "Status." + ".".join(parts)
    if isinstance(value, list):
        vtype = ua.VariantType.String
        initial: Any = [str(v) for v in value]
    else:
        vtype = variant_type_of(value)
        initial = coerce(value, vtype)
    unit = unit or (unit_from_key(parts[-1]) if vtype == ua.VariantType.Double else None)
    if unit is not None and vtype == ua.VariantType.Double:
        node = await _analog(
            server,
            parent,
            space.ns,
            path,
            parts[-1],
            initial,
            unit,
            space.ranges.get(key),
            description or parts[-1],
        )
    else:
        node = await parent.add_variable(
            _nid(space.ns, path), ua.QualifiedName(parts[-1], space.ns), initial, vtype
        )
        if description:
            await node.write_attribute(
                ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(description)))
            )
    var = StatusVar(node.nodeid, vtype, initial)
    space.status_vars[key] = var
    return var

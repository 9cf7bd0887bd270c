"""OPC-UA clients that misbehave on purpose, for the fault campaign.

Each is a real asyncua client with a real certificate and user, talking to
the PLC's server like any other client: a second navigation session that
wants to command, one that only "beats" (a Write of Sequence alone, or
SetCommand with the sequence alone: what a navigation whose command task
died while its heartbeat task lives would send), a write storm, and
navigation trying the operator's acts. Every function returns what the PLC
answered, by status-code name, for the fault table's detail column.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from asyncua import Client, ua

from gateway.certs import PkiLayout
from gateway.opcua_contract import (
    AUTHORITY_FOLDER,
    COMMAND,
    COMMAND_VARIABLES,
    NAMESPACE_URI,
    OPERATOR_METHODS,
    SET_COMMAND,
    STATUS,
    TURNER,
    node_id,
)
from gateway.users import read_password
from nav.client import connect_client


async def _connect(endpoint: str, pki_dir: Path, user: str, app: str | None = None) -> Client:
    password = read_password(PkiLayout(pki_dir).credentials_file(user), user)
    app = app or ("nav" if user == "navigation" else "hmi")
    return await connect_client(endpoint, pki_dir, user, password, app=app)


def _args(linear: float, angular: float, drum: bool, sequence: int) -> list[ua.Variant]:
    return [
        ua.Variant(linear, ua.VariantType.Double),
        ua.Variant(angular, ua.VariantType.Double),
        ua.Variant(drum, ua.VariantType.Boolean),
        ua.Variant(sequence, ua.VariantType.UInt64),
    ]


async def _call(client: Client, args: list[ua.Variant]) -> str:
    """SetCommand once: "Good", or "<status>" / "<status>/<the wrong argument's status>"."""
    ns = await client.get_namespace_index(NAMESPACE_URI)
    request = ua.CallMethodRequest(
        ObjectId=ua.NodeId(node_id(COMMAND), ns),
        MethodId=ua.NodeId(node_id(COMMAND, SET_COMMAND), ns),
        InputArguments=args,
    )
    result = (await client.uaclient.call([request]))[0]
    name = result.StatusCode.name
    bad = [r.name for r in result.InputArgumentResults or [] if not r.is_good()]
    return f"{name}/{bad[0]}" if bad else name


async def _close(client: Client) -> None:
    with contextlib.suppress(Exception):  # the measurement is done
        await asyncio.wait_for(client.disconnect(), 2.0)


async def set_command_once(
    endpoint: str, pki_dir: Path, linear: float, user: str = "navigation"
) -> str:
    """One SetCommand with ``linear`` from a session of its own."""
    client = await _connect(endpoint, pki_dir, user)
    try:
        return await _call(client, _args(linear, 0.0, False, 1))
    finally:
        await _close(client)


async def storm(endpoint: str, pki_dir: Path, seconds: float) -> dict[str, Any]:
    """A viewer and a navigation session commanding as fast as they can; all refused."""

    async def hammer(user: str, linear: float) -> Counter[str]:
        client = await _connect(endpoint, pki_dir, user)
        codes: Counter[str] = Counter()
        try:
            end = time.monotonic() + seconds
            seq = 0
            while time.monotonic() < end:
                seq += 1
                codes[await _call(client, _args(linear, 0.0, False, seq))] += 1
        finally:
            await _close(client)
        return codes

    viewer, nav = await asyncio.gather(hammer("viewer", 0.1), hammer("navigation", 99.0))
    codes = viewer + nav
    return {
        "writes": sum(codes.values()),
        "refused": sum(n for c, n in codes.items() if c != "Good"),
        "codes": dict(codes),
    }


async def heartbeat_only(
    endpoint: str,
    pki_dir: Path,
    seconds: float,
    rate_hz: float = 50.0,
    connected: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """A navigation session that only beats: the Sequence variable written alone and
    SetCommand with the sequence alone, at ``rate_hz``; ``connected`` is called
    once its session is up, just before the first beat."""
    client = await _connect(endpoint, pki_dir, "navigation")
    codes: Counter[str] = Counter()
    if connected is not None:
        connected()
    try:
        ns = await client.get_namespace_index(NAMESPACE_URI)
        sequence_node = ua.NodeId(node_id(COMMAND, COMMAND_VARIABLES[-1]), ns)
        seq = 10**9  # above anything navigation sent
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            seq += 1
            dv = ua.DataValue(ua.Variant(seq, ua.VariantType.UInt64))
            (result,) = await client.uaclient.write_attributes(
                [sequence_node], [dv], ua.AttributeIds.Value
            )
            codes[f"write:{result.name}"] += 1
            codes[f"call:{await _call(client, _args(0, 0, False, seq)[-1:])}"] += 1
            await asyncio.sleep(1.0 / rate_hz)
    finally:
        await _close(client)
    return {"beats": sum(codes.values()), "codes": dict(codes)}


async def second_writer(
    endpoint: str, pki_dir: Path, seconds: float, rate_hz: float = 50.0
) -> dict[str, Any]:
    """A second navigation session sending valid whole commands (reverse, turning,
    drum on) with a higher sequence, and one Write of all four Command variables;
    then reads who Status says holds the authority."""
    client = await _connect(endpoint, pki_dir, "navigation")
    codes: Counter[str] = Counter()
    try:
        ns = await client.get_namespace_index(NAMESPACE_URI)
        ids = [ua.NodeId(node_id(COMMAND, name), ns) for name in COMMAND_VARIABLES]
        dvs = [ua.DataValue(v) for v in _args(-0.3, 0.2, True, 10**9)]
        for r in await client.uaclient.write_attributes(ids, dvs, ua.AttributeIds.Value):
            codes[f"write:{r.name}"] += 1
        seq = 10**9
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            seq += 1
            codes[f"call:{await _call(client, _args(-0.3, 0.2, True, seq))}"] += 1
            await asyncio.sleep(1.0 / rate_hz)
        holder = await client.get_node(
            ua.NodeId(node_id(STATUS, AUTHORITY_FOLDER, "Holder"), ns)
        ).read_value()
    finally:
        await _close(client)
    return {"sent": sum(codes.values()), "codes": dict(codes), "holder": holder}


async def navigation_operator_acts(endpoint: str, pki_dir: Path) -> dict[str, str]:
    """Navigation tries Arm and ResetFault: as the navigation user, and with the
    operator's password but navigation's certificate."""
    out: dict[str, str] = {}
    for label, user, app in (
        ("navigation_user", "navigation", "nav"),
        ("operator_password_nav_certificate", "operator", "nav"),
    ):
        client = await _connect(endpoint, pki_dir, user, app)
        try:
            turner = await client.nodes.objects.get_child(
                f"{await client.get_namespace_index(NAMESPACE_URI)}:{TURNER}"
            )
            ns = turner.nodeid.NamespaceIndex
            for action in ("reset", "arm"):
                method = OPERATOR_METHODS[action]
                try:
                    await turner.call_method(f"{ns}:{method}")
                    out[f"{label}:{method}"] = "Good"
                except ua.UaStatusCodeError as err:
                    out[f"{label}:{method}"] = ua.StatusCode(err.code).name
        finally:
            await _close(client)
    return out

"""The OPC-UA gateway's contract with the scan: commands in, status out, checks at
the boundary. A real asyncua server (OpcUaGateway, own thread) and real
clients on loopback; the test calls update_inputs/publish itself, standing in
for the scan thread."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Any

import pytest
from asyncua import ua
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.contract import Mode
from gateway.opcua_server import OpcUaGateway
from gateway.opcua_validation import ARGUMENT_CODES, REFUSAL_CODES, check_variant, command_fields
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage
from tests.opcua_helpers import (
    FakeClock,
    Pki,
    call_command,
    command,
    command_args,
    command_ids,
    connect,
    delta,
    dv,
    wait_for,
    write,
)

pytest_plugins = ["tests.opcua_fixtures"]
pytestmark = pytest.mark.timeout(60)

GOOD = ua.StatusCodes.Good
NOT_WRITABLE = ua.StatusCodes.BadNotWritable
LIMITS = TurnerConfig().limits.drum_off
D, B, U = ua.VariantType.Double, ua.VariantType.Boolean, ua.VariantType.UInt64


def scan(gw: OpcUaGateway) -> InputImage:
    image = InputImage()
    gw.update_inputs(image)
    return image


@pytest.fixture
def gw(shared_gateway: OpcUaGateway) -> OpcUaGateway:
    """The module's gateway with the PLC in STOCK and nobody holding the authority."""
    shared_gateway.publish(OutputImage(), {})
    deadline = time.monotonic() + 3.0  # a closed connection releases it a moment later
    while shared_gateway.authority is not None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert shared_gateway.authority is None
    return shared_gateway


async def test_a_whole_command_reaches_the_program_inputs(
    gw: OpcUaGateway, pki: Pki, module_clock: FakeClock
) -> None:
    before = gw.counters
    client = await connect(gw, pki)
    try:
        module_clock.t = 123.5
        assert await command(client, 0.4, -0.2, True, 77) == GOOD
        nav = scan(gw).nav
        grant = gw.counters["authority_grants"]
        assert (nav.linear_mps, nav.angular_radps, nav.drum_request, nav.sequence) == (
            0.4,
            -0.2,
            True,
            77,
        )
        assert (nav.accepted_s, nav.authority) == (123.5, grant)
        # Two commands between scans: the scan sees the latest.
        await command(client, 0.1, 0.0, False, 78)
        module_clock.t = 123.6
        await command(client, 0.2, 0.0, False, 79)
        nav = scan(gw).nav
        assert (nav.linear_mps, nav.sequence, nav.accepted_s) == (0.2, 79, 123.6)
        # The Command variables mirror the last accepted command (at the status rate).
        ids = await command_ids(client)
        assert await wait_for_value(client.get_node(ids[3]), 79)
        assert await client.get_node(ids[0]).read_value() == 0.2
        assert delta(gw, before) == {"commands_accepted": 3, "authority_grants": 1}
    finally:
        await client.disconnect()


@pytest.mark.parametrize("user", ["viewer", "operator"])
async def test_commands_from_navigation_only(gw: OpcUaGateway, pki: Pki, user: str) -> None:
    seen = scan(gw).nav
    before = gw.counters
    client = await connect(gw, pki, user=user, app="hmi")
    try:
        code, results = await call_command(client, command_args(0.1, 0.0, False, 9999))
        assert code == ua.StatusCodes.BadUserAccessDenied
        assert results == [GOOD] * 4
    finally:
        await client.disconnect()
    assert scan(gw).nav == seen
    assert delta(gw, before) == {"refused_access": 1}


BAD_ARGUMENTS = [
    # (index, value, variant, reason)
    (0, math.nan, D, "nan"),
    (1, math.nan, D, "nan"),
    (0, math.inf, D, "inf"),
    (1, -math.inf, D, "inf"),
    (0, LIMITS.max_linear_mps + 1e-9, D, "range"),
    (0, -LIMITS.max_reverse_mps - 0.01, D, "range"),
    (1, LIMITS.max_angular_radps * 1.001, D, "range"),
    (1, -LIMITS.max_angular_radps - 1.0, D, "range"),
    (0, 1e308, D, "range"),
    (0, 0.1, ua.VariantType.Float, "type"),
    (0, "0.1", ua.VariantType.String, "type"),
    (0, [0.1], D, "type"),
    (2, 1, ua.VariantType.Int32, "type"),
    (3, 5, ua.VariantType.UInt32, "type"),
    (3, 5, ua.VariantType.Int64, "type"),
    (3, 5.0, D, "type"),
    (3, None, ua.VariantType.Null, "type"),
]


async def test_bad_arguments_are_refused_with_their_code_and_never_reach_the_image(
    gw: OpcUaGateway, pki: Pki
) -> None:
    """The whole command is refused: BadInvalidArgument, the wrong argument's own
    result says why, the others are Good; the image keeps the last command."""
    client = await connect(gw, pki)
    try:
        assert await command(client, 0.1, 0.0, False, 1) == GOOD
        seen = scan(gw).nav
        for index, value, vtype, reason in BAD_ARGUMENTS:
            args = command_args(0.1, 0.05, True, 1000)
            args[index] = ua.Variant(value, vtype)
            before = gw.counters
            code, results = await call_command(client, args)
            expected = [GOOD] * 4
            expected[index] = ARGUMENT_CODES[reason]
            assert (code, results) == (ua.StatusCodes.BadInvalidArgument, expected), (
                index,
                value,
            )
            assert delta(gw, before) == {f"refused_{reason}": 1}
            assert scan(gw).nav == seen
    finally:
        await client.disconnect()


@pytest.mark.parametrize(
    ("n_args", "code", "reason"),
    [
        (0, ua.StatusCodes.BadArgumentsMissing, "missing"),
        (1, ua.StatusCodes.BadArgumentsMissing, "missing"),  # the sequence alone: a heartbeat
        (3, ua.StatusCodes.BadArgumentsMissing, "missing"),
        (5, ua.StatusCodes.BadTooManyArguments, "too_many"),
    ],
)
async def test_a_partial_command_is_refused(
    gw: OpcUaGateway, pki: Pki, n_args: int, code: int, reason: str
) -> None:
    client = await connect(gw, pki)
    try:
        assert await command(client, 0.1, 0.0, False, 1) == GOOD
        seen = scan(gw).nav
        args = [*command_args(0.3, 0.1, True, 2), ua.Variant(7, ua.VariantType.UInt64)]
        before = gw.counters
        got, results = await call_command(client, args[-n_args:] if n_args else [])
        assert got == code and all(r == GOOD for r in results)
        assert delta(gw, before) == {f"refused_{reason}": 1}
        assert scan(gw).nav == seen
    finally:
        await client.disconnect()


async def test_range_limits_are_inclusive(gw: OpcUaGateway, pki: Pki) -> None:
    client = await connect(gw, pki)
    try:
        for seq, (linear, angular) in enumerate(
            [
                (LIMITS.max_linear_mps, LIMITS.max_angular_radps),
                (-LIMITS.max_reverse_mps, -LIMITS.max_angular_radps),
            ],
            start=1,
        ):
            assert await command(client, linear, angular, False, seq) == GOOD
            nav = scan(gw).nav
            assert (nav.linear_mps, nav.angular_radps, nav.sequence) == (linear, angular, seq)
    finally:
        await client.disconnect()


async def wait_for_value(node: Any, expected: object, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(ua.UaStatusCodeError):
            if await node.read_value() == expected:
                return True
        await asyncio.sleep(0.02)
    return False


async def test_writes_to_the_command_variables_are_refused(gw: OpcUaGateway, pki: Pki) -> None:
    """Defect: a Write of the heartbeat alone used to be accepted. The Command
    variables only mirror the last accepted command: any Write to them - all
    four, one velocity, the sequence alone - is refused and counted."""
    client = await connect(gw, pki)
    try:
        ids = await command_ids(client)
        assert await command(client, 0.1, 0.0, False, 1) == GOOD
        seen = scan(gw).nav
        dvs = [dv(0.3, D), dv(0.1, D), dv(True, B), dv(2, U)]
        before = gw.counters
        assert await write(client, ids, dvs) == [NOT_WRITABLE] * 4
        assert await write(client, ids[3:], dvs[3:]) == [NOT_WRITABLE]
        assert await write(client, ids[:1], dvs[:1]) == [NOT_WRITABLE]
        assert delta(gw, before) == {"refused_command_write": 6}
        assert scan(gw).nav == seen
        texts = [r.text for r in gw.drain_audit()]
        assert any(t.startswith("Write refused: a Write to the Command variables") for t in texts)
    finally:
        await client.disconnect()


@pytest.mark.parametrize("user", ["navigation", "viewer"])
async def test_status_and_other_attributes_are_not_writable(
    shared_gateway: OpcUaGateway, pki: Pki, user: str
) -> None:
    gw = shared_gateway
    client = await connect(gw, pki, user=user, app="nav" if user == "navigation" else "hmi")
    try:
        ns = await client.get_namespace_index("urn:turner:plc")
        before = gw.counters
        mode = ua.NodeId("Turner.Status.Mode", ns)
        assert await write(client, [mode], [dv("AUTO", ua.VariantType.String)]) == [
            ua.StatusCodes.BadNotWritable
        ]
        results = await client.uaclient.write_attributes(
            [ua.NodeId("Turner.Command.LinearVelocity", ns)],
            [ua.DataValue(ua.Variant(ua.LocalizedText("x")))],
            ua.AttributeIds.DisplayName,
        )
        assert results[0].value == ua.StatusCodes.BadNotWritable
        assert delta(gw, before) == {"refused_not_writable": 2}
        assert await client.get_node(mode).read_value() != "AUTO"
    finally:
        await client.disconnect()


async def test_command_variables_carry_units_and_ranges(
    shared_gateway: OpcUaGateway, pki: Pki
) -> None:
    """What UaExpert shows: AnalogItemType, UNECE units, EURange = the drum-off limits."""
    client = await connect(shared_gateway, pki, user="viewer", app="hmi")
    try:
        ns = await client.get_namespace_index("urn:turner:plc")
        expected = {
            "LinearVelocity": ("m/s", 5067859, -LIMITS.max_reverse_mps, LIMITS.max_linear_mps),
            "AngularVelocity": (
                "rad/s",
                12865,
                -LIMITS.max_angular_radps,
                LIMITS.max_angular_radps,
            ),
        }
        for name, (unit, unit_id, low, high) in expected.items():
            node = client.get_node(ua.NodeId(f"Turner.Command.{name}", ns))
            assert (await node.read_type_definition()) == ua.NodeId(ua.ObjectIds.AnalogItemType)
            eu = await (await node.get_child("0:EngineeringUnits")).read_value()
            assert (eu.DisplayName.Text, eu.UnitId) == (unit, unit_id)
            rng = await (await node.get_child("0:EURange")).read_value()
            assert (rng.Low, rng.High) == (low, high)
            assert await node.read_data_type() == ua.NodeId(ua.ObjectIds.Double)
    finally:
        await client.disconnect()


async def test_operator_methods_are_one_scan_pulses(shared_gateway: OpcUaGateway, pki: Pki) -> None:
    gw = shared_gateway
    scan(gw)  # consume anything pending
    client = await connect(gw, pki, user="operator", app="hmi")
    try:
        ns = await client.get_namespace_index("urn:turner:plc")
        turner = client.get_node(ua.NodeId("Turner", ns))
        for method, pulse in [("Arm", "arm"), ("Disable", "disable"), ("ResetFault", "reset")]:
            before = gw.counters
            await turner.call_method(f"{ns}:{method}")
            first, second = scan(gw).operator, scan(gw).operator
            assert getattr(first, pulse) is True
            assert {p for p in ("arm", "disable", "reset") if getattr(first, p)} == {pulse}
            assert not (second.arm or second.disable or second.reset)
            assert delta(gw, before) == {f"calls_{pulse}": 1}
    finally:
        await client.disconnect()


@pytest.mark.parametrize("user", ["navigation", "viewer"])
async def test_operator_methods_refused_for_other_roles(
    shared_gateway: OpcUaGateway, pki: Pki, user: str
) -> None:
    gw = shared_gateway
    scan(gw)
    client = await connect(gw, pki, user=user, app="nav" if user == "navigation" else "hmi")
    try:
        ns = await client.get_namespace_index("urn:turner:plc")
        turner = client.get_node(ua.NodeId("Turner", ns))
        before = gw.counters
        for method in ("Arm", "Disable", "ResetFault"):
            with pytest.raises(ua.UaStatusCodeError) as err:
                await turner.call_method(f"{ns}:{method}")
            assert err.value.code == ua.StatusCodes.BadUserAccessDenied
        assert delta(gw, before) == {"refused_method": 3}
        op = scan(gw).operator
        assert not (op.arm or op.disable or op.reset)
    finally:
        await client.disconnect()


async def test_operator_methods_refused_from_the_navigation_certificate(
    gw: OpcUaGateway, pki: Pki
) -> None:
    """Even with the operator's password, the navigation application (its
    certificate) never performs an operator act."""
    scan(gw)
    client = await connect(gw, pki, user="operator", app="nav")
    try:
        ns = await client.get_namespace_index("urn:turner:plc")
        turner = client.get_node(ua.NodeId("Turner", ns))
        before = gw.counters
        gw.drain_audit()
        for method in ("Arm", "ResetFault"):
            with pytest.raises(ua.UaStatusCodeError) as err:
                await turner.call_method(f"{ns}:{method}")
            assert err.value.code == ua.StatusCodes.BadUserAccessDenied
        assert delta(gw, before) == {"refused_method": 2}
        assert not scan(gw).operator.arm
        texts = [r.line() for r in gw.drain_audit()]
        assert any(
            "operator Arm refused: from the navigation application's certificate" in t
            and "user=operator app=urn:turner:nav" in t
            for t in texts
        ), texts
    finally:
        await client.disconnect()


async def test_operator_acts_and_refusals_are_audited_with_user_and_application(
    gw: OpcUaGateway, pki: Pki
) -> None:
    """Every operator act, and a refused one, is in the audit trail with the
    session's user and its certificate's application URI, also as an OPC UA
    AuditUpdateMethodEvent on the Server object."""
    viewer = await connect(gw, pki, user="viewer", app="hmi")
    operator = await connect(gw, pki, user="operator", app="hmi")
    nav = await connect(gw, pki)
    events: list[Any] = []

    class Handler:
        def event_notification(self, event: Any) -> None:
            events.append(event)

    try:
        sub = await viewer.create_subscription(20, Handler())
        method_type = viewer.get_node(ua.ObjectIds.AuditUpdateMethodEventType)
        await sub.subscribe_events(viewer.nodes.server, method_type)
        gw.drain_audit()
        ns = await operator.get_namespace_index("urn:turner:plc")
        await operator.get_node(ua.NodeId("Turner", ns)).call_method(f"{ns}:Arm")
        with pytest.raises(ua.UaStatusCodeError):
            await nav.get_node(ua.NodeId("Turner", ns)).call_method(f"{ns}:ResetFault")
        scan(gw)
        lines = [r.line() for r in gw.drain_audit()]
        assert any(
            ln.startswith("audit: operator Arm user=operator app=urn:turner:hmi session=")
            for ln in lines
        ), lines
        assert any(
            ln.startswith(
                "audit: operator ResetFault refused: role navigation user=navigation "
                "app=urn:turner:nav"
            )
            for ln in lines
        ), lines
        assert await wait_for(lambda: len(events) >= 2)
        by_user = {e.ClientUserId: e for e in events}
        arm, reset = by_user["operator"], by_user["navigation"]
        assert arm.Status is True and arm.ClientApplicationUri == "urn:turner:hmi"
        assert arm.MethodId == ua.NodeId("Turner.Arm", ns)
        assert reset.Status is False and reset.ClientApplicationUri == "urn:turner:nav"
        assert reset.StatusCodeId.value == ua.StatusCodes.BadUserAccessDenied
        await sub.delete()
    finally:
        for c in (viewer, operator, nav):
            await c.disconnect()


async def test_published_status_is_readable_and_subscribable(
    shared_gateway: OpcUaGateway, pki: Pki
) -> None:
    gw = shared_gateway
    out = OutputImage(
        mode=Mode.AUTO,
        transmit_drive_command=True,
        remote_request=True,
        left_track_setpoint_mps=0.25,
        right_track_setpoint_mps=0.35,
        drum_setpoint_rps=3.0,
        faults=frozenset({"nav_heartbeat", "mcu_timeout"}),
        last_event="arm",
    )
    status = {"cycle.jitter_p99_s": 1.5e-4, "can.rx_frames": 42, "watchdog_ok": True, "note": "x"}
    gw.publish(out, status)
    client = await connect(gw, pki, user="viewer", app="hmi")
    try:
        ns = await client.get_namespace_index("urn:turner:plc")

        def node(path: str):  # noqa: ANN202
            return client.get_node(ua.NodeId(f"Turner.Status.{path}", ns))

        values: dict[str, object] = {}

        async def read_all() -> None:
            for path in ("Mode", "ModeCode", "Faults", "LeftTrackSetpoint", "cycle.jitter_p99_s"):
                try:
                    values[path] = await node(path).read_value()
                except ua.UaStatusCodeError:
                    values[path] = None

        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            await read_all()
            if values["Mode"] == "AUTO" and values["cycle.jitter_p99_s"] is not None:
                break
        assert values == {
            "Mode": "AUTO",
            "ModeCode": int(Mode.AUTO),
            "Faults": ["mcu_timeout", "nav_heartbeat"],
            "LeftTrackSetpoint": 0.25,
            "cycle.jitter_p99_s": 1.5e-4,
        }
        assert await node("can.rx_frames").read_value() == 42
        assert await node("watchdog_ok").read_value() is True
        jitter = node("cycle.jitter_p99_s")
        eu = await (await jitter.get_child("0:EngineeringUnits")).read_value()
        assert eu.DisplayName.Text == "s"
        assert (
            await node("OpcUa.commands_accepted").read_value() == gw.counters["commands_accepted"]
        )

        seen: list[object] = []

        class Handler:
            def datachange_notification(self, _node: object, val: object, _data: object) -> None:
                seen.append(val)

        sub = await client.create_subscription(20, Handler())
        await sub.subscribe_data_change(node("Mode"))
        gw.publish(OutputImage(mode=Mode.SAFE_STOP), status)
        assert await wait_for(lambda: "SAFE_STOP" in seen)
        await sub.delete()
    finally:
        await client.disconnect()


def test_scan_side_calls_are_cheap(shared_gateway: OpcUaGateway) -> None:
    """update_inputs and publish are a few copies under a lock (generous bound)."""
    gw = shared_gateway
    image, out = InputImage(), OutputImage()
    status = {f"k{i}": float(i) for i in range(40)}
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        gw.update_inputs(image)
        gw.publish(out, status)
    per_scan_s = (time.perf_counter() - t0) / n
    assert per_scan_s < 200e-6


SPECS = {s.field: s for s in command_fields(LIMITS)}


@settings(max_examples=2000, deadline=None)
@given(x=st.floats(allow_nan=True, allow_infinity=True, width=64))
def test_velocity_reaches_the_image_only_if_finite_and_in_range(x: float) -> None:
    """For any double written to LinearVelocity or AngularVelocity: it is accepted
    exactly when it is finite and inside EURange, and every refusal names a reason
    with an OPC-UA Bad status code."""
    for name in ("linear_mps", "angular_radps"):
        spec = SPECS[name]
        reason, value = check_variant(spec, ua.Variant(x, D))
        ok = math.isfinite(x) and spec.low <= x <= spec.high
        assert (reason is None) == ok
        if ok:
            assert value == x
        else:
            assert reason in REFUSAL_CODES
            assert ua.StatusCode(REFUSAL_CODES[reason]).is_bad()


@settings(max_examples=500, deadline=None)
@given(
    value=st.one_of(
        st.integers(min_value=-(2**63), max_value=2**64),
        st.booleans(),
        st.floats(),
        st.text(max_size=5),
    ),
    vtype=st.sampled_from(
        [U, ua.VariantType.UInt32, ua.VariantType.Int32, ua.VariantType.Int64, D, B]
    ),
)
def test_sequence_accepts_only_uint64(value: object, vtype: ua.VariantType) -> None:
    """A sequence is accepted only as a UInt64 variant holding 0..2**64-1."""
    try:
        data = dv(value, vtype)
    except (ua.UaError, TypeError, ValueError):
        return  # asyncua cannot even encode it
    reason, accepted = check_variant(SPECS["sequence"], data.Value)
    ok = vtype == U and type(value) is int and 0 <= value <= 2**64 - 1
    assert (reason is None) == ok
    if ok:
        assert accepted == value


async def test_a_command_storm_is_throttled_per_connection(gw: OpcUaGateway, pki: Pki) -> None:
    """A client above the per-connection rate waits; another client is not slowed.
    The storm (a second navigation session, NaN commands) is refused whole."""
    storm = await connect(gw, pki)
    nav = await connect(gw, pki)
    try:
        assert await command(nav, 0.1, 0.0, False, 1) == GOOD  # nav holds the authority
        bad = command_args(math.nan, 0.0, False, 1)
        before = gw.counters
        sent = 0
        t0 = time.monotonic()
        stop = asyncio.Event()

        async def worker() -> None:
            nonlocal sent
            while not stop.is_set():
                await call_command(storm, bad)
                sent += 1

        storm_tasks = [asyncio.create_task(worker()) for _ in range(8)]
        accepted, seq = 0, 1
        # At least 1 s; longer (up to 15 s) on a loaded machine whose storm has not
        # yet used up the burst of 100: the throttle is a rate, not a time.
        while (elapsed := time.monotonic() - t0) < 1.0 or (
            elapsed < 15.0 and not delta(gw, before).get("throttled")
        ):
            seq += 1
            if await command(nav, 0.1, 0.0, False, seq) == GOOD:
                accepted += 1
            await asyncio.sleep(0.02)
        stop.set()
        await asyncio.gather(*storm_tasks)
        elapsed = time.monotonic() - t0
        d = delta(gw, before)
        assert d.get("throttled", 0) > 0
        assert d["refused_nan"] == sent
        assert d["commands_accepted"] == accepted
        # rate 250/s with a burst of 100: generous bound over the run
        assert sent < 250 * 1.5 * elapsed + 100
        # ~45/s at 50 Hz minus round trips on a quiet machine; generous for a loaded one
        assert accepted >= 10 * elapsed
    finally:
        await storm.disconnect()
        await nav.disconnect()


def test_the_opcua_contract_has_one_owner():
    """No module outside gateway/opcua_contract.py spells the namespace, an application
    URI or a method name of its own: server and clients import the same constants."""
    import ast
    from pathlib import Path

    from gateway import opcua_contract as c

    spelled = {
        c.NAMESPACE_URI,
        c.SERVER_APP_URI,
        c.PRODUCT_URI,
        *c.CLIENT_APPS.values(),
        c.SET_COMMAND,
        c.SUBMIT_READINGS,
        *c.OPERATOR_METHODS.values(),
    }
    root = Path(__file__).resolve().parents[1]
    found = []
    for pkg in (
        "siteconf",
        "plc",
        "gateway",
        "sensing",
        "nav",
        "sim",
        "guard",
        "bench",
        "benchmarks",
        "server",
        "turner",
    ):
        for path in (root / pkg).rglob("*.py"):
            if path.name == "opcua_contract.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Constant) and node.value in spelled:
                    found.append(f"{path.relative_to(root)}:{node.lineno} {node.value!r}")
    assert not found, "copies of the OPC-UA contract:\n" + "\n".join(found)


@pytest.mark.hazard("H17")
async def test_the_configuration_warnings_are_status_variables(
    shared_gateway: OpcUaGateway, pki: Pki
) -> None:
    """A protection the site turned off stays visible at the HMI: a Boolean per
    warning, declared with the space (false until the PLC says otherwise)."""
    from gateway.opcua_contract import CONFIG_WARNING_FLAGS

    gw = shared_gateway
    flags = list(CONFIG_WARNING_FLAGS.values())
    client = await connect(gw, pki, user="viewer", app="hmi")
    try:
        ns = await client.get_namespace_index("urn:turner:plc")
        nodes = {f: client.get_node(ua.NodeId(f"Turner.Status.{f}", ns)) for f in flags}
        for f, n in nodes.items():
            assert await n.read_data_type_as_variant_type() == ua.VariantType.Boolean, f
            assert "false" in (await n.read_description()).Text, f
        gw.publish(OutputImage(), {flags[0]: True, flags[1]: False})
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not await nodes[flags[0]].read_value():
            await asyncio.sleep(0.02)
        assert await nodes[flags[0]].read_value() is True
        assert await nodes[flags[1]].read_value() is False
    finally:
        await client.disconnect()

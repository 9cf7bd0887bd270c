"""The OPC-UA gateway's contract with the scan: commands in, status out, checks at
the boundary. A real asyncua server (OpcUaGateway, own thread) and real
clients on loopback; the test calls update_inputs/publish itself, standing in
for the scan thread."""

from __future__ import annotations

import math
import time

import pytest
from asyncua import ua
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.opcua_server import OpcUaGateway
from gateway.opcua_validation import REFUSAL_CODES, check_value, command_fields
from plc.config import TurnerConfig
from plc.image import InputImage, Mode, OutputImage
from tests.opcua_helpers import (
    FakeClock,
    Pki,
    command_dvs,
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
LIMITS = TurnerConfig().limits.drum_off
D, B, U = ua.VariantType.Double, ua.VariantType.Boolean, ua.VariantType.UInt32


def scan(gw: OpcUaGateway) -> InputImage:
    image = InputImage()
    gw.update_inputs(image)
    return image


async def test_authorised_write_reaches_the_program_inputs(
    shared_gateway: OpcUaGateway, pki: Pki, module_clock: FakeClock
) -> None:
    gw = shared_gateway
    before = gw.counters
    client = await connect(gw, pki)
    try:
        ids = await command_ids(client)
        module_clock.t = 123.5
        assert await write(client, ids, command_dvs(0.4, -0.2, True, 77)) == [GOOD] * 4
        nav = scan(gw).nav
        assert (nav.linear_mps, nav.angular_radps, nav.drum_request, nav.heartbeat) == (
            0.4,
            -0.2,
            True,
            77,
        )
        assert nav.received_s == 123.5
        # Two writes between scans: the scan sees the latest.
        await write(client, ids, command_dvs(0.1, 0.0, False, 78))
        await write(client, ids, command_dvs(0.2, 0.0, False, 79))
        nav = scan(gw).nav
        assert (nav.linear_mps, nav.heartbeat) == (0.2, 79)
        # The accepted values are readable back.
        assert await client.get_node(ids[3]).read_value() == 79
        assert delta(gw, before) == {"writes_accepted": 3}
    finally:
        await client.disconnect()


@pytest.mark.parametrize("user", ["viewer", "operator"])
async def test_command_writable_by_navigation_only(
    shared_gateway: OpcUaGateway, pki: Pki, user: str
) -> None:
    gw = shared_gateway
    seen = scan(gw).nav.heartbeat
    before = gw.counters
    client = await connect(gw, pki, user=user, app="hmi")
    try:
        codes = await write(client, await command_ids(client), command_dvs(0.1, 0.0, False, 9999))
        assert codes == [ua.StatusCodes.BadUserAccessDenied] * 4
    finally:
        await client.disconnect()
    assert scan(gw).nav.heartbeat == seen
    assert delta(gw, before) == {"refused_access": 4}


BAD_VALUES = [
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
    (3, 5, ua.VariantType.Int32, "type"),
    (3, 5, ua.VariantType.Int64, "type"),
    (3, 5.0, D, "type"),
    (3, None, ua.VariantType.Null, "type"),
]


@pytest.mark.parametrize(("index", "value", "vtype", "reason"), BAD_VALUES)
async def test_bad_values_are_refused_with_their_code_and_never_reach_the_image(
    shared_gateway: OpcUaGateway, pki: Pki, index: int, value: object, vtype: object, reason: str
) -> None:
    """The whole request is refused: a fresh heartbeat never carries a bad value."""
    gw = shared_gateway
    seen = scan(gw).nav
    client = await connect(gw, pki)
    try:
        ids = await command_ids(client)
        dvs = command_dvs(0.1, 0.05, True, seen.heartbeat + 1000)
        dvs[index] = dv(value, vtype)  # type: ignore[arg-type]
        before = gw.counters
        codes = await write(client, ids, dvs)
    finally:
        await client.disconnect()
    expected = [ua.StatusCodes.BadRequestNotAllowed] * 4
    expected[index] = REFUSAL_CODES[reason]
    assert codes == expected
    assert delta(gw, before) == {f"refused_{reason}": 1, "refused_batch": 3}
    after = scan(gw).nav
    assert (after.heartbeat, after.linear_mps, after.received_s) == (
        seen.heartbeat,
        seen.linear_mps,
        seen.received_s,
    )


async def test_range_limits_are_inclusive(shared_gateway: OpcUaGateway, pki: Pki) -> None:
    gw = shared_gateway
    client = await connect(gw, pki)
    try:
        ids = await command_ids(client)
        for linear, angular in [
            (LIMITS.max_linear_mps, LIMITS.max_angular_radps),
            (-LIMITS.max_reverse_mps, -LIMITS.max_angular_radps),
        ]:
            hb = scan(gw).nav.heartbeat + 1
            assert await write(client, ids, command_dvs(linear, angular, False, hb)) == [GOOD] * 4
            nav = scan(gw).nav
            assert (nav.linear_mps, nav.angular_radps, nav.heartbeat) == (linear, angular, hb)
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
        assert await node("OpcUa.writes_accepted").read_value() == gw.counters["writes_accepted"]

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
        reason, value = check_value(spec, dv(x, D))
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
    vtype=st.sampled_from([U, ua.VariantType.Int32, ua.VariantType.Int64, D, B]),
)
def test_heartbeat_accepts_only_uint32(value: object, vtype: ua.VariantType) -> None:
    """A heartbeat is accepted only as a UInt32 variant holding 0..2**32-1."""
    try:
        data = dv(value, vtype)
    except (ua.UaError, TypeError, ValueError):
        return  # asyncua cannot even encode it
    reason, accepted = check_value(SPECS["heartbeat"], data)
    ok = vtype == U and type(value) is int and 0 <= value <= 0xFFFF_FFFF
    assert (reason is None) == ok
    if ok:
        assert accepted == value


async def test_a_write_storm_is_throttled_per_connection(
    shared_gateway: OpcUaGateway, pki: Pki
) -> None:
    """A client above the per-connection rate waits; another client is not slowed."""
    import asyncio

    gw = shared_gateway
    storm = await connect(gw, pki)
    nav = await connect(gw, pki)
    try:
        ids = await command_ids(storm)
        bad = command_dvs(math.nan, 0.0, False, 1)
        before = gw.counters
        sent = 0
        stop_at = time.monotonic() + 1.0

        async def worker() -> None:
            nonlocal sent
            while time.monotonic() < stop_at:
                await storm.uaclient.write_attributes(ids, bad, ua.AttributeIds.Value)
                sent += 1

        storm_tasks = [asyncio.create_task(worker()) for _ in range(8)]
        accepted = 0
        while time.monotonic() < stop_at:
            hb = scan(gw).nav.heartbeat + 1
            if await write(nav, ids, command_dvs(0.1, 0.0, False, hb)) == [GOOD] * 4:
                accepted += 1
            await asyncio.sleep(0.02)
        await asyncio.gather(*storm_tasks)
        d = delta(gw, before)
        assert d["throttled"] > 0
        assert d["refused_nan"] == sent
        # rate 250/s with a burst of 100: generous bound over ~1 s
        assert sent < 250 * 1.5 + 100
        assert accepted >= 20  # ~45 at 50 Hz minus round trips; generous
    finally:
        await storm.disconnect()
        await nav.disconnect()

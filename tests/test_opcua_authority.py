"""Whole commands and one command authority, over the wire.

A real asyncua server (OpcUaGateway, own thread) and real clients on
loopback. Where the program's reaction matters, the real TurnerProgram
scans what the gateway hands it under the test's clock (`ScanLoop`), so the
watchdog bound is checked exactly and not at the mercy of this shared
machine's scheduling.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from asyncua import Client, ua
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.contract import Mode
from gateway.opcua_authority import CommandAuthority
from gateway.opcua_server import OpcUaGateway
from plc.image import InputImage, OutputImage
from tests.opcua_helpers import (
    FakeClock,
    Pki,
    ScanLoop,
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
pytestmark = pytest.mark.timeout(90)

GOOD = ua.StatusCodes.Good
LOCKED = ua.StatusCodes.BadLocked
U64 = ua.VariantType.UInt64


def scan(gw: OpcUaGateway) -> InputImage:
    image = InputImage()
    gw.update_inputs(image)
    return image


@pytest.fixture
def plc(shared_gateway: OpcUaGateway, module_clock: FakeClock) -> tuple[OpcUaGateway, ScanLoop]:
    """The module's gateway, nobody holding the authority, the PLC in STOCK, and a
    fresh program scanning it (starting a gateway costs seconds: one per module)."""
    gw = shared_gateway
    gw.publish(OutputImage(), {})
    deadline = time.monotonic() + 3.0  # a closed connection releases it a moment later
    while gw.authority is not None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert gw.authority is None, "a previous test left a session holding the authority"
    gw.drain_audit()
    return gw, ScanLoop(gw, module_clock, gw.config)


@pytest.fixture
def clock(module_clock: FakeClock) -> FakeClock:
    return module_clock


async def _drive_to_auto(loop: ScanLoop, nav: Client, operator: Client, seq: int) -> int:
    """Navigation commands at 50 Hz (every other scan); the operator arms."""
    ns = await operator.get_namespace_index("urn:turner:plc")
    turner = operator.get_node(ua.NodeId("Turner", ns))
    for i in range(400):
        if i % 2 == 0:
            seq += 1
            assert await command(nav, 0.4, 0.0, False, seq) == GOOD
        if i == 40:  # after limits.standstill_time_s of measured standstill
            await turner.call_method(f"{ns}:Arm")
        out = loop.scan()
        if out.mode is Mode.AUTO and i > 60:
            return seq
    raise AssertionError(f"not in AUTO: {loop.out}")


@pytest.mark.hazard("H6")
async def test_heartbeat_only_writes_are_refused_and_auto_ends_within_the_bound(
    plc: tuple[OpcUaGateway, ScanLoop], pki: Pki, clock: FakeClock
) -> None:
    """Defect: a Write of the heartbeat alone kept AUTO alive on the last velocity.
    Now the navigation session that holds the authority keeps "beating" (a Write
    of Sequence alone, and SetCommand with only the sequence) after its whole
    commands stop: every such request is refused and the program leaves AUTO
    no later than the command timeout + one scan after the last whole command."""
    gw, loop = plc
    nav = await connect(gw, pki)
    operator = await connect(gw, pki, user="operator", app="hmi")
    try:
        seq = await _drive_to_auto(loop, nav, operator, 0)
        last_command_s = scan_accepted(gw)
        ids = await command_ids(nav)
        before = gw.counters
        left_auto_s = None
        for i in range(100):
            if i % 2 == 0:
                seq += 1
                assert await write(nav, ids[3:], [dv(seq, U64)]) == [ua.StatusCodes.BadNotWritable]
                code, _ = await call_command(nav, command_args(sequence=seq)[3:])
                assert code == ua.StatusCodes.BadArgumentsMissing
            t = clock.t
            if loop.scan().mode is not Mode.AUTO and left_auto_s is None:
                left_auto_s = t
        bound = loop.config.watchdog.heartbeat_timeout_s + loop.config.runtime.period_s
        assert left_auto_s is not None
        assert left_auto_s - last_command_s <= bound + 1e-9, (left_auto_s - last_command_s, bound)
        assert loop.out.mode in (Mode.SAFE_STOP, Mode.DISABLING, Mode.STOCK)
        assert "navigation command stale" in loop.program.cause
        d = delta(gw, before)
        assert d["refused_command_write"] == 50 and d["refused_missing"] == 50
        assert "commands_accepted" not in d
        assert scan(gw).nav.sequence < seq  # the image kept the last whole command
    finally:
        await nav.disconnect()
        await operator.disconnect()


def scan_accepted(gw: OpcUaGateway) -> float:
    accepted = scan(gw).nav.accepted_s
    assert accepted is not None
    return accepted


@pytest.mark.hazard("H6")
async def test_a_second_navigation_session_is_locked_out(
    plc: tuple[OpcUaGateway, ScanLoop], pki: Pki
) -> None:
    """Defect: two writers interleaved. Now the first session with a valid command
    holds the authority; another navigation session's commands (even valid ones,
    even with a higher sequence) are refused with BadLocked and never reach the
    image, and Status shows the holder's application URI."""
    gw, _loop = plc
    first = await connect(gw, pki)
    second = await connect(gw, pki)
    try:
        assert await command(first, 0.3, 0.0, False, 1) == GOOD
        grant = gw.counters["authority_grants"]
        before = gw.counters
        for seq in range(2, 12):
            assert await command(first, 0.3, 0.0, False, seq) == GOOD
            code, results = await call_command(second, command_args(-0.5, 0.2, True, 1000 + seq))
            assert (code, results) == (LOCKED, [GOOD] * 4)
        nav = scan(gw).nav
        assert (nav.linear_mps, nav.sequence, nav.authority) == (0.3, 11, grant)
        assert delta(gw, before) == {"commands_accepted": 10, "refused_locked": 10}
        assert gw.authority is not None and gw.authority["app_uri"] == "urn:turner:nav"
        ns = await second.get_namespace_index("urn:turner:plc")
        holder = second.get_node(ua.NodeId("Turner.Status.Authority.Holder", ns))
        held = second.get_node(ua.NodeId("Turner.Status.Authority.Held", ns))
        assert await wait_for_value(holder, "urn:turner:nav")
        assert await held.read_value() is True
    finally:
        await first.disconnect()
        await second.disconnect()


async def wait_for_value(node, expected, timeout_s: float = 5.0) -> bool:  # noqa: ANN001
    async def poll() -> bool:
        deadline = asyncio.get_running_loop().time() + timeout_s
        while asyncio.get_running_loop().time() < deadline:
            try:
                if await node.read_value() == expected:
                    return True
            except ua.UaStatusCodeError:
                pass
            await asyncio.sleep(0.02)
        return False

    return await poll()


async def test_authority_released_when_its_session_closes(
    plc: tuple[OpcUaGateway, ScanLoop], pki: Pki
) -> None:
    """Closing the holder's session ends its authority at once: the image's
    authority turns 0 (the program stops on that), and another session may
    take it (the PLC being in STOCK)."""
    gw, _loop = plc
    first = await connect(gw, pki)
    second = await connect(gw, pki)
    try:
        assert await command(first, 0.2, 0.0, False, 1) == GOOD
        grant = scan(gw).nav.authority
        assert await command(second, 0.2, 0.0, False, 1) == LOCKED
        before = gw.counters
        await first.disconnect()
        assert await wait_for(lambda: gw.authority is None, 2.0)
        assert scan(gw).nav.authority == 0
        assert await command(second, 0.1, 0.0, False, 1) == GOOD
        nav = scan(gw).nav
        assert (nav.linear_mps, nav.authority) == (0.1, grant + 1)
        assert delta(gw, before) == {
            "authority_releases": 1,
            "authority_grants": 1,
            "commands_accepted": 1,
        }
        texts = [r.text for r in gw.drain_audit()]
        assert f"command authority released (grant {grant}): connection closed" in texts
    finally:
        await second.disconnect()


async def test_authority_released_after_the_command_timeout(
    plc: tuple[OpcUaGateway, ScanLoop], pki: Pki, clock: FakeClock
) -> None:
    """A holder whose commands stop for the command timeout loses the authority
    (its session still open); its late command then needs a new grant too."""
    gw, loop = plc
    timeout = loop.config.watchdog.heartbeat_timeout_s
    first = await connect(gw, pki)
    second = await connect(gw, pki)
    try:
        assert await command(first, 0.2, 0.0, False, 1) == GOOD
        grant = scan(gw).nav.authority
        clock.t += timeout * 0.9
        assert await command(second, 0.2, 0.0, False, 1) == LOCKED  # still held
        clock.t += timeout * 0.2
        assert await wait_for(lambda: gw.authority is None, 2.0)  # the status loop saw it
        assert scan(gw).nav.authority == 0
        assert await command(second, 0.3, 0.0, False, 7) == GOOD
        assert gw.authority is not None and gw.authority["grant"] == grant + 1
        assert await command(first, 0.2, 0.0, False, 2) == LOCKED
        records = [r.text for r in gw.drain_audit()]
        assert f"command authority released (grant {grant}): no command for 0.2 s" in records
        assert f"command authority granted (grant {grant + 1}): first valid command" in records
    finally:
        await first.disconnect()
        await second.disconnect()


async def test_taking_the_authority_needs_the_plc_in_stock(
    plc: tuple[OpcUaGateway, ScanLoop], pki: Pki
) -> None:
    """After a release outside STOCK nobody may take the authority (BadInvalidState)
    until the PLC is back in STOCK; a new authority then needs a new arm."""
    gw, _loop = plc
    first = await connect(gw, pki)
    second = await connect(gw, pki)
    try:
        assert await command(first, 0.2, 0.0, False, 1) == GOOD
        gw.publish(OutputImage(mode=Mode.SAFE_STOP), {})
        await first.disconnect()
        assert await wait_for(lambda: gw.authority is None, 2.0)
        before = gw.counters
        assert await command(second, 0.0, 0.0, False, 1) == ua.StatusCodes.BadInvalidState
        gw.publish(OutputImage(mode=Mode.DISABLING), {})
        assert await command(second, 0.0, 0.0, False, 2) == ua.StatusCodes.BadInvalidState
        assert delta(gw, before) == {"refused_takeover": 2}
        gw.publish(OutputImage(mode=Mode.STOCK), {})
        assert await command(second, 0.0, 0.0, False, 3) == GOOD
        assert scan(gw).nav.authority == gw.counters["authority_grants"]
    finally:
        await second.disconnect()


@pytest.mark.hazard("H6")
async def test_a_new_authority_in_auto_stops_the_program(
    plc: tuple[OpcUaGateway, ScanLoop], pki: Pki
) -> None:
    """AUTO is bound to the authority that held it at the arm: when that session
    goes, the program stops at its next scan, before the command goes stale."""
    gw, loop = plc
    nav = await connect(gw, pki)
    operator = await connect(gw, pki, user="operator", app="hmi")
    try:
        await _drive_to_auto(loop, nav, operator, 0)
        await nav.disconnect()
        assert await wait_for(lambda: gw.authority is None, 2.0)
        assert loop.scan().mode is Mode.SAFE_STOP
        assert loop.program.cause == "command authority released"
    finally:
        await operator.disconnect()


@pytest.mark.hazard("H6")
async def test_a_replayed_or_decreasing_sequence_is_refused(
    plc: tuple[OpcUaGateway, ScanLoop], pki: Pki
) -> None:
    """The holder's sequence must strictly increase: a replayed or older command is
    refused (BadInvalidArgument, BadSequenceNumberInvalid for the Sequence
    argument) and the image keeps the last accepted command."""
    gw, _loop = plc
    for first, then in [(5, 5), (5, 4), (5, 0), (2**64 - 1, 2**64 - 1)]:
        nav = await connect(gw, pki)
        try:
            assert await command(nav, 0.2, 0.0, False, first) == GOOD
            accepted = scan(gw).nav
            before = gw.counters
            code, results = await call_command(nav, command_args(0.5, 0.1, True, then))
            assert code == ua.StatusCodes.BadInvalidArgument, (first, then)
            assert results == [GOOD, GOOD, GOOD, ua.StatusCodes.BadSequenceNumberInvalid]
            assert delta(gw, before) == {"refused_sequence": 1}
            assert scan(gw).nav == accepted
        finally:
            await nav.disconnect()
        assert await wait_for(lambda: gw.authority is None, 2.0)


# ------------------------------------------------- the authority's logic on its own


class _Caller:
    def __init__(self, session: object) -> None:
        self.session = session


@settings(max_examples=300, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.integers(0, 2),  # which session acts
            st.sampled_from(["command", "close", "wait"]),
            st.integers(0, 6),  # the sequence it sends
            st.floats(0.0, 0.3),  # time passing first
            st.booleans(),  # the PLC in STOCK
        ),
        max_size=60,
    )
)
def test_one_authority_at_a_time(steps: list[tuple[int, str, int, float, bool]]) -> None:
    """Whatever the sessions do: at most one session holds the authority; a command
    is accepted only from the holder, or from a session that takes a free
    authority while the PLC is in STOCK; within one grant the accepted sequences
    strictly increase; a holder whose last command is a timeout old, or whose
    session closed, no longer holds it; grants are numbered 1, 2, ..."""
    timeout = 0.2
    authority = CommandAuthority(timeout)
    sessions = [object(), object(), object()]
    closed: set[int] = set()
    now = 0.0
    last_seq: dict[int, int] = {}
    for who, action, seq, dt, stock in steps:
        now += dt
        authority.expire(now, lambda s: sessions.index(s) in closed)
        holder = authority.holder
        if holder is not None:
            assert now - holder.last_s < timeout
            assert sessions.index(holder.caller.session) not in closed
        if action == "close":
            closed.add(who)
            authority.release("session closed", sessions[who])
            continue
        if action == "wait" or who in closed:
            continue
        caller = _Caller(sessions[who])
        if authority.locked_for(caller) is not None:
            assert holder is not None and holder.caller.session is not caller.session
            continue
        grants_before = authority.grants
        reason = authority.admit(caller, seq, now, takeover_allowed=stock)
        if holder is None:
            assert (reason is None) == stock
            if reason is None:
                assert authority.grants == grants_before + 1
                assert authority.holder.grant == authority.grants  # type: ignore[union-attr]
                last_seq[authority.grants] = seq
        else:
            ok = seq > last_seq[holder.grant]
            assert (reason is None) == ok
            if ok:
                last_seq[holder.grant] = seq

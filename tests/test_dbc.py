"""The CAN contract itself: dbc/turner.dbc loads strictly, every signal is
documented and bounded, every message round-trips at its limits."""

from __future__ import annotations

import importlib.resources
import subprocess
import sys

import cantools
import pytest
from cantools.database.can import Message, Signal

from dbc import (
    DBC_PATH,
    bus_load,
    cycle_time_s,
    e2e_data_id,
    e2e_profile,
    frame_bits_worst_case,
    load_database,
)
from safety.e2e import E2EReceiver, E2EStatus, check_frame, protect

DB = load_database()
MESSAGES = DB.messages
COUNTER_SIGNALS = {"E2E_Counter", "Counter", "E2E_CounterExt", "E2E_DataIDNibble"}
PROTECTED = {"PLC_DriveCommand", "MCU_Status", "IO_Panel", "Guard_Status"}


def _base_value(sig: Signal) -> float:
    """A legal value for a signal that is not the one under test."""
    if sig.choices:
        return min(sig.choices)
    lo, hi = sig.minimum, sig.maximum
    return min(max(0.0, lo), hi)


def _test_values(sig: Signal) -> list[float]:
    values = [sig.minimum, sig.maximum]
    if sig.minimum <= 0 <= sig.maximum:
        values.append(0)
    values.extend(sig.choices or {})
    return values


def _assert_round_trip(msg: Message, values: dict[str, float]) -> None:
    data = msg.encode(values, strict=True)
    assert len(data) == msg.length
    back = msg.decode(data, decode_choices=False)
    for name, want in values.items():
        sig = msg.get_signal_by_name(name)
        assert back[name] == pytest.approx(want, abs=abs(sig.scale) / 2), (msg.name, name)


def test_loads_strict_and_cached():
    assert cantools.database.load_file(str(DBC_PATH), strict=True).messages
    assert load_database() is load_database()
    names = {m.name for m in MESSAGES}
    assert names == {
        "PLC_DriveCommand",
        "MCU_Status",
        "MCU_Encoders",
        "IMU_Motion",
        "IMU_Attitude",
        "IO_Panel",
        "Guard_Status",
        "Compost_Gas",
        "Compost_Temperature",
        "Compost_Heartbeat",
    }


def test_dbc_ships_as_package_data():
    packaged = importlib.resources.files("dbc") / "turner.dbc"
    assert packaged.is_file()
    assert packaged.read_text() == DBC_PATH.read_text()


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_every_signal_round_trips_at_its_limits(msg: Message):
    base = {s.name: _base_value(s) for s in msg.signals}
    _assert_round_trip(msg, base)
    _assert_round_trip(msg, {s.name: s.minimum for s in msg.signals})
    _assert_round_trip(msg, {s.name: s.maximum for s in msg.signals})
    for sig in msg.signals:
        for value in _test_values(sig):
            _assert_round_trip(msg, {**base, sig.name: value})


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_out_of_range_refused_by_strict_encode(msg: Message):
    base = {s.name: _base_value(s) for s in msg.signals}
    for sig in msg.signals:
        with pytest.raises(cantools.database.EncodeError):
            msg.encode({**base, sig.name: sig.maximum + abs(sig.scale) * 2}, strict=True)


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_documented_and_bounded(msg: Message):
    assert msg.comment, msg.name
    assert not msg.is_extended_frame and msg.frame_id < 0x800
    assert msg.senders and all(s in {n.name for n in DB.nodes} for s in msg.senders)
    assert cycle_time_s(msg) > 0
    for sig in msg.signals:
        assert sig.comment, f"{msg.name}.{sig.name} has no comment"
        assert sig.minimum is not None and sig.maximum is not None, f"{msg.name}.{sig.name}"
        assert sig.minimum < sig.maximum
        # the DBC range must be representable in the signal's bits
        raw_lo = -(2 ** (sig.length - 1)) if sig.is_signed else 0
        raw_hi = 2 ** (sig.length - 1) - 1 if sig.is_signed else 2**sig.length - 1
        assert raw_lo * sig.scale + sig.offset <= sig.minimum + 1e-9
        assert sig.maximum <= raw_hi * sig.scale + sig.offset + 1e-9
        if sig.receivers:
            assert all(r in {n.name for n in DB.nodes} for r in sig.receivers)


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_enums_have_value_tables(msg: Message):
    """Every small unitless field that is not a counter or reserved is an enum,
    and its table covers only raw values the field can hold."""
    for sig in msg.signals:
        small = sig.length <= 4 and not sig.unit
        if sig.name in COUNTER_SIGNALS or sig.name == "Reserved":
            assert not sig.choices
            continue
        if small:
            assert sig.choices, f"{msg.name}.{sig.name} looks like an enum but has no VAL_"
        for raw in sig.choices or {}:
            assert sig.minimum <= raw <= sig.maximum, (msg.name, sig.name, raw)
    enum_signals = {s.name for s in msg.signals if s.choices}
    expected = {
        "PLC_DriveCommand": {"RemoteRequest", "PlcMode"},
        "MCU_Status": {"McuMode", "EStopActive", "RemoteReady"},
        "IMU_Motion": {"ImuStatus"},
        "IMU_Attitude": {"AttitudeStatus"},
        "IO_Panel": {"MaintenanceSwitch", "EStop", "ResetButton"},
        "Guard_Status": {"GuardState"},
        "Compost_Gas": {"ProbeStatus"},
        "Compost_Temperature": {"ProbeStatus"},
        "Compost_Heartbeat": {"NmtState"},
    }.get(msg.name, set())
    assert expected <= enum_signals


def test_enum_tables_match_the_process_image():
    from dbc.contract import GuardState, McuMode, Mode, SwitchState

    def table(msg: str, sig: str) -> dict[int, str]:
        s = DB.get_message_by_name(msg).get_signal_by_name(sig)
        return {int(k): str(v) for k, v in s.choices.items()}

    assert table("PLC_DriveCommand", "PlcMode") == {m.value: m.name for m in Mode}
    assert table("MCU_Status", "McuMode") == {m.value: m.name for m in McuMode}
    for sig in ("MaintenanceSwitch", "EStop"):
        assert table("IO_Panel", sig) == {m.value: m.name for m in SwitchState}
    assert table("Guard_Status", "GuardState") == {m.value: m.name for m in GuardState}


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_e2e_layout(msg: Message):
    """Protected frames (AUTOSAR Profile 11, nibble mode): byte 0 CRC, low nibble
    of byte 1 the alive counter 0..14, high nibble the data ID's bits 8..11, a
    12-bit data ID attribute, a counter extension nibble in the payload;
    unprotected frames carry no E2E fields."""
    data_id = e2e_data_id(msg)
    if msg.name not in PROTECTED:
        assert data_id is None
        assert "E2E_CRC" not in {s.name for s in msg.signals}
        return
    assert data_id is not None and 0 < data_id <= 0xFFF
    crc = msg.get_signal_by_name("E2E_CRC")
    counter = msg.get_signal_by_name("E2E_Counter")
    nibble = msg.get_signal_by_name("E2E_DataIDNibble")
    ext = msg.get_signal_by_name("E2E_CounterExt")
    assert (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian")
    assert (counter.start, counter.length, counter.byte_order) == (8, 4, "little_endian")
    assert (counter.minimum, counter.maximum) == (0, 14)
    assert (nibble.start, nibble.length) == (12, 4)
    assert ext.length == 4 and ext.start % 4 == 0 and ext.start >= 16
    # a protected, encoded frame passes the receiver's check and shows its fields
    profile = e2e_profile(msg)
    base = {s.name: _base_value(s) for s in msg.signals}
    frame = protect(data_id, msg.encode(base), 20, profile["ext_bit"])
    assert check_frame(data_id, msg.length, frame) is None
    rx = E2EReceiver(**profile, sync_counter=1)
    assert rx.check(frame) is E2EStatus.SYNC
    assert rx.check(protect(data_id, msg.encode(base), 21, profile["ext_bit"])) is E2EStatus.OK
    decoded = msg.decode(frame, decode_choices=False)
    assert (decoded["E2E_Counter"], decoded["E2E_CounterExt"]) == (5, 1)
    assert decoded["E2E_DataIDNibble"] == data_id >> 8
    # the same payload under another message's data ID fails
    assert check_frame(data_id + 1, msg.length, frame) is E2EStatus.WRONG_CRC


def test_e2e_data_ids_are_unique():
    ids = [e2e_data_id(m) for m in MESSAGES if e2e_data_id(m) is not None]
    assert len(ids) == len(set(ids)) == len(PROTECTED)


def test_cycle_times():
    assert cycle_time_s("PLC_DriveCommand") == pytest.approx(0.010)
    assert cycle_time_s("MCU_Status") == pytest.approx(0.020)
    assert cycle_time_s("IO_Panel") == pytest.approx(0.050)


def test_bus_load_within_budget():
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(0) == 55
    load = bus_load(500_000)
    assert load["total"] == pytest.approx(sum(v for k, v in load.items() if k != "total"))
    assert 0 < load["total"] <= 30.0


def test_cantools_dump_runs():
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    for msg in MESSAGES:
        assert msg.name in result.stdout
    assert "E2E_Counter" in result.stdout


def test_the_can_contract_has_one_owner():
    """No module outside dbc/ spells a DBC message name or a frame id of its own:
    they import dbc.contract, whose names are checked against the DBC at import."""
    import ast
    import re
    from pathlib import Path

    import dbc.contract as contract

    names = {m.name for m in DB.messages}
    ids = {m.frame_id for m in DB.messages}
    root = Path(__file__).resolve().parents[1]
    found = []
    for pkg in (
        "siteconf",
        "plc",
        "gateway",
        "safety",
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
            text = path.read_text()
            lines = text.splitlines()
            for node in ast.walk(ast.parse(text)):
                if not isinstance(node, ast.Constant):
                    continue
                if isinstance(node.value, str) and node.value in names:
                    found.append(f"{path.relative_to(root)}:{node.lineno} {node.value!r}")
                hex_id = re.search(r"\b0x[0-9A-Fa-f]{3}\b", lines[node.lineno - 1])
                if type(node.value) is int and node.value in ids and hex_id:
                    found.append(f"{path.relative_to(root)}:{node.lineno} {hex(node.value)}")
    assert not found, "copies of the CAN contract:\n" + "\n".join(found)
    assert DB.dbc.attribute_definitions["Baudrate"].default_value == contract.BITRATE_BPS
    assert DB.get_message_by_name(contract.MCU_STATUS).frame_id == contract.MCU_STATUS_ID


def test_a_contract_name_the_dbc_lacks_stops_the_import(monkeypatch):
    import dbc.contract as contract

    monkeypatch.setattr(contract, "MCU_STATUS", "MCU_Stat")
    with pytest.raises(ImportError, match="MCU_Stat"):
        contract._check_names()

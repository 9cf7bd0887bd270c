"""The turner's CAN contract: dbc/turner.dbc and small helpers around it.

The .dbc file ships inside this package, so every process (PLC, MCU
simulator, panel, navigation) loads the same contract from the same place.
It is loaded once per process, in cantools' strict mode: overlapping
signals or signals outside their frame stop start-up.
"""

from __future__ import annotations

import functools
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

DBC_PATH: Path = Path(__file__).with_name("turner.dbc")


@functools.cache
def load_database() -> Database:
    """The DBC as a cantools database (strict, cached; treat it as read-only)."""
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert isinstance(db, Database)
    return db


def bitrate_bps() -> int:
    """The bus's bit rate: the DBC's Baudrate attribute (its definition's default)."""
    dbc = load_database().dbc
    if dbc is None or "Baudrate" not in dbc.attribute_definitions:
        raise ValueError(f"{DBC_PATH.name} defines no Baudrate")
    attr = dbc.attributes.get("Baudrate")
    return int(
        attr.value if attr is not None else dbc.attribute_definitions["Baudrate"].default_value
    )


BITRATE_BPS = bitrate_bps()


def _attribute(message: Message, name: str) -> int | None:
    attrs = message.dbc.attributes if message.dbc is not None else {}
    attr = attrs.get(name)
    return None if attr is None else int(attr.value)


def cycle_time_s(message: Message | str) -> float:
    """The message's GenMsgCycleTime in seconds (every message in the DBC has one)."""
    if isinstance(message, str):
        message = load_database().get_message_by_name(message)
    ms = message.cycle_time
    if not ms:
        raise ValueError(f"{message.name} has no GenMsgCycleTime")
    return ms / 1000.0


def e2e_data_id(message: Message | str) -> int | None:
    """The E2E data ID (attribute E2EDataID), or None for an unprotected message.

    Only messages that set the attribute are protected; the attribute's
    default (0) is not a data ID.
    """
    if isinstance(message, str):
        message = load_database().get_message_by_name(message)
    return _attribute(message, "E2EDataID")


E2E_EXT_SIGNAL = "E2E_CounterExt"


def e2e_ext_bit(message: Message | str) -> int | None:
    """Start bit of the message's E2E counter extension (E2E_CounterExt), or None."""
    if isinstance(message, str):
        message = load_database().get_message_by_name(message)
    for sig in message.signals:
        if sig.name == E2E_EXT_SIGNAL:
            return int(sig.start)
    return None


def e2e_profile(message: Message | str) -> dict[str, int | None] | None:
    """Keyword arguments for safety.e2e's sender and receiver (data_id, length,
    ext_bit) as the DBC defines them, or None for an unprotected message."""
    if isinstance(message, str):
        message = load_database().get_message_by_name(message)
    data_id = e2e_data_id(message)
    if data_id is None:
        return None
    return {"data_id": data_id, "length": message.length, "ext_bit": e2e_ext_bit(message)}


def signal_range(message: str, signal: str) -> tuple[float, float]:
    """(minimum, maximum) of a signal as the DBC declares it."""
    sig = load_database().get_message_by_name(message).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


def frame_bits_worst_case(dlc: int) -> int:
    """Bits on the wire of one classic CAN frame with an 11-bit ID, worst-case
    bit stuffing: 47 fixed bits + 8*DLC + floor((34 + 8*DLC - 1) / 4) stuff
    bits (Davis et al., "CAN schedulability analysis revisited")."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc}")
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def bus_load(bitrate_bps: int = BITRATE_BPS) -> dict[str, float]:
    """Worst-case bus load in percent per message at its DBC cycle time, plus
    ``"total"``."""
    out: dict[str, float] = {}
    for msg in load_database().messages:
        bits_per_s = frame_bits_worst_case(msg.length) / cycle_time_s(msg)
        out[msg.name] = 100.0 * bits_per_s / bitrate_bps
    out["total"] = sum(out.values())
    return out


def receive_filters(node: str, own: bool = False) -> list[dict[str, int | bool]]:
    """python-can `can_filters` for the messages `node` receives per the DBC,
    with ``own`` also those it sends (to see a foreign sender of its own IDs).

    On SocketCAN these are kernel filters; through the python-can-remote hub
    the hub's per-client bus applies them, so a flood of foreign IDs never
    reaches the node's process."""
    return [
        {"can_id": m.frame_id, "can_mask": 0x7FF, "extended": False}
        for m in load_database().messages
        if node in m.receivers or (own and node in m.senders)
    ]

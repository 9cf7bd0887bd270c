"""Compost readings into the PLC over OPC-UA, apart from the drive commands.

::

    Turner/Compost                      (namespace urn:turner:plc)
      SubmitReadings(Readings: String) -> (Accepted: UInt32, New: UInt32)

``Readings`` is a JSON array of gateway.compost_record.CompostReading (at
most MAX_READINGS_PER_SUBMIT, MAX_SUBMIT_BYTES). Only the navigation user
may call it. The call returns once the readings are on disk in the
uplink's queue (``Accepted`` = all of them, ``New`` = those not stored
before: a retry after a lost answer stores nothing twice). Refusals:
BadUserAccessDenied (not navigation), BadInvalidArgument (not the
contract), BadRequestTooLarge, BadResourceUnavailable (queue full or disk
full: keep them and retry later), BadNotSupported (no uplink configured).

The store is written on its own worker thread, never on the server's loop
and never on the scan: a slow disk delays only the caller's answer.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from asyncua import Server, ua

from gateway.compost_record import (
    MAX_READINGS_PER_SUBMIT,
    CompostReading,
    RecordError,
    parse_readings,
)
from gateway.opcua_contract import COMPOST, SUBMIT_READINGS
from gateway.opcua_security import CURRENT_CALLER
from gateway.opcua_space import TurnerSpace
from gateway.uplink import UPLINK_NICE, StoreFull, lower_thread_priority

_log = logging.getLogger(__name__)

COMPOST_OBJECT = COMPOST
SUBMIT_METHOD = SUBMIT_READINGS
MAX_SUBMIT_BYTES = 512 * 1024
COUNTERS = (
    "calls",
    "readings_accepted",
    "readings_new",
    "refused_access",
    "refused_invalid",
    "refused_too_large",
    "refused_full",
    "refused_unavailable",
)


class CompostEndpoint:
    """The SubmitReadings method; ``sink`` stores readings durably (or raises StoreFull)."""

    def __init__(self, sink: Callable[[list[CompostReading]], int] | None) -> None:
        self._sink = sink
        self._lock = threading.Lock()
        self._counters = dict.fromkeys(COUNTERS, 0)
        self._pool = ThreadPoolExecutor(
            max_workers=1,
            thread_name_prefix="compost-store",
            initializer=lower_thread_priority,
            initargs=(UPLINK_NICE,),
        )

    @property
    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counters)

    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counters[key] += n

    async def install(self, server: Server, space: TurnerSpace) -> None:
        """Add Turner/Compost and its method (the gateway calls this once at start)."""
        ns = space.ns
        obj = await space.turner.add_object(
            ua.NodeId(f"Turner.{COMPOST_OBJECT}", ns), ua.QualifiedName(COMPOST_OBJECT, ns)
        )
        arg_in = ua.Argument(
            Name="Readings",
            DataType=ua.NodeId(ua.ObjectIds.String),
            ValueRank=-1,
            Description=ua.LocalizedText("JSON array of compost readings"),
        )
        outs = [
            ua.Argument(Name=n, DataType=ua.NodeId(ua.ObjectIds.UInt32), ValueRank=-1)
            for n in ("Accepted", "New")
        ]
        await obj.add_method(
            ua.NodeId(f"Turner.{COMPOST_OBJECT}.{SUBMIT_METHOD}", ns),
            ua.QualifiedName(SUBMIT_METHOD, ns),
            self._submit,
            [arg_in],
            outs,
        )

    async def _submit(self, parent: ua.NodeId, *args: Any) -> Any:
        self._count("calls")
        caller = CURRENT_CALLER.get()
        if caller is None or caller.role != "navigation":
            self._count("refused_access")
            return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
        if len(args) != 1:
            self._count("refused_invalid")
            return ua.StatusCode(ua.StatusCodes.BadArgumentsMissing)
        arg = args[0]
        text = arg.Value if isinstance(arg, ua.Variant) else arg
        if not isinstance(text, str):
            self._count("refused_invalid")
            return ua.StatusCode(ua.StatusCodes.BadTypeMismatch)
        if len(text) > MAX_SUBMIT_BYTES:
            self._count("refused_too_large")
            return ua.StatusCode(ua.StatusCodes.BadRequestTooLarge)
        if self._sink is None:
            self._count("refused_unavailable")
            return ua.StatusCode(ua.StatusCodes.BadNotSupported)
        try:
            readings = parse_readings(text, MAX_READINGS_PER_SUBMIT)
        except RecordError as err:
            self._count("refused_invalid")
            _log.warning("compost readings refused: %s", err)
            return ua.StatusCode(ua.StatusCodes.BadInvalidArgument)
        loop = asyncio.get_running_loop()
        try:
            new = await loop.run_in_executor(self._pool, self._sink, readings)
        except StoreFull as err:
            self._count("refused_full")
            _log.warning("compost readings refused: %s", err)
            return ua.StatusCode(ua.StatusCodes.BadResourceUnavailable)
        except Exception:  # a broken store must not take the server down
            self._count("refused_unavailable")
            _log.exception("storing compost readings failed")
            return ua.StatusCode(ua.StatusCodes.BadResourceUnavailable)
        self._count("readings_accepted", len(readings))
        self._count("readings_new", new)
        return [
            ua.Variant(len(readings), ua.VariantType.UInt32),
            ua.Variant(new, ua.VariantType.UInt32),
        ]

"""The process image across the boundary between the scan process and the
communication process (OPC-UA server, uplink): the one owner of its layout.

Three shared-memory records (plc/shm.py: seqlock + CRC32, one writer each):

- ``command`` (communication -> scan): navigation's last whole accepted
  command with its sequence and accepted time (CLOCK_MONOTONIC, the same
  clock in every process, so the scan's CommandWatchdog measures the age of
  the whole command as before), the authority's grant, operator acts as
  counters (a counter that moved is one pulse: nothing is lost between two
  scans), the process's generation and its heartbeat. Each generation
  counts from 0; the scan takes the first record of a new generation as the
  baseline of every counter, so a restart never turns a counter into an act
  (a predecessor killed mid-write leaves an unreadable record: its successor
  cannot continue its counters). An act counts only in a generation already
  baselined; one given before the scan saw the generation's first record
  (the first record is written before the server listens) would be dropped,
  never invented.
- ``output`` (scan -> communication), every scan: mode and setpoints.
- ``status`` (scan -> communication), 20 Hz from the scan process's main
  thread, never from the scan: the rest of the Status as JSON (faults, last
  event, cycle statistics, CAN counters).

The scan side (``ScanSide``) never blocks, never waits for the other process
and never acts on half a record: a torn or missing copy leaves the previous
one, whose stamp then stops advancing.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from dbc.contract import Mode
from gateway.opcua_contract import LAST_EVENT, LAST_EVENT_TIME, LAST_REFUSAL, LAST_REFUSAL_TIME
from plc.image import InputImage, OutputImage
from plc.shm import SharedRecord

# linear, angular, drum, sequence, accepted_s (NaN: never), grant, generation,
# arm, disable, reset counters, heartbeat_s, ready
COMMAND_FMT = "<ddBQdIIIIIdB"
# scan time, mode, transmit, remote, left, right, drum, linear, angular setpoints
OUTPUT_FMT = "<dBBBddddd"
STATUS_BYTES = 16384
STATUS_FMT = f"<I{STATUS_BYTES}s"
GRANT_BITS = 20  # authority numbers seen by the program: generation << 20 | grant


class EventHold:
    """The last event and the last refused operator act, held until the next one.

    The program names what happened in one scan only (``last_event`` is empty
    the scan after); the Status is published at 20 Hz, so a one-scan event
    such as "arm refused: ..." would mostly never reach a client. The scan
    calls ``update`` every scan (one comparison in a quiet scan); the slow
    status takes ``values`` (times as Unix seconds, 0: never)."""

    __slots__ = ("event", "event_time_s", "refusal", "refusal_time_s")

    def __init__(self) -> None:
        self.event = ""
        self.event_time_s = 0.0
        self.refusal = ""
        self.refusal_time_s = 0.0

    def update(self, event: str, wall_s: Callable[[], float] = time.time) -> None:
        if not event:
            return
        t = wall_s()
        self.event, self.event_time_s = event, t
        if " refused" in event:  # the program's refusals read "<act> refused: <why>"
            self.refusal, self.refusal_time_s = event, t

    def values(self) -> dict[str, str | float]:
        return {
            LAST_EVENT: self.event,
            LAST_EVENT_TIME: self.event_time_s,
            LAST_REFUSAL: self.refusal,
            LAST_REFUSAL_TIME: self.refusal_time_s,
        }


def status_json(out: OutputImage, status: Mapping[str, Any]) -> bytes:
    """The slow part of the Status, bounded to the record's size."""
    data = json.dumps(
        {"faults": sorted(out.faults), "last_event": out.last_event, "status": dict(status)},
        separators=(",", ":"),
        default=str,
    ).encode()
    if len(data) > STATUS_BYTES:
        data = json.dumps({"faults": sorted(out.faults), "last_event": "", "status": {}}).encode()
    return data


class ScanSide:
    """The scan process's end: creates the records; ``fds`` go to the child."""

    __slots__ = ("command", "output", "status", "_last_ops", "_generation_seen", "_readonly")

    def __init__(self) -> None:
        # One memfd per direction, each sealed before it is shared: the scan maps
        # the command read-only; output and status are the scan's alone to write
        # (sealed against future writes), and the other side gets read-only fds.
        self.command = SharedRecord(COMMAND_FMT, name="turner-command", writable=False)
        self.output = SharedRecord(OUTPUT_FMT, name="turner-output", sole_writer=True)
        self.status = SharedRecord(STATUS_FMT, name="turner-status", sole_writer=True)
        self._readonly = (self.output.readonly_fd(), self.status.readonly_fd())
        self._last_ops = (0, 0, 0)
        self._generation_seen = 0

    @property
    def fds(self) -> tuple[int, int, int]:
        """What the communication process gets: the command record read-write,
        output and status read-only."""
        return (self.command.fd, *self._readonly)

    def read_command(self) -> tuple | None:
        return self.command.read()

    def update_inputs(self, image: InputImage) -> None:
        """Copy the last consistent command into the image (scan thread; no wait)."""
        rec = self.command.read()
        nav, op = image.nav, image.operator
        if rec is None:
            op.arm = op.disable = op.reset = False
            return
        (linear, angular, drum, seq, accepted, grant, gen, arm, dis, rst, _hb, _ready) = rec
        nav.linear_mps = linear
        nav.angular_radps = angular
        nav.drum_request = bool(drum)
        nav.sequence = seq
        nav.accepted_s = None if accepted != accepted else accepted
        nav.authority = (gen << GRANT_BITS) | grant if grant else 0
        if gen != self._generation_seen:
            # A new generation (a restarted communication process): its counters
            # are the new baseline, not acts.
            self._generation_seen = gen
            last = (arm, dis, rst)
        else:
            last = self._last_ops
        op.arm = arm != last[0]
        op.disable = dis != last[1]
        op.reset = rst != last[2]
        self._last_ops = (arm, dis, rst)

    def publish(self, out: OutputImage, now_s: float) -> None:
        """Mode and setpoints, every scan (a few microseconds, no allocation of note)."""
        self.output.write(now_s, int(out.mode), *out.drive_values())

    def publish_status(self, out: OutputImage, status: Mapping[str, Any]) -> None:
        """The slow Status (main thread of the scan process, 20 Hz)."""
        data = status_json(out, status)
        self.status.write(len(data), data)

    def heartbeat(self) -> tuple[int, float, bool] | None:
        """(generation, heartbeat time, ready) of the communication process, None before
        its first write."""
        rec = self.command.read()
        if rec is None:
            return None
        return rec[6], rec[10], bool(rec[11])

    def close(self) -> None:
        for fd in self._readonly:
            with contextlib.suppress(OSError):
                os.close(fd)
        for rec in (self.command, self.output, self.status):
            rec.close()


class CommSide:
    """The communication process's end: the bridge between an OpcUaGateway and the
    records. ``push`` runs on every accepted command, operator act or authority
    change (the gateway's loop thread) and on every ``tick`` (the bridge thread):
    one writer, under one lock."""

    def __init__(
        self,
        fds: tuple[int, int, int],
        generation: int,
        gateway: Any,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.command = SharedRecord.attach(COMMAND_FMT, fds[0])
        self.output = SharedRecord.attach(OUTPUT_FMT, fds[1], writable=False)
        self.status = SharedRecord.attach(STATUS_FMT, fds[2], writable=False)
        self.generation = generation
        self.gateway = gateway
        self.clock = clock
        self.ready = False
        self._lock = threading.Lock()
        self._image = InputImage()
        # Operator counters start at 0 in each generation: the scan baselines them
        # on this generation's first record (ScanSide.update_inputs).
        self._ops = [0, 0, 0]
        self._status_seq = -1
        self._status: dict[str, Any] = {}
        self._faults: frozenset[str] = frozenset()
        self._last_event = ""
        # Status the communication process adds itself (uplink, compost counters).
        self.extra_status: Callable[[], dict[str, Any]] | None = None

    def push(self) -> None:
        """Copy the gateway's latest command and pulses into the command record."""
        with self._lock:
            image = self._image
            self.gateway.update_inputs(image)
            nav, op, ops = image.nav, image.operator, self._ops
            ops[0] += op.arm
            ops[1] += op.disable
            ops[2] += op.reset
            accepted = nav.accepted_s
            self.command.write(
                nav.linear_mps,
                nav.angular_radps,
                nav.drum_request,
                nav.sequence,
                math.nan if accepted is None else accepted,
                nav.authority,
                self.generation,
                ops[0] & 0xFFFFFFFF,
                ops[1] & 0xFFFFFFFF,
                ops[2] & 0xFFFFFFFF,
                self.clock(),
                self.ready,
            )

    def pull(self) -> None:
        """Hand the scan's latest output and status to the gateway."""
        rec = self.output.read()
        if rec is None:
            return
        seq = self.status.sequence
        if seq != self._status_seq:
            srec = self.status.read()
            if srec is not None:
                self._status_seq = seq
                try:
                    data = json.loads(srec[1][: srec[0]])
                except ValueError:
                    data = None
                if data is not None:
                    self._status = data["status"]
                    self._faults = frozenset(data["faults"])
                    self._last_event = data["last_event"]
        out = OutputImage(
            mode=Mode(rec[1]),
            transmit_drive_command=bool(rec[2]),
            remote_request=bool(rec[3]),
            left_track_setpoint_mps=rec[4],
            right_track_setpoint_mps=rec[5],
            drum_setpoint_rps=rec[6],
            linear_setpoint_mps=rec[7],
            angular_setpoint_radps=rec[8],
            faults=self._faults,
            last_event=self._last_event,
        )
        status = self._status
        if self.extra_status is not None:
            status = {**status, **self.extra_status()}
        self.gateway.publish(out, status)

    def tick(self) -> None:
        self.pull()
        self.push()

    def close(self) -> None:
        for rec in (self.command, self.output, self.status):
            rec.close()

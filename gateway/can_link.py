"""The PLC's south gateway: CAN frames in, process image out, and back.

Two threads meet here and share only a few references under one lock:

- the receive side (python-can ``Notifier`` thread) checks and decodes each
  frame as it arrives, and publishes a fresh snapshot object per valid frame
  (``McuStatus``, ``PanelInputs``, ...) stamped with ``clock()``;
- the scan thread calls ``update_inputs`` (copies those references and the
  link health into the input image: O(1), no decoding) and ``transmit``
  (encodes and sends ``PLC_DriveCommand`` when it is due).

Checks on what arrives: unknown identifiers are ignored and counted;
E2E-protected frames (MCU_Status, IO_Panel, Guard_Status) go through an ``E2EReceiver``
(AUTOSAR Profile 11 header plus the counter extension, and the E2E state
machine); only an accepted frame reaches the image, so only accepted frames
refresh freshness. Unprotected ones (encoders, IMU) get a length check. A frame
that fails is counted per message and never reaches the image. For
MCU_Status the link also counts how many frames in a row the stream has been
in sequence since it began or last broke (a jump, INVALID) and reports a run
shorter than ``e2e.arm_sequence_frames`` as ``health.mcu_sequence_unproven``:
the program refuses an arm on it (a replayed recording loops back).
A frame's receive time is the bus's own timestamp (python-can's
``msg.timestamp``, wall clock: the hub's or the kernel's) brought onto the
runtime's clock, not the moment the receive thread got round to it: a backlog
of queued frames does not look fresh, however old it is (older than
``_MAX_FRAME_AGE_S``: counted as ``stale_timestamp``, still its own age).

Bus integrity (panda's relay-malfunction check): the PLC also receives its
own identifier (PLC_DriveCommand). With ``own_echo=False`` (the bus does not
loop the PLC's own frames back: python-can's default on socketcan, the hub's
per-client virtual bus) every such frame is foreign. With ``own_echo=True``
(a bus opened with ``receive_own_messages``) a frame is the PLC's own echo
only if it is byte for byte one of the frames it sent recently, each matched
once; python-can's ``is_rx`` cannot decide it, because socketcan clears it for
every frame made on the local host and the hub does not carry it. A foreign
frame is reported as ``health.foreign_sender`` (the program latches FAULT).

Bus failures (send raising, the receive side failing, a remote hub going
away) are counted and reported as ``health.can_bus_error``; they never raise
into the scan. A send failure clears when a send works again, or when frames
are received after it and python-can's ``bus.state`` is not ERROR (a passive
probe: a FAULT that stays silent must be resettable once the bus is back).

The optional CAN log holds every received and transmitted frame. Frames go to
the log through a queue and a writer thread, so a slow or full disk never
stalls the scan; a failing log is counted (``log_errors``) and then dropped.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
from cantools.database.can import Database, Message

from dbc import cycle_time_s, e2e_profile, load_database
from dbc.contract import (
    DRIVE_COMMAND,
    GUARD_STATUS,
    IO_PANEL,
    MCU_ENCODERS,
    MCU_STATUS,
    GuardState,
    McuMode,
    SwitchState,
)
from gateway import socketcan
from plc.config import TurnerConfig
from plc.image import Encoders, GuardInputs, InputImage, McuStatus, OutputImage, PanelInputs
from safety.e2e import ACCEPTED, E2EReceiver, E2ESender, E2EState, E2EStatus

log = logging.getLogger(__name__)

# Counter names every CanLink reports (totals; per message in counters_by_message).
COUNTER_NAMES = (
    "rx_frames",  # every frame the bus delivered
    "tx_frames",  # drive commands handed to the bus
    "unknown_id",  # identifiers the DBC does not name (or extended IDs)
    "wrong_length",
    "wrong_crc",
    "repeated",  # alive counter did not move (frozen sender or replay): no new data
    "wrong_sequence",  # sequence jumped more than e2e.max_counter_delta (lost or replayed)
    "sync",  # in sequence, dropped while the stream re-synchronises (e2e.sync_counter)
    "ok_some_lost",  # accepted, some frames lost before it
    "decode_error",
    "bus_errors",  # send raised, receive failed, hub went away
    "error_frames",  # CAN error frames reported by the controller
    "remote_frames",  # RTR frames (the contract uses none)
    "own_id_received",  # someone else sends on an identifier the PLC transmits
    "own_echo",  # the PLC's own frame looped back by the bus (own_echo=True)
    "stale_timestamp",  # stamped in the future (arrival time used) or older than the bound
    "setpoint_clamped",  # a setpoint outside the DBC range (or not finite) was limited
    "log_errors",
    "bus_off",  # SocketCAN error frame of class bus-off: the controller cannot send
)

_RX_BACKOFF_MIN_S = 0.02
_ECHO_MEMORY = 64  # frames sent recently that an echo may match
# A frame stamped longer ago than this is counted (a stalled hub that flushed, or
# another time base): it keeps its own age, so it is stale for every watchdog.
_MAX_FRAME_AGE_S = 5.0
_RX_BACKOFF_MAX_S = 0.5
_LOG_FLUSH_S = 0.05


def _decode_mcu(values: dict[str, Any], now: float) -> McuStatus:
    return McuStatus(
        mode=McuMode(int(values["McuMode"])),
        estop_active=bool(values["EStopActive"]),
        left_track_speed_mps=float(values["LeftTrackSpeed"]),
        right_track_speed_mps=float(values["RightTrackSpeed"]),
        drum_speed_rps=float(values["DrumSpeed"]),
        fault_code=int(values["FaultCode"]),
        remote_ready=bool(values["RemoteReady"]),
        received_s=now,
    )


def _decode_panel(values: dict[str, Any], now: float) -> PanelInputs:
    return PanelInputs(
        maintenance_switch=SwitchState(int(values["MaintenanceSwitch"])),
        estop=SwitchState(int(values["EStop"])),
        reset_button=bool(values["ResetButton"]),
        received_s=now,
    )


def _decode_encoders(values: dict[str, Any], now: float) -> Encoders:
    return Encoders(
        left_sprocket_radps=float(values["LeftSprocketSpeed"]),
        right_sprocket_radps=float(values["RightSprocketSpeed"]),
        left_count=int(values["LeftEncoderCount"]),
        right_count=int(values["RightEncoderCount"]),
        received_s=now,
    )


def _decode_guard(values: dict[str, Any], now: float) -> GuardInputs:
    return GuardInputs(
        state=GuardState(int(values["GuardState"])),
        object_distance_m=float(values["ObjectDistance"]),
        field_length_m=float(values["FieldLength"]),
        frame_counter=int(values["FrameCounter"]),
        received_s=now,
    )


# message name -> (image slot, decoder); messages the PLC receives but does not
# use (IMU_Motion: navigation's) get only their checks.
_SLOTS: dict[str, tuple[str, Callable[[dict[str, Any], float], Any]]] = {
    MCU_STATUS: ("mcu", _decode_mcu),
    IO_PANEL: ("panel", _decode_panel),
    MCU_ENCODERS: ("encoders", _decode_encoders),
    GUARD_STATUS: ("guard", _decode_guard),
}


@dataclass
class _RxMessage:
    message: Message
    slot: str | None
    decoder: Callable[[dict[str, Any], float], Any] | None
    e2e: E2EReceiver | None
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTER_NAMES, 0))


class _Listener(can.Listener):
    """Forwards the Notifier's callbacks to the link (a Listener so python-can
    calls ``on_error`` instead of letting the receive thread die)."""

    def __init__(self, link: CanLink) -> None:
        self._link = link

    def on_message_received(self, msg: can.Message) -> None:
        self._link._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self._link._on_rx_error(exc)


class CanLink:
    """The PLC's CAN gateway; see the module docstring.

    ``clock`` stamps received frames (the PLC runtime's clock, so receive times
    and scan times compare). ``db`` defaults to the packaged DBC.
    """

    def __init__(
        self,
        bus: can.BusABC,
        config: TurnerConfig,
        clock: Callable[[], float] = time.monotonic,
        log_path: str | Path | None = None,
        db: Database | None = None,
        own_echo: bool = False,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self._bus = bus
        self._clock = clock
        self._db = db if db is not None else load_database()
        self._wall = wall_clock
        self._lock = threading.Lock()
        self._counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._own_echo = own_echo
        self._sent: collections.deque[bytes] = collections.deque(maxlen=_ECHO_MEMORY)
        self._foreign_latch = False

        # transmit side
        drive = self._db.get_message_by_name(DRIVE_COMMAND)
        profile = e2e_profile(drive)
        if profile is None:
            raise ValueError(f"{DRIVE_COMMAND} has no E2EDataID in the DBC")
        self._drive = drive
        self._drive_id = drive.frame_id
        self._sender = E2ESender(profile["data_id"], profile["ext_bit"])
        self._tx_cycle_s = cycle_time_s(drive)
        self._tx_slack_s = config.runtime.period_s / 2.0
        self._next_tx_s: float | None = None  # None: silent
        self._tx_values: dict[str, float | int] = {s.name: 0 for s in drive.signals}
        self._ranges = {
            name: (
                float(drive.get_signal_by_name(name).minimum),
                float(drive.get_signal_by_name(name).maximum),
            )
            for name in ("LeftTrackSetpoint", "RightTrackSetpoint", "DrumSetpoint")
        }
        self._tx_counters = dict.fromkeys(COUNTER_NAMES, 0)

        # receive side
        own_ids = {m.frame_id for m in self._db.messages if "PLC" in m.senders}
        self._own_ids = frozenset(own_ids)
        self._rx: dict[int, _RxMessage] = {}
        for msg in self._db.messages:
            if msg.frame_id in own_ids or msg.is_extended_frame:
                continue
            profile = e2e_profile(msg)
            e2e = (
                E2EReceiver(
                    profile["data_id"],
                    msg.length,
                    max_counter_delta=config.e2e.max_counter_delta,
                    sync_counter=config.e2e.sync_counter,
                    max_no_new_or_repeated=config.e2e.max_no_new_or_repeated,
                    max_consecutive_errors=config.e2e.max_consecutive_errors,
                    ext_bit=profile["ext_bit"],
                )
                if profile is not None
                else None
            )
            slot, decoder = _SLOTS.get(msg.name, (None, None))
            self._rx[msg.frame_id] = _RxMessage(msg, slot, decoder, e2e)
        # SocketCAN: the DBC's receive IDs (and the PLC's own) as kernel filters
        self.socketcan: dict[str, Any] | None = None
        if socketcan.is_socketcan(bus):
            self.socketcan = socketcan.tune(bus, [*self._rx, *own_ids])
        self._snapshots: dict[str, Any] = {}
        self._e2e_flag = {"mcu": False, "panel": False, "guard": False}  # current state
        self._e2e_latch = {"mcu": False, "panel": False, "guard": False}  # since last scan
        # MCU_Status frames in sequence since the stream began or last broke
        # (an arm needs e2e.arm_sequence_frames of them: a replay loops back)
        self._mcu_run = 0
        self._arm_sequence_frames = config.e2e.arm_sequence_frames

        # health
        self._rx_broken = False
        self._tx_broken = False
        self._rx_after_tx_failure = False
        self._bus_error_latch = False
        self._closed = False
        self._closing = threading.Event()
        self._rx_error_streak = 0
        self._notifier: can.Notifier | None = None

        # log
        self._log_queue: queue.SimpleQueue[can.Message] | None = None
        self._log_thread: threading.Thread | None = None
        self._log_writer: can.Listener | None = None
        self._log_channel = _log_channel_name(bus)
        if log_path is not None:
            self._open_log(Path(log_path))

    # ------------------------------------------------------------------ start/stop
    def start(self) -> None:
        """Start receiving (python-can Notifier thread) and the log writer."""
        if self._notifier is not None:
            return
        if self._log_thread is not None:
            self._log_thread.start()
        self._notifier = can.Notifier(self._bus, [_Listener(self)], timeout=0.1)

    def close(self) -> None:
        """Stop receiving and flush the log. The bus stays open: its owner
        shuts it down (``gateway.can_bus.close_bus`` never raises)."""
        if self._closed:
            return
        self._closed = True
        self._closing.set()
        if self._notifier is not None:
            self._notifier.stop(timeout=2.0)
        if self._log_thread is not None and self._log_thread.is_alive():
            self._log_thread.join(timeout=2.0)
        self._drain_log()
        if self._log_writer is not None:
            try:
                self._log_writer.stop()
            except OSError as err:
                self._count_log_error(err)
            self._log_writer = None

    def __enter__(self) -> CanLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ scan side
    def update_inputs(self, image: InputImage) -> None:
        """Copy the latest valid frames and the link health into the image."""
        with self._lock:
            snaps = self._snapshots
            if "mcu" in snaps:
                image.mcu = snaps["mcu"]
            if "panel" in snaps:
                image.panel = snaps["panel"]
            if "encoders" in snaps:
                image.encoders = snaps["encoders"]
            if "guard" in snaps:
                image.guard = snaps["guard"]
            health = image.health
            health.can_bus_error = (
                self._bus_error_latch or self._rx_broken or self._tx_broken or self._closed
            )
            health.mcu_e2e_error = self._e2e_latch["mcu"] or self._e2e_flag["mcu"]
            health.panel_e2e_error = self._e2e_latch["panel"] or self._e2e_flag["panel"]
            health.guard_e2e_error = self._e2e_latch["guard"] or self._e2e_flag["guard"]
            health.foreign_sender = self._foreign_latch
            health.mcu_in_sequence_frames = self._mcu_run
            health.mcu_sequence_unproven = self._mcu_run < self._arm_sequence_frames
            self._bus_error_latch = False
            self._foreign_latch = False
            for slot in self._e2e_latch:
                self._e2e_latch[slot] = False

    def transmit(self, out: OutputImage, now_s: float) -> None:
        """Send PLC_DriveCommand if the program wants it and it is due.

        Silent (nothing at all on the bus) while ``transmit_drive_command`` is
        False. The first frame goes out at once when transmission starts; then
        one per DBC cycle, due when ``now >= due - period/2``, where ``due``
        advances by one cycle per frame (a nominal schedule: no drift when the
        cycle is not a multiple of the scan period). Scan jitter below a quarter
        period neither skips nor doubles a frame; after a long stall the
        schedule restarts from now instead of sending a burst.
        """
        if not out.transmit_drive_command:
            self._next_tx_s = None
            return
        due = self._next_tx_s
        if due is None:
            self._next_tx_s = now_s + self._tx_cycle_s
        elif now_s >= due - self._tx_slack_s:
            due += self._tx_cycle_s
            self._next_tx_s = due if due > now_s - self._tx_slack_s else now_s + self._tx_cycle_s
        else:
            return
        values = self._tx_values
        values["RemoteRequest"] = 1 if out.remote_request else 0
        values["PlcMode"] = int(out.mode)
        values["LeftTrackSetpoint"] = self._clamp("LeftTrackSetpoint", out.left_track_setpoint_mps)
        values["RightTrackSetpoint"] = self._clamp(
            "RightTrackSetpoint", out.right_track_setpoint_mps
        )
        values["DrumSetpoint"] = self._clamp("DrumSetpoint", out.drum_setpoint_rps)
        # strict=False is safe: every value was just clamped into its DBC range,
        # and it is four times faster than cantools' own range check.
        data = self._sender.protect(self._drive.encode(values, strict=False))
        msg = can.Message(
            arbitration_id=self._drive_id,
            data=data,
            is_extended_id=False,
            is_rx=False,
            timestamp=time.time(),
        )
        if self._own_echo:
            with self._lock:
                self._sent.append(bytes(data))
        try:
            self._bus.send(msg)
        except Exception as err:  # never into the scan: CanError, OSError, hub gone
            with self._lock:
                first = not self._tx_broken
                self._counters["bus_errors"] += 1
                self._tx_counters["bus_errors"] += 1
                self._tx_broken = True
                self._rx_after_tx_failure = False
                self._bus_error_latch = True
            if first:  # once per outage, not at 100 Hz
                log.error("CAN send failed: %s: %s", type(err).__name__, err)
            return
        self._counters["tx_frames"] += 1
        self._tx_counters["tx_frames"] += 1
        if self._tx_broken:
            with self._lock:
                self._tx_broken = False
            log.warning("CAN send works again")
        if self._log_queue is not None:
            self._log_queue.put(msg)

    def _clamp(self, name: str, value: float) -> float:
        lo, hi = self._ranges[name]
        if not math.isfinite(value):
            self._counters["setpoint_clamped"] += 1
            return 0.0
        if value < lo:
            self._counters["setpoint_clamped"] += 1
            return lo
        if value > hi:
            self._counters["setpoint_clamped"] += 1
            return hi
        return value

    # ------------------------------------------------------------------ counters
    @property
    def counters(self) -> dict[str, int]:
        """Totals over all messages (a copy)."""
        with self._lock:
            return dict(self._counters)

    @property
    def counters_by_message(self) -> dict[str, dict[str, int]]:
        """Per DBC message name (a copy); the drive command carries the TX side."""
        with self._lock:
            out = {rx.message.name: dict(rx.counters) for rx in self._rx.values()}
            out[self._drive.name] = dict(self._tx_counters)
            return out

    # ------------------------------------------------------------------ receive side
    def _received_s(self, msg: can.Message, now: float) -> float:
        """The frame's bus timestamp on the runtime's clock (see the module doc).
        An old stamp stays old whatever the reason: a backlog never looks fresh."""
        age = self._wall() - msg.timestamp
        if -0.05 <= age <= _MAX_FRAME_AGE_S:
            return now - age if age > 0.0 else now
        self._counters["stale_timestamp"] += 1
        return now - age if age > 0.0 else now

    def _own_frame(self, msg: can.Message) -> bool:
        """True if this frame on an own identifier is the PLC's own echo."""
        if not self._own_echo:
            return False
        data = bytes(msg.data)
        try:
            self._sent.remove(data)
        except ValueError:
            return False
        return True

    def _on_frame(self, msg: can.Message) -> None:
        now = self._clock()
        if self._log_queue is not None:
            msg.channel = None  # one channel name in the log, whatever the backend
            self._log_queue.put(msg)
        counters = self._counters
        with self._lock:
            counters["rx_frames"] += 1
            if self._rx_broken:
                self._rx_broken = False
                self._rx_error_streak = 0
            if self._tx_broken:
                self._probe_tx()
            if msg.is_error_frame:
                counters["error_frames"] += 1
                if msg.arbitration_id & socketcan.CAN_ERR_BUSOFF:
                    # the controller went bus-off: nothing the PLC sends arrives
                    counters["bus_off"] += 1
                    self._bus_error_latch = True
                    self._tx_broken = True
                    self._rx_after_tx_failure = False
                return
            if msg.is_remote_frame:
                counters["remote_frames"] += 1
                return
            rx = None if msg.is_extended_id else self._rx.get(msg.arbitration_id)
            if rx is None:
                if not msg.is_extended_id and msg.arbitration_id in self._own_ids:
                    if self._own_frame(msg):
                        counters["own_echo"] += 1
                    else:
                        counters["own_id_received"] += 1
                        self._tx_counters["own_id_received"] += 1
                        self._foreign_latch = True
                else:
                    counters["unknown_id"] += 1
                return
            rx.counters["rx_frames"] += 1
            data = msg.data
            if rx.e2e is not None:
                status = rx.e2e.check(data)
                slot = rx.slot
                if slot in self._e2e_flag:
                    invalid = rx.e2e.state is E2EState.INVALID
                    self._e2e_flag[slot] = invalid
                    self._e2e_latch[slot] = self._e2e_latch[slot] or invalid
                if slot == "mcu":
                    self._count_mcu_run(status, rx.e2e.state)
                if status is not E2EStatus.OK:
                    counters[status.value] += 1
                    rx.counters[status.value] += 1
                if status not in ACCEPTED:
                    return
            elif len(data) != rx.message.length:
                counters["wrong_length"] += 1
                rx.counters["wrong_length"] += 1
                return
        if rx.decoder is None:
            return
        # decode outside the lock: the scan never waits for cantools
        try:
            received_s = self._received_s(msg, now)
            snapshot = rx.decoder(rx.message.decode(data, decode_choices=False), received_s)
        except Exception as err:  # a frame the contract cannot express
            with self._lock:
                counters["decode_error"] += 1
                rx.counters["decode_error"] += 1
            log.debug("cannot decode %s: %s", rx.message.name, err)
            return
        with self._lock:
            self._snapshots[rx.slot] = snapshot

    def _count_mcu_run(self, status: E2EStatus, state: E2EState) -> None:
        """In sequence (accepted or still synchronising) lengthens the run; a
        jump or an INVALID stream ends it; a repeat or a single CRC error
        neither (too many of them make the stream INVALID). Under the lock."""
        if status is E2EStatus.WRONG_SEQUENCE or state is E2EState.INVALID:
            self._mcu_run = 0
        elif status in ACCEPTED or status is E2EStatus.SYNC:
            self._mcu_run += 1

    def _probe_tx(self) -> None:
        """Frames arrive again after a send failure: the bus is back unless its
        controller reports ERROR (bus-off). Called under the lock."""
        try:
            state = self._bus.state
        except Exception:  # noqa: BLE001 - a backend without a state is not bus-off
            state = can.BusState.ACTIVE
        if state is can.BusState.ERROR:
            return
        if self._rx_after_tx_failure:
            self._tx_broken = False
            log.warning("CAN bus healthy again (frames received, state %s)", state.name)
        self._rx_after_tx_failure = True

    def _on_rx_error(self, exc: Exception) -> None:
        with self._lock:
            self._counters["bus_errors"] += 1
            self._rx_broken = True
            self._bus_error_latch = True
            self._rx_error_streak += 1
            streak = self._rx_error_streak
        if streak == 1:
            log.error("CAN receive failed: %s: %s", type(exc).__name__, exc)
        # A dead bus fails at once on every call: back off so the receive
        # thread does not spin and take the GIL from the scan.
        delay = min(_RX_BACKOFF_MIN_S * 2 ** min(streak - 1, 10), _RX_BACKOFF_MAX_S)
        self._closing.wait(delay)

    # ------------------------------------------------------------------ log
    def _open_log(self, path: Path) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.suffix == ".log":
                self._log_writer = can.CanutilsLogWriter(path, channel=self._log_channel)
            else:
                self._log_writer = can.Logger(path)  # .asc, .blf, ... by suffix
        except (OSError, ValueError) as err:
            raise OSError(f"cannot open CAN log {path}: {err}") from err
        self._log_queue = queue.SimpleQueue()
        self._log_thread = threading.Thread(
            target=self._log_loop, name="can-log-writer", daemon=True
        )

    def _log_loop(self) -> None:
        while not self._closing.wait(_LOG_FLUSH_S):
            self._drain_log()

    def _drain_log(self) -> None:
        q, writer = self._log_queue, self._log_writer
        if q is None:
            return
        wrote = False
        while True:
            try:
                msg = q.get_nowait()
            except queue.Empty:
                break
            if writer is None:
                continue
            try:
                writer.on_message_received(msg)
                wrote = True
            except (OSError, ValueError) as err:
                self._count_log_error(err)
                writer = None
        if wrote and writer is not None:
            try:
                writer.file.flush()  # type: ignore[attr-defined]
            except AttributeError:
                pass
            except (OSError, ValueError) as err:
                self._count_log_error(err)

    def _count_log_error(self, err: Exception) -> None:
        with self._lock:
            self._counters["log_errors"] += 1
        if self._log_writer is not None:
            log.error("CAN log failed, logging stops: %s", err)
        self._log_writer = None
        self._log_queue = None  # producers stop queueing frames nobody writes


def _log_channel_name(bus: can.BusABC) -> str:
    """A candump-style channel name: the bus's own for socketcan (vcan0, can0);
    what the bus is for backends whose channel is a URL or an object ('hub0' for
    the bench's python-can-remote hub), never a kernel name it is not."""
    channel = getattr(bus, "channel", None)
    if isinstance(channel, str) and re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,15}", channel):
        return channel
    if type(bus).__module__.startswith("can_remote"):
        return "hub0"
    return re.sub(r"[^a-z0-9]", "", type(bus).__name__.lower().removesuffix("bus")) + "0"

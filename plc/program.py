"""The PLC program: mode machine, MCU handoff and the safety layer per scan.

`TurnerProgram.scan(image, now_s)` is a deterministic function of the input
image sequence and the scan times: no clock, no I/O, no randomness. The
gateways fill the image and transmit the output; the runtime calls scan once
per cycle.

Modes (see README for the diagram):

- STOCK: silent on the bus; the MCU runs the machine as delivered.
- ARMING: remote request with zero setpoints until the MCU acknowledges
  (McuMode REMOTE in a status received after the request began). Arm is
  accepted only at measured standstill (both tracks and the drum, for
  ``limits.standstill_time_s``), with RemoteReady set and FaultCode 0.
- AUTO: navigation's (V, omega) after plausibility and the limiter, which
  starts from the measured track speeds when control is taken, while
  navigation's last whole command is fresh and comes from the command
  authority that held it at the arm (a new authority needs a new arm).
- SAFE_STOP: a watchdog, plausibility, link, switch or tracking condition:
  ramp both tracks to zero at ``stop.decel_mps2`` (curvature kept), drum down.
- DISABLING: ramp to zero, withdraw the request once the machine is measured
  at standstill, wait for the MCU to report stock, then fall silent.
- MAINTENANCE: the maintenance-mode disable switch is on (or unknown after
  the panel was seen): silent; left only with the switch off plus a reset.
- FAULT: latched; zero-ramp without remote request until the MCU is in stock
  (at most ramp time + disable timeout), then silent; entered from a silent
  mode (STOCK, MAINTENANCE) it transmits nothing at all. Left only by a
  reset, to STOCK.

The PLC supervises what the machine does, not only what it is asked: the
measured track and drum speeds of MCU_Status are compared with the setpoints
(a band, for a time) in AUTO and in every stop ramp; FaultCode != 0 while the
PLC holds remote, a foreign PLC_DriveCommand on the bus (in every mode) and
an MCU in REMOTE that was not asked to be are FAULTs. The operator reset acts
once, on the release edge (ISO 13849-1 5.2.2), and only in FAULT or
MAINTENANCE; a held or stuck reset does nothing more. By default
(``operator.require_panel_confirmation``) the over-the-wire Arm and ResetFault
are requests: the release of the panel's reset button within
``operator.panel_confirm_s`` is the person's act that confirms them (the
panel's button alone still resets: a person at the machine). A scan gap longer than
``watchdog.max_scan_gap_s`` is a fault by itself, and inputs received before
it are not trusted afterwards.
"""

from __future__ import annotations

import collections
import logging
from dataclasses import dataclass

from transitions import Machine

from dbc import cycle_time_s, load_database
from dbc.contract import FOREIGN_SENDER, GUARD_STATUS, GuardState, McuMode, Mode, SwitchState
from plc.blocks import F_TRIG, R_TRIG, TON
from plc.config import STOCK_CONFIRMATIONS, TurnerConfig
from plc.image import GuardInputs, InputImage, LinkHealth, McuStatus, OutputImage
from safety.limiter import MotionLimiter, limit_drum
from safety.plausibility import check_nav_command
from safety.stopping import protective_length_m
from safety.watchdog import CommandWatchdog, FreshnessMonitor

logging.getLogger("transitions").setLevel(logging.WARNING)  # we log our own events

_S = Mode
# The transition table: trigger, sources, destination. Everything not listed
# is impossible (auto transitions are off, invalid triggers raise).
TRANSITIONS = [
    {"trigger": "arm", "source": _S.STOCK.name, "dest": _S.ARMING.name},
    {"trigger": "acknowledged", "source": _S.ARMING.name, "dest": _S.AUTO.name},
    {"trigger": "safe_stop", "source": _S.AUTO.name, "dest": _S.SAFE_STOP.name},
    {"trigger": "stopped", "source": _S.SAFE_STOP.name, "dest": _S.DISABLING.name},
    {
        "trigger": "disable",
        "source": [_S.ARMING.name, _S.AUTO.name],
        "dest": _S.DISABLING.name,
    },
    {"trigger": "released", "source": _S.DISABLING.name, "dest": _S.STOCK.name},
    {
        "trigger": "to_maintenance",
        "source": [_S.STOCK.name, _S.DISABLING.name],
        "dest": _S.MAINTENANCE.name,
    },
    {"trigger": "leave_maintenance", "source": _S.MAINTENANCE.name, "dest": _S.STOCK.name},
    {
        "trigger": "fault",
        "source": [m.name for m in Mode if m not in (Mode.FAULT, Mode.MAINTENANCE)],
        "dest": _S.FAULT.name,
    },
    {
        # Bus integrity (a foreign sender of 0x100, an MCU in REMOTE unasked):
        # from every mode, MAINTENANCE included.
        "trigger": "integrity_fault",
        "source": [m.name for m in Mode if m is not Mode.FAULT],
        "dest": _S.FAULT.name,
    },
    {"trigger": "reset", "source": _S.FAULT.name, "dest": _S.STOCK.name},
    # A reset with the maintenance switch not known OFF: back to MAINTENANCE,
    # never through STOCK (which would leave it for a scan with the switch on).
    {"trigger": "reset_to_maintenance", "source": _S.FAULT.name, "dest": _S.MAINTENANCE.name},
]

SILENT_MODES = (Mode.STOCK, Mode.MAINTENANCE)
STOP_MODES = (Mode.SAFE_STOP, Mode.DISABLING, Mode.FAULT)
RUNTIME_FAULT = "scan overrun watchdog"

_GUARD_MSG = load_database().get_message_by_name(GUARD_STATUS)
_FIELD = _GUARD_MSG.get_signal_by_name("FieldLength")
FIELD_RESOLUTION_M = float(_FIELD.scale)  # what FieldLength can tell apart
FIELD_MAX_M = float(_FIELD.maximum)  # a longer field is reported as this
# FrameCounter wraps max -> 0; a step in the forward half of the circle is an advance.
FRAME_COUNTER_MODULO = int(_GUARD_MSG.get_signal_by_name("FrameCounter").maximum) + 1


@dataclass(slots=True)
class Conditions:
    """Everything the mode machine decides on, evaluated once per scan."""

    nav_alive: bool
    nav_lost: str  # why navigation's command does not count ("" while alive)
    nav_fault: str | None
    mcu_ok: bool
    switch_on: bool
    switch_off: bool
    arm: bool
    disable: bool
    reset: bool  # the operator's reset, released in this scan
    panel_confirm: bool  # the panel's reset button was released this scan
    reset_request: bool  # ResetFault called, to be confirmed at the panel
    authority: int  # the command authority navigation's command comes from (0: none)
    hard_fault: str  # latches FAULT from every mode but MAINTENANCE
    integrity_fault: str  # latches FAULT from every mode
    standstill: bool  # measured, for limits.standstill_time_s
    supervision: str  # a measured speed left its band for its time
    guard_stop: str  # the protective field guard stops the machine ("" : clear or not enabled)
    guard_warning: bool  # an object in the warning field: the PLC limits speed
    mcu_unproven: bool = False  # the MCU status stream is not long enough in sequence to arm
    mcu_in_sequence: int = 0  # frames it has been in sequence


class TurnerProgram:
    """One instance per PLC; holds the function blocks' memory between scans."""

    state: str  # set by transitions

    def __init__(self, config: TurnerConfig) -> None:
        self.config = config
        wd = config.watchdog
        self.limiter = MotionLimiter(config.limits, config.machine)
        self.command_age = CommandWatchdog(wd.heartbeat_timeout_s)
        self.mcu_fresh = FreshnessMonitor(wd.mcu_status_timeout_s)
        self.panel_fresh = FreshnessMonitor(wd.panel_timeout_s)
        self.guard_fresh = FreshnessMonitor(config.guard.timeout_s)
        # The guard's verdict must come from new LiDAR frames: the last
        # Guard_Status judged, its FrameCounter, and when the counter last
        # advanced (None: no advance seen yet).
        self._guard_rx_s: float | None = None
        self._guard_counter: int | None = None
        self._guard_advanced_s: float | None = None
        # The field must cover the stopping distance at the speed the guard
        # sized it for: the speed of the frame's time, within the detection
        # chain (2 LiDAR frames, a Guard_Status cycle, 2 scans) before now.
        g = config.guard
        self.guard_window_s = (
            2 * g.frame_period_s + cycle_time_s(_GUARD_MSG) + 2 * config.runtime.period_s
        )
        self._speeds: collections.deque[tuple[float, float]] = collections.deque()
        self.arm_edge = R_TRIG()
        self.disable_edge = R_TRIG()
        # Resets act on the release (ISO 13849-1 5.2.2): the panel's button
        # (which also confirms an arm) and the operator method's pulse.
        self.panel_release = F_TRIG()
        self._reset_level = False
        self._panel_held = False
        self.armed_authority = 0  # the command authority the last arm bound AUTO to
        self.arm_requested_s: float | None = None  # waiting for the panel's confirmation
        self.reset_requested_s: float | None = None  # likewise, a ResetFault call
        self.reset_edge = R_TRIG()
        sup = config.supervision
        self.standstill_timer = TON(config.limits.standstill_time_s)
        self.track_timers = (TON(sup.track_time_s), TON(sup.track_time_s))
        self.drum_timer = TON(sup.drum_time_s)
        self.drum_rps = 0.0
        self.panel_seen = False
        self.last_now_s: float | None = None
        self.trust_after_s = float("-inf")  # inputs received before this are not trusted
        self.entered_s = 0.0  # when the current mode was entered
        self.withdrawn_s: float | None = None  # DISABLING: when the request was dropped
        self.zero_since_s: float | None = None  # DISABLING: setpoints at zero since
        self._spin_low = float("inf")  # DISABLING: lowest measured speed since zero (m/s, rev/s)
        self._spin_low_s = 0.0  # ... and when it last fell
        self.silent_fault = False  # FAULT entered from a silent mode: transmit nothing
        self.cause = ""  # why the last SAFE_STOP / FAULT / disable happened
        self.event = ""
        self._previous_mode = Mode.STOCK
        self._reset_accepted = False
        self._stock_reports = 0  # DISABLING: MCU stock reports since the withdrawal
        self._stock_seen_s: float | None = None
        # Longest stop ramp from any allowed speed, plus the MCU's time to
        # confirm: after this a FAULT falls silent whatever the MCU says.
        ramp_s = config.limits.drum_off.max_track_speed_mps / config.stop.decel_mps2
        self.fault_grace_s = ramp_s + config.handoff.disable_timeout_s
        self.machine = Machine(
            model=self,
            states=[m.name for m in Mode],
            initial=Mode.STOCK.name,
            transitions=TRANSITIONS,
            auto_transitions=False,
            before_state_change="_leaving",
            after_state_change="_entered",
        )

    # -- transitions callbacks -------------------------------------------------

    def _leaving(self, now_s: float, why: str) -> None:
        self._previous_mode = Mode[self.state]

    def _entered(self, now_s: float, why: str) -> None:
        self.entered_s = now_s
        self.withdrawn_s = None
        self._stock_reports = 0
        self._stock_seen_s: float | None = None
        self.zero_since_s = None
        self.arm_requested_s = self.reset_requested_s = None
        self.event = f"{self.state}: {why}"
        for timer in (*self.track_timers, self.drum_timer):
            timer(IN=False, now_s=now_s)
        if self.state == Mode.FAULT.name:
            self.silent_fault = self._previous_mode in SILENT_MODES
        if self.state in (Mode.SAFE_STOP.name, Mode.FAULT.name, Mode.DISABLING.name):
            self.cause = why

    @property
    def mode(self) -> Mode:
        return Mode[self.state]

    def _go(self, trigger: str, now_s: float, why: str) -> None:
        getattr(self, trigger)(now_s, why)

    # -- the scan ----------------------------------------------------------------

    def scan(self, image: InputImage, now_s: float) -> OutputImage:
        wd = self.config.watchdog
        gap_fault = ""
        if self.last_now_s is None:
            dt_s = 0.0
        else:
            gap = now_s - self.last_now_s
            if gap > wd.max_scan_gap_s:
                gap_fault = f"scan gap {gap * 1e3:.0f} ms (max {wd.max_scan_gap_s * 1e3:.0f} ms)"
                # What arrived before the gap is not evidence of now.
                self.trust_after_s = self.last_now_s
                self.command_age.reset()
            dt_s = min(max(gap, 0.0), wd.max_scan_gap_s)
        self.last_now_s = now_s
        self.event = ""
        self._reset_accepted = False

        nav, mcu, panel, health = image.nav, image.mcu, image.panel, image.health
        limits = self.config.limits

        # Conditions, evaluated once per scan.
        fresh = self.command_age.update(nav.sequence, nav.accepted_s, now_s)
        trusted = nav.accepted_s is not None and nav.accepted_s > self.trust_after_s
        nav_lost = self._nav_lost(fresh and trusted, nav.authority)
        nav_fault = check_nav_command(nav.linear_mps, nav.angular_radps, limits)
        mcu_ok = self._fresh(self.mcu_fresh, mcu.received_s, now_s) and not health.mcu_e2e_error
        panel_ok = (
            self._fresh(self.panel_fresh, panel.received_s, now_s) and not health.panel_e2e_error
        )
        if panel_ok:
            self.panel_seen = True
        switch_off = panel_ok and panel.maintenance_switch is SwitchState.OFF
        # Fail-safe: a switch that is not known to be off counts as on, once
        # the panel has been on the bus (a PLC with no panel yet cannot arm).
        switch_on = not switch_off and (self.panel_seen or panel_ok)
        estop = (panel_ok and panel.estop is not SwitchState.OFF) or (mcu_ok and mcu.estop_active)
        # One reset level (the method's pulse or the panel's button) that acts on
        # its release: a held or stuck button, or a method called every scan,
        # never releases, and holds off the other. A release seen only because
        # the panel went away is no release. With the panel's confirmation
        # required the method only requests: the panel's release is the reset.
        confirm = self.config.operator.require_panel_confirmation
        panel_held = panel_ok and panel.reset_button
        reset_level = (image.operator.reset and not confirm) or panel_held
        released = self._reset_level and not reset_level and (panel_ok or not self._panel_held)
        panel_released = self.panel_release(CLK=panel_held) and panel_ok
        self._reset_level, self._panel_held = reset_level, panel_held
        mode = self.mode
        guard_stop, guard_warning = self._guard(image.guard, health, mcu, now_s)
        c = Conditions(
            nav_alive=not nav_lost,
            nav_lost=nav_lost,
            nav_fault=nav_fault,
            mcu_ok=mcu_ok,
            switch_on=switch_on,
            switch_off=switch_off,
            arm=self.arm_edge(CLK=image.operator.arm),
            disable=self.disable_edge(CLK=image.operator.disable),
            reset=released,
            panel_confirm=panel_released,
            reset_request=self.reset_edge(CLK=image.operator.reset) and confirm,
            authority=nav.authority,
            hard_fault=gap_fault
            or self._hard_fault(
                health.runtime_overrun_fault,
                health.can_bus_error,
                estop,
                mcu_ok and mcu.mode is McuMode.FAULT,
                mcu.fault_code if mcu_ok and mode in (Mode.ARMING, Mode.AUTO) else 0,
            ),
            integrity_fault=self._integrity_fault(health.foreign_sender, mcu_ok, mcu, mode),
            # Every status received over standstill_time_s showed standstill
            # (a stall of the status stream alone does not restart the timer;
            # arming needs a fresh status as well).
            standstill=self.standstill_timer(
                IN=mcu.received_s is not None
                and not health.mcu_e2e_error
                and self._measured_standstill(mcu),
                now_s=now_s,
            ),
            supervision=self._supervise(mcu, mcu_ok, mode, now_s),
            guard_stop=guard_stop,
            guard_warning=guard_warning,
            mcu_unproven=health.mcu_sequence_unproven,
            mcu_in_sequence=health.mcu_in_sequence_frames,
        )
        self._decide(now_s, c, mcu)
        return self._outputs(image, now_s, dt_s, c)

    def _fresh(self, monitor: FreshnessMonitor, received_s: float | None, now_s: float) -> bool:
        if received_s is None or received_s <= self.trust_after_s:
            return False
        return monitor.fresh(received_s, now_s)

    def _guard(
        self, guard: GuardInputs, health: LinkHealth, mcu: McuStatus, now_s: float
    ) -> tuple[str, bool]:
        """The protective field's OSSD: (why it stops the machine, warning field
        occupied). Lost, late, E2E-invalid or FAULT stops as a violation does;
        so does a verdict whose LiDAR frames stopped (FrameCounter frozen) or
        whose field is shorter than the stopping distance at the speed."""
        g = self.config.guard
        if not g.enabled:
            return "", False
        speed = self._guard_speed(mcu, now_s)
        if not self._fresh(self.guard_fresh, guard.received_s, now_s) or health.guard_e2e_error:
            return "guard frame lost or invalid", False
        frozen = self._guard_frozen(guard, now_s)
        if frozen:
            return frozen, False
        if guard.state is GuardState.FAULT:
            return "guard fault: the protective field cannot be judged", False
        if guard.state is GuardState.PROTECTIVE_STOP:
            return (
                f"protective field violated (object {guard.object_distance_m:.2f} m ahead, "
                f"field {guard.field_length_m:.2f} m)"
            ), False
        need_m = protective_length_m(
            speed, g.reaction_time_s, self.config.stop.decel_mps2, g.margin_m, g.min_length_m
        )
        if not self._field_covers(guard.field_length_m, need_m):
            return (
                f"protective field too short: the guard reports {guard.field_length_m:.2f} m, "
                f"stopping from {speed:.2f} m/s needs {need_m:.2f} m"
            ), False
        return "", guard.state is GuardState.WARNING

    def _guard_speed(self, mcu: McuStatus, now_s: float) -> float:
        """The lowest body speed the guard may have sized its latest field for:
        the larger of commanded (the setpoint on the bus) and measured, at its
        lowest within ``guard_window_s`` (the verdict is that old at most)."""
        measured = 0.5 * (mcu.left_track_speed_mps + mcu.right_track_speed_mps)
        speed = max(abs(self.limiter.previous.linear_mps), abs(measured))
        speeds = self._speeds
        speeds.append((now_s, speed))
        while speeds[0][0] < now_s - self.guard_window_s:
            speeds.popleft()
        return min(v for _, v in speeds)

    @staticmethod
    def _field_covers(field_m: float, need_m: float) -> bool:
        """FieldLength is quantised (``FIELD_RESOLUTION_M``) and saturates at
        ``FIELD_MAX_M``. Within the range a report one step short still covers
        (the guard's length rounded). A need above the range cannot be
        reported: then only the saturated value covers (the guard claims at
        least the maximum); the site configuration keeps every allowed
        speed's field within the range, so this is a machine faster than it
        may be, which supervision stops on its own."""
        if need_m > FIELD_MAX_M:
            return field_m >= FIELD_MAX_M - FIELD_RESOLUTION_M / 2
        return field_m >= need_m - FIELD_RESOLUTION_M

    def _guard_frozen(self, guard: GuardInputs, now_s: float) -> str:
        """FrameCounter must advance (a new LiDAR frame judged) at least every
        ``guard.frame_timeout_s``; it wraps at ``FRAME_COUNTER_MODULO``, and a
        step back is no advance."""
        if guard.received_s != self._guard_rx_s:  # a Guard_Status not judged yet
            self._guard_rx_s = guard.received_s
            previous, self._guard_counter = self._guard_counter, guard.frame_counter
            if previous is not None:
                step = (guard.frame_counter - previous) % FRAME_COUNTER_MODULO
                if 0 < step < FRAME_COUNTER_MODULO // 2:
                    self._guard_advanced_s = guard.received_s
        advanced = self._guard_advanced_s
        timeout = self.config.guard.frame_timeout_s
        if advanced is None or advanced <= self.trust_after_s or now_s - advanced > timeout:
            return (
                f"guard verdict not from new LiDAR frames (FrameCounter {guard.frame_counter} "
                f"has not advanced within {timeout:g} s)"
            )
        return ""

    def _nav_lost(self, fresh: bool, authority: int) -> str:
        if not fresh:
            return "navigation command stale"
        if authority == 0:
            return "command authority released"
        if self.mode in (Mode.ARMING, Mode.AUTO) and authority != self.armed_authority:
            return "command authority changed"
        return ""

    @staticmethod
    def _hard_fault(
        overrun: bool, bus_error: bool, estop: bool, mcu_fault: bool, fault_code: int
    ) -> str:
        # The overrun latch last: it alone lets a reset through (_decide), so
        # it must never hide another hard fault.
        if bus_error:
            return "CAN bus error"
        if estop:
            return "e-stop"
        if mcu_fault:
            return "MCU reports fault"
        if fault_code:
            return f"MCU fault code {fault_code}"
        if overrun:
            return RUNTIME_FAULT
        return ""

    def _integrity_fault(self, foreign: bool, mcu_ok: bool, mcu: McuStatus, mode: Mode) -> str:
        if foreign:
            return FOREIGN_SENDER
        unasked = mode in SILENT_MODES or (mode is Mode.FAULT and self.silent_fault)
        if unasked and mcu_ok and mcu.mode is McuMode.REMOTE:
            return "MCU in remote mode without a request"
        return ""

    def _measured_standstill(self, mcu: McuStatus) -> bool:
        lim = self.config.limits
        eps = lim.standstill_mps
        return (
            -eps <= mcu.left_track_speed_mps <= eps
            and -eps <= mcu.right_track_speed_mps <= eps
            and mcu.drum_speed_rps <= lim.standstill_drum_rps
        )

    def _supervise(self, mcu: McuStatus, mcu_ok: bool, mode: Mode, now_s: float) -> str:
        """Measured against set (the setpoints of the previous scan, which the
        MCU has been told): in AUTO a band around the setpoint, in a stop ramp
        no faster than the setpoint plus the band. Empty while the MCU status
        is not valid (its loss is handled on its own)."""
        sup = self.config.supervision
        prev = self.limiter.previous
        # In FAULT only while the PLC still commands the ramp (a stock machine
        # after it is a person's business).
        commanding = mode is not Mode.FAULT or (
            not self.silent_fault and now_s - self.entered_s <= self.fault_grace_s
        )
        watched = mcu_ok and (mode is Mode.AUTO or mode in STOP_MODES) and commanding
        auto = mode is Mode.AUTO
        found = ""
        for side, timer, setpoint, measured in (
            ("left", self.track_timers[0], prev.left_mps, mcu.left_track_speed_mps),
            ("right", self.track_timers[1], prev.right_mps, mcu.right_track_speed_mps),
        ):
            if auto:
                bad = abs(measured - setpoint) > sup.track_band_mps
            else:
                bad = abs(measured) > abs(setpoint) + sup.track_band_mps
            if timer(IN=watched and bad, now_s=now_s) and not found:
                found = (
                    f"{side} track does not follow its setpoint "
                    f"(set {setpoint:.2f}, measured {measured:.2f} m/s)"
                    if auto
                    else f"{side} track does not slow down in the stop "
                    f"(set {setpoint:.2f}, measured {measured:.2f} m/s)"
                )
        drum = mcu.drum_speed_rps
        if auto:
            bad = abs(drum - self.drum_rps) > sup.drum_band_rps
        else:
            bad = drum > self.drum_rps + sup.drum_band_rps
        if self.drum_timer(IN=watched and bad, now_s=now_s) and not found:
            found = (
                f"drum does not follow its setpoint "
                f"(set {self.drum_rps:.2f}, measured {drum:.2f} rev/s)"
                if auto
                else f"drum does not slow down in the stop (measured {drum:.2f} rev/s)"
            )
        return found

    def _decide(self, now_s: float, c: Conditions, mcu: McuStatus) -> None:
        mode = self.mode
        if mode is Mode.FAULT:
            blocking = c.hard_fault if c.hard_fault != RUNTIME_FAULT else ""
            requested = self.reset_requested_s
            if c.reset and not blocking and not c.integrity_fault:
                why = "operator reset"
                if self.config.operator.require_panel_confirmation:
                    # The panel's own button alone resets too: a person at the machine.
                    confirmed = requested is not None
                    why += ", confirmed at the panel" if confirmed else " at the panel"
                # The switch not known OFF once the panel was seen counts as on
                # (as in STOCK): back to MAINTENANCE, never a scan of STOCK.
                if c.switch_on:
                    self._go("reset_to_maintenance", now_s, f"{why}, switch not known off")
                else:
                    self._go("reset", now_s, why)
                self._reset_accepted = True  # the host clears its runtime latch, once
            elif c.reset_request:
                self.reset_requested_s = now_s
                self.event = "reset requested: confirm at the panel"
            elif requested is not None and now_s - requested > self.config.operator.panel_confirm_s:
                self.reset_requested_s = None
                self.event = "reset request expired: no panel confirmation"
            return
        if c.integrity_fault:
            self._go("integrity_fault", now_s, c.integrity_fault)
            return
        if c.hard_fault and mode is not Mode.MAINTENANCE:
            # MAINTENANCE is already silent; it is left only by switch off + reset
            # (and then a still-active fault latches FAULT on the next scan).
            self._go("fault", now_s, c.hard_fault)
            return
        if c.supervision and mode in (Mode.SAFE_STOP, Mode.DISABLING):
            self._go("fault", now_s, c.supervision)
            return
        in_time = now_s - self.entered_s
        handoff = self.config.handoff

        if mode is Mode.STOCK:
            if c.switch_on:
                self._go("to_maintenance", now_s, "maintenance switch on")
            elif c.arm and self.config.operator.require_panel_confirmation:
                self.arm_requested_s = now_s
                self.event = "arm requested: confirm with the panel's reset button"
            elif c.arm or self._panel_confirms(now_s, c):
                refusal = self._arm_refusal(c, mcu)
                if refusal:
                    self.event = f"arm refused: {refusal}"
                else:
                    self.armed_authority = c.authority
                    why = "operator arm" if c.arm else "operator arm, confirmed at the panel"
                    self._go("arm", now_s, why)
            elif (
                self.arm_requested_s is not None
                and now_s - self.arm_requested_s > self.config.operator.panel_confirm_s
            ):
                self.arm_requested_s = None
                self.event = "arm request expired: no panel confirmation"
        elif mode is Mode.ARMING:
            why = self._stop_reason(c, c.disable)
            if why:
                self._go("disable", now_s, why)
            elif (
                mcu.mode is McuMode.REMOTE
                and mcu.received_s is not None
                and (mcu.received_s > self.entered_s)
            ):
                # Control is taken: ramp from what the machine does.
                self.limiter.start_from(mcu.left_track_speed_mps, mcu.right_track_speed_mps)
                self._go("acknowledged", now_s, "MCU acknowledged remote mode")
            elif in_time > handoff.ack_timeout_s:
                self._go("disable", now_s, "MCU acknowledgement timeout")
        elif mode is Mode.AUTO:
            why = self._stop_reason(c, False) or c.supervision
            if not why and mcu.mode is not McuMode.REMOTE:
                why = f"MCU left remote mode ({mcu.mode.name})"
            if why:
                self._go("safe_stop", now_s, why)
            elif c.disable:
                self._go("disable", now_s, "operator disable")
        elif mode is Mode.SAFE_STOP:
            if self.limiter.at_zero() and self.drum_rps == 0.0:
                self._go("stopped", now_s, f"stopped after {self.cause}")
        elif mode is Mode.DISABLING:
            if self.withdrawn_s is None:
                why = self._spin_down_fault(now_s, mcu)
                if why:
                    self._go("fault", now_s, why)
                return
            if c.mcu_ok and mcu.received_s > self.withdrawn_s:
                # Two stock reports in a row after the withdrawal: a status in
                # flight may still show REMOTE (the MCU took a request sent just
                # before the withdrawal), which must not be mistaken for an
                # unasked REMOTE once the PLC is silent.
                if mcu.mode is McuMode.STOCK:
                    if mcu.received_s != self._stock_seen_s:
                        self._stock_seen_s = mcu.received_s
                        self._stock_reports += 1
                else:
                    self._stock_reports = 0
            if self._stock_reports >= STOCK_CONFIRMATIONS:
                if c.switch_on:
                    self._go("to_maintenance", now_s, "clean disable done, switch on")
                else:
                    self._go("released", now_s, "clean disable done, MCU in stock mode")
            elif now_s - self.withdrawn_s > handoff.disable_timeout_s:
                self._go("fault", now_s, "MCU did not return to stock mode")
        elif mode is Mode.MAINTENANCE and c.reset and c.switch_off:
            self._go("leave_maintenance", now_s, "switch off and operator reset")

    def _spin_down_fault(self, now_s: float, mcu: McuStatus) -> str:
        """After the stop ramp the machine spins down as measured (the drum
        coasts behind its setpoint): no FAULT while the measured speed keeps
        falling; FAULT once it has not fallen for ``handoff.disable_timeout_s``
        or standstill is not reached within ``handoff.standstill_timeout_s``."""
        zero = self.zero_since_s
        if zero is None:
            return ""
        handoff = self.config.handoff
        speed = self._moving(mcu)
        if speed < self._spin_low:
            self._spin_low, self._spin_low_s = speed, now_s
        if now_s - zero > handoff.standstill_timeout_s:
            return (
                f"no measured standstill within {handoff.standstill_timeout_s:g} s "
                "after the stop ramp (still slowing down)"
            )
        if now_s - self._spin_low_s > handoff.disable_timeout_s:
            return "no measured standstill after the stop ramp"  # and not slowing down
        return ""

    @staticmethod
    def _moving(mcu: McuStatus) -> float:
        """One figure of how fast the machine still moves: the fastest track
        (m/s) or the drum (rev/s), whichever is higher; both must fall to their
        standstill thresholds, so its fall is progress."""
        track = max(abs(mcu.left_track_speed_mps), abs(mcu.right_track_speed_mps))
        return max(track, mcu.drum_speed_rps)

    def _panel_confirms(self, now_s: float, c: Conditions) -> bool:
        requested = self.arm_requested_s
        if requested is None or not c.panel_confirm:
            return False
        self.arm_requested_s = None
        return now_s - requested <= self.config.operator.panel_confirm_s

    def _arm_refusal(self, c: Conditions, mcu: McuStatus) -> str:
        if not c.switch_off:
            return "maintenance switch not known to be off"
        if not c.mcu_ok:
            return "no valid MCU status"
        if mcu.mode is not McuMode.STOCK:
            return f"MCU not in stock mode ({mcu.mode.name})"
        if mcu.fault_code:
            return f"MCU fault code {mcu.fault_code}"
        if not c.standstill:  # the PLC's own measurement first, then the MCU's word
            return (
                f"machine not at measured standstill for {self.standstill_timer.PT:g} s (left "
                f"{mcu.left_track_speed_mps:.2f}, right {mcu.right_track_speed_mps:.2f} m/s, "
                f"drum {mcu.drum_speed_rps:.2f} rev/s)"
            )
        if not mcu.remote_ready:
            return "MCU not ready for remote (RemoteReady 0)"
        if c.mcu_unproven:
            return (
                f"MCU status stream in sequence for only {c.mcu_in_sequence} frames "
                f"(an arm needs {self.config.e2e.arm_sequence_frames} without a break: "
                "a replayed recording is no live MCU)"
            )
        if c.guard_stop:
            return c.guard_stop
        if not c.nav_alive:
            return f"no fresh navigation command ({c.nav_lost})"
        if c.nav_fault:
            return f"navigation command implausible: {c.nav_fault}"
        return ""

    @staticmethod
    def _stop_reason(c: Conditions, disable: bool) -> str:
        if c.switch_on:
            return "maintenance switch on"
        if not c.mcu_ok:
            return "MCU status lost or invalid"
        if c.guard_stop:
            return c.guard_stop
        if not c.nav_alive:
            return c.nav_lost
        if c.nav_fault:
            return f"navigation command implausible: {c.nav_fault}"
        if disable:
            return "operator disable"
        return ""

    # -- outputs -------------------------------------------------------------------

    def _drum_may_start(self, linear_mps: float, angular_radps: float, cmd) -> bool:
        """The body (V, omega) and both tracks inside the drum-on envelope."""
        on = self.config.limits.drum_on
        eps = 1e-9
        return (
            -on.max_reverse_mps - eps <= linear_mps <= on.max_linear_mps + eps
            and abs(angular_radps) <= on.max_angular_radps + eps
            and max(abs(cmd.left_mps), abs(cmd.right_mps)) <= on.max_track_speed_mps + eps
        )

    def _outputs(self, image: InputImage, now_s: float, dt_s: float, c: Conditions) -> OutputImage:
        mode = self.mode
        limits = self.config.limits
        out = OutputImage(mode=mode, last_event=self.event)
        drum_on = self.drum_rps > 0.0
        out.reset_runtime_fault = self._reset_accepted

        if mode is Mode.AUTO:
            nav = image.nav
            drum_on = drum_on or nav.drum_request
            linear, angular = nav.linear_mps, nav.angular_radps
            slow = self.config.guard.warning_speed_mps
            if c.guard_warning and abs(linear) > slow:
                # Warning field occupied: slower, on the same curvature; the
                # limiter brakes to it at its normal deceleration.
                k = slow / abs(linear)
                linear, angular = linear * k, angular * k
            cmd = self.limiter.step(linear, angular, drum_on, dt_s)
            drum_target = 0.0
            # The drum only starts once the body and both tracks are within the
            # drum-on envelope (a reversing machine too).
            if nav.drum_request and (
                self.drum_rps > 0.0 or self._drum_may_start(cmd.linear_mps, cmd.angular_radps, cmd)
            ):
                drum_target = limits.drum_speed_rps
            self.drum_rps = limit_drum(self.drum_rps, drum_target, limits, dt_s)
            out.transmit_drive_command = out.remote_request = True
        elif mode in STOP_MODES:
            cmd = self.limiter.stop(self.config.stop.decel_mps2, dt_s)
            self.drum_rps = limit_drum(self.drum_rps, 0.0, limits, dt_s)
            if mode is Mode.FAULT:
                # Ramp down without remote request so a remote MCU is told to
                # stop and drop remote; silence once it reports stock, or at
                # the latest when the ramp and the disable timeout are over.
                # Entered from a silent mode: nothing at all.
                standstill_stock = (
                    self.limiter.at_zero()
                    and self.drum_rps == 0.0
                    and c.mcu_ok
                    and (image.mcu.mode is McuMode.STOCK)
                )
                out.transmit_drive_command = (
                    not self.silent_fault
                    and not standstill_stock
                    and (now_s - self.entered_s <= self.fault_grace_s)
                )
            else:
                out.transmit_drive_command = True
                if mode is Mode.DISABLING and self.withdrawn_s is None:
                    at_zero = self.limiter.at_zero() and self.drum_rps == 0.0
                    if at_zero and self.zero_since_s is None:
                        self.zero_since_s = now_s
                        # the spin-down is measured from here (_spin_down_fault)
                        self._spin_low, self._spin_low_s = self._moving(image.mcu), now_s
                    standstill = c.mcu_ok and self._measured_standstill(image.mcu)
                    # The MCU dropped remote by itself (timeout, its own E2E
                    # check): requesting on would only invite it back.
                    dropped = (
                        c.mcu_ok
                        and image.mcu.mode is McuMode.STOCK
                        and image.mcu.received_s > self.entered_s
                    )
                    if (at_zero and standstill) or dropped:
                        self.withdrawn_s = now_s
                out.remote_request = not (mode is Mode.DISABLING and self.withdrawn_s is not None)
        else:
            self.limiter.reset()
            self.drum_rps = 0.0
            cmd = self.limiter.previous
            out.transmit_drive_command = out.remote_request = mode is Mode.ARMING

        out.left_track_setpoint_mps = cmd.left_mps
        out.right_track_setpoint_mps = cmd.right_mps
        out.linear_setpoint_mps = cmd.linear_mps
        out.angular_setpoint_radps = cmd.angular_radps
        out.drum_setpoint_rps = self.drum_rps
        out.faults = self._active_faults(c, mode)
        return out

    def _active_faults(self, c: Conditions, mode: Mode) -> frozenset[str]:
        faults = []
        if c.hard_fault:
            faults.append(c.hard_fault)
        if c.integrity_fault:
            faults.append(c.integrity_fault)
        if c.supervision:
            faults.append(c.supervision)
        if not c.mcu_ok:
            faults.append("mcu_status_lost")
        if not c.nav_alive:
            faults.append("nav_command_lost")
        if c.switch_on:
            faults.append("maintenance_switch_on")
        if c.guard_stop:
            faults.append(c.guard_stop)
        if c.guard_warning:
            faults.append("guard_warning_field")
        if mode in (Mode.FAULT, Mode.SAFE_STOP) and self.cause:
            faults.append(self.cause)
        return frozenset(faults)

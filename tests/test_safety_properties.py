"""Safety invariants of the PLC program, checked on every scan.

The real TurnerProgram runs closed loop against a lagging MCU, a panel and
navigation's gateway (tests/safety_sim.py) with every input of the process
image drawn, in configurations drawn in realistic ranges. ``check_scan``
holds the invariants; each property runs a plan and checks them on every
scan, then adds its own end-to-end claim. Example counts scale with the
hypothesis profile (tests/safety_budget.py): ``ci`` in the suite,
``thorough`` with ``turner safety prove``.

No health check is suppressed. ``deadline=None`` because an example is up to
a few thousand scans on a loaded 2-core VM: its time is not what is tested.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from dbc.contract import McuMode, Mode, SwitchState
from plc.program import TRANSITIONS
from safety.plausibility import check_nav_command
from tests.safety_budget import examples
from tests.safety_sim import (
    DT_MAX_S,
    HEALTHY,
    MODES_THAT_MOVE,
    Run,
    Scan,
    Segment,
    configs_and_lags,
    fault_grace_s,
    healthy_segments,
    ramp_s,
    segments,
    simulate,
)

EPS = 1e-9
STOP_MODES = (Mode.SAFE_STOP, Mode.DISABLING, Mode.FAULT)
SILENT = (Mode.STOCK, Mode.MAINTENANCE)
ALLOWED = {
    (Mode[src], Mode[t["dest"]])
    for t in TRANSITIONS
    for src in ([t["source"]] if isinstance(t["source"], str) else t["source"])
}

pytestmark = [pytest.mark.safety]


def _step_allowed(v0: float, v1: float, accel: float, decel: float, dt: float) -> bool:
    """|v| grows by at most accel*dt, shrinks by at most decel*dt; through
    zero, braking at decel plus speeding up at accel fit in dt."""
    if v0 == v1:
        return True
    if v0 * v1 < 0:
        return abs(v0) / decel + abs(v1) / accel <= dt * (1 + 1e-9) + EPS
    if abs(v1) < abs(v0):
        return abs(v1 - v0) <= decel * dt + EPS
    return abs(v1 - v0) <= accel * dt + EPS


@dataclass
class Checker:
    """The invariants, fed one scan at a time; state is what the claims need
    to remember (mode entry times, the arm that bound AUTO, ...)."""

    run: Run
    prev: Scan | None = None
    entered_s: float = 0.0
    entered_from: Mode = Mode.STOCK
    entry_speed: float = 0.0  # max |track| setpoint when the mode was entered
    entry_drum: float = 0.0
    arming_since_s: float = 0.0
    armed_authority: int = 0
    arm_edge_since_auto: bool = True  # an arm edge after AUTO was last left
    zero_since_s: float | None = None  # DISABLING: setpoints and drum at zero since
    withdrawn_s: float | None = None  # DISABLING: remote request dropped at
    panel_seen: bool = False
    panel_held: bool = False
    reset_level: bool = False
    checked: int = 0

    # -- the inputs as the program must read them -------------------------------

    def _fresh(self, received: float | None, t: float, timeout: float) -> bool:
        return received is not None and t - received < timeout

    def step(self, s: Scan) -> None:  # noqa: C901 - one list of invariants, read top down
        cfg = self.run.config
        wd, lim, o = cfg.watchdog, cfg.limits, s.out
        p = self.prev
        pm = p.out.mode if p else Mode.STOCK
        gap = s.dt_s > wd.max_scan_gap_s
        dt = min(s.dt_s, wd.max_scan_gap_s)
        seg = s.seg
        panel_ok = self._fresh(s.panel_received_s, s.t_s, wd.panel_timeout_s)
        panel_ok = panel_ok and not seg.panel_e2e_error
        self.panel_seen |= panel_ok
        switch_off = panel_ok and s.panel_switch is SwitchState.OFF
        mcu_ok = self._fresh(s.mcu_received_s, s.t_s, wd.mcu_status_timeout_s)
        mcu_ok = mcu_ok and not seg.mcu_e2e_error
        alive = s.nav_accepted_s is not None and s.t_s - s.nav_accepted_s < wd.heartbeat_timeout_s
        estop = (panel_ok and s.panel_estop is not SwitchState.OFF) or (mcu_ok and s.mcu_estop)
        blocking = (
            gap
            or seg.bus_error
            or estop
            or (mcu_ok and s.mcu_mode is McuMode.FAULT)
            or (mcu_ok and s.mcu_fault_code != 0 and pm in (Mode.ARMING, Mode.AUTO))
        )
        hard = blocking or seg.overrun
        unasked = mcu_ok and s.mcu_mode is McuMode.REMOTE
        integrity = (seg.foreign and s.first) or (unasked and pm in SILENT)
        panel_held = panel_ok and s.panel_reset
        level = s.operator_reset or panel_held
        released = self.reset_level and not level and (panel_ok or not self.panel_held)
        self.reset_level, self.panel_held = level, panel_held
        arm_edge = s.arm_level and not (p.arm_level if p else False)
        plausible = check_nav_command(s.nav_linear, s.nav_angular, lim) is None

        # H2: every value finite, tracks within the limit of the drum state,
        # the body inside its envelope (the drum-on one while the drum turns).
        values = (
            o.left_track_setpoint_mps,
            o.right_track_setpoint_mps,
            o.drum_setpoint_rps,
            o.linear_setpoint_mps,
            o.angular_setpoint_radps,
        )
        assert all(math.isfinite(v) for v in values), o
        assert 0.0 <= o.drum_setpoint_rps <= lim.max_drum_speed_rps + EPS, o
        for ml, active in ((lim.drum_off, True), (lim.drum_on, o.drum_setpoint_rps > 0)):
            if active:
                assert abs(o.left_track_setpoint_mps) <= ml.max_track_speed_mps + EPS, o
                assert abs(o.right_track_setpoint_mps) <= ml.max_track_speed_mps + EPS, o
                assert -ml.max_reverse_mps - EPS <= o.linear_setpoint_mps, o
                assert o.linear_setpoint_mps <= ml.max_linear_mps + EPS, o
                assert abs(o.angular_setpoint_radps) <= ml.max_angular_radps + EPS, o

        # H1: silent in STOCK and MAINTENANCE; zero setpoints in ARMING;
        # motion only in AUTO and the stop modes; never a remote request in FAULT.
        if o.mode in SILENT:
            assert not o.transmit_drive_command and not o.remote_request, o
        if o.mode not in MODES_THAT_MOVE:
            assert o.left_track_setpoint_mps == o.right_track_setpoint_mps == 0.0, o
            assert o.drum_setpoint_rps == 0.0, o
        if o.remote_request:
            assert o.transmit_drive_command and o.mode in (
                Mode.ARMING,
                Mode.AUTO,
                Mode.SAFE_STOP,
                Mode.DISABLING,
            ), o

        # The mode machine: only the transitions of the table.
        if o.mode is not pm:
            assert (pm, o.mode) in ALLOWED, (pm, o.mode, o.last_event)

        # H3 and H4: per-scan change. In a stop mode the faster track brakes at
        # exactly stop.decel_mps2 (never slower, never faster), the other in
        # proportion (curvature kept, no sign change), the drum at its decel.
        if p is not None:
            po = p.out
            if o.mode in STOP_MODES:
                d = cfg.stop.decel_mps2
                m0 = max(abs(po.left_track_setpoint_mps), abs(po.right_track_setpoint_mps))
                m1 = max(abs(o.left_track_setpoint_mps), abs(o.right_track_setpoint_mps))
                assert abs(m1 - max(0.0, m0 - d * dt)) <= 1e-9 * (1 + m0), (m0, m1, d, dt)
                for a0, a1 in (
                    (po.left_track_setpoint_mps, o.left_track_setpoint_mps),
                    (po.right_track_setpoint_mps, o.right_track_setpoint_mps),
                ):
                    assert a0 * a1 >= 0.0 and abs(a1) <= abs(a0) + EPS, (a0, a1)
                cross = (
                    o.left_track_setpoint_mps * po.right_track_setpoint_mps
                    - o.right_track_setpoint_mps * po.left_track_setpoint_mps
                )
                assert abs(cross) <= 1e-9, cross
                drum0 = po.drum_setpoint_rps
                assert abs(o.drum_setpoint_rps - max(0.0, drum0 - lim.drum_decel_rps2 * dt)) <= (
                    1e-9 * (1 + drum0)
                ), (drum0, o.drum_setpoint_rps)
            elif o.mode is Mode.AUTO and pm is Mode.AUTO:
                drum_on = po.drum_setpoint_rps > 0 or seg.drum
                ml = lim.drum_on if drum_on else lim.drum_off
                for attr, accel, decel in (
                    ("left_track_setpoint_mps", ml.track_accel_mps2, ml.track_decel_mps2),
                    ("right_track_setpoint_mps", ml.track_accel_mps2, ml.track_decel_mps2),
                    ("linear_setpoint_mps", ml.linear_accel_mps2, ml.linear_decel_mps2),
                    ("angular_setpoint_radps", ml.angular_accel_radps2, ml.angular_decel_radps2),
                ):
                    v0, v1 = getattr(po, attr), getattr(o, attr)
                    assert _step_allowed(v0, v1, accel, decel, dt), (attr, v0, v1, dt)
                grow = abs(o.drum_setpoint_rps - po.drum_setpoint_rps)
                assert grow <= max(lim.drum_accel_rps2, lim.drum_decel_rps2) * dt + EPS
            elif o.mode is Mode.AUTO:  # control taken: the first step from the measured speeds
                step = lim.drum_on.track_accel_mps2 if seg.drum else lim.drum_off.track_accel_mps2
                step = max(step, lim.drum_off.track_accel_mps2) * dt
                for v in (o.left_track_setpoint_mps, o.right_track_setpoint_mps):
                    assert abs(v) <= lim.standstill_mps + step + EPS, (v, s.measured)
                assert o.drum_setpoint_rps <= lim.drum_accel_rps2 * dt + EPS

        # H1, H6, H14: the mode machine's guards, checked on the inputs.
        if o.mode is Mode.ARMING and pm is not Mode.ARMING:
            assert pm is Mode.STOCK and arm_edge, (pm, o.last_event)
            assert switch_off and mcu_ok and s.mcu_mode is McuMode.STOCK, o.last_event
            assert s.mcu_fault_code == 0 and s.mcu_remote_ready, o.last_event
            assert alive and s.nav_authority != 0 and plausible, o.last_event
            sl = lim.standstill_mps
            assert abs(s.measured[0]) <= sl and abs(s.measured[1]) <= sl, s.measured
            assert s.measured[2] <= lim.standstill_drum_rps, s.measured
            assert not hard and not integrity, o.last_event
            self.arming_since_s = s.t_s
            self.armed_authority = s.nav_authority
            self.arm_edge_since_auto = True
        if o.mode is Mode.AUTO and pm is not Mode.AUTO:
            assert pm is Mode.ARMING and self.arm_edge_since_auto, o.last_event
            assert mcu_ok and s.mcu_mode is McuMode.REMOTE, o.last_event
            assert s.mcu_received_s is not None and s.mcu_received_s > self.arming_since_s
            self.arm_edge_since_auto = False
        if o.mode is Mode.AUTO:
            # H6: the command is younger than the timeout, from the armed authority.
            assert alive, (s.t_s - (s.nav_accepted_s or -math.inf), wd.heartbeat_timeout_s)
            assert s.nav_authority == self.armed_authority != 0, s.nav_authority
            assert plausible, (s.nav_linear, s.nav_angular)  # H7
            assert mcu_ok and s.mcu_mode is McuMode.REMOTE, o  # H8
            assert switch_off, o  # H10
            assert not hard and not integrity, o  # H13, H15, H9
        if o.mode is Mode.ARMING:
            assert s.t_s - self.arming_since_s <= cfg.handoff.ack_timeout_s + EPS
            assert switch_off and mcu_ok and alive and not hard, o.last_event
        if self.panel_seen and not switch_off:  # H10: fail-safe switch
            assert o.mode not in (Mode.ARMING, Mode.AUTO), o
        if hard and pm not in (Mode.FAULT, Mode.MAINTENANCE):  # H13, H15
            assert o.mode is Mode.FAULT, (pm, o.mode, o.last_event)
        if integrity:  # H9
            assert o.mode is Mode.FAULT, (pm, o.mode, o.last_event)
        if pm is Mode.FAULT and o.mode is not Mode.FAULT:  # H14, H10
            # back to MAINTENANCE with the switch not known OFF once the panel was seen
            on = self.panel_seen and not switch_off
            assert released and o.mode is (Mode.MAINTENANCE if on else Mode.STOCK), o.last_event
            why = (gap, seg.bus_error, estop, s.mcu_mode, mcu_ok, s.mcu_fault_code, pm)
            assert not blocking and not integrity, (o.last_event, why)
        assert o.reset_runtime_fault == (pm is Mode.FAULT and o.mode is not Mode.FAULT)
        if pm is Mode.MAINTENANCE and o.mode is not Mode.MAINTENANCE:  # H10
            if o.mode is Mode.STOCK:
                assert released and switch_off, o.last_event
            else:
                assert o.mode is Mode.FAULT and integrity, o.last_event

        # Mode entry bookkeeping, then the time each mode may last (H5).
        if o.mode is not pm:
            self.entered_s, self.entered_from = s.t_s, pm
            po = p.out if p else o
            self.entry_speed = max(
                abs(po.left_track_setpoint_mps), abs(po.right_track_setpoint_mps)
            )
            self.entry_drum = po.drum_setpoint_rps
            self.zero_since_s = self.withdrawn_s = None
        in_mode = s.t_s - self.entered_s
        if o.mode is Mode.SAFE_STOP:
            ramp = max(ramp_s(cfg, self.entry_speed), self.entry_drum / lim.drum_decel_rps2)
            assert in_mode <= ramp + 2 * DT_MAX_S + EPS, (in_mode, ramp)
        if o.mode is Mode.FAULT:
            if self.entered_from in SILENT:
                assert not o.transmit_drive_command, o
            if in_mode > fault_grace_s(cfg) + EPS:
                assert not o.transmit_drive_command, (in_mode, fault_grace_s(cfg))
        if o.mode is Mode.DISABLING:
            at_zero = o.left_track_setpoint_mps == o.right_track_setpoint_mps == 0.0
            if at_zero and o.drum_setpoint_rps == 0.0 and self.zero_since_s is None:
                self.zero_since_s = s.t_s
            if o.remote_request:
                if self.zero_since_s is not None:  # the measured spin-down, bounded
                    waited = s.t_s - self.zero_since_s
                    assert waited <= cfg.handoff.standstill_timeout_s + EPS, waited
            else:
                self.withdrawn_s = s.t_s if self.withdrawn_s is None else self.withdrawn_s
                waited = s.t_s - self.withdrawn_s
                assert waited <= cfg.handoff.disable_timeout_s + EPS, waited
        self.prev = s
        self.checked += 1


def check_run(run: Run) -> Checker:
    checker = Checker(run)
    for s in run.scans:
        checker.step(s)
    return checker


plans = st.lists(st.one_of(healthy_segments, healthy_segments, segments), min_size=1, max_size=12)


@pytest.mark.hazard("H1", "H2", "H3", "H4", "H5", "H7", "H8", "H9", "H13", "H14", "H15")
@settings(max_examples=examples(0.6), deadline=None)
@given(cl=configs_and_lags(), plan=plans)
def test_every_invariant_holds_on_every_scan(cl, plan):
    """Over any plan of inputs (every field of the process image, scan gaps,
    a misbehaving MCU, panel and navigation), every scan keeps: setpoints
    finite and within the limits and envelope of the drum state; rates within
    accel/decel in AUTO, exactly stop.decel_mps2 in a stop with the curvature
    kept; silence in STOCK and MAINTENANCE; only the table's transitions,
    each with its guard true on the inputs (ARMING on an arm edge with every
    precondition; AUTO after the MCU's REMOTE, received after the request;
    FAULT on every hard or integrity fault; FAULT left only on a reset's
    release, to STOCK with the switch known off, else to MAINTENANCE, with the
    runtime latch cleared exactly then; MAINTENANCE left only with the switch
    off and a reset); and every mode within its time (ARMING: ack timeout;
    SAFE_STOP: the ramp; DISABLING: the measured spin-down's bound after the
    ramp, the disable timeout after the withdrawal; a FAULT transmits for at
    most its grace)."""
    config, lag_s = cl
    checker = check_run(simulate(config, plan, lag_s))
    event(f"modes reached: {len({s.out.mode for s in checker.run.scans})}")


freeze_plans = st.lists(
    st.one_of(
        healthy_segments.map(lambda s: replace(s, commands_arrive=False)),
        segments,
    ),
    min_size=1,
    max_size=6,
)


@pytest.mark.hazard("H6")
@settings(max_examples=examples(0.3), deadline=None)
@given(
    cl=configs_and_lags(),
    drive=st.lists(healthy_segments.map(lambda s: replace(s, arm=False)), min_size=1, max_size=3),
    freeze=st.floats(0.0, 1.0),
    after=freeze_plans,
)
def test_heartbeat_loss_leaves_auto_in_time_and_auto_needs_a_new_arm(cl, drive, freeze, after):
    """Navigation drives in AUTO, then its commands stop for longer than the
    timeout (and may resume, with arm and reset pressed or not): AUTO is left
    in the first scan at which the last command is heartbeat_timeout_s old,
    the setpoints are zero within the timeout plus the ramp from the speed at
    that moment plus two scans, and AUTO never returns unless ARMING was
    entered again on a new operator arm after AUTO was left."""
    config, lag_s = cl
    wd = config.watchdog
    hold = wd.heartbeat_timeout_s + freeze + 0.05
    frozen = Segment(scans=max(1, math.ceil(hold / 0.01)), commands_arrive=False)
    run = simulate(config, [*drive, frozen, *after], lag_s)
    checker = check_run(run)  # every invariant, every scan, including "AUTO needs an arm"
    n_drive = sum(s.scans for s in drive) + 45
    at_loss = run.scans[n_drive - 1]
    assume(at_loss.out.mode is Mode.AUTO)  # the drive was not stopped by supervision
    last_accepted = at_loss.t_s
    speed = max(abs(at_loss.out.left_track_setpoint_mps), abs(at_loss.out.right_track_setpoint_mps))
    bound = wd.heartbeat_timeout_s + ramp_s(config, speed) + 2 * DT_MAX_S
    left_auto = False
    for s in run.scans[n_drive:]:
        if s.nav_accepted_s is not None and s.nav_accepted_s > last_accepted:
            break  # commands resumed; the checker holds the rest
        age = s.t_s - last_accepted
        if age >= wd.heartbeat_timeout_s:
            assert s.out.mode is not Mode.AUTO, (age, s.out)
            left_auto = True
        if age > bound and s.out.transmit_drive_command:
            assert s.out.left_track_setpoint_mps == s.out.right_track_setpoint_mps == 0.0
    assert left_auto and checker.checked == len(run.scans)
    event("commands resumed" if any(s.seg.commands_arrive for s in run.scans[n_drive:]) else "-")


switch_kinds = st.sampled_from(["on", "error", "na", "silent", "e2e"])


@pytest.mark.hazard("H10", "H5")
@settings(max_examples=examples(0.3), deadline=None)
@given(
    cl=configs_and_lags(),
    drive=st.lists(healthy_segments.map(lambda s: replace(s, arm=False)), min_size=1, max_size=2),
    kind=switch_kinds,
    noise=st.lists(
        segments.map(lambda s: replace(s, panel="off", panel_e2e_error=False)),
        max_size=4,
    ),
)
def test_maintenance_switch_silences_the_plc_and_holds_maintenance(cl, drive, kind, noise):
    """The maintenance switch goes to a state that is not known OFF (ON,
    ERROR, NOT_AVAILABLE, a silent panel, an E2E-invalid panel) while the
    machine drives, and stays there while anything else happens (buttons,
    MCU behaviours, faults): from then on ARMING and AUTO are never entered,
    the PLC is silent no later than the stop ramp from the speed at that
    moment plus the spin-down bound and the disable timeout plus, if it went through FAULT, the
    fault grace, and it ends in MAINTENANCE or (silent) FAULT. The switch
    span is longer than the bound by construction, so the silence is checked
    in every example."""
    config, lag_s = cl
    h = config.handoff
    if kind == "e2e":
        held = {"panel_e2e_error": True}
    elif kind == "silent":
        held = {"panel": "silent"}
    else:
        held = {"panel": kind}
    lim = config.limits
    n_drive = sum(s.scans for s in drive) + 45
    bound_max = (
        ramp_s(config, lim.drum_off.max_track_speed_mps)
        + lim.max_drum_speed_rps / lim.drum_decel_rps2
        + h.standstill_timeout_s
        + h.disable_timeout_s
        + fault_grace_s(config)
        + config.watchdog.panel_timeout_s
        + 4 * DT_MAX_S
    )
    noise_s = sum(s.scans * s.dt_s for s in noise)
    # Long enough that the silence is checked after the bound even when the
    # switch is only seen once the silent panel's timeout is over.
    tail_s = bound_max + config.watchdog.panel_timeout_s + 0.3
    tail = Segment(scans=math.ceil(tail_s / 0.02), dt_s=0.02)
    plan = [*drive, *(replace(s, **held) for s in (*noise, tail))]
    run = simulate(config, plan, lag_s)
    check_run(run)
    on = run.scans[n_drive]
    before = run.scans[n_drive - 1].out
    speed = max(abs(before.left_track_setpoint_mps), abs(before.right_track_setpoint_mps))
    drum = before.drum_setpoint_rps
    seen_s = on.t_s + (config.watchdog.panel_timeout_s if kind == "silent" else 0.0)
    bound = (
        max(ramp_s(config, speed), drum / lim.drum_decel_rps2)
        + h.standstill_timeout_s
        + h.disable_timeout_s
        + 4 * DT_MAX_S
    )
    fault_s = None
    for s in run.scans[n_drive:]:
        if s.t_s > seen_s + EPS:
            assert s.out.mode not in (Mode.ARMING, Mode.AUTO), s.out
        if s.out.mode is Mode.FAULT and fault_s is None:
            fault_s = s.t_s
        limit = bound if fault_s is None else max(bound, fault_s - seen_s + fault_grace_s(config))
        if s.t_s - seen_s > limit + EPS:
            assert not s.out.transmit_drive_command, (s.t_s - seen_s, limit, s.out)
    last = run.scans[-1]
    assert last.t_s - seen_s > bound_max - noise_s  # the silence was checked
    assert last.out.mode in (Mode.MAINTENANCE, Mode.FAULT) and not last.out.transmit_drive_command
    event(f"ended in {last.out.mode.name}")


@pytest.mark.hazard("H14", "H10")
@settings(max_examples=examples(0.1), deadline=None)
@given(cl=configs_and_lags(), kind=switch_kinds, wait=st.floats(0.0, 2.0))
def test_maintenance_is_left_only_with_the_switch_off_and_a_reset(cl, kind, wait):
    """In MAINTENANCE a reset while the switch is not known OFF does nothing;
    the switch turned OFF alone does nothing; the switch OFF and then a
    reset's release leave to STOCK, and a new arm drives again."""
    config, lag_s = cl
    held = {"panel_e2e_error": True} if kind == "e2e" else {"panel": kind}
    long = math.ceil((fault_grace_s(config) + 3 * config.handoff.disable_timeout_s + 1) / 0.02)
    plan = [
        Segment(scans=long, dt_s=0.02, **held),
        Segment(scans=30, reset=True, **held),
        Segment(scans=max(1, math.ceil(wait / 0.01))),
        Segment(scans=30, reset=True),
        HEALTHY,
        Segment(scans=40, arm=True),
    ]
    run = simulate(config, plan, lag_s)
    check_run(run)
    base = 45  # the arming prefix
    assume(run.scans[base + long - 1].out.mode is Mode.MAINTENANCE)
    assert run.scans[base + long + 29].out.mode is Mode.MAINTENANCE  # reset, switch still on
    off_end = base + long + 30 + max(1, math.ceil(wait / 0.01)) - 1
    assert run.scans[off_end].out.mode is Mode.MAINTENANCE  # switch off alone
    assert run.scans[off_end + 30].out.mode is Mode.STOCK  # switch off and the reset's release
    assert any(s.out.mode is Mode.AUTO for s in run.scans[off_end + 31 :])


@settings(max_examples=examples(0.05), deadline=None)
@given(cl=configs_and_lags(), plan=plans)
def test_same_inputs_same_outputs(cl, plan):
    """The program is deterministic: the same configuration and input
    sequence give exactly the same outputs, scan for scan."""
    config, lag_s = cl
    first = [s.out for s in simulate(config, plan, lag_s).scans]
    second = [s.out for s in simulate(config, plan, lag_s).scans]
    assert first == second


# One precondition of the arm broken (or none), held from before the arm on.
BROKEN = {
    "none": {},
    "switch on": {"panel": "on"},
    "switch error": {"panel": "error"},
    "switch n/a": {"panel": "na"},
    "panel silent": {"panel": "silent"},
    "panel e2e": {"panel_e2e_error": True},
    "panel e-stop": {"panel_estop": "on"},
    "mcu silent": {"mcu": "silent"},
    "mcu e2e": {"mcu_e2e_error": True},
    "mcu remote": {"mcu": "remote"},
    "mcu fault": {"mcu": "fault"},
    "mcu e-stop": {"mcu": "estop"},
    "fault code": {"mcu": "faultcode"},
    "not ready": {"mcu": "notready"},
    "moving": {"mcu": "readymoving"},
    "nav stale": {"commands_arrive": False},
    "no authority": {"authority": 0},
    "implausible": {"linear_mps": math.nan},
    "outside envelope": {"linear_mps": 5.0},
    "bus error": {"bus_error": True},
    "overrun": {"overrun": True},
}
NO_ACK = ("stock", "silent", "fault", "estop", "faultcode")
# Something that ends ARMING while the MCU has not acknowledged (it stays in
# stock): (segment fields, the longest ARMING may still last, the mode after).
DURING = {
    "bus error": ({"bus_error": True}, 0.0, Mode.FAULT),
    "overrun": ({"overrun": True}, 0.0, Mode.FAULT),
    "panel e-stop": ({"panel_estop": "on"}, 0.0, Mode.FAULT),
    "foreign sender": ({"foreign": True}, 0.0, Mode.FAULT),
    "switch on": ({"panel": "on"}, 0.0, Mode.DISABLING),
    "panel e2e": ({"panel_e2e_error": True}, 0.0, Mode.DISABLING),
    "disable": ({"disable": True}, 0.0, Mode.DISABLING),
    "mcu e2e": ({"mcu_e2e_error": True}, 0.0, Mode.DISABLING),
    "implausible": ({"linear_mps": math.inf, "in_envelope": False}, 0.0, Mode.DISABLING),
    "no authority": ({"authority": 0}, 0.0, Mode.DISABLING),
    "new authority": ({"authority": 2}, 0.0, Mode.DISABLING),
    "nav stale": ({"commands_arrive": False}, 1.0, Mode.DISABLING),
}
ARM_CASES = (
    [f"refused: {b}" for b in sorted(BROKEN) if b != "none"]
    + [f"no ack: {b}" for b in NO_ACK]
    + [f"during: {d}" for d in sorted(DURING)]
    + ["armed"]
)


@pytest.mark.hazard("H1", "H5", "H6")
@pytest.mark.parametrize("case", ARM_CASES)
@settings(max_examples=examples(0.05), deadline=None)
@given(cl=configs_and_lags(), linear=st.floats(-1.0, 1.0))
def test_arm_needs_every_precondition_and_the_mcu_acknowledgement(case, cl, linear):
    """An operator arm at standstill with every precondition met enters
    ARMING and, on the MCU's REMOTE, AUTO. With any one precondition broken
    (switch not known OFF, panel lost or E2E-invalid, an e-stop, an MCU that
    is silent, E2E-invalid, in REMOTE or FAULT, reports a fault code, is not
    ready or the machine moves, navigation stale, without authority or
    implausible, a bus error, an overrun) it never enters ARMING and stays
    silent. An MCU that does not acknowledge ends ARMING within
    ack_timeout_s; a fault during ARMING latches FAULT at once, a stop
    reason (switch, disable, MCU or navigation lost) disables at once (stale
    navigation: within its timeout). AUTO comes only after the MCU's REMOTE."""
    config, lag_s = cl
    kind, _, name = case.partition(": ")
    cond = BROKEN[name] if kind == "refused" else {}
    hold = replace(Segment(scans=60, linear_mps=linear, in_envelope=True), **cond)
    h = config.handoff
    worst_s = h.ack_timeout_s + 2 * h.disable_timeout_s + fault_grace_s(config)
    after = replace(hold, scans=math.ceil((worst_s + 0.2) / 0.01))
    if kind == "no ack":
        after = replace(after, mcu=name)
    elif kind == "during":
        fields, _, _ = DURING[name]
        after = replace(after, mcu="stock", **fields)
    arm = replace(hold, scans=1, arm=True)
    run = simulate(config, [hold, arm, after], lag_s, prefix=(Segment(scans=40),))
    check_run(run)
    scans = run.scans[100:]
    modes = [s.out.mode for s in scans]
    if kind == "refused":
        assert Mode.ARMING not in modes and Mode.AUTO not in modes, (case, modes[:3])
        assert all(not s.out.transmit_drive_command for s in run.scans), case
        return
    assert modes[0] is Mode.ARMING, scans[0].out.last_event
    if kind == "armed":
        assert Mode.AUTO in modes
        return
    assert Mode.AUTO not in modes
    left = next(i for i, m in enumerate(modes) if m is not Mode.ARMING)
    waited = scans[left].t_s - scans[0].t_s
    if kind == "no ack":
        assert waited <= h.ack_timeout_s + DT_MAX_S, waited
        assert modes[left] in (Mode.DISABLING, Mode.FAULT), modes[left]
    else:
        _, scale, dest = DURING[name]
        bound = scale * config.watchdog.heartbeat_timeout_s + 0.01 + EPS
        assert waited <= bound, (case, waited, bound)
        assert modes[left] is dest, (case, modes[left], scans[left].out.last_event)
    assert not run.scans[-1].out.transmit_drive_command  # silent again at the end

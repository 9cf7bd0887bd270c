"""Safety invariants of the PLC program over arbitrary input sequences.

Hypothesis draws a valid configuration (tests/strategies.py, inside the
DBC's ranges) and a sequence of segments; each segment holds the inputs for
1-80 scans: navigation's command (including NaN, inf and huge values),
whether new commands keep arriving, operator buttons, the panel's reset button, how
the MCU behaves (honest, silent, always stock, always remote, fault, e-stop,
driven in stock mode, a stuck track, a fault code), the maintenance switch
(off, on, error, not available, panel lost, panel e-stop), CAN bus errors,
E2E errors on the MCU and panel streams, the runtime's overrun latch, a
foreign sender on 0x100, and the scan time step. The MCU model has drives
with a first-order lag: its measured speeds follow what the PLC transmitted
and feed back into the image, as MCU_Status would. Every run starts with a
short prefix that arms the machine, so AUTO is reached often.

Examples per property: EXAMPLES (below); each example is up to ~1000 scans.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.contract import McuMode, Mode, SwitchState
from plc.config import Handoff, TurnerConfig
from plc.image import InputImage, OutputImage
from plc.program import TurnerProgram
from safety.params import Machine, Stop, Supervision, Watchdogs
from tests.strategies import valid_limits

EXAMPLES = 150
PROPERTY = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
EPS = 1e-9
DT_MAX_S = 0.03
STOP_MODES = (Mode.SAFE_STOP, Mode.DISABLING, Mode.FAULT)

_weird = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300])


@dataclass(frozen=True)
class Segment:
    scans: int
    dt_s: float
    linear_mps: float
    angular_radps: float
    drum: bool
    commands_arrive: bool
    arm: bool
    disable: bool
    reset: bool
    mcu: str
    panel: str
    bus_error: bool
    e2e_error: str = ""  # "", "mcu", "panel"
    overrun: bool = False
    reset_button: bool = False  # the panel's, held for the whole segment
    foreign: bool = False


MCU_BEHAVIOURS = ["honest"] * 5 + [
    "silent",
    "stock",
    "remote",
    "fault",
    "estop",
    "stockdrive",
    "stuck",
    "faultcode",
]

segments = st.builds(
    Segment,
    scans=st.integers(1, 80),
    dt_s=st.floats(0.002, DT_MAX_S),
    linear_mps=st.one_of(st.floats(-3, 3), _weird),
    angular_radps=st.one_of(st.floats(-2, 2), _weird),
    drum=st.booleans(),
    commands_arrive=st.sampled_from([True, True, True, False]),
    arm=st.booleans(),
    disable=st.sampled_from([False, False, False, True]),
    reset=st.booleans(),
    mcu=st.sampled_from(MCU_BEHAVIOURS),
    panel=st.sampled_from(["off"] * 5 + ["on", "error", "na", "silent", "estop"]),
    bus_error=st.sampled_from([False] * 9 + [True]),
    e2e_error=st.sampled_from([""] * 8 + ["mcu", "panel"]),
    overrun=st.sampled_from([False] * 9 + [True]),
    reset_button=st.sampled_from([False] * 4 + [True]),
    foreign=st.sampled_from([False] * 19 + [True]),
)

# A segment where everything is well, so the machine actually drives (and
# drum, reverse and curves get exercised) between the disturbances.
healthy_segments = st.builds(
    Segment,
    scans=st.integers(20, 150),
    dt_s=st.floats(0.005, 0.02),
    linear_mps=st.floats(-3, 3),
    angular_radps=st.floats(-2, 2),
    drum=st.booleans(),
    commands_arrive=st.just(True),
    arm=st.booleans(),
    disable=st.just(False),
    reset=st.booleans(),
    mcu=st.just("honest"),
    panel=st.just("off"),
    bus_error=st.just(False),
)

ARMING_PREFIX = [
    Segment(40, 0.01, 0.0, 0.0, False, True, False, False, False, "honest", "off", False),
    Segment(5, 0.01, 0.0, 0.0, False, True, True, False, False, "honest", "off", False),
]


@st.composite
def configs(draw) -> TurnerConfig:
    limits = draw(valid_limits(max_speed=1.5, max_drum_rps=5.0))
    decels = [
        getattr(ml, key)
        for ml in (limits.drum_off, limits.drum_on)
        for key in ("track_decel_mps2", "linear_decel_mps2")
    ]
    stop = max(decels) * draw(st.floats(1.0, 1.5))
    return TurnerConfig(
        limits=limits,
        stop=Stop(decel_mps2=stop),
        machine=Machine(max_decel_mps2=stop * draw(st.floats(1.0, 2.0))),
        supervision=Supervision(
            track_band_mps=draw(st.floats(0.1, 0.45)),
            track_time_s=draw(st.floats(0.1, 1.0)),
            drum_band_rps=draw(st.floats(0.3, 2.0)),
            drum_time_s=draw(st.floats(0.2, 1.5)),
        ),
        watchdog=Watchdogs(
            heartbeat_timeout_s=draw(st.floats(0.05, 0.5)),
            mcu_status_timeout_s=draw(st.floats(0.05, 0.3)),
            panel_timeout_s=draw(st.floats(0.1, 0.5)),
        ),
        handoff=Handoff(
            ack_timeout_s=draw(st.floats(0.1, 2.0)),
            disable_timeout_s=draw(st.floats(0.1, 2.0)),
        ),
    )


@dataclass
class Scan:
    """What one scan saw and did, as the checks need it."""

    t_s: float
    dt_s: float
    out: OutputImage
    command_accepted: bool
    drum_requested: bool
    reset_level: bool  # operator or panel reset, as the program sees it
    mcu_mode: McuMode
    mcu_received_s: float | None
    switch_on: bool  # as the fail-safe rule defines it: known on, error, n/a, or panel lost
    measured: tuple[float, float]  # measured track speeds in the image
    integrity: bool  # a foreign sender or an unasked REMOTE could latch FAULT this scan


class LaggedMcu:
    """The MCU and its drives: REMOTE only on a zero-setpoint request, measured
    speeds that follow the transmitted setpoints with a first-order lag
    (``lag_s``), feeding back into the image as MCU_Status would."""

    def __init__(self, lag_s: float) -> None:
        self.lag_s = lag_s
        self.left = self.right = self.drum = 0.0
        self.mode = McuMode.STOCK

    def step(self, image: InputImage, out: OutputImage, behaviour: str, t: float, dt: float):
        mcu = image.mcu
        requested = out.transmit_drive_command and out.remote_request
        if behaviour in ("honest", "estop", "stockdrive", "stuck", "faultcode"):
            if not requested or behaviour == "estop":
                self.mode = McuMode.STOCK
            elif self.mode is McuMode.STOCK and (
                out.left_track_setpoint_mps == 0.0 and out.right_track_setpoint_mps == 0.0
            ):
                self.mode = McuMode.REMOTE
        elif behaviour in ("stock", "remote", "fault"):
            self.mode = {"stock": McuMode.STOCK, "remote": McuMode.REMOTE, "fault": McuMode.FAULT}[
                behaviour
            ]
        if self.mode is McuMode.REMOTE and out.transmit_drive_command:
            target = (out.left_track_setpoint_mps, out.right_track_setpoint_mps)
            drum = out.drum_setpoint_rps
        elif behaviour == "stockdrive" and self.mode is McuMode.STOCK:
            target, drum = (0.4, 0.5), 0.0
        else:
            target, drum = (0.0, 0.0), 0.0
        k = 1.0 - math.exp(-dt / self.lag_s)
        self.left += k * (target[0] - self.left)
        if behaviour != "stuck":
            self.right += k * (target[1] - self.right)
        self.drum += k * (drum - self.drum)
        if behaviour == "silent":
            return
        mcu.mode = self.mode
        mcu.estop_active = behaviour == "estop"
        mcu.fault_code = 5 if behaviour == "faultcode" else 0
        mcu.left_track_speed_mps, mcu.right_track_speed_mps = self.left, self.right
        mcu.drum_speed_rps = self.drum
        mcu.remote_ready = max(abs(self.left), abs(self.right)) < 0.005 and behaviour not in (
            "estop",
            "fault",
            "faultcode",
            "stockdrive",
        )
        mcu.received_s = t


def run(config: TurnerConfig, plan: list[Segment], lag_s: float = 0.15) -> list[Scan]:
    """Feed the real program the plan, scan by scan; the MCU model reacts to outputs."""
    program = TurnerProgram(config)
    image = InputImage()
    mcu = LaggedMcu(lag_s)
    image.mcu.mode = McuMode.STOCK
    out = OutputImage()
    t = 0.0
    sequence = 0
    panel_last_s: float | None = None
    scans: list[Scan] = []
    for seg in ARMING_PREFIX + plan:
        for i in range(seg.scans):
            first = i == 0
            changed = seg.commands_arrive
            nav = image.nav
            nav.linear_mps, nav.angular_radps = seg.linear_mps, seg.angular_radps
            nav.drum_request = seg.drum
            if changed:  # the gateway accepted a new whole command from authority 1
                sequence += 1
                nav.sequence, nav.accepted_s, nav.authority = sequence, t, 1
            image.operator.arm = seg.arm and first
            image.operator.disable = seg.disable and first
            image.operator.reset = seg.reset and first
            health = image.health
            health.can_bus_error = seg.bus_error
            health.mcu_e2e_error = seg.e2e_error == "mcu"
            health.panel_e2e_error = seg.e2e_error == "panel"
            health.runtime_overrun_fault = seg.overrun
            health.foreign_sender = seg.foreign and first
            mcu.step(image, out, seg.mcu, t, seg.dt_s)
            if seg.panel != "silent":
                image.panel.received_s = panel_last_s = t
                image.panel.maintenance_switch = {
                    "off": SwitchState.OFF,
                    "estop": SwitchState.OFF,
                    "on": SwitchState.ON,
                    "error": SwitchState.ERROR,
                    "na": SwitchState.NOT_AVAILABLE,
                }[seg.panel]
                image.panel.estop = SwitchState.ON if seg.panel == "estop" else SwitchState.OFF
                image.panel.reset_button = seg.reset_button
            panel_lost = panel_last_s is None or (
                t - panel_last_s >= config.watchdog.panel_timeout_s
            )
            panel_ok = not panel_lost and not health.panel_e2e_error
            switch_on = (
                panel_lost
                or health.panel_e2e_error
                or image.panel.maintenance_switch is not SwitchState.OFF
            )
            reset_level = image.operator.reset or (panel_ok and image.panel.reset_button)
            out = program.scan(image, t)
            scans.append(
                Scan(
                    t,
                    seg.dt_s,
                    out,
                    changed,
                    seg.drum,
                    reset_level,
                    image.mcu.mode,
                    image.mcu.received_s,
                    switch_on,
                    (image.mcu.left_track_speed_mps, image.mcu.right_track_speed_mps),
                    health.foreign_sender or image.mcu.mode is McuMode.REMOTE,
                )
            )
            t += seg.dt_s
    return scans


def _active_set(config: TurnerConfig, prev: OutputImage, scan: Scan):
    """The documented rule: drum-on limits apply while the drum turns or,
    in AUTO, is requested."""
    drum_on = prev.drum_setpoint_rps > 0 or (scan.out.mode is Mode.AUTO and scan.drum_requested)
    return config.limits.drum_on if drum_on else config.limits.drum_off


def _step_allowed(v0: float, v1: float, accel: float, decel: float, dt: float) -> bool:
    if v0 == v1:
        return True
    if v0 * v1 < 0:  # through zero: brake to 0, then accelerate the other way
        return abs(v0) / decel + abs(v1) / accel <= dt * (1 + 1e-9) + EPS
    if abs(v1) < abs(v0):
        return abs(v1 - v0) <= decel * dt + EPS
    return abs(v1 - v0) <= accel * dt + EPS


def _ramp_s(config: TurnerConfig) -> float:
    return config.limits.drum_off.max_track_speed_mps / config.stop.decel_mps2


plans = st.lists(st.one_of(healthy_segments, healthy_segments, segments), min_size=1, max_size=12)
lags = st.floats(0.02, 0.3)


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_track_setpoints_never_exceed_their_limits(config, plan, lag_s):
    """Every track setpoint, in every scan, is within the track speed limit of
    the drum state (the tighter drum-on limit whenever the drum turns), the
    drum within its maximum, and nothing is ever NaN or infinite."""
    for s in run(config, plan, lag_s):
        o = s.out
        values = (
            o.left_track_setpoint_mps,
            o.right_track_setpoint_mps,
            o.drum_setpoint_rps,
            o.linear_setpoint_mps,
            o.angular_setpoint_radps,
        )
        assert all(math.isfinite(v) for v in values), o
        ml = config.limits.drum_on if o.drum_setpoint_rps > 0 else config.limits.drum_off
        assert abs(o.left_track_setpoint_mps) <= ml.max_track_speed_mps + EPS, o
        assert abs(o.right_track_setpoint_mps) <= ml.max_track_speed_mps + EPS, o
        assert 0.0 <= o.drum_setpoint_rps <= config.limits.max_drum_speed_rps + EPS


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_change_per_scan_never_exceeds_accel_or_decel(config, plan, lag_s):
    """Between two consecutive transmitted scans each track's setpoint, and the
    body's V and omega, move by at most accel*dt when their magnitude grows and
    decel*dt when it shrinks, in reverse as well as forward (through zero:
    braking time at decel plus speed-up time at accel fit in dt), with the
    active set's limits in AUTO; in a stop ramp (SAFE_STOP, DISABLING, FAULT)
    each track and V brake by at most stop.decel_mps2*dt and no magnitude of a
    track, V or omega grows. After a silence the first transmitted setpoints
    are zero; when control is taken (ARMING -> AUTO) the first step starts
    from the measured speeds, which are at standstill."""
    scans = run(config, plan, lag_s)
    stop = config.stop.decel_mps2
    standstill = config.limits.standstill_mps
    for prev, s in zip(scans, scans[1:], strict=False):
        o, p = s.out, prev.out
        if not o.transmit_drive_command:
            continue
        if not p.transmit_drive_command:
            assert o.left_track_setpoint_mps == o.right_track_setpoint_mps == 0.0
            continue
        dt = prev.dt_s
        if o.mode in STOP_MODES:
            for attr in ("left_track_setpoint_mps", "right_track_setpoint_mps"):
                v0, v1 = getattr(p, attr), getattr(o, attr)
                if p.mode in STOP_MODES:
                    assert abs(v1) <= abs(v0) + EPS, (attr, v0, v1, o.mode)
                assert _step_allowed(v0, v1, EPS, stop, dt) or p.mode not in STOP_MODES, (
                    attr, v0, v1, dt, o.mode,
                )  # fmt: skip
            if p.mode in STOP_MODES:
                assert abs(o.linear_setpoint_mps) <= abs(p.linear_setpoint_mps) + EPS
                assert abs(o.angular_setpoint_radps) <= abs(p.angular_setpoint_radps) + EPS
                assert abs(o.linear_setpoint_mps - p.linear_setpoint_mps) <= stop * dt + EPS
            continue
        if o.mode is Mode.AUTO and p.mode is Mode.ARMING:
            step = _active_set(config, p, s).track_accel_mps2 * dt
            for v in (o.left_track_setpoint_mps, o.right_track_setpoint_mps):
                assert abs(v) <= standstill + step + EPS, (v, s.measured)
            continue
        ml = _active_set(config, p, s)
        pairs = (
            ("left_track_setpoint_mps", ml.track_accel_mps2, ml.track_decel_mps2),
            ("right_track_setpoint_mps", ml.track_accel_mps2, ml.track_decel_mps2),
            ("linear_setpoint_mps", ml.linear_accel_mps2, ml.linear_decel_mps2),
            ("angular_setpoint_radps", ml.angular_accel_radps2, ml.angular_decel_radps2),
        )
        for attr, accel, decel in pairs:
            v0, v1 = getattr(p, attr), getattr(o, attr)
            assert _step_allowed(v0, v1, accel, decel, dt), (attr, v0, v1, dt, o.mode)


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_body_stays_inside_its_envelope_and_the_drum_on_envelope(config, plan, lag_s):
    """Every scan, the body command (V, omega) is inside the drum-off envelope
    (forward up to max_linear_mps, reverse down to -max_reverse_mps, |omega| up
    to max_angular_radps), and while the drum turns inside the drum-on
    envelope, body and tracks alike: a reversing machine never has the drum
    running beyond drum_on.max_reverse_mps."""
    for s in run(config, plan, lag_s):
        o = s.out
        for ml, active in (
            (config.limits.drum_off, True),
            (config.limits.drum_on, o.drum_setpoint_rps > 0),
        ):
            if not active:
                continue
            assert -ml.max_reverse_mps - EPS <= o.linear_setpoint_mps <= ml.max_linear_mps + EPS, o
            assert abs(o.angular_setpoint_radps) <= ml.max_angular_radps + EPS, o
            assert abs(o.left_track_setpoint_mps) <= ml.max_track_speed_mps + EPS, o
            assert abs(o.right_track_setpoint_mps) <= ml.max_track_speed_mps + EPS, o


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_command_loss_stops_within_timeout_plus_ramp_plus_one_cycle(config, plan, lag_s):
    """Once no new command is accepted from navigation, the transmitted setpoints
    are zero no later than the command timeout + the longest ramp from the speed
    limit at the deceleration limit + one cycle."""
    bound = config.watchdog.heartbeat_timeout_s + _ramp_s(config) + 2 * DT_MAX_S
    last_change = 0.0
    for s in run(config, plan, lag_s):
        if s.command_accepted:
            last_change = s.t_s
        elif s.t_s - last_change > bound and s.out.transmit_drive_command:
            assert s.out.left_track_setpoint_mps == 0.0, (s.t_s - last_change, s.out)
            assert s.out.right_track_setpoint_mps == 0.0, (s.t_s - last_change, s.out)


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_maintenance_switch_silences_the_plc_and_holds_maintenance(config, plan, lag_s):
    """While the maintenance switch is on (or unknown, or the panel lost), the
    PLC stops transmitting within a bounded time (ramp + disable timeout +
    fault grace), never enters ARMING or AUTO, and leaves MAINTENANCE only for
    FAULT on a bus-integrity fault (silent as well)."""
    h = config.handoff
    bound = config.watchdog.panel_timeout_s + 2 * (_ramp_s(config) + h.disable_timeout_s) + 0.1
    on_since: float | None = None
    prev_mode = Mode.STOCK
    for s in run(config, plan, lag_s):
        if s.switch_on:
            on_since = s.t_s if on_since is None else on_since
            if s.t_s - on_since > bound:
                assert not s.out.transmit_drive_command, (s.t_s - on_since, s.out)
            if prev_mode is Mode.MAINTENANCE and s.out.mode is not Mode.MAINTENANCE:
                assert s.out.mode is Mode.FAULT and s.integrity, s.out
                assert not s.out.transmit_drive_command
            if prev_mode not in (Mode.ARMING, Mode.AUTO):
                assert s.out.mode not in (Mode.ARMING, Mode.AUTO), s.out
        else:
            on_since = None
        prev_mode = s.out.mode


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_fault_left_only_by_reset_release_and_only_to_stock(config, plan, lag_s):
    """FAULT is latched: the only way out is an operator reset, on its release
    edge (a held or stuck reset does nothing), and it leads to STOCK; the
    host is told to clear its runtime watchdog exactly then, never else."""
    scans = run(config, plan, lag_s)
    for prev, s in zip(scans, scans[1:], strict=False):
        left = prev.out.mode is Mode.FAULT and s.out.mode is not Mode.FAULT
        if left:
            assert s.out.mode is Mode.STOCK
            assert prev.reset_level and not s.reset_level
        assert s.out.reset_runtime_fault == left


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_fault_from_a_silent_mode_transmits_nothing(config, plan, lag_s):
    """A FAULT entered from STOCK or MAINTENANCE never puts a frame on the bus
    (a stock machine's bus carries no PLC frame), until the next arm."""
    silent_fault = False
    scans = run(config, plan, lag_s)
    for prev, s in zip(scans, scans[1:], strict=False):
        if s.out.mode is Mode.FAULT and prev.out.mode in (Mode.STOCK, Mode.MAINTENANCE):
            silent_fault = True
        if s.out.mode is not Mode.FAULT:
            silent_fault = False
        if silent_fault:
            assert not s.out.transmit_drive_command, s.out


@PROPERTY
@given(config=configs(), plan=plans, lag_s=lags)
def test_auto_only_after_the_mcu_acknowledged(config, plan, lag_s):
    """AUTO is entered only from ARMING, in a scan that sees a fresh MCU status
    reporting REMOTE that was received after the remote request began."""
    scans = run(config, plan, lag_s)
    arming_since = None
    for prev, s in zip(scans, scans[1:], strict=False):
        if s.out.mode is Mode.ARMING and prev.out.mode is not Mode.ARMING:
            arming_since = s.t_s
        if s.out.mode is Mode.AUTO and prev.out.mode is not Mode.AUTO:
            assert prev.out.mode is Mode.ARMING
            assert s.mcu_mode is McuMode.REMOTE
            assert s.mcu_received_s is not None and s.mcu_received_s > arming_since
            assert s.t_s - s.mcu_received_s <= config.watchdog.mcu_status_timeout_s


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config=configs(), plan=plans)
def test_same_inputs_same_outputs(config, plan):
    """The program is deterministic: the same configuration and input sequence
    give exactly the same outputs, scan for scan."""
    first = [s.out for s in run(config, plan)]
    second = [s.out for s in run(config, plan)]
    assert first == second

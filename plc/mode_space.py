"""Exhaustive exploration of the PLC program's mode machine.

Breadth-first search over the reachable abstract states of the *real*
TurnerProgram, driven scan by scan with virtual time over an abstract input
alphabet: each input of the process image reduced to its classes
(navigation's command alive/dead/implausible, MCU status STOCK/REMOTE/FAULT/
stale, panel switch OFF/ON/lost/e-stop, the machine measured at standstill or
moving, one operator button edge: none/arm/disable/reset, held for one scan
or for longer than every timeout). An abstract state is the mode with every
latch and the class of every timer (``abstract_state``); each one is
represented by the first concrete program state that reached it, and a
transition is one letter applied to that representative. This is an
exploration of the real code over a quotient, not a proof for every concrete
state: two concrete states in one class are assumed to behave alike, which
the timer classes are chosen to make true for the mode machine's decisions.

Invariants checked on every transition and in every state (``check``):
AUTO entered only from ARMING on the MCU's REMOTE, and ARMING only from
STOCK on an arm edge with its preconditions; MAINTENANCE left only with the
switch known OFF and a reset's release (to STOCK) or on a bus-integrity
fault (to a silent FAULT); FAULT left only by a reset's release, to
MAINTENANCE with the switch not known OFF once the panel was seen, else to
STOCK;
silent in STOCK and MAINTENANCE; and from every reachable state a path back
to STOCK exists.
"""

from __future__ import annotations

import copy
import functools
import itertools
from collections import deque
from dataclasses import dataclass, field

from plc.config import Operator, TurnerConfig
from plc.image import InputImage, McuMode, Mode, OutputImage, SwitchState
from plc.program import TurnerProgram

SHORT_S = 0.01  # one scan
LONG_SCANS, LONG_DT_S = 22, 0.19  # held 4.2 s: longer than every default timeout

NAV = ("alive", "dead")  # implausible commands: tests/test_safety_properties.py
MCU = ("STOCK", "REMOTE", "FAULT", "stale")
PANEL = ("OFF", "ON", "lost", "estop")
MOTION = ("standstill", "moving")
BUTTON = ("none", "arm", "disable", "reset")


@dataclass(frozen=True, slots=True)
class Letter:
    nav: str
    mcu: str
    panel: str
    motion: str
    button: str
    long: bool

    def __str__(self) -> str:
        hold = "long" if self.long else "scan"
        return f"{self.nav}/{self.mcu}/{self.panel}/{self.motion}/{self.button}/{hold}"


def alphabet(
    nav: tuple[str, ...] = NAV,
    mcu: tuple[str, ...] = MCU,
    panel: tuple[str, ...] = PANEL,
    motion: tuple[str, ...] = MOTION,
) -> list[Letter]:
    """Every combination of the classes; a long hold only without a button (a
    pressed button acts on its edge, so holding it longer adds nothing that
    the short letter followed by long ones does not)."""
    letters = []
    for n, m, p, mo in itertools.product(nav, mcu, panel, motion):
        letters += [Letter(n, m, p, mo, b, False) for b in BUTTON]
        letters.append(Letter(n, m, p, mo, "none", True))
    return letters


def small_alphabet() -> list[Letter]:
    """No e-stop (a hard fault like MCU FAULT) and the machine always
    measured at standstill (moving: the full alphabet)."""
    return alphabet(panel=("OFF", "ON", "lost"), motion=("standstill",))


def suite_alphabet() -> list[Letter]:
    """The test suite's: also no MCU FAULT (the MCU's hard fault; MCU REMOTE
    unasked is one too) and no lost panel (the switch ON is the same class)."""
    return alphabet(mcu=("STOCK", "REMOTE", "stale"), panel=("OFF", "ON"), motion=("standstill",))


ALPHABETS = {"suite": suite_alphabet, "small": small_alphabet, "full": alphabet}


@dataclass
class Env:
    """The concrete world around the program: the image, time, sequence."""

    image: InputImage = field(default_factory=InputImage)
    t_s: float = 0.0
    sequence: int = 0
    out: OutputImage = field(default_factory=OutputImage)


def _apply(program: TurnerProgram, env: Env, letter: Letter, config: TurnerConfig) -> list:
    """Run the letter's scans; returns each scan's (inputs seen, output)."""
    seen = []
    scans, dt = (LONG_SCANS, LONG_DT_S) if letter.long else (1, SHORT_S)
    for i in range(scans):
        env.t_s += dt
        t = env.t_s
        im = env.image
        nav = im.nav
        nav.authority = 1
        if letter.nav == "dead":
            pass  # nothing accepted: the last stamp ages
        else:
            env.sequence += 1
            nav.sequence, nav.accepted_s = env.sequence, t
            nav.linear_mps = float("nan") if letter.nav == "implausible" else 0.3
        mcu = im.mcu
        if letter.mcu != "stale":
            mcu.mode = McuMode[letter.mcu]
            mcu.received_s = t
        moving = 0.5 if letter.motion == "moving" else 0.0
        mcu.left_track_speed_mps = mcu.right_track_speed_mps = moving
        mcu.remote_ready = letter.mcu == "STOCK" and not moving
        panel = im.panel
        if letter.panel != "lost":
            panel.received_s = t
            panel.maintenance_switch = SwitchState.ON if letter.panel == "ON" else SwitchState.OFF
            panel.estop = SwitchState.ON if letter.panel == "estop" else SwitchState.OFF
        op = im.operator
        first = i == 0
        op.arm = letter.button == "arm" and first
        op.disable = letter.button == "disable" and first
        op.reset = letter.button == "reset" and first
        was_held = program._reset_level
        out = program.scan(im, t)
        inputs = _inputs_class(env, config)
        inputs["released"] = was_held and not op.reset  # the panel's button stays released
        inputs["panel_seen"] = program.panel_seen  # once seen, a switch not OFF counts as on
        seen.append((t, inputs, out))
        env.out = out
    return seen


def _inputs_class(env: Env, config: TurnerConfig) -> dict:
    """The inputs of one scan as the invariants need them."""
    im, t, wd = env.image, env.t_s, config.watchdog
    mcu_fresh = im.mcu.received_s is not None and t - im.mcu.received_s < wd.mcu_status_timeout_s
    panel_fresh = im.panel.received_s is not None and t - im.panel.received_s < wd.panel_timeout_s
    return {
        "mcu": im.mcu.mode if mcu_fresh else None,
        "switch_off": panel_fresh and im.panel.maintenance_switch is SwitchState.OFF,
        "estop": panel_fresh and im.panel.estop is not SwitchState.OFF,
        "arm": im.operator.arm,
        "reset": im.operator.reset,
    }


def abstract_state(program: TurnerProgram, env: Env) -> tuple:
    """The mode, every latch, and the class of every timer."""
    p, t = program, env.t_s
    cfg = p.config
    in_mode = t - p.entered_s

    def ton(timer) -> int:
        return 0 if timer._start_s is None else (2 if timer.Q else 1)

    last_cmd = p.command_age.command_s
    supervision = [ton(x) for x in (*p.track_timers, p.drum_timer)]
    wd = cfg.watchdog
    mcu, panel = env.image.mcu, env.image.panel
    return (
        p.state,
        p.silent_fault,
        p.state == Mode.FAULT.name and in_mode > p.fault_grace_s,
        p.state == Mode.ARMING.name and in_mode > cfg.handoff.ack_timeout_s,
        p.withdrawn_s is not None,
        p.zero_since_s is not None,
        min(p._stock_reports, 2),
        p.limiter.at_zero(),
        p.drum_rps == 0.0,
        ton(p.standstill_timer),
        max(supervision),  # a measured speed out of its band: not yet, timing, expired
        p._reset_level,  # the panel's button is not in the alphabet: _panel_held stays False
        p.arm_edge._m,
        p.disable_edge._m,
        p.panel_seen,
        last_cmd is not None and t - last_cmd < wd.heartbeat_timeout_s,
        p.armed_authority,
        mcu.received_s is not None and t - mcu.received_s < wd.mcu_status_timeout_s,
        panel.received_s is not None and t - panel.received_s < wd.panel_timeout_s,
        env.out.transmit_drive_command,
    )


def _clone(value):
    """A copy deep enough for the program's memory: function blocks, the
    limiter and the watchdogs are flat objects (their configuration is shared
    and immutable), tuples hold such objects."""
    if isinstance(value, tuple):
        return tuple(_clone(v) for v in value)
    if isinstance(value, str | int | float | bool | type(None) | frozenset | Mode):
        return value
    return copy.copy(value)


def _memory(program: TurnerProgram) -> dict:
    # Not the machine, the configuration or the triggers transitions bound to
    # the model (partials of the one machine): only the program's own memory.
    return {
        k: _clone(v)
        for k, v in program.__dict__.items()
        if k not in ("machine", "config") and not isinstance(v, functools.partial)
    }


def _copy_env(env: Env) -> Env:
    im = env.image
    image = InputImage(
        nav=copy.copy(im.nav),
        operator=copy.copy(im.operator),
        mcu=copy.copy(im.mcu),
        panel=copy.copy(im.panel),
        encoders=im.encoders,
        health=copy.copy(im.health),
    )
    return Env(image=image, t_s=env.t_s, sequence=env.sequence, out=env.out)


def _snapshot(program: TurnerProgram, env: Env) -> tuple[dict, Env]:
    return _memory(program), _copy_env(env)


def _restore(program: TurnerProgram, snap: tuple[dict, Env]) -> Env:
    state, env = snap
    program.__dict__.update({k: _clone(v) for k, v in state.items()})
    return _copy_env(env)


@dataclass
class Exploration:
    states: dict[tuple, int] = field(default_factory=dict)  # abstract state -> index
    edges: dict[tuple[int, int], str] = field(default_factory=dict)  # -> first letter
    mode_edges: dict[tuple[str, str], int] = field(default_factory=dict)  # scan by scan
    applications: int = 0
    violations: list[str] = field(default_factory=list)
    no_way_back: list[tuple] = field(default_factory=list)

    def modes(self) -> dict[int, str]:
        return {i: key[0] for key, i in self.states.items()}


def check(prev_mode: Mode, seen: list, letter: Letter) -> list[str]:
    """The invariants on every scan of one transition."""
    found = []
    mode = prev_mode
    for i, (_t, inp, out) in enumerate(seen):
        released = inp["released"]
        new = out.mode
        where = f"{letter} scan {i}: {mode.name} -> {new.name} ({out.last_event})"
        if new in (Mode.STOCK, Mode.MAINTENANCE) and out.transmit_drive_command:
            found.append(f"{where}: transmits in a silent mode")
        if new is Mode.ARMING and mode is not Mode.ARMING:
            ok = mode is Mode.STOCK and inp["arm"] and inp["switch_off"]
            ok = ok and inp["mcu"] is McuMode.STOCK and not inp["estop"]
            if not ok:
                found.append(f"{where}: ARMING without an arm and its preconditions")
        acknowledged = mode is Mode.ARMING and inp["mcu"] is McuMode.REMOTE
        if new is Mode.AUTO and mode is not Mode.AUTO and not acknowledged:
            found.append(f"{where}: AUTO without the MCU's acknowledgement")
        if mode is Mode.MAINTENANCE and new is not Mode.MAINTENANCE:
            if new is Mode.STOCK and not (inp["switch_off"] and released):
                found.append(f"{where}: MAINTENANCE left without switch OFF and a reset")
            if new not in (Mode.STOCK, Mode.FAULT):
                found.append(f"{where}: MAINTENANCE left to {new.name}")
            if new is Mode.FAULT and inp["mcu"] is not McuMode.REMOTE:
                found.append(f"{where}: MAINTENANCE -> FAULT without a bus-integrity fault")
        if mode is Mode.FAULT and new is not Mode.FAULT:
            # back to MAINTENANCE with the switch not known OFF (the panel seen), else STOCK
            on = inp.get("panel_seen", True) and not inp["switch_off"]
            to = Mode.MAINTENANCE if on else Mode.STOCK
            if new is not to or not released:
                found.append(
                    f"{where}: FAULT left other than by a reset's release to STOCK "
                    "(switch OFF) or MAINTENANCE (switch not known OFF)"
                )
        if out.reset_runtime_fault != (mode is Mode.FAULT and new is not Mode.FAULT):
            found.append(f"{where}: runtime latch cleared out of turn")
        mode = new
    return found


def explore(
    config: TurnerConfig | None = None,
    letters: list[Letter] | None = None,
    max_states: int = 100_000,
) -> Exploration:
    """BFS from the start-up state over ``letters`` (default: the whole alphabet)."""
    # The mode machine over the method's pulses: the panel's confirmation of an
    # Arm or ResetFault (on at a site) is off here; tests/test_program_operator.py
    # covers it.
    config = config or TurnerConfig(operator=Operator(require_panel_confirmation=False))
    letters = letters or alphabet()
    program = TurnerProgram(config)
    env = Env()
    env.out = program.scan(env.image, env.t_s)
    result = Exploration()
    start = abstract_state(program, env)
    result.states[start] = 0
    reps = {0: _snapshot(program, env)}
    queue = deque([0])
    while queue:
        src = queue.popleft()
        for letter in letters:
            env = _restore(program, reps[src])
            prev_mode = Mode[program.state]
            seen = _apply(program, env, letter, config)
            result.applications += 1
            result.violations += check(prev_mode, seen, letter)
            mode = prev_mode
            for _t, _inp, out in seen:
                if out.mode is not mode:
                    pair = (mode.name, out.mode.name)
                    result.mode_edges[pair] = result.mode_edges.get(pair, 0) + 1
                mode = out.mode
            key = abstract_state(program, env)
            dst = result.states.get(key)
            if dst is None:
                if len(result.states) >= max_states:
                    raise RuntimeError(f"more than {max_states} abstract states")
                dst = result.states[key] = len(result.states)
                reps[dst] = _snapshot(program, env)
                queue.append(dst)
            result.edges.setdefault((src, dst), str(letter))
    # From every state a path back to STOCK (reverse reachability).
    back: dict[int, list[int]] = {}
    for a, b in result.edges:
        back.setdefault(b, []).append(a)
    modes = result.modes()
    reach = {i for i, m in modes.items() if m == Mode.STOCK.name}
    todo = deque(reach)
    while todo:
        for a in back.get(todo.popleft(), ()):
            if a not in reach:
                reach.add(a)
                todo.append(a)
    result.no_way_back = [k for k, i in result.states.items() if i not in reach]
    return result


def mermaid(result: Exploration) -> str:
    """The reachable mode graph: per mode its number of abstract states, per
    mode change (scan by scan) how many letter applications made it."""
    per_mode: dict[str, int] = {}
    for m in result.modes().values():
        per_mode[m] = per_mode.get(m, 0) + 1
    lines = ["stateDiagram-v2", "  direction LR", "  [*] --> STOCK"]
    for m, n in per_mode.items():
        lines.append(f"  {m}: {m} ({n} states)")
    for (a, b), n in sorted(result.mode_edges.items()):
        lines.append(f"  {a} --> {b}: {n}")
    return "\n".join(lines) + "\n"


def dot(result: Exploration) -> str:
    """Every abstract state and edge (Graphviz), coloured by mode."""
    colours = {
        "STOCK": "palegreen",
        "ARMING": "khaki",
        "AUTO": "lightblue",
        "SAFE_STOP": "orange",
        "DISABLING": "gold",
        "MAINTENANCE": "plum",
        "FAULT": "salmon",
    }
    lines = ["digraph modes {", '  node [style=filled, shape=circle, label=""];']
    for key, i in result.states.items():
        lines.append(f'  s{i} [fillcolor={colours[key[0]]}, tooltip="{key[0]}"];')
    for a, b in result.edges:
        if a != b:
            lines.append(f"  s{a} -> s{b};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def summary(result: Exploration, letters: list[Letter]) -> dict:
    """What the closing note needs, as JSON-ready data."""
    per_mode: dict[str, int] = {}
    for m in result.modes().values():
        per_mode[m] = per_mode.get(m, 0) + 1
    return {
        "letters": len(letters),
        "states": len(result.states),
        "transitions": len(result.edges),
        "letter_applications": result.applications,
        "states_per_mode": per_mode,
        "mode_changes": {f"{a}->{b}": n for (a, b), n in sorted(result.mode_edges.items())},
        "violations": len(result.violations),
        "first_violations": result.violations[:20],
        "states_without_a_path_to_stock": len(result.no_way_back),
    }

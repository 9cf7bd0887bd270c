"""How long the PLC program takes per scan, and how
punctually the real runtime starts its scans (`turner perf scan`).

What it does and why, its options and examples: the manual in turner/perf_scan.py
(`--help` shows it).
"""

from __future__ import annotations

import gc
import math
import os
import platform
import sys
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from dbc.contract import McuMode, Mode, SwitchState
from plc.blocks import R_TRIG, RAMP, TON
from plc.config import TurnerConfig
from plc.image import InputImage, OutputImage
from plc.runtime import (
    MonotonicClock,
    ScanTask,
    VirtualClock,
    apply_switch_interval,
)

SCRIPT_PERIOD_S = 30.0  # one arm -> drive -> disable round of the scripted input


# -- the scripted world --------------------------------------------------------


class ScriptedInputs:
    """Deterministic inputs for the program: navigation alive at 50 Hz with a
    varying command, the panel at 20 Hz with the switch off, and a stand-in
    MCU at 50 Hz that acknowledges a zero-setpoint remote request and lets the
    track speeds follow the setpoints. Every 30 s: arm at 0.5 s, drum from
    10 s to 20 s, operator disable at 25 s."""

    def __init__(self) -> None:
        self.image = InputImage()
        self.image.panel.maintenance_switch = SwitchState.OFF
        self.image.panel.estop = SwitchState.OFF
        self.image.mcu.remote_ready = True  # the MCU would accept remote (standstill, no fault)
        self.k = 0
        self.mcu_mode = McuMode.STOCK
        self.t0_s: float | None = None
        self.last_tau = -1.0

    def update(self, now_s: float, last: OutputImage | None) -> InputImage:
        img = self.image
        k = self.k
        self.k = k + 1
        if self.t0_s is None:
            self.t0_s = now_s
        t = now_s - self.t0_s
        tau = math.fmod(t, SCRIPT_PERIOD_S)
        # Operator buttons fire on the scan that crosses their time (a real
        # clock may skip the exact grid point); the program takes the edge.
        prev, self.last_tau = self.last_tau, tau
        crossed = tau < prev  # wrapped into a new round
        if k % 2 == 0:  # navigation writes at 50 Hz
            nav = img.nav
            nav.sequence += 1
            nav.authority = 1
            nav.linear_mps = 0.6 + 0.4 * math.sin(2 * math.pi * t / 7.0)
            nav.angular_radps = 0.3 * math.sin(2 * math.pi * t / 5.0)
            nav.drum_request = 10.0 <= tau < 20.0
            nav.accepted_s = now_s
        img.operator.arm = (prev < 0.5 or crossed) and tau >= 0.5
        img.panel.reset_button = 0.6 <= tau < 0.8  # the operator confirms the arm at the panel
        img.operator.disable = (prev < 25.0 or crossed) and tau >= 25.0
        if k % 5 == 0:
            img.panel.received_s = now_s
        if k % 2 == 0 and last is not None:  # MCU_Status at 50 Hz
            mcu = img.mcu
            if not (last.transmit_drive_command and last.remote_request):
                self.mcu_mode = McuMode.STOCK
            elif (
                self.mcu_mode is McuMode.STOCK
                and last.left_track_setpoint_mps == 0.0
                and last.right_track_setpoint_mps == 0.0
            ):
                self.mcu_mode = McuMode.REMOTE
            remote = self.mcu_mode is McuMode.REMOTE
            a = 0.12  # first-order lag, ~0.15 s at 20 ms
            mcu.left_track_speed_mps += a * (
                (last.left_track_setpoint_mps if remote else 0.0) - mcu.left_track_speed_mps
            )
            mcu.right_track_speed_mps += a * (
                (last.right_track_setpoint_mps if remote else 0.0) - mcu.right_track_speed_mps
            )
            mcu.drum_speed_rps += a * (
                (last.drum_setpoint_rps if remote else 0.0) - mcu.drum_speed_rps
            )
            mcu.mode = self.mcu_mode
            mcu.received_s = now_s
        elif last is None:
            img.mcu.mode = McuMode.STOCK
            img.mcu.received_s = now_s
        return img


class StandInProgram:
    """Used only when plc.program cannot be imported: a program of similar
    shape (edges, a timer, two ramps, one output image per scan)."""

    def __init__(self, config: TurnerConfig) -> None:
        self.config = config
        self.mode = Mode.STOCK
        self.arm = R_TRIG()
        self.disable = R_TRIG()
        self.ack_timeout = TON(PT=config.handoff.ack_timeout_s)
        self.v = RAMP(initial=0.0)
        self.w = RAMP(initial=0.0)

    def scan(self, image: InputImage, now_s: float) -> OutputImage:
        lim = self.config.limits.drum_off
        arm = self.arm(CLK=image.operator.arm)
        disable = self.disable(CLK=image.operator.disable)
        if self.mode is Mode.STOCK and arm:
            self.mode = Mode.ARMING
        elif self.mode is Mode.ARMING:
            if image.mcu.mode is McuMode.REMOTE:
                self.mode = Mode.AUTO
            elif self.ack_timeout(IN=True, now_s=now_s):
                self.mode = Mode.STOCK
        elif self.mode is Mode.AUTO and (disable or image.mcu.mode is not McuMode.REMOTE):
            self.mode = Mode.DISABLING
        elif self.mode is Mode.DISABLING and self.v.OUT == 0.0 and self.w.OUT == 0.0:
            self.mode = Mode.STOCK
        if self.mode is not Mode.ARMING:
            self.ack_timeout(IN=False, now_s=now_s)
        auto = self.mode is Mode.AUTO
        v_target = max(-lim.max_reverse_mps, min(image.nav.linear_mps, lim.max_linear_mps))
        w_target = max(-lim.max_angular_radps, min(image.nav.angular_radps, lim.max_angular_radps))
        v = self.v(v_target if auto else 0.0, lim.linear_accel_mps2, lim.linear_decel_mps2, now_s)
        w = self.w(
            w_target if auto else 0.0, lim.angular_accel_radps2, lim.angular_decel_radps2, now_s
        )
        half_b = self.config.machine.track_gauge_m / 2
        active = self.mode in (Mode.ARMING, Mode.AUTO, Mode.DISABLING)
        return OutputImage(
            mode=self.mode,
            transmit_drive_command=active,
            remote_request=active,
            left_track_setpoint_mps=v - w * half_b,
            right_track_setpoint_mps=v + w * half_b,
            linear_setpoint_mps=v,
            angular_setpoint_radps=w,
        )


def _program_factory(kind: str) -> tuple[str, Callable[[TurnerConfig], Any]]:
    if kind in ("auto", "real"):
        try:
            from plc.program import TurnerProgram
        except ImportError as err:
            if kind == "real":
                raise
            print(
                f"perf scan: plc.program not importable ({err}); using the stand-in program",
                file=sys.stderr,
            )
        else:
            return "plc.program.TurnerProgram", TurnerProgram
    return "stand-in (benchmarks.scan.StandInProgram)", StandInProgram


class ScriptedCycle:
    """The host's cycle for the benchmark: inputs -> program -> outputs."""

    def __init__(self, program: Any, samples: int = 0) -> None:
        self.program = program
        self.inputs = ScriptedInputs()
        self.last: OutputImage | None = None
        self.modes: Counter[str] = Counter()
        self.exec_ns = array("q", bytes(8 * samples))
        self.n = 0

    def __call__(self, now_s: float) -> None:
        image = self.inputs.update(now_s, self.last)
        self.last = self.program.scan(image, now_s)
        self.modes[self.last.mode.name] += 1

    def timed(self, now_s: float) -> None:
        """As ``__call__``, timing only the program's ``scan``."""
        image = self.inputs.update(now_s, self.last)
        t = time.perf_counter_ns()
        out = self.program.scan(image, now_s)
        self.exec_ns[self.n] = time.perf_counter_ns() - t
        self.n += 1
        self.last = out
        self.modes[out.mode.name] += 1


# -- measurements -----------------------------------------------------------------


def _us(values_s: Any) -> dict[str, float]:
    a = np.asarray(values_s, dtype=float) * 1e6
    if a.size == 0:
        return {"p50": 0.0, "p90": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "p50": round(float(np.percentile(a, 50)), 1),
        "p90": round(float(np.percentile(a, 90)), 1),
        "p99": round(float(np.percentile(a, 99)), 1),
        "max": round(float(a.max()), 1),
    }


def measure_program(
    factory: Callable[[TurnerConfig], Any], config: TurnerConfig, scans: int
) -> dict[str, Any]:
    """Time ``scan()`` of the program over ``scans`` virtual-clock scans."""
    period = config.runtime.period_s
    cycle = ScriptedCycle(factory(config), samples=scans)
    task = ScanTask(
        period, cycle.timed, VirtualClock(), config.runtime.overrun_fault_count, history=1
    )
    gc0 = sum(s["collections"] for s in gc.get_stats())
    stats = task.run(max_scans=scans)
    if stats.errors:
        raise RuntimeError(f"the program raised during the benchmark: {task.last_error!r}")
    exec_s = np.frombuffer(cycle.exec_ns, dtype=np.int64)[: cycle.n] * 1e-9
    return {
        "scans": cycle.n,
        "virtual_duration_s": round(cycle.n * period, 3),
        "exec_us": {**_us(exec_s), "mean": round(float(exec_s.mean()) * 1e6, 1)},
        "scans_per_mode": dict(sorted(cycle.modes.items())),
        "gc_collections": sum(s["collections"] for s in gc.get_stats()) - gc0,
    }


def _gil_load(stop: threading.Event) -> None:
    from dbc import load_database

    frames = []
    for msg in load_database().messages:
        values = {s.name: (s.minimum if s.minimum is not None else 0) for s in msg.signals}
        frames.append((msg, msg.encode(values, strict=False)))
    while not stop.is_set():
        for msg, data in frames:
            msg.decode(data)


def measure_runtime(
    cycle: Callable[[float], None],
    config: TurnerConfig,
    duration_s: float,
    clock: MonotonicClock,
    rt_priority: int,
    label: str,
    baseline_s: float = 0.0,
    block_s: float = 5.0,
) -> tuple[dict[str, Any], dict[str, Any] | None, bool]:
    """Run ``cycle`` in a real ScanTask thread for ``duration_s`` in blocks of
    ``block_s``, each preceded by a block of the empty-cycle floor (``baseline_s``
    in all) in the same task: floor, runtime, floor, runtime, ...; returns the
    runtime's figures, the floor's (None without a baseline) and whether the
    priority was applied."""
    period = config.runtime.period_s
    rounds = max(1, math.ceil(duration_s / block_s))
    run_block, floor_block = duration_s / rounds, baseline_s / rounds
    empty = [False]

    def dispatch(now_s: float) -> None:
        if not empty[0]:
            cycle(now_s)

    total_s = duration_s + baseline_s
    task = ScanTask(
        period,
        dispatch,
        clock,
        config.runtime.overrun_fault_count,
        history=int(total_s / period) + 64 * rounds + 16,
        name=f"perf-{label}",
        rt_priority=rt_priority,
    )
    blocks: dict[str, list[tuple[int, int, int, int, float]]] = {"floor": [], "runtime": []}
    cpu0 = time.process_time()
    t0 = time.monotonic()
    task.start()
    try:
        for r in range(rounds):
            for name, length in (("floor", floor_block), ("runtime", run_block)):
                if length <= 0:
                    continue
                empty[0] = name == "floor"
                st = task.stats
                b0 = (st.scans, st.overruns, st.skipped_deadlines, time.monotonic())
                time.sleep(length)
                st = task.stats
                blocks[name].append(
                    (b0[0], st.scans, st.overruns - b0[1], st.skipped_deadlines - b0[2], b0[3])
                )
            st = task.stats
            print(
                f"perf scan [{label}]: round {r + 1}/{rounds}, {time.monotonic() - t0:5.1f} s, "
                f"{st.scans} scans, {st.overruns} overruns, max jitter "
                f"{st.max_jitter_s * 1e3:.2f} ms",
                file=sys.stderr,
                flush=True,
            )
    finally:
        task.stop()
    cpu_s = time.process_time() - cpu0
    st = task.stats
    jitter, execs = task.recent_jitter_s(), task.recent_exec_s()
    offset = st.scans - len(jitter)

    def pooled(name: str) -> tuple[list[float], list[float]]:
        js: list[float] = []
        es: list[float] = []
        for s0, s1, *_ in blocks[name]:
            js += jitter[max(s0 - offset, 0) : max(s1 - offset, 0)]
            es += execs[max(s0 - offset, 0) : max(s1 - offset, 0)]
        return js, es

    def figures(name: str) -> dict[str, Any]:
        js, es = pooled(name)
        return {
            "scans": sum(b[1] - b[0] for b in blocks[name]),
            "blocks": len(blocks[name]),
            "overruns": sum(b[2] for b in blocks[name]),
            "skipped_deadlines": sum(b[3] for b in blocks[name]),
            "jitter_us": _us(js),
            "exec_us": _us(es),
        }

    result = figures("runtime")
    result.update(
        {
            "duration_s": round(time.monotonic() - t0, 2),
            "max_consecutive_overruns": st.max_consecutive_overruns,
            "overrun_fault": task.overrun_fault,
            "cycle_errors": st.errors,
            "process_cpu_s": round(cpu_s, 2),
        }
    )
    if task.last_error is not None:
        result["last_error"] = repr(task.last_error)
    floor = figures("floor") if blocks["floor"] else None
    return result, floor, task.rt_applied or rt_priority <= 0


def measure(
    config: TurnerConfig,
    scans: int = 20_000,
    duration_s: float = 60.0,
    baseline_s: float = 10.0,
    program: str = "auto",
    spin_us: float | None = None,
    switch_interval_s: float | None = None,
    rt_priority: int = 0,
    block_s: float = 5.0,
    gil_load: bool = False,
) -> dict[str, Any]:
    """Both measurements as one dict (progress on stderr); ``runtime.cycle_errors``
    counts the cycles that raised."""
    if scans < 1 or not duration_s > 0 or baseline_s < 0:
        raise ValueError("scans and duration_s must be > 0, baseline_s >= 0")
    name, factory = _program_factory(program)
    switch_s = (
        switch_interval_s if switch_interval_s is not None else config.runtime.switch_interval_s
    )
    previous_switch = apply_switch_interval(switch_s)
    clock = MonotonicClock() if spin_us is None else MonotonicClock(spin_us * 1e-6)

    print(f"perf scan: timing {scans} scans of {name} (virtual clock)", file=sys.stderr)
    program_result = measure_program(factory, config, scans)

    load_stop = threading.Event()
    load = None
    if gil_load:
        load = threading.Thread(target=_gil_load, args=(load_stop,), name="gil-load", daemon=True)
        load.start()
    try:
        cycle = ScriptedCycle(factory(config))
        runtime, baseline, rt_ok = measure_runtime(
            cycle,
            config,
            duration_s,
            clock,
            rt_priority,
            "runtime",
            baseline_s=baseline_s,
            block_s=block_s,
        )
        runtime["scans_per_mode"] = dict(sorted(cycle.modes.items()))
    finally:
        load_stop.set()
        if load is not None:
            load.join()
        apply_switch_interval(previous_switch)

    result = {
        "benchmark": "scan",
        "program_under_test": name,
        "period_s": config.runtime.period_s,
        "program": program_result,
        "runtime": runtime,
        "platform_baseline": baseline,
        # The runtime's jitter p99 over the empty-task floor's, interleaved in one run.
        "ratio_to_floor": (
            {"runtime": round(runtime["jitter_us"]["p99"] / baseline["jitter_us"]["p99"], 3)}
            if baseline and baseline["jitter_us"]["p99"] > 0
            else None
        ),
        "settings": {
            "clock": "MonotonicClock",
            "spin_us": round(clock.spin_s * 1e6, 1),
            "switch_interval_s": switch_s,
            "rt_priority": rt_priority if rt_ok else f"{rt_priority} (refused)",
            "gil_load": bool(gil_load),
        },
        "host": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "kernel": platform.release(),
            "cpus": os.cpu_count(),
        },
    }
    return result


def print_table(r: dict[str, Any]) -> None:
    p, rt, b = r["program"], r["runtime"], r["platform_baseline"]
    print(
        f"program {r['program_under_test']}: {p['scans']} scans, exec p50/p99/max "
        f"{p['exec_us']['p50']}/{p['exec_us']['p99']}/{p['exec_us']['max']} µs"
    )
    print(
        f"runtime {r['period_s'] * 1e3:.1f} ms, {rt['scans']} scans in {rt['duration_s']} s: "
        f"jitter p50/p99/max {rt['jitter_us']['p50']}/{rt['jitter_us']['p99']}/"
        f"{rt['jitter_us']['max']} µs, overruns {rt['overruns']}, exec p50/p99/max "
        f"{rt['exec_us']['p50']}/{rt['exec_us']['p99']}/{rt['exec_us']['max']} µs"
    )
    if b:
        print(
            f"baseline (empty cycle): jitter p50/p99/max {b['jitter_us']['p50']}/"
            f"{b['jitter_us']['p99']}/{b['jitter_us']['max']} µs, overruns {b['overruns']}"
        )
    print(f"settings: {r['settings']}")

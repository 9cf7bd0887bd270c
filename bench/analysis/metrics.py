"""Metrics of a bench run from what the run left on disk.

Inputs: the MCU simulator's truth CSV (the plant's true pose and speeds),
the bus log (candump ``.log`` from the hub, decoded with the DBC), the
navigation command script and the target path. Everything is put on one
time axis, *scenario time*: 0 is the start of the navigation commands.

* Time alignment. The bus log stamps frames with the hub's wall clock; the
  truth CSV has its own monotonic ``t_s`` and a ``unix_s`` column, whose
  median offset maps it onto the same clock. ``t0_unix_s`` (the wall-clock
  time the script started, from the runner) fixes scenario time 0; without
  it 0 is the first truth row, and the script is placed by matching its first
  moving command with the first moving setpoint on the bus. A truth file
  without ``unix_s`` is assumed to start at 0 (an approximation).
* 2D error: the distance of the true position to the target path: the
  nearest point on the stretch of polyline around the progress made (so the
  lemniscate's other branch does not count where the two cross), not a
  time-matched target point. Max and time-weighted RMS over the *following
  window*: from
  the first motion (either track faster than ``standstill_mps``) to the path's
  end (the progress along the path, tracked locally so the lemniscate's
  crossing cannot make it jump, reaches the path's length) or the last
  motion, whichever comes first. Standing still before the start and
  anything after the end are excluded. Also its time-weighted 95th
  percentile.
* Limit violations: PLC_DriveCommand frames on the bus whose track setpoint
  exceeds the configured ``max_track_speed_mps`` (the drum-on set when the
  frame's drum setpoint is above 0, drum-off otherwise) or whose drum
  setpoint exceeds ``max_drum_speed_rps``, by more than half a DBC step.
* PLC modes: the sequence its PLC_DriveCommand frames report, and the number
  of entries into a safety reaction (SAFE_STOP, FAULT) among them.
* Clean disable: the MCU_Status frames reporting STOCK after the disable
  request; PLC frames later than the one that ends the handoff (the PLC's
  STOCK_CONFIRMATIONS-th) plus ``grace_s`` (the PLC needs one scan to see it)
  are ``plc_frames_after_disable``; ``disable_to_stock_s`` runs to the first.
  If the MCU never reports STOCK, the reference is the request plus the
  handoff's ``disable_timeout_s``.

Malformed truth rows and bus lines are counted and dropped, never fatal.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import can
import numpy as np

from bench.commands import CommandRow, read_script, script_arrays
from bench.paths import TargetPath
from dbc import load_database
from dbc.contract import DRIVE_COMMAND_ID, MCU_STATUS_ID, McuMode, Mode
from plc.config import STOCK_CONFIRMATIONS, TurnerConfig

TRUTH_REQUIRED = ("t_s", "x_m", "y_m", "yaw_rad", "left_mps", "right_mps", "drum_rps")
FRAME_GAP_S = 0.1  # no frame for this long: the sender counts as silent
DISABLE_GRACE_S = 0.05  # one PLC scan plus hub latency and scheduling slack
TRACK_TOLERANCE_MPS = 0.0005  # half the DBC step of a track setpoint
DRUM_TOLERANCE_RPS = 0.01  # half the DBC step of the drum setpoint
MOVING_COMMAND_MPS = 1e-3
END_TOLERANCE_M = 0.005  # progress this close to the path's length: the end is reached


@dataclass
class Truth:
    """The plant's true state; ``t_s`` on scenario time after ``load_run``."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    left_mps: np.ndarray
    right_mps: np.ndarray
    drum_rps: np.ndarray
    mcu_mode: np.ndarray  # str per row ("" when absent)
    unix_s: np.ndarray | None = None
    bad_rows: int = 0

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class DriveFrames:
    """Decoded PLC_DriveCommand frames."""

    t_s: np.ndarray
    left_mps: np.ndarray
    right_mps: np.ndarray
    drum_rps: np.ndarray
    remote_request: np.ndarray
    plc_mode: np.ndarray


@dataclass
class StatusFrames:
    """Decoded MCU_Status frames."""

    t_s: np.ndarray
    mode: np.ndarray
    left_mps: np.ndarray
    right_mps: np.ndarray
    drum_rps: np.ndarray
    estop: np.ndarray


@dataclass
class BusLog:
    drive: DriveFrames
    status: StatusFrames
    frames: int = 0
    malformed: int = 0


@dataclass
class ErrorTrace:
    """2D error per truth sample and the following window."""

    t_s: np.ndarray
    error_m: np.ndarray
    cross_track_m: np.ndarray
    s_m: np.ndarray
    following: np.ndarray  # bool mask: inside the window
    start_s: float | None
    end_s: float | None


@dataclass
class RunData:
    """Everything plots and the summary need, on scenario time."""

    scenario: str
    truth: Truth
    bus: BusLog
    config: TurnerConfig
    path: TargetPath | None = None
    script: dict[str, np.ndarray] | None = None
    error: ErrorTrace | None = None
    events: list[tuple[float, str]] = field(default_factory=list)
    disable_s: float | None = None
    first_event_s: float | None = None
    metrics: dict[str, object] = field(default_factory=dict)


# -- reading -------------------------------------------------------------------
def _float(value: str | None) -> float:
    if value is None:
        raise ValueError("missing")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError("not finite")
    return x


def read_truth(path: str | Path) -> Truth:
    """Read the truth CSV; extra columns are ignored, rows that do not parse
    (a torn last line of a killed simulator) or go back in time are dropped."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in TRUTH_REQUIRED if c not in header]
        if missing:
            raise ValueError(f"{path}: truth CSV lacks column(s) {', '.join(missing)}")
        has_unix = "unix_s" in header
        cols: dict[str, list[float]] = {c: [] for c in (*TRUTH_REQUIRED, "unix_s")}
        modes: list[str] = []
        bad = 0
        last_t = -math.inf
        for row in reader:
            row = {(k or "").strip(): v for k, v in row.items()}
            try:
                values = {c: _float(row.get(c)) for c in TRUTH_REQUIRED}
                if has_unix:
                    values["unix_s"] = _float(row.get("unix_s"))
            except (TypeError, ValueError):
                bad += 1
                continue
            if values["t_s"] <= last_t:
                bad += 1
                continue
            last_t = values["t_s"]
            for c, v in values.items():
                cols[c].append(v)
            modes.append((row.get("mcu_mode") or "").strip())
    arr = {c: np.asarray(v, dtype=float) for c, v in cols.items()}
    return Truth(
        t_s=arr["t_s"],
        x_m=arr["x_m"],
        y_m=arr["y_m"],
        yaw_rad=arr["yaw_rad"],
        left_mps=arr["left_mps"],
        right_mps=arr["right_mps"],
        drum_rps=arr["drum_rps"],
        mcu_mode=np.asarray(modes, dtype=object),
        unix_s=arr["unix_s"] if has_unix else None,
        bad_rows=bad,
    )


def _candump_frames(path: Path) -> Iterable[can.Message | None]:
    """Frames of a candump .log, parsed line by line with python-can's own
    reader so a torn or garbled line yields None (counted) instead of ending
    the log."""
    with open(path, errors="replace") as f:
        for line in f:
            if not line.strip():
                continue
            try:
                msgs = list(can.CanutilsLogReader(io.StringIO(line)))
            except (ValueError, IndexError, TypeError):
                yield None
                continue
            yield from (msgs or [None])


def _other_frames(path: Path) -> Iterable[can.Message | None]:
    try:
        with can.LogReader(str(path)) as reader:
            yield from reader
    except (ValueError, OSError, EOFError, can.CanError):
        yield None  # the rest of a damaged binary log is lost; counted once


def read_bus_log(path: str | Path) -> BusLog:
    """Decode PLC_DriveCommand and MCU_Status from a bus log (times: the
    log's own wall-clock timestamps). Frames with the wrong DLC or that do
    not decode are counted as malformed; other IDs are only counted."""
    path = Path(path)
    db = load_database()
    drive_msg = db.get_message_by_frame_id(DRIVE_COMMAND_ID)
    status_msg = db.get_message_by_frame_id(MCU_STATUS_ID)
    drive: list[tuple[float, ...]] = []
    status: list[tuple[float, ...]] = []
    frames = malformed = 0
    source = _candump_frames(path) if path.suffix.lower() == ".log" else _other_frames(path)
    for msg in source:
        if msg is None:
            malformed += 1
            continue
        frames += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            continue
        fid = msg.arbitration_id
        if fid not in (DRIVE_COMMAND_ID, MCU_STATUS_ID):
            continue
        spec = drive_msg if fid == DRIVE_COMMAND_ID else status_msg
        if len(msg.data) != spec.length:
            malformed += 1
            continue
        try:
            sig = spec.decode(bytes(msg.data), decode_choices=False)
        except Exception:  # noqa: BLE001 - cantools raises several kinds; all mean "bad frame"
            malformed += 1
            continue
        if fid == DRIVE_COMMAND_ID:
            drive.append(
                (
                    msg.timestamp,
                    sig["LeftTrackSetpoint"],
                    sig["RightTrackSetpoint"],
                    sig["DrumSetpoint"],
                    sig["RemoteRequest"],
                    sig["PlcMode"],
                )
            )
        else:
            status.append(
                (
                    msg.timestamp,
                    sig["McuMode"],
                    sig["LeftTrackSpeed"],
                    sig["RightTrackSpeed"],
                    sig["DrumSpeed"],
                    sig["EStopActive"],
                )
            )
    d = np.asarray(drive, dtype=float).reshape(-1, 6)
    s = np.asarray(status, dtype=float).reshape(-1, 6)
    return BusLog(
        drive=DriveFrames(d[:, 0], d[:, 1], d[:, 2], d[:, 3], d[:, 4] > 0.5, d[:, 5].astype(int)),
        status=StatusFrames(s[:, 0], s[:, 1].astype(int), s[:, 2], s[:, 3], s[:, 4], s[:, 5] > 0.5),
        frames=frames,
        malformed=malformed,
    )


# -- computing -----------------------------------------------------------------
def body_velocity(truth: Truth, half_window: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """True body speed (m/s, signed along the heading) and yaw rate (rad/s)
    from the pose, so slip shows as the real motion, not the track speeds.

    Central differences over +-half_window samples (0.1 s at 100 Hz): the
    simulator's log times jitter with the machine's stalls, and a one-sample
    derivative turns that jitter into spikes."""
    n = len(truth)
    if n < 2:
        return np.zeros(n), np.zeros(n)
    k = max(1, min(half_window, (n - 1) // 2))
    hi = np.minimum(np.arange(n) + k, n - 1)
    lo = np.maximum(np.arange(n) - k, 0)
    dt = truth.t_s[hi] - truth.t_s[lo]
    dt = np.where(dt > 0, dt, np.inf)
    yaw = np.unwrap(truth.yaw_rad)
    vx = (truth.x_m[hi] - truth.x_m[lo]) / dt
    vy = (truth.y_m[hi] - truth.y_m[lo]) / dt
    v = vx * np.cos(truth.yaw_rad) + vy * np.sin(truth.yaw_rad)
    w = (yaw[hi] - yaw[lo]) / dt
    return v, w


def _moving(truth: Truth, standstill_mps: float) -> np.ndarray:
    return np.maximum(np.abs(truth.left_mps), np.abs(truth.right_mps)) > standstill_mps


def _rms(t: np.ndarray, e: np.ndarray) -> float:
    if len(e) < 2 or t[-1] <= t[0]:
        return float(np.sqrt(np.mean(e * e)))
    e2 = e * e
    return float(np.sqrt(np.sum(0.5 * (e2[1:] + e2[:-1]) * np.diff(t)) / (t[-1] - t[0])))


def _p95(t: np.ndarray, e: np.ndarray) -> float:
    """The 95th percentile of the error over time (samples weighted by their interval)."""
    if len(e) < 2:
        return float(np.percentile(e, 95))
    w = np.empty(len(t))
    w[1:-1] = 0.5 * (t[2:] - t[:-2])
    w[0], w[-1] = 0.5 * (t[1] - t[0]), 0.5 * (t[-1] - t[-2])
    order = np.argsort(e)
    cum = np.cumsum(w[order])
    i = int(np.searchsorted(cum, 0.95 * cum[-1]))
    return float(e[order][min(i, len(e) - 1)])


def path_error(truth: Truth, path: TargetPath, standstill_mps: float = 0.01) -> ErrorTrace:
    """2D error of the true position against ``path`` and the following window."""
    xy = np.column_stack([truth.x_m, truth.y_m])
    if len(xy) == 0:
        empty = np.zeros(0)
        return ErrorTrace(empty, empty, empty, empty, np.zeros(0, bool), None, None)
    proj = path.project_along(xy)
    moving = _moving(truth, standstill_mps)
    following = np.zeros(len(truth), dtype=bool)
    start_s = end_s = None
    if moving.any():
        i0 = int(np.argmax(moving))
        i_last = len(moving) - 1 - int(np.argmax(moving[::-1]))
        reached = np.nonzero(proj.s_m[i0:] >= path.length_m - END_TOLERANCE_M)[0]
        i1 = min(i_last, i0 + int(reached[0])) if len(reached) else i_last
        if i1 >= i0:
            following[i0 : i1 + 1] = True
            start_s, end_s = float(truth.t_s[i0]), float(truth.t_s[i1])
    return ErrorTrace(
        truth.t_s, proj.distance_m, proj.cross_track_m, proj.s_m, following, start_s, end_s
    )


def limit_violations(drive: DriveFrames, config: TurnerConfig) -> int:
    """PLC_DriveCommand frames above the configured track or drum limit."""
    lim = config.limits
    track = np.maximum(np.abs(drive.left_mps), np.abs(drive.right_mps))
    limit = np.where(
        drive.drum_rps > 0, lim.drum_on.max_track_speed_mps, lim.drum_off.max_track_speed_mps
    )
    bad = (track > limit + TRACK_TOLERANCE_MPS) | (
        drive.drum_rps > lim.max_drum_speed_rps + DRUM_TOLERANCE_RPS
    )
    return int(np.count_nonzero(bad))


def enum_label(names: type, value: int) -> str:
    """The name of ``value`` in the value table ``names``; an unknown code as its number."""
    try:
        return names(int(value)).name
    except ValueError:
        return str(int(value))


def mode_intervals(
    t_s: np.ndarray,
    values: np.ndarray,
    names: type,
    span: tuple[float, float],
    gap_s: float = FRAME_GAP_S,
    silent: str = "SILENT",
) -> list[tuple[float, float, str]]:
    """(start, end, label) spans of a mode signal over ``span``; where no frame
    came for ``gap_s`` the label is ``silent``."""
    out: list[tuple[float, float, str]] = []

    def add(a: float, b: float, label: str) -> None:
        if b <= a:
            return
        if out and out[-1][2] == label and abs(out[-1][1] - a) < 1e-9:
            out[-1] = (out[-1][0], b, label)
        else:
            out.append((a, b, label))

    t0, t1 = span
    if len(t_s) == 0:
        add(t0, t1, silent)
        return out

    add(t0, float(t_s[0]), silent)
    for i in range(len(t_s)):
        a = float(t_s[i])
        nxt = float(t_s[i + 1]) if i + 1 < len(t_s) else t1
        if nxt - a > gap_s:
            add(a, a + gap_s, enum_label(names, values[i]))
            add(a + gap_s, nxt, silent)
        else:
            add(a, nxt, enum_label(names, values[i]))
    return out


def _first_moving(t: np.ndarray, speed: np.ndarray) -> float | None:
    idx = np.nonzero(np.abs(speed) > MOVING_COMMAND_MPS)[0]
    return float(t[idx[0]]) if len(idx) else None


def _shift_truth(truth: Truth, t0_unix_s: float | None) -> tuple[Truth, float | None]:
    """Truth on scenario time; returns it and the wall-clock time of 0."""
    if len(truth) == 0:
        return truth, t0_unix_s
    if truth.unix_s is not None:
        offset = float(np.median(truth.unix_s - truth.t_s))  # wall clock - monotonic
        t0 = t0_unix_s if t0_unix_s is not None else float(truth.t_s[0]) + offset
        return replace(truth, t_s=truth.t_s + offset - t0), t0
    return replace(truth, t_s=truth.t_s - truth.t_s[0]), t0_unix_s


def _shift_bus(bus: BusLog, t0_unix_s: float) -> BusLog:
    return replace(
        bus,
        drive=replace(bus.drive, t_s=bus.drive.t_s - t0_unix_s),
        status=replace(bus.status, t_s=bus.status.t_s - t0_unix_s),
    )


def load_run(
    truth_csv: str | Path,
    bus_log: str | Path,
    path: TargetPath | None = None,
    script: Sequence[CommandRow] | str | Path | None = None,
    config: TurnerConfig | None = None,
    scenario: str = "run",
    t0_unix_s: float | None = None,
    script_start_s: float | None = None,
    events: Sequence[tuple[float, str]] = (),
    disable_s: float | None = None,
    first_event_s: float | None = None,
) -> RunData:
    """Read a run's files, align them on scenario time and compute the metrics.

    ``events``, ``disable_s`` and ``first_event_s`` are on scenario time
    (``disable_s``: when the disable was requested, e.g. the maintenance
    switch; ``first_event_s``: the reference of the scenario's expectations)."""
    cfg = config or TurnerConfig()
    truth, t0 = _shift_truth(read_truth(truth_csv), t0_unix_s)
    bus = read_bus_log(bus_log)
    if t0 is None:
        stamps = np.concatenate([bus.drive.t_s, bus.status.t_s])
        t0 = float(stamps.min()) if len(stamps) else 0.0
    bus = _shift_bus(bus, t0)
    rows = read_script(script) if isinstance(script, str | Path) else script
    arrays = script_arrays(list(rows)) if rows is not None else None
    if arrays is not None:
        if script_start_s is None:
            script_start_s = 0.0
            if t0_unix_s is None:
                first_cmd = _first_moving(
                    arrays["t_s"], np.abs(arrays["linear_mps"]) + np.abs(arrays["angular_radps"])
                )
                first_sp = _first_moving(
                    bus.drive.t_s,
                    np.maximum(np.abs(bus.drive.left_mps), np.abs(bus.drive.right_mps)),
                )
                if first_cmd is not None and first_sp is not None:
                    script_start_s = first_sp - first_cmd
        arrays["t_s"] = arrays["t_s"] + script_start_s
    error = path_error(truth, path, cfg.limits.standstill_mps) if path is not None else None
    data = RunData(
        scenario, truth, bus, cfg, path, arrays, error, list(events), disable_s, first_event_s
    )
    data.metrics = compute_metrics(data)
    return data


def run_span(data: RunData) -> tuple[float, float]:
    stamps = [a for a in (data.truth.t_s, data.bus.drive.t_s, data.bus.status.t_s) if len(a)]
    if not stamps:
        return 0.0, 0.0
    return float(min(a[0] for a in stamps)), float(max(a[-1] for a in stamps))


def final_mcu_mode(data: RunData) -> str | None:
    if len(data.bus.status.t_s):
        return enum_label(McuMode, data.bus.status.mode[-1])
    if len(data.truth.mcu_mode) and data.truth.mcu_mode[-1]:
        return str(data.truth.mcu_mode[-1])
    return None


def disable_metrics(data: RunData, grace_s: float = DISABLE_GRACE_S) -> dict[str, object]:
    """How the clean disable went (all None without a disable request)."""
    out: dict[str, object] = {
        "disable_s": data.disable_s,
        "disable_to_stock_s": None,
        "plc_frames_after_disable": None,
        "plc_silent_after_disable_s": None,
    }
    if data.disable_s is None:
        return out
    st, dr = data.bus.status, data.bus.drive
    stock = st.t_s[(st.t_s >= data.disable_s) & (st.mode == int(McuMode.STOCK))]
    if len(stock):
        out["disable_to_stock_s"] = float(stock[0]) - data.disable_s
        # The PLC ends the handoff on its STOCK_CONFIRMATIONS-th stock report
        # (plc/program.py): a late second report (an MCU behind on its cycle)
        # rightly keeps its withdrawal frames on the bus until then.
        reference = float(stock[min(STOCK_CONFIRMATIONS, len(stock)) - 1])
    else:
        reference = data.disable_s + data.config.handoff.disable_timeout_s
    out["plc_frames_after_disable"] = int(np.count_nonzero(dr.t_s > reference + grace_s))
    later = dr.t_s[dr.t_s >= data.disable_s]
    out["plc_silent_after_disable_s"] = float(later[-1] - data.disable_s) if len(later) else 0.0
    return out


SAFETY_REACTIONS = frozenset({Mode.SAFE_STOP.name, Mode.FAULT.name})


def plc_modes(drive: DriveFrames) -> list[str]:
    """The PLC's modes in the order its own frames report them (each once per entry)."""
    modes: list[str] = []
    for code in drive.plc_mode:
        label = enum_label(Mode, code)
        if not modes or modes[-1] != label:
            modes.append(label)
    return modes


def safety_reactions(modes: Sequence[str]) -> int:
    """Entries into a safety reaction (SAFE_STOP or FAULT) in a mode sequence."""
    return sum(label in SAFETY_REACTIONS for label in modes)


def mode_metrics(data: RunData) -> dict[str, object]:
    """The PLC's modes in the order its own frames report them, and how often it
    entered a safety reaction (SAFE_STOP or FAULT). A run that exits cleanly can
    still have safe-stopped on the way (a starved MCU's status lost, say); only
    the mode sequence tells that run from one that went as the scenario says."""
    modes = plc_modes(data.bus.drive)
    return {"plc_modes": modes, "plc_safety_reactions": safety_reactions(modes)}


def event_metrics(data: RunData) -> dict[str, object]:
    """Reaction to the scenario's first event: when the machine stopped for
    good, how fast it still went, when the PLC fell silent."""
    out: dict[str, object] = {
        "first_event_s": data.first_event_s,
        "stopped_after_event_s": None,
        "peak_track_speed_after_event_mps": None,
        "plc_silent_after_event_s": None,
    }
    t_ev = data.first_event_s
    if t_ev is None:
        return out
    tr = data.truth
    after = tr.t_s >= t_ev
    if after.any():
        moving = _moving(tr, data.config.limits.standstill_mps) & after
        last = tr.t_s[moving][-1] if moving.any() else t_ev
        out["stopped_after_event_s"] = float(last - t_ev)
        out["peak_track_speed_after_event_mps"] = float(
            np.max(np.maximum(np.abs(tr.left_mps[after]), np.abs(tr.right_mps[after])))
        )
    later = data.bus.drive.t_s[data.bus.drive.t_s >= t_ev]
    out["plc_silent_after_event_s"] = float(later[-1] - t_ev) if len(later) else 0.0
    return out


def _max_abs(*arrays: np.ndarray) -> float | None:
    vals = [float(np.max(np.abs(a))) for a in arrays if len(a)]
    return max(vals) if vals else None


def compute_metrics(data: RunData) -> dict[str, object]:
    """The figures summary.json reports (JSON-ready: floats, ints, str, None)."""
    t0, t1 = run_span(data)
    m: dict[str, object] = {
        "scenario": data.scenario,
        "duration_s": t1 - t0,
        "max_2d_error_m": None,
        "rms_2d_error_m": None,
        "p95_2d_error_m": None,
        "following_start_s": None,
        "following_end_s": None,
        "path_length_m": data.path.length_m if data.path is not None else None,
        "final_position_error_m": None,
        "limit_violations": limit_violations(data.bus.drive, data.config),
        "final_mcu_mode": final_mcu_mode(data),
        "max_track_setpoint_mps": _max_abs(data.bus.drive.left_mps, data.bus.drive.right_mps),
        "max_track_speed_mps": _max_abs(data.truth.left_mps, data.truth.right_mps),
        "max_drum_setpoint_rps": _max_abs(data.bus.drive.drum_rps),
        "max_drum_speed_rps": _max_abs(data.truth.drum_rps),
        "plc_frames": len(data.bus.drive.t_s),
        "mcu_status_frames": len(data.bus.status.t_s),
        "bus_frames": data.bus.frames,
        "malformed_bus_frames": data.bus.malformed,
        "truth_samples": len(data.truth),
        "bad_truth_rows": data.truth.bad_rows,
    }
    err = data.error
    if err is not None and err.following.any():
        e = err.error_m[err.following]
        m["max_2d_error_m"] = float(e.max())
        m["rms_2d_error_m"] = _rms(err.t_s[err.following], e)
        m["p95_2d_error_m"] = _p95(err.t_s[err.following], e)
        m["following_start_s"], m["following_end_s"] = err.start_s, err.end_s
    if data.path is not None and len(data.truth):
        end = data.path.point_at(data.path.length_m)
        m["final_position_error_m"] = float(
            math.hypot(data.truth.x_m[-1] - end[0], data.truth.y_m[-1] - end[1])
        )
    m.update(disable_metrics(data))
    m.update(event_metrics(data))
    m.update(mode_metrics(data))
    return m


def plc_mode_intervals(data: RunData) -> list[tuple[float, float, str]]:
    return mode_intervals(data.bus.drive.t_s, data.bus.drive.plc_mode, Mode, run_span(data))


def mcu_mode_intervals(data: RunData) -> list[tuple[float, float, str]]:
    return mode_intervals(data.bus.status.t_s, data.bus.status.mode, McuMode, run_span(data))

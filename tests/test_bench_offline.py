"""The offline half of the bench: scenarios, paths, command scripts, metrics,
summary.json and plots, on synthetic run files (no processes).

The synthetic runs are real files in the real formats: a truth CSV as the
MCU simulator writes it and a candump .log written by python-can's
CanutilsLogWriter with frames encoded by cantools from the real DBC and E2E
protected as on the bench.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench import commands, paths
from bench.analysis import metrics, plots, report
from bench.scenario import ScenarioError, available, load_scenario, scenario_from_dict
from dbc import e2e_profile, load_database
from dbc.contract import McuMode, Mode
from nav.script import load_script
from plc.config import TurnerConfig
from safety.e2e import E2ESender
from safety.kinematics import body_to_tracks
from sim.plant import Plant, PlantParams


def _zeros(msg) -> dict:
    return {sig.name: 0 for sig in msg.signals}


def _sender_args(msg) -> dict:
    profile = e2e_profile(msg)
    return {"data_id": profile["data_id"], "ext_bit": profile["ext_bit"]}


CFG = TurnerConfig()
B = CFG.machine.track_gauge_m
T0_UNIX = 1_700_000_000.0  # wall-clock time of scenario time 0 in the synthetic runs
TRUTH_HEADER = (
    "t_s",
    "x_m",
    "y_m",
    "yaw_rad",
    "left_mps",
    "right_mps",
    "drum_rps",
    "left_cmd_mps",
    "right_cmd_mps",
    "mcu_mode",
    "unix_s",
    "extra_col",
)


# -- synthetic run files -------------------------------------------------------
class BusWriter:
    """PLC_DriveCommand / MCU_Status frames into a candump log, E2E protected."""

    def __init__(self, path: Path) -> None:
        self.db = load_database()
        self.writer = can.CanutilsLogWriter(str(path), channel="vcan0")
        self.drive = self.db.get_message_by_name("PLC_DriveCommand")
        self.status = self.db.get_message_by_name("MCU_Status")
        self.drive_e2e = E2ESender(**_sender_args(self.drive))
        self.status_e2e = E2ESender(**_sender_args(self.status))

    def _write(self, frame_id: int, data: bytes, t_unix: float) -> None:
        self.writer.on_message_received(
            can.Message(timestamp=t_unix, arbitration_id=frame_id, data=data, is_extended_id=False)
        )

    def drive_command(
        self,
        t_unix: float,
        left: float,
        right: float,
        drum: float = 0.0,
        mode: Mode = Mode.AUTO,
        remote: bool = True,
    ) -> None:
        raw = self.drive.encode(
            _zeros(self.drive)
            | {
                "RemoteRequest": int(remote),
                "PlcMode": int(mode),
                "LeftTrackSetpoint": left,
                "RightTrackSetpoint": right,
                "DrumSetpoint": drum,
            }
        )
        self._write(0x100, self.drive_e2e.protect(raw), t_unix)

    def mcu_status(
        self, t_unix: float, mode: McuMode, left: float = 0.0, right: float = 0.0, drum: float = 0.0
    ) -> None:
        raw = self.status.encode(
            _zeros(self.status)
            | {
                "McuMode": int(mode),
                "EStopActive": 0,
                "RemoteReady": 1,
                "LeftTrackSpeed": left,
                "RightTrackSpeed": right,
                "DrumSpeed": drum,
                "FaultCode": 0,
            }
        )
        self._write(0x180, self.status_e2e.protect(raw), t_unix)

    def raw(self, t_unix: float, frame_id: int, data: bytes) -> None:
        self._write(frame_id, data, t_unix)

    def close(self) -> None:
        self.writer.stop()


def write_truth(path: Path, rows: list[tuple]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRUTH_HEADER)
        for r in rows:
            w.writerow(r)


def offset_run(tmp_path: Path, path: paths.TargetPath, offset_m: float, speed_mps: float = 0.4):
    """Truth that drives ``path`` exactly ``offset_m`` to its left (at the
    path's speed), a second of standstill before and after; the bus carries
    the matching setpoints and MCU status. Returns (truth_csv, bus_log)."""
    dt = 0.01
    truth, bus_path = tmp_path / "truth.csv", tmp_path / "bus.log"
    bus = BusWriter(bus_path)
    rows = []
    t_move = path.length_m / speed_mps
    times = np.arange(-1.0, t_move + 1.0, dt)
    for i, t in enumerate(times):
        s = min(max(t, 0.0), t_move) * speed_mps
        moving = 0.0 <= t <= t_move
        p = path.point_at(s)
        h = float(np.interp(s, path.s_m, path.heading_rad))
        x, y = p[0] - offset_m * math.sin(h), p[1] + offset_m * math.cos(h)
        k = float(path.curvature_at(s))
        v = speed_mps if moving else 0.0
        left, right = body_to_tracks(v, v * k, B)
        mode = "REMOTE"
        rows.append(
            (
                f"{t + 1.0:.4f}",
                f"{x:.5f}",
                f"{y:.5f}",
                f"{h:.6f}",
                f"{left:.5f}",
                f"{right:.5f}",
                "0.0",
                f"{left:.5f}",
                f"{right:.5f}",
                mode,
                f"{T0_UNIX + t + 0.0003:.6f}",
                "ignored",
            )
        )
        bus.drive_command(T0_UNIX + t, left, right)
        if i % 2 == 0:
            bus.mcu_status(T0_UNIX + t + 0.001, McuMode.REMOTE, left, right)
    bus.close()
    write_truth(truth, rows)
    return truth, bus_path


def simulated_run(tmp_path: Path, scenario_name: str, disable_at_s: float | None = None):
    """A bench-like run without processes: the open-loop script of a shipped
    scenario through ideal setpoints into the real plant model (drive lag);
    on ``disable_at_s`` a clean disable (ramp to zero, request withdrawn, MCU
    STOCK, PLC silent)."""
    sc = load_scenario(scenario_name)
    path = sc.target_path()
    rows = commands.rows_for_scenario(sc, CFG)
    arr = commands.script_arrays(rows)
    x0, y0, yaw0 = sc.start_pose()
    plant = Plant(PlantParams(), x0, y0, yaw0)
    truth, bus_path = tmp_path / "truth.csv", tmp_path / "bus.log"
    bus = BusWriter(bus_path)
    out = []
    dt = 0.01
    mode, mcu = Mode.AUTO, McuMode.REMOTE
    left = right = 0.0
    drum = 0.0
    silent = False
    end_s = min(arr["t_s"][-1], sc.duration_s) + 2.0
    if disable_at_s is not None:
        end_s = max(end_s, disable_at_s + 3.0)  # long enough to show the PLC silent
    n = int(end_s / dt)
    for i in range(n):
        t = i * dt
        j = max(0, int(np.searchsorted(arr["t_s"], t, side="right")) - 1)
        v, w, drum_req = arr["linear_mps"][j], arr["angular_radps"][j], bool(arr["drum"][j])
        if disable_at_s is not None and t >= disable_at_s:
            mode = Mode.DISABLING
            step = 0.6 * dt
            left = math.copysign(max(abs(left) - step, 0.0), left)
            right = math.copysign(max(abs(right) - step, 0.0), right)
            drum = max(drum - 1.5 * dt, 0.0)
            if left == right == 0.0 and drum == 0.0:
                mcu = McuMode.STOCK
        else:
            left, right = body_to_tracks(v, w, B)
            drum = min(drum + dt, 3.0) if drum_req else max(drum - 1.5 * dt, 0.0)
        left, right = round(left, 3), round(right, 3)
        s = plant.step(left, right, drum, dt)
        out.append(
            (
                f"{t:.4f}",
                f"{s.x_m:.5f}",
                f"{s.y_m:.5f}",
                f"{s.yaw_rad:.6f}",
                f"{s.left_mps:.5f}",
                f"{s.right_mps:.5f}",
                f"{s.drum_rps:.4f}",
                f"{left:.5f}",
                f"{right:.5f}",
                mcu.name,
                f"{T0_UNIX + t:.6f}",
                "",
            )
        )
        if not silent:
            bus.drive_command(T0_UNIX + t, left, right, drum, mode, remote=mode is Mode.AUTO)
            silent = mcu is McuMode.STOCK
        if i % 2 == 0:
            bus.mcu_status(T0_UNIX + t + 0.002, mcu, s.left_mps, s.right_mps, s.drum_rps)
    bus.close()
    write_truth(truth, out)
    return sc, path, rows, truth, bus_path


# -- paths ---------------------------------------------------------------------
def test_circle_has_its_radius_and_turns_left() -> None:
    c = paths.circle(5.0)
    r = np.hypot(c.xy_m[:, 0], c.xy_m[:, 1] - 5.0)
    assert np.allclose(r, 5.0, atol=1e-9)
    assert c.length_m == pytest.approx(2 * math.pi * 5.0)
    assert np.allclose(c.curvature_1pm, 0.2)
    assert c.start_pose == (0.0, 0.0, 0.0)
    assert c.closed and np.allclose(c.xy_m[0], c.xy_m[-1], atol=1e-9)
    right = paths.circle(5.0, direction="right")
    assert np.all(right.xy_m[1:-1, 1] < 0) and np.allclose(right.curvature_1pm, -0.2)


def test_lemniscate_is_closed_symmetric_and_sampled_by_arc_length() -> None:
    a = 8.0
    lem = paths.lemniscate(a)
    xy = lem.xy_m
    assert lem.closed and np.allclose(xy[0], xy[-1])
    assert xy[0] == pytest.approx([a, 0.0])
    # Known length of the lemniscate of Bernoulli: a * Γ(1/4)^2 / sqrt(2 pi).
    assert lem.length_m == pytest.approx(
        a * math.gamma(0.25) ** 2 / math.sqrt(2 * math.pi), rel=1e-6
    )
    # Symmetric about both axes: every mirrored vertex lies on the curve.
    for mirror in (np.array([1, -1]), np.array([-1, 1]), np.array([-1, -1])):
        assert lem.project(xy * mirror).distance_m.max() < 1e-4
    # Uniform in arc length, unlike the parameter t.
    seg = np.hypot(*np.diff(xy, axis=0).T)
    assert seg.max() - seg.min() < 1e-5 * seg.mean() + 1e-7
    assert np.allclose(np.diff(lem.s_m), lem.s_m[1])
    # Curvature 3 r / a^2: largest (3 / a) at the tips, zero at the crossing.
    assert np.abs(lem.curvature_1pm).max() == pytest.approx(3.0 / a, rel=1e-4)
    mid = np.argmin(np.hypot(xy[:, 0], xy[:, 1]))
    assert abs(lem.curvature_1pm[mid]) < 1e-3
    # Heading is tangent: it points from each vertex to the next.
    step_heading = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
    mid_heading = (lem.heading_rad[:-1] + lem.heading_rad[1:]) / 2
    assert np.abs(np.angle(np.exp(1j * (step_heading - mid_heading)))).max() < 1e-3


@settings(max_examples=60, deadline=None)
@given(
    d=st.floats(-1.5, 1.5),
    s_frac=st.floats(0.02, 0.98),
    radius=st.floats(2.0, 20.0),
)
def test_projection_recovers_a_known_lateral_offset(d: float, s_frac: float, radius: float) -> None:
    """A point placed d to the left of the circle's point at arc length s
    projects back onto s, with distance |d| and signed cross-track d."""
    c = paths.circle(radius, spacing_m=0.02)
    s = s_frac * c.length_m
    p = c.point_at(s)
    h = s / radius
    q = np.array([[p[0] - d * math.sin(h), p[1] + d * math.cos(h)]])
    pr = c.project(q)
    assert pr.distance_m[0] == pytest.approx(abs(d), abs=1e-4)
    assert pr.cross_track_m[0] == pytest.approx(d, abs=1e-4)
    assert pr.s_m[0] == pytest.approx(s, abs=0.05)


# -- command scripts -----------------------------------------------------------
def _check_within_limits(rows: list[commands.CommandRow], drum_any: bool) -> None:
    arr = commands.script_arrays(rows)
    v, w = arr["linear_mps"], arr["angular_radps"]
    ml = CFG.limits.drum_on if drum_any else CFG.limits.drum_off
    left, right = v - w * B / 2, v + w * B / 2
    on = arr["drum"]
    track_limit = np.where(
        on, CFG.limits.drum_on.max_track_speed_mps, CFG.limits.drum_off.max_track_speed_mps
    )
    assert np.all(np.maximum(np.abs(left), np.abs(right)) <= track_limit + 1e-9)
    w_limit = np.where(
        on, CFG.limits.drum_on.max_angular_radps, CFG.limits.drum_off.max_angular_radps
    )
    assert np.all(np.abs(w) <= w_limit + 1e-9)
    assert np.all(np.abs(np.diff(w)) / np.diff(arr["t_s"]) <= ml.angular_accel_radps2 + 1e-9)
    dt = np.diff(arr["t_s"])
    assert np.all(np.abs(np.diff(v)) / dt <= ml.linear_accel_mps2 + 1e-9)
    assert np.all(np.abs(np.diff(left)) / dt <= ml.track_accel_mps2 + 1e-9)
    assert np.all(np.abs(np.diff(right)) / dt <= ml.track_accel_mps2 + 1e-9)
    assert v[0] <= ml.linear_accel_mps2 * dt[0]  # starts from rest
    assert v[-1] == 0.0 and w[-1] == 0.0 and not on[-1]


@pytest.mark.parametrize(
    "name", ["circle_replay", "lemniscate_replay", "maintenance", "nav_crash", "short"]
)
def test_command_script_respects_limits_and_covers_the_path(name: str) -> None:
    sc = load_scenario(name)
    rows = commands.rows_for_scenario(sc, CFG)
    arr = commands.script_arrays(rows)
    assert np.allclose(np.diff(arr["t_s"]), 0.02)  # 50 Hz
    _check_within_limits(rows, sc.drum is not None)
    driven = float(np.sum(arr["linear_mps"][:-1] * np.diff(arr["t_s"])))
    assert driven == pytest.approx(sc.target_path().length_m, abs=1e-3)


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(["circle", "lemniscate"]),
    size_m=st.floats(2.0, 12.0),
    laps=st.floats(0.05, 1.0),
    speed=st.floats(0.2, 1.0),
    drum=st.one_of(st.none(), st.tuples(st.floats(0.0, 30.0), st.floats(1.0, 30.0))),
)
def test_any_command_script_stays_inside_the_limits(
    kind: str, size_m: float, laps: float, speed: float, drum: tuple[float, float] | None
) -> None:
    """Whatever the path, speed and drum phase: no row asks for a track speed
    above the limit set in force, no step exceeds the acceleration limits,
    the script ends at zero and drives exactly the path's length."""
    path = paths.circle(size_m, laps) if kind == "circle" else paths.lemniscate(size_m)
    on, off = (None, None) if drum is None else (drum[0], drum[0] + drum[1])
    rows = commands.command_rows(path, speed, CFG, drum_on_s=on, drum_off_s=off)
    _check_within_limits(rows, drum is not None)
    arr = commands.script_arrays(rows)
    driven = float(np.sum(arr["linear_mps"][:-1] * np.diff(arr["t_s"])))
    assert driven == pytest.approx(path.length_m, abs=1e-3)
    assert arr["linear_mps"].max() <= speed + 1e-9


def test_omega_is_speed_times_curvature_at_the_distance_reached() -> None:
    lem = paths.lemniscate(8.0)
    rows = commands.command_rows(lem, 0.4, CFG)
    arr = commands.script_arrays(rows)
    v, w = arr["linear_mps"][:-1], arr["angular_radps"][:-1]
    s_end = np.cumsum(v * 0.02)
    s_mid = s_end - v * 0.01
    assert np.allclose(w, v * lem.curvature_at(s_mid), atol=1e-9)


def test_drum_limits_are_reached_before_the_drum_starts() -> None:
    """With the drum requested from 20 s, the tracks are inside the drum-on
    limit from before 20 s until the drum has run down after 40 s."""
    c = paths.circle(8.0, laps=1.5)
    rows = commands.command_rows(c, 0.6, CFG, drum_on_s=20.0, drum_off_s=40.0)
    arr = commands.script_arrays(rows)
    v, w, t = arr["linear_mps"], arr["angular_radps"], arr["t_s"]
    track = np.maximum(np.abs(v - w * B / 2), np.abs(v + w * B / 2))
    on_limit = CFG.limits.drum_on.max_track_speed_mps
    window = (t >= 19.0) & (t < 42.5)
    assert np.all(track[window] <= on_limit + 1e-9)
    assert track[(t > 5) & (t < 15)].max() > on_limit  # faster while the drum is off
    assert np.all(arr["drum"][(t >= 20) & (t < 40)]) and not arr["drum"][t >= 40].any()


@pytest.mark.parametrize("suffix", [".csv", ".toml"])
def test_written_script_is_what_nav_replays(tmp_path: Path, suffix: str) -> None:
    rows = commands.command_rows(paths.circle(5.0, laps=0.1), 0.4, CFG, drum_on_s=1.0)
    out = commands.write_script(rows, tmp_path / f"script{suffix}")
    script = load_script(out)
    assert len(script.steps) == len(rows)
    assert script.duration_s == pytest.approx(rows[-1].t_s)
    for t in (0.0, 1.01, 3.3, rows[-1].t_s):
        j = max(i for i, r in enumerate(rows) if r.t_s <= t + 1e-9)
        lin, ang, drum = script.command_at(t)
        assert lin == pytest.approx(rows[j].linear_mps, abs=1e-6)
        assert ang == pytest.approx(rows[j].angular_radps, abs=1e-6)
        assert drum == rows[j].drum
    assert commands.read_script(out)[-1] == (pytest.approx(rows[-1].t_s), 0.0, 0.0, False)


# -- scenarios -----------------------------------------------------------------
def test_shipped_scenarios_load() -> None:
    names = available()
    assert {"circle", "lemniscate", "maintenance", "nav_crash", "short"} <= set(names)
    assert "example_nav" not in names  # a nav script, not a scenario
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name and sc.duration_s > 0
    lem = load_scenario("lemniscate")
    assert lem.start_pose() == pytest.approx((8.0, 0.0, math.pi / 2), abs=1e-3)
    assert load_scenario("maintenance").events[0].action == "maintenance"
    assert load_scenario("nav_crash").events[0].target == "nav"


GOOD = {
    "name": "x",
    "duration_s": 10,
    "path": {"kind": "circle", "radius_m": 5, "speed_mps": 0.4},
}


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"duration_s": -1}, "duration_s"),
        ({"duration_s": "10"}, "duration_s"),
        ({"colour": "red"}, "colour: unknown key"),
        ({"path": {"kind": "circle", "radius_m": 0, "speed_mps": 0.4}}, "path.radius_m"),
        ({"path": {"kind": "circle", "radius_m": 5}}, "path.speed_mps: missing"),
        ({"path": {"kind": "square", "side_m": 3}}, "path"),
        (
            {"path": {"kind": "circle", "radius_m": 5, "speed_mps": 0.4, "direction": "up"}},
            "path.direction",
        ),
        ({"events": [{"t_s": 1, "action": "maintenance"}]}, "events[0].value"),
        ({"events": [{"t_s": 1, "action": "kill", "target": "moon"}]}, "events[0].target"),
        ({"events": [{"t_s": 1, "action": "explode"}]}, "events[0].action"),
        ({"events": [{"t_s": 1, "action": "mcu", "value": "rm -rf"}]}, "events[0].value"),
        ({"events": [{"t_s": 11, "action": "arm"}]}, "events[0].t_s"),
        ({"drum": {"on_s": 5, "off_s": 2}}, "drum.off_s"),
        ({"expect": {"final_mcu_mode": "DANCING"}}, "expect.final_mcu_mode"),
        ({"expect": {"silent_after_s": 1.0}}, "expect.silent_after_s"),
        ({"path": None}, "path"),
    ],
)
def test_bad_scenario_is_refused_naming_the_key(change: dict, key: str) -> None:
    data = {**GOOD, **change}
    if data.get("path") is None:
        data.pop("path")
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert key in str(err.value)


def test_bad_scenario_file_names_file_and_key(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(
        'name = "bad"\nduration_s = 5\npath = {kind = "lemniscate", a_m = -8, speed_mps = 0.4}\n'
    )
    with pytest.raises(ScenarioError, match=r"bad\.toml: path\.a_m"):
        load_scenario(f)
    f.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")


# -- metrics, summary, plots ---------------------------------------------------
@pytest.mark.parametrize("offset_m", [0.0, 0.05, -0.12])
def test_known_offset_gives_known_error(tmp_path: Path, offset_m: float) -> None:
    """Driving the circle a constant offset beside it: max = RMS = |offset|."""
    c = paths.circle(5.0)
    truth, bus = offset_run(tmp_path, c, offset_m)
    data = metrics.load_run(truth, bus, path=c, t0_unix_s=T0_UNIX, scenario="offset")
    m = data.metrics
    assert m["max_2d_error_m"] == pytest.approx(abs(offset_m), abs=2e-5)
    assert m["rms_2d_error_m"] == pytest.approx(abs(offset_m), abs=2e-5)
    assert m["following_start_s"] == pytest.approx(0.0, abs=0.02)
    assert m["following_end_s"] == pytest.approx(c.length_m / 0.4, abs=0.05)
    assert np.allclose(data.error.cross_track_m[data.error.following], offset_m, atol=2e-5)
    assert m["limit_violations"] == 0
    assert m["final_mcu_mode"] == "REMOTE"
    assert m["malformed_bus_frames"] == 0


@pytest.mark.parametrize(("offset_m", "k"), [(0.003, 100.0), (-0.015, 20.0), (0.3, None)])
def test_trajectory_plot_magnifies_a_small_deviation(tmp_path: Path, offset_m, k) -> None:
    """Millimetres are drawn magnified by a round factor, on the side they are
    (a 3 mm offset shown x100 is 0.3 m left of the circle); a deviation that is
    visible at scale is not magnified."""
    c = paths.circle(5.0)
    truth, bus = offset_run(tmp_path, c, offset_m)
    data = metrics.load_run(truth, bus, path=c, t0_unix_s=T0_UNIX, scenario="offset")
    got = plots._magnified_deviation(data)
    if k is None:
        assert got is None
        return
    factor, xy = got
    assert factor == k
    radius = np.hypot(xy[:, 0] - 0.0, xy[:, 1] - 5.0)  # the circle's centre is (0, 5)
    assert np.allclose(radius, 5.0 - factor * offset_m, atol=factor * 5e-5)
    assert plots.plot_trajectory(data, tmp_path / "t.png").stat().st_size > 20_000


def test_known_offset_on_the_lemniscate(tmp_path: Path) -> None:
    """The error follows the branch being driven: the offset everywhere, also
    at the crossing, where the path as a set (``project``) is closer."""
    lem = paths.lemniscate(6.0)
    truth, bus = offset_run(tmp_path, lem, 0.08)
    data = metrics.load_run(truth, bus, path=lem, t0_unix_s=T0_UNIX)
    err = data.error
    assert np.allclose(err.error_m[err.following], 0.08, atol=3e-5)
    assert np.allclose(err.cross_track_m[err.following], 0.08, atol=3e-5)
    assert data.metrics["max_2d_error_m"] == pytest.approx(0.08, abs=3e-5)
    assert data.metrics["rms_2d_error_m"] == pytest.approx(0.08, abs=3e-5)
    xy = np.column_stack([data.truth.x_m, data.truth.y_m])
    assert lem.project(xy[err.following]).distance_m.min() < 0.01  # the other branch
    progress = lem.track_progress(xy[err.following])
    assert np.all(np.diff(progress) > -1e-3) and progress[-1] == pytest.approx(
        lem.length_m, abs=0.006
    )


def test_standstill_outside_the_window_does_not_count(tmp_path: Path) -> None:
    """Before the first motion and after the path end the machine stands far
    off the path; only the following window is measured."""
    c = paths.circle(5.0)
    truth, bus = offset_run(tmp_path, c, 0.03)
    text = truth.read_text().splitlines()
    rows = [r.split(",") for r in text[1:]]
    for r in rows:
        if float(r[0]) < 0.9 or float(r[0]) > 1.0 + c.length_m / 0.4 + 0.1:
            r[1], r[2] = "3.0", "3.0"  # 2.8 m off the path, standing still
    truth.write_text("\n".join([text[0], *(",".join(r) for r in rows)]) + "\n")
    m = metrics.load_run(truth, bus, path=c, t0_unix_s=T0_UNIX).metrics
    assert m["max_2d_error_m"] == pytest.approx(0.03, abs=2e-4)


def test_limit_violation_and_malformed_frames_are_counted(tmp_path: Path) -> None:
    truth, bus_path = offset_run(tmp_path, paths.circle(5.0, laps=0.05), 0.0)
    db = load_database()
    bus = BusWriter(tmp_path / "extra.log")
    t = T0_UNIX + 1.0
    bus.drive_command(t, 0.2, 1.05)  # above the drum-off limit (1.0)
    bus.drive_command(t + 0.01, 0.45, 0.55, drum=3.0)  # above the drum-on limit (0.5)
    bus.drive_command(t + 0.02, 0.45, 0.5, drum=3.0)  # at the drum-on limit: fine
    bus.drive_command(t + 0.03, 0.0, 0.0, drum=4.0)  # drum above max (3.5)
    bus.drive_command(t + 0.04, -1.0, 1.0)  # at the limit, both ways: fine
    bus.raw(t + 0.05, 0x100, bytes(7))  # wrong DLC: malformed, not decoded
    bus.raw(t + 0.06, 0x7FF, bytes(8))  # unknown id: ignored
    bus.close()
    merged = tmp_path / "merged.log"
    lines = bus_path.read_text().splitlines() + (tmp_path / "extra.log").read_text().splitlines()
    lines.insert(3, "(garbage line")
    merged.write_text("\n".join(sorted(lines[:3]) + lines[3:]) + "\n")
    data = metrics.load_run(truth, merged, t0_unix_s=T0_UNIX)
    assert data.metrics["limit_violations"] == 3
    assert data.metrics["malformed_bus_frames"] == 2
    assert data.metrics["max_track_setpoint_mps"] == pytest.approx(1.05)
    assert db.get_message_by_name("PLC_DriveCommand").length == 8


def test_truth_tolerates_extra_columns_and_torn_rows(tmp_path: Path) -> None:
    truth, _ = offset_run(tmp_path, paths.circle(5.0, laps=0.05), 0.0)
    with open(truth, "a") as f:
        f.write("1e9,not-a-number,1,2,3,4,5,6,7,REMOTE,8,9\n")
        f.write("12.3,4.5")  # torn last line of a killed simulator
    t = metrics.read_truth(truth)
    assert t.bad_rows == 2 and len(t) > 100 and t.unix_s is not None


def test_clean_disable_mid_run_metrics(tmp_path: Path) -> None:
    """A clean disable in the middle of a simulated run: no PLC frame after
    the MCU reported STOCK, the machine stopped, nothing above a limit."""
    disable_s = 4.0
    sc, path, rows, truth, bus = simulated_run(tmp_path, "short", disable_at_s=disable_s)
    data = metrics.load_run(
        truth,
        bus,
        path=path,
        script=rows,
        scenario=sc.name,
        t0_unix_s=T0_UNIX,
        events=[(disable_s, "maintenance on")],
        disable_s=disable_s,
        first_event_s=disable_s,
    )
    m = data.metrics
    assert m["final_mcu_mode"] == "STOCK"
    assert m["plc_frames_after_disable"] == 0
    assert 0 < m["disable_to_stock_s"] < 3.0
    assert m["plc_silent_after_event_s"] <= m["disable_to_stock_s"] + 0.02
    assert m["stopped_after_event_s"] < 3.0
    assert m["limit_violations"] == 0
    assert m["max_2d_error_m"] < 0.05  # open loop through the real plant model (drive lag)


def _assert_pngs(files: dict[str, Path]) -> None:
    assert set(files) == {"trajectory", "velocities", "error"}
    for f in files.values():
        assert f.exists() and f.stat().st_size > 20_000
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(("name", "disable_s"), [("maintenance", 15.0), ("short", 8.0)])
def test_report_run_writes_summary_and_plots(tmp_path: Path, name: str, disable_s: float) -> None:
    """The runner's one call: summary.json with its keys and the scenario's
    checks all passed, and the three figures. The maintenance run is
    disabled by its switch at 15 s, the short one by the runner at its end."""
    sc, _path, _rows, truth, bus = simulated_run(tmp_path, name, disable_at_s=disable_s)
    summary = report.report_run(tmp_path, sc, truth, bus, t0_unix_s=T0_UNIX)
    assert summary == json.loads((tmp_path / "summary.json").read_text())
    for key in report.REQUIRED_KEYS:
        assert key in summary
    assert summary["scenario"] == name
    assert summary["disable_s"] == disable_s
    checks = {c["check"]: c for c in summary["checks"]}
    assert {"limit_violations", "final_mcu_mode", "plc_frames_after_disable"} <= set(checks)
    if name == "maintenance":
        assert {"silent_after_s", "stopped_after_s"} <= set(checks)
    assert summary["passed"] is True, summary["checks"]
    _assert_pngs({k: tmp_path / v for k, v in summary["plots"].items()})
    text = report.format_summary(summary)
    assert name in text and "FAIL" not in text
    assert f"2D error max {summary['max_2d_error_m'] * 1e3:.1f} mm" in text  # as the plots


def test_frames_after_disable_are_counted(tmp_path: Path) -> None:
    """A PLC that keeps sending after the MCU reported STOCK is caught."""
    bus = BusWriter(tmp_path / "bus.log")
    for i in range(300):
        t = T0_UNIX + i * 0.01
        bus.drive_command(
            t, 0.0, 0.0, mode=Mode.DISABLING if i >= 100 else Mode.AUTO, remote=i < 100
        )
        if i % 2 == 0:
            bus.mcu_status(t + 0.002, McuMode.STOCK if i >= 120 else McuMode.REMOTE)
    bus.close()
    write_truth(
        tmp_path / "truth.csv", [("0.0", 0, 0, 0, 0, 0, 0, 0, 0, "STOCK", f"{T0_UNIX:.6f}", "")]
    )
    data = metrics.load_run(
        tmp_path / "truth.csv",
        tmp_path / "bus.log",
        t0_unix_s=T0_UNIX,
        disable_s=1.0,
        first_event_s=1.0,
    )
    m = data.metrics
    assert m["disable_to_stock_s"] == pytest.approx(0.202, abs=1e-3)
    # The handoff ends on the second stock report (1.222 s); frames after it
    # + 50 ms grace: i = 128 .. 299.
    assert m["plc_frames_after_disable"] == 300 - 128
    assert m["max_2d_error_m"] is None  # no path
    modes = metrics.plc_mode_intervals(data)
    assert [label for *_, label in modes] == ["AUTO", "DISABLING"]
    checks = report.check_expectations(
        scenario_from_dict(
            {
                **GOOD,
                "events": [{"t_s": 1, "action": "disable"}],
                "expect": {"silent_after_s": 1.0, "final_mcu_mode": "STOCK"},
            }
        ).expect,
        m,
    )
    assert {c["check"]: c["passed"] for c in checks} == {
        "limit_violations": True,
        "final_mcu_mode": True,
        "plc_frames_after_disable": False,
        "silent_after_s": False,
    }


def _run_with_modes(tmp_path: Path, spans: list[tuple[float, Mode]]) -> dict:
    """Metrics of a run whose PLC frames report ``spans`` (start time, mode), 10 ms
    apart, with the MCU in REMOTE until the last span and in STOCK after it."""
    bus = BusWriter(tmp_path / "bus.log")
    end_s = spans[-1][0] + 0.5
    for i in range(int(end_s / 0.01)):
        t_s = i * 0.01
        mode = [m for start, m in spans if start <= t_s][-1]
        bus.drive_command(T0_UNIX + t_s, 0.0, 0.0, mode=mode, remote=mode is Mode.AUTO)
        if i % 2 == 0:
            stock = t_s > spans[-1][0]
            bus.mcu_status(T0_UNIX + t_s + 0.002, McuMode.STOCK if stock else McuMode.REMOTE)
    bus.close()
    write_truth(
        tmp_path / "truth.csv", [("0.0", 0, 0, 0, 0, 0, 0, 0, 0, "STOCK", f"{T0_UNIX:.6f}", "")]
    )
    return metrics.load_run(
        tmp_path / "truth.csv", tmp_path / "bus.log", t0_unix_s=T0_UNIX, disable_s=spans[-1][0]
    ).metrics


def test_a_run_that_safe_stopped_on_the_way_fails_the_short_scenario(tmp_path: Path) -> None:
    """The VM's short scenario on a starved host (2026-12-24): the MCU's status was
    lost in AUTO, the PLC safe-stopped, disabled and went to FAULT when the MCU did
    not confirm stock in time; the MCU then fell back to stock on the PLC's silence.
    Limits kept, final MCU mode STOCK, the PLC silent: every check passed, though the
    operator's disable never ran. The scenario now also says no safety reaction
    may happen (failed before: no such check, the run passed)."""
    m = _run_with_modes(
        tmp_path,
        [
            (0.0, Mode.ARMING),
            (0.5, Mode.AUTO),
            (3.0, Mode.SAFE_STOP),
            (3.05, Mode.DISABLING),
            (4.0, Mode.FAULT),
        ],
    )
    assert m["plc_modes"] == ["ARMING", "AUTO", "SAFE_STOP", "DISABLING", "FAULT"]
    assert m["plc_safety_reactions"] == 2
    checks = {c["check"]: c for c in report.check_expectations(load_scenario("short").expect, m)}
    assert checks["final_mcu_mode"]["passed"] and checks["limit_violations"]["passed"]
    assert not checks["safety_reactions"]["passed"]
    assert "SAFE_STOP" in checks["safety_reactions"]["actual"]


def test_a_run_that_went_as_the_scenario_says_has_no_safety_reaction(tmp_path: Path) -> None:
    m = _run_with_modes(tmp_path, [(0.0, Mode.ARMING), (0.5, Mode.AUTO), (3.0, Mode.DISABLING)])
    assert m["plc_modes"] == ["ARMING", "AUTO", "DISABLING"]
    assert m["plc_safety_reactions"] == 0
    checks = {c["check"]: c for c in report.check_expectations(load_scenario("short").expect, m)}
    assert checks["safety_reactions"]["passed"]


@pytest.mark.parametrize(("last_frame_i", "after"), [(145, 0), (160, 15)])
def test_a_late_second_stock_report_ends_the_handoff(
    tmp_path: Path, last_frame_i: int, after: int
) -> None:
    """An MCU behind on its cycle (the emulated VM) sends its second STOCK report
    0.5 s after the first: the PLC's withdrawal frames until then are its rule
    (two reports in a row), frames later than that and one scan are not."""
    bus = BusWriter(tmp_path / "bus.log")
    for i in range(last_frame_i + 1):
        t = T0_UNIX + i * 0.01
        bus.drive_command(t, 0.0, 0.0, mode=Mode.DISABLING, remote=False)
    for t_s in (0.5, 0.9, 1.4, 1.9):  # REMOTE, then STOCK at 0.9 s and (late) 1.4 s
        bus.mcu_status(T0_UNIX + t_s, McuMode.STOCK if t_s > 0.8 else McuMode.REMOTE)
    bus.close()
    write_truth(
        tmp_path / "truth.csv", [("0.0", 0, 0, 0, 0, 0, 0, 0, 0, "STOCK", f"{T0_UNIX:.6f}", "")]
    )
    m = metrics.load_run(
        tmp_path / "truth.csv", tmp_path / "bus.log", t0_unix_s=T0_UNIX, disable_s=0.1
    ).metrics
    assert m["disable_to_stock_s"] == pytest.approx(0.8, abs=1e-3)  # to the first report
    # silent after 1.4 s + 50 ms grace: frames i = 146.. count, none before
    assert m["plc_frames_after_disable"] == after


def test_script_is_aligned_with_the_bus_without_a_start_time(tmp_path: Path) -> None:
    sc, path, rows, truth, bus = simulated_run(tmp_path, "short")
    data = metrics.load_run(truth, bus, path=path, script=rows)  # no t0: estimated
    first_cmd = data.script["t_s"][np.argmax(data.script["linear_mps"] > 0)]
    first_sp = data.bus.drive.t_s[np.argmax(data.bus.drive.right_mps > 0)]
    assert first_cmd == pytest.approx(first_sp, abs=1e-6)


def test_every_fault_row_expects_a_typed_reaction():
    """Each row of the campaign names what it expects as a Reaction, never a loose
    string: a misspelt reaction is refused when the table is built, not judged as
    "nothing checked" after a run."""
    import pytest

    from bench.faults.table import FAULTS
    from bench.faults.vocabulary import Fault, Reaction

    assert FAULTS and all(isinstance(f.reaction, Reaction) for f in FAULTS)
    assert len({f.name for f in FAULTS}) == len(FAULTS)
    assert all(f.continues == (f.reaction is Reaction.CONTINUES) for f in FAULTS)
    with pytest.raises(ValueError, match="stoping"):
        Fault("typo", "-", lambda ctx: 0.0, "stoping", 1.0)

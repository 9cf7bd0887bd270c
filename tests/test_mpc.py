"""The MPC path follower (nav/mpc.py) on the bench's plant.

Closed loop from ``benchmarks.mpc.simulate``: the bench's plant
(``sim.plant.Plant``, 0.15 s lag on each track, the paper's kinematics), a
30 ms command dead time, the MPC at 20 Hz on the true pose. No mock.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.mpc import metrics, plc_check, simulate
from nav.mpc import MpcParams, MpcTracker
from nav.path import Path
from nav.tracker import TrackerState
from safety.kinematics import body_to_tracks
from safety.params import Limits, Machine
from sensing.frames import Pose2D
from sim.plant import Plant, PlantParams
from turner.perf_mpc import configure, run

GAUGE_M = Machine().track_gauge_m
LIMITS = Limits()
CIRCLE = Path.circle(5.0)
LEMNISCATE = Path.lemniscate(8.0)
RATE_HZ = 20.0
DT_S = 1.0 / RATE_HZ

_RUNS: dict = {}


def circle_run(drum_on: bool):
    if drum_on not in _RUNS:
        mpc = MpcTracker(CIRCLE, LIMITS, GAUGE_M, drum_on=drum_on)
        _RUNS[drum_on] = simulate(mpc, CIRCLE, RATE_HZ)
    return _RUNS[drum_on]


@pytest.mark.parametrize("drum_on", [False, True])
def test_follows_the_circle_within_a_few_mm_and_stops_on_the_end(drum_on):
    r = circle_run(drum_on)
    m = metrics(r, CIRCLE, "nominal", LIMITS)
    print(f"MPC circle drum={'on' if drum_on else 'off'}: {m}")
    assert m["max_cross_track_mm"] < 5.0
    assert m["rms_cross_track_mm"] < 2.0
    assert r.states[-1] == TrackerState.DONE
    assert r.end_error_m < 0.01
    assert r.fallbacks == 0
    assert r.net_clipped == 0  # the QP's command was already inside the limits
    assert r.cmd[-1, 0] == 0.0 and r.cmd[-1, 1] == 0.0
    assert max(abs(r.final_tracks[0]), abs(r.final_tracks[1])) < 1e-3
    assert m["excess_reversals_per_s"] <= 0.02


@pytest.mark.parametrize("drum_on", [False, True])
def test_never_exceeds_the_plc_limits(drum_on):
    """Every command is inside the PLC's envelope (forward speed, yaw rate, each track)
    and moves per step by at most the PLC's accel/decel * dt; the PLC's own limiter
    at 10 ms scans passes every command unchanged. With the drum on the track speed
    limit binds on the circle (0.4 m/s * (1 + kappa b/2) > 0.5 m/s), so the QP's
    constraints are active, not idle."""
    r = circle_run(drum_on)
    ml = LIMITS.drum_on if drum_on else LIMITS.drum_off
    v, w = r.cmd[:, 0], r.cmd[:, 1]
    left, right = v - 0.5 * w * GAUGE_M, v + 0.5 * w * GAUGE_M
    eps = 1e-9
    assert v.min() >= 0.0
    assert v.max() <= ml.max_linear_mps + eps
    assert np.abs(w).max() <= ml.max_angular_radps + eps
    assert max(np.abs(left).max(), np.abs(right).max()) <= ml.max_track_speed_mps + eps
    dv = np.diff(v)
    assert dv.max() <= ml.linear_accel_mps2 * DT_S + eps
    assert -dv.max() <= ml.linear_decel_mps2 * DT_S + eps
    assert np.abs(np.diff(w)).max() <= ml.angular_decel_radps2 * DT_S + eps
    for track in (left, right):
        assert np.abs(np.diff(track)).max() <= ml.track_decel_mps2 * DT_S + eps
    assert plc_check(r, LIMITS, drum_on) == {"outside_envelope": 0, "plc_clipped": 0}
    if drum_on:  # the margined track limit (95 %) was reached: a binding constraint
        assert max(np.abs(left).max(), np.abs(right).max()) > 0.94 * ml.max_track_speed_mps


def test_converges_from_an_offset_without_overshoot():
    mpc = MpcTracker(CIRCLE, LIMITS, GAUGE_M)
    r = simulate(mpc, CIRCLE, RATE_HZ, offset_m=0.3, max_t_s=30.0)
    e = r.cross_track
    overshoot = max(0.0, float(-e.min()))  # started left (+): overshoot is to the right
    t_1cm = float(r.t[np.argmax(np.abs(e) < 0.01)])
    print(f"offset 0.3 m: within 1 cm after {t_1cm:.2f} s, overshoot {overshoot * 1e3:.2f} mm")
    assert overshoot < 0.005
    assert t_1cm < 15.0
    assert np.abs(e[r.t > 20.0]).max() < 0.002


def test_drum_switched_on_at_speed_falls_back_then_recovers():
    """Switching to the drum-on limits while driving faster than they allow makes the
    QP infeasible (the rate limits cannot reach the new bounds in one step): the
    command falls back to the limiter's ramp, the track speed never grows while above
    the new limit, and within a second the MPC is back and inside the new envelope."""
    mpc = MpcTracker(CIRCLE, LIMITS, GAUGE_M)
    p0 = CIRCLE.sample(0.0)
    plant = Plant(PlantParams(track_gauge_m=GAUGE_M), p0.x_m, p0.y_m, p0.heading_rad)
    on = LIMITS.drum_on
    peaks, solved, errors = [], [], []
    for k in range(int(25 * RATE_HZ)):
        if k == int(15 * RATE_HZ):
            mpc.set_drum(True)
        s = plant.state
        v, w, status = mpc.step(Pose2D(s.x_m, s.y_m, s.yaw_rad), DT_S)
        left, right = body_to_tracks(v, w, GAUGE_M)
        peaks.append(max(abs(left), abs(right)))
        solved.append(status.solved)
        errors.append(status.cross_track_m)
        for _ in range(10):
            plant.step(left, right, 0.0, DT_S / 10)
    k_on = int(15 * RATE_HZ)
    before, after = np.array(peaks[:k_on]), np.array(peaks[k_on:])
    assert before.max() > on.max_track_speed_mps  # it was too fast for the drum-on set
    assert not all(solved[k_on:])  # the fallback was used
    assert all(solved[k_on + int(RATE_HZ) :])  # and left within a second
    above = after > on.max_track_speed_mps
    assert np.all(np.diff(after)[above[:-1]] <= 1e-12)  # never grows while above
    assert after[int(RATE_HZ) :].max() <= on.max_track_speed_mps + 1e-9
    assert np.abs(errors[k_on:]).max() < 0.005


def test_deterministic():
    poses = [Pose2D(0.01 * k, -5.0 + 0.001 * k, 0.002 * k) for k in range(200)]
    a = MpcTracker(CIRCLE, LIMITS, GAUGE_M)
    b = MpcTracker(CIRCLE, LIMITS, GAUGE_M)
    assert [a.step(p, DT_S) for p in poses] == [b.step(p, DT_S) for p in poses]


def test_fast_enough_for_20_hz():
    """Generous bound only (machine shared): the solve fits a 20 Hz loop many times over."""
    r = circle_run(True)  # drum on: constraints active, the slower case
    p50 = statistics.median(r.step_s)
    p99 = sorted(r.step_s)[int(0.99 * len(r.step_s))]
    print(f"MPC step: p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms over {len(r.step_s)}")
    assert p50 < 0.010
    assert p99 < 0.050


def test_off_path_stops_and_latches():
    line = Path.from_waypoints([(0.0, 0.0), (20.0, 0.0)])
    mpc = MpcTracker(line, LIMITS, GAUGE_M, MpcParams(max_cross_track_m=0.5))
    for _ in range(40):
        v, _, _ = mpc.step(Pose2D(1.0, 0.0, 0.0), DT_S)
    assert v > 0.1
    for _ in range(60):
        v, w, status = mpc.step(Pose2D(2.0, 0.8, 0.0), DT_S)
    assert status.state == TrackerState.OFF_PATH
    assert (v, w) == (0.0, 0.0)
    _, _, status = mpc.step(Pose2D(2.0, 0.0, 0.0), DT_S)
    assert status.state == TrackerState.OFF_PATH  # latched until reset
    mpc.reset(start_s_m=2.0)
    for _ in range(10):
        v, _, status = mpc.step(Pose2D(2.0, 0.0, 0.0), DT_S)
    assert status.state == TrackerState.FOLLOWING and v > 0.0


def test_bad_inputs_are_refused():
    mpc = MpcTracker(CIRCLE, LIMITS, GAUGE_M)
    with pytest.raises(ValueError, match="dt_s"):
        mpc.step(Pose2D(0.0, -5.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="pose"):
        mpc.step(Pose2D(math.nan, -5.0, 0.0), DT_S)
    with pytest.raises(ValueError, match="horizon_steps"):
        MpcParams(horizon_steps=1)
    with pytest.raises(ValueError, match="q_lateral_per_m2"):
        MpcParams(q_lateral_per_m2=-1.0)
    with pytest.raises(ValueError, match="speed_margin"):
        MpcParams(speed_margin=1.5)
    with pytest.raises(ValueError, match="track_gauge_m"):
        MpcTracker(CIRCLE, LIMITS, 0.0)


@given(
    steps=st.lists(
        st.tuples(
            st.floats(0.0, 1.0),  # along the lemniscate, share of its length
            st.floats(-0.9, 0.9),  # lateral offset
            st.floats(-math.pi, math.pi),  # yaw
            st.floats(0.02, 0.2),  # dt
        ),
        min_size=1,
        max_size=12,
    ),
    drum_on=st.booleans(),
)
@settings(max_examples=40, deadline=None)
def test_any_pose_sequence_stays_in_the_envelope(steps, drum_on):
    """Whatever the pose estimates (jumps, any yaw, any dt), every command is finite,
    inside the PLC's speed envelope, never reverses, and moves from the previous one
    by no more than the PLC's accel/decel * dt (linear, angular, each track)."""
    ml = LIMITS.drum_on if drum_on else LIMITS.drum_off
    mpc = MpcTracker(LEMNISCATE, LIMITS, GAUGE_M, drum_on=drum_on)
    prev = (0.0, 0.0)
    for frac, lateral, yaw, dt in steps:
        p = LEMNISCATE.sample(frac * LEMNISCATE.length_m)
        x = p.x_m - lateral * math.sin(p.heading_rad)
        y = p.y_m + lateral * math.cos(p.heading_rad)
        v, w, status = mpc.step(Pose2D(x, y, yaw), dt)
        assert math.isfinite(v) and math.isfinite(w)
        assert 0.0 <= v <= ml.max_linear_mps + 1e-9
        assert abs(w) <= ml.max_angular_radps + 1e-9
        lt, rt = body_to_tracks(v, w, GAUGE_M)
        assert max(abs(lt), abs(rt)) <= ml.max_track_speed_mps + 1e-9
        pl, pr = body_to_tracks(*prev, GAUGE_M)
        assert abs(v - prev[0]) <= ml.linear_decel_mps2 * dt + 1e-9
        assert abs(w - prev[1]) <= ml.angular_decel_radps2 * dt + 1e-9
        assert abs(lt - pl) <= ml.track_decel_mps2 * dt + 1e-9
        assert abs(rt - pr) <= ml.track_decel_mps2 * dt + 1e-9
        assert status.state in TrackerState
        prev = (v, w)


def test_comparison_prints_json(capsys):
    """`turner perf mpc --json` (benchmarks/mpc.py), cut to one short run."""
    parser = argparse.ArgumentParser()
    configure(parser)
    args = parser.parse_args(
        ["--paths", "circle", "--scenarios", "nominal", "--controllers", "tracker", "--json"]
    )
    assert run(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["benchmark"] == "mpc"
    (row,) = out["runs"]
    assert (row["path"], row["scenario"], row["controller"]) == ("circle", "nominal", "tracker")
    assert row["max_cross_track_mm"] < 20.0 and row["plc_clipped"] == 0

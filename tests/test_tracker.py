"""Path and path follower on a kinematic tracked vehicle with first-order drive lag.

The plant is simulated here: each track follows its command with a lag of
0.15 s (exact exponential per sub-step), the body moves as the paper's
differential-drive model. The tracker runs at 50 Hz on the true pose for the
algorithm tests, and on the EKF's estimate from sim/sensors.py's noisy
sensors for the closed-loop test.

"No sustained oscillation" is measured two ways (``nav.tracker.oscillation_metrics``):
direction reversals of omega with a 2 mrad/s hysteresis, per second, beyond
those of the path's own yaw rate v*kappa; and the largest spectral line of
omega - v*kappa between 0.05 and 2 Hz. The paper's point-to-point approach,
simulated here as a baseline, fails both.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav.ekf import EkfParams, PoseEkf
from nav.path import Path
from nav.tracker import PathTracker, TrackerParams, TrackerState, oscillation_metrics
from safety.kinematics import body_to_tracks, tracks_to_body
from safety.limiter import MotionLimiter
from safety.params import Limits, Machine
from sensing.frames import LocalFrame, Pose2D, angle_diff, wrap_angle
from sensing.nmea import GgaFix, HdtHeading, NmeaParser, utc_age_s
from sim.gnss_errors import GnssErrorParams
from sim.sensors import (
    EncoderSimParams,
    EncoderSimulator,
    GnssSimParams,
    GnssSimulator,
    ImuSimParams,
    ImuSimulator,
    TrueState,
)

GAUGE_M = Machine().track_gauge_m
TAU_S = 0.15  # drive lag
NAV_DT_S = 0.02  # 50 Hz
SUB = 4
LIMITS = Limits()
CIRCLE = Path.circle(5.0)
LEMNISCATE = Path.lemniscate(8.0)
CONVERGED_S = 5.0


@dataclass
class Drive:
    t: np.ndarray
    pose: np.ndarray  # (n, 3) true pose after each step
    cmd: np.ndarray  # (n, 2) (V, omega) commanded
    cross_track: np.ndarray  # true distance to the path (signed)
    reported_cross_track: np.ndarray
    s: np.ndarray
    states: list[TrackerState]
    tracker: PathTracker | None
    final_tracks: tuple[float, float]


def drive(
    path: Path,
    drum_on: bool = False,
    x0: tuple[float, float, float] | None = None,
    params: TrackerParams | None = None,
    max_t_s: float = 400.0,
    controller=None,
) -> Drive:
    """Run the tracker (or ``controller(pose, dt) -> (v, w)``) on the lagged plant."""
    trk = PathTracker(path, LIMITS, GAUGE_M, params, drum_on=drum_on)
    p0 = path.sample(0.0)
    x, y, yaw = (p0.x_m, p0.y_m, p0.heading_rad) if x0 is None else x0
    vl = vr = 0.0
    rows, states = [], []
    hint = 0.0
    t, done_t = 0.0, None
    while t < max_t_s:
        if controller is None:
            v, w, st_ = trk.step(Pose2D(x, y, yaw), NAV_DT_S)
            states.append(st_.state)
            reported = st_.cross_track_m
        else:
            v, w = controller(Pose2D(x, y, yaw), NAV_DT_S)
            states.append(TrackerState.FOLLOWING)
            reported = math.nan
        cl, cr = body_to_tracks(v, w, GAUGE_M)
        h = NAV_DT_S / SUB
        a = math.exp(-h / TAU_S)
        for _ in range(SUB):
            vl0, vr0 = vl, vr
            vl, vr = cl + (vl - cl) * a, cr + (vr - cr) * a
            vm, wm = tracks_to_body(0.5 * (vl + vl0), 0.5 * (vr + vr0), GAUGE_M)
            x += vm * h * math.cos(yaw + 0.5 * wm * h)
            y += vm * h * math.sin(yaw + 0.5 * wm * h)
            yaw = wrap_angle(yaw + wm * h)
        t += NAV_DT_S
        pr = path.project(x, y, hint)
        hint = pr.s_m
        rows.append((t, x, y, yaw, v, w, pr.cross_track_m, reported, pr.s_m))
        if states[-1] == TrackerState.DONE and done_t is None:
            done_t = t
        if done_t is not None and t > done_t + 3.0:
            break
        if controller is not None and pr.remaining_m < 0.05:
            break
    a = np.array(rows)
    return Drive(
        t=a[:, 0],
        pose=a[:, 1:4],
        cmd=a[:, 4:6],
        cross_track=a[:, 6],
        reported_cross_track=a[:, 7],
        s=a[:, 8],
        states=states,
        tracker=trk if controller is None else None,
        final_tracks=(vl, vr),
    )


_CACHE: dict = {}


def cached(name: str, drum_on: bool) -> Drive:
    key = (name, drum_on)
    if key not in _CACHE:
        _CACHE[key] = drive({"circle": CIRCLE, "lemniscate": LEMNISCATE}[name], drum_on)
    return _CACHE[key]


CASES = [("circle", False), ("circle", True), ("lemniscate", False), ("lemniscate", True)]


def omega_ref(path: Path, d: Drive) -> np.ndarray:
    """The path's own yaw rate at the machine: commanded speed times curvature."""
    return np.array([v * path.curvature_at(s) for v, s in zip(d.cmd[:, 0], d.s, strict=True)])


# -- path ---------------------------------------------------------------------------------


def test_circle_geometry():
    assert CIRCLE.length_m == pytest.approx(2 * math.pi * 5.0, rel=1e-4)
    k = CIRCLE.curvatures[5:-5]
    assert np.allclose(k, 0.2, rtol=1e-3)  # CCW: positive, 1/r
    start = CIRCLE.sample(0.0)
    assert (start.x_m, start.y_m, start.heading_rad) == (
        pytest.approx(0.0, abs=1e-9),
        pytest.approx(-5.0),
        pytest.approx(0.0, abs=1e-3),
    )
    cw = Path.circle(5.0, ccw=False)
    assert np.all(cw.curvatures[5:-5] < 0)


def test_lemniscate_geometry():
    # Arc length of Bernoulli's lemniscate: 4 * a * K(1/sqrt 2)/sqrt 2 = 5.2441151 a.
    assert LEMNISCATE.length_m == pytest.approx(5.2441151 * 8.0, rel=1e-4)
    start = LEMNISCATE.sample(0.0)
    assert (start.x_m, start.y_m) == (pytest.approx(8.0), pytest.approx(0.0, abs=1e-9))
    assert start.heading_rad == pytest.approx(math.pi / 2, abs=1e-3)  # north
    # Curvature 3 r / a^2: 3/a at the tips, 0 at the crossing.
    assert np.abs(LEMNISCATE.curvatures).max() == pytest.approx(3 / 8.0, rel=2e-3)
    assert LEMNISCATE.curvature_at(LEMNISCATE.length_m / 4) == pytest.approx(0.0, abs=1e-3)


def test_projection_signed_error_and_remaining():
    line = Path.from_waypoints([(0.0, 0.0), (10.0, 0.0)])
    pr = line.project(3.0, 0.25)
    assert (pr.s_m, pr.cross_track_m, pr.remaining_m) == (
        pytest.approx(3.0),
        pytest.approx(0.25),  # left of the path: positive
        pytest.approx(7.0),
    )
    assert line.project(3.0, -0.25).cross_track_m == pytest.approx(-0.25)
    beyond = line.project(10.4, 0.1)
    assert beyond.past_end_m == pytest.approx(0.4)
    assert beyond.cross_track_m == pytest.approx(0.1)
    assert line.heading_error(0.1, pr) == pytest.approx(0.1)
    assert line.heading_error(-math.pi + 0.05, line.project(3, 0)) == pytest.approx(-math.pi + 0.05)


def test_projection_window_keeps_the_branch_at_the_crossing():
    """At the lemniscate's crossing both branches are equally near: the window around
    the last s keeps the projection on the branch being driven."""
    q = LEMNISCATE.length_m / 4  # first pass through the centre
    three_q = 3 * q  # second pass, other branch
    for hint in (q - 0.3, three_q - 0.3):
        pr = LEMNISCATE.project(0.001, 0.0, hint)
        assert abs(pr.s_m - (hint + 0.3)) < 0.05
    # Walking along the whole path with the hint never jumps.
    hint, prev = 0.0, 0.0
    for s in np.arange(0.0, LEMNISCATE.length_m, 0.05):
        p = LEMNISCATE.sample(s)
        pr = LEMNISCATE.project(p.x_m + 0.01, p.y_m - 0.01, hint)
        assert -0.02 < pr.s_m - prev < 0.1
        hint = prev = pr.s_m


def test_waypoints_with_rounded_corners():
    path = Path.from_waypoints([(0, 0), (10, 0), (10, 8), (0, 8)], corner_radius_m=3.0)
    k = path.curvatures
    assert k.max() == pytest.approx(1 / 3.0, rel=1e-2)
    assert np.all(k >= -1e-9)  # all left turns
    # Tangent-continuous: heading changes at most kappa * spacing between vertices.
    dh = np.abs(np.diff(np.unwrap(path.headings)))
    assert dh.max() < 0.01
    straight = 10 + 8 + 10 - 4 * 3.0
    assert path.length_m == pytest.approx(straight + 2 * (math.pi / 2) * 3.0, rel=1e-3)
    with pytest.raises(ValueError):
        Path([(0.0, 0.0)])
    with pytest.raises(ValueError):
        Path([(0.0, 0.0), (math.nan, 1.0)])


# -- following ------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "drum_on"), CASES)
def test_tracks_within_2cm_max_1cm_rms(name, drum_on):
    d = cached(name, drum_on)
    conv = d.t > CONVERGED_S
    e = np.abs(d.cross_track[conv])
    rms = float(np.sqrt(np.mean(e**2)))
    print(
        f"{name} drum={'on' if drum_on else 'off'}: max {e.max() * 1000:.3f} mm, "
        f"rms {rms * 1000:.3f} mm, {d.t[-1]:.1f} s"
    )
    assert e.max() < 0.02
    assert rms < 0.01
    # The tracker reports the cross-track error it sees (here the true pose).
    assert np.allclose(d.reported_cross_track[1:], d.cross_track[:-1], atol=2e-3)


@pytest.mark.parametrize(("name", "drum_on"), CASES)
def test_no_sustained_oscillation(name, drum_on):
    d = cached(name, drum_on)
    path = {"circle": CIRCLE, "lemniscate": LEMNISCATE}[name]
    conv = (d.t > CONVERGED_S) & (d.s < path.length_m - 1.0)  # cruise, not the stop
    m = oscillation_metrics(d.cmd[conv, 1], omega_ref(path, d)[conv], NAV_DT_S)
    print(name, drum_on, {k: round(v, 5) for k, v in m.items()})
    assert m["excess_reversals_per_s"] <= 0.02
    assert m["peak_amplitude_radps"] < 5e-4


def test_the_paper_point_to_point_baseline_oscillates():
    """Heading for the next target point on the circle, switching on arrival (paper
    3.1): the same metrics flag it, so they do measure weaving."""
    targets = [CIRCLE.sample(s) for s in np.arange(0.5, CIRCLE.length_m, 0.5)]
    state = {"i": 0}

    def point_to_point(pose: Pose2D, dt: float) -> tuple[float, float]:
        tp = targets[min(state["i"], len(targets) - 1)]
        if math.hypot(tp.x_m - pose.x_m, tp.y_m - pose.y_m) < 0.25:
            state["i"] += 1
            tp = targets[min(state["i"], len(targets) - 1)]
        bearing = math.atan2(tp.y_m - pose.y_m, tp.x_m - pose.x_m)
        return 0.4, max(-0.5, min(0.5, 1.5 * angle_diff(bearing, pose.yaw_rad)))

    d = drive(CIRCLE, controller=point_to_point, max_t_s=60.0)
    conv = d.t > CONVERGED_S
    m = oscillation_metrics(d.cmd[conv, 1], omega_ref(CIRCLE, d)[conv], NAV_DT_S)
    print("point-to-point baseline", {k: round(v, 5) for k, v in m.items()})
    assert m["excess_reversals_per_s"] > 0.5
    assert m["peak_amplitude_radps"] > 5e-3


@pytest.mark.parametrize(("name", "drum_on"), CASES)
def test_stops_at_the_end(name, drum_on):
    d = cached(name, drum_on)
    path = {"circle": CIRCLE, "lemniscate": LEMNISCATE}[name]
    end = path.sample(path.length_m)
    x, y, _ = d.pose[-1]
    assert d.states[-1] == TrackerState.DONE
    assert math.hypot(x - end.x_m, y - end.y_m) < 0.01
    assert d.cmd[-1, 0] == 0.0 and d.cmd[-1, 1] == 0.0
    assert max(abs(d.final_tracks[0]), abs(d.final_tracks[1])) < 1e-4
    # It never drove past the end and back: the speed command is never negative.
    assert d.cmd[:, 0].min() >= 0.0
    done = d.states.index(TrackerState.DONE)
    assert np.all(np.array([s == TrackerState.DONE for s in d.states[done:]]))


@pytest.mark.parametrize(("name", "drum_on"), CASES)
def test_never_exceeds_the_plc_limits(name, drum_on):
    """Every command is inside the PLC's envelope (speeds, yaw rate, each track) and
    changes per step by at most the PLC's accel/decel * dt; the PLC's own limiter
    (10 ms scans, each command held for two) reaches every command unclipped."""
    d = cached(name, drum_on)
    ml = LIMITS.drum_on if drum_on else LIMITS.drum_off
    v, w = d.cmd[:, 0], d.cmd[:, 1]
    left, right = v - 0.5 * w * GAUGE_M, v + 0.5 * w * GAUGE_M
    eps = 1e-9
    assert v.max() <= ml.max_linear_mps + eps
    assert np.abs(w).max() <= ml.max_angular_radps + eps
    assert max(np.abs(left).max(), np.abs(right).max()) <= ml.max_track_speed_mps + eps
    for sig, acc in (
        (v, ml.linear_decel_mps2),
        (w, ml.angular_decel_radps2),
        (left, ml.track_decel_mps2),
        (right, ml.track_decel_mps2),
    ):
        assert np.abs(np.diff(sig)).max() <= acc * NAV_DT_S + eps
    plc = MotionLimiter(LIMITS, Machine())
    clipped = 0
    for vc, wc in d.cmd:
        for _ in range(2):
            out = plc.step(float(vc), float(wc), drum_on, 0.01)
        clipped += abs(out.linear_mps - vc) > 1e-9 or abs(out.angular_radps - wc) > 1e-9
    assert clipped == 0


def test_converges_from_an_offset_without_overshoot():
    p0 = CIRCLE.sample(0.0)
    n = (-math.sin(p0.heading_rad), math.cos(p0.heading_rad))
    for off, dyaw in ((0.3, 0.0), (-0.5, 0.2)):
        x0 = (p0.x_m + off * n[0], p0.y_m + off * n[1], p0.heading_rad + dyaw)
        d = drive(CIRCLE, x0=x0)
        e = d.cross_track
        overshoot = max(0.0, float((-math.copysign(1.0, off) * e).max()))
        t_1cm = float(d.t[np.argmax(np.abs(e) < 0.01)])
        print(
            f"offset {off} m, {dyaw} rad: within 1 cm after {t_1cm:.1f} s, "
            f"overshoot {overshoot * 1000:.2f} mm"
        )
        assert overshoot < 0.005
        assert t_1cm < 20.0
        assert np.abs(e[d.t > 20.0]).max() < 0.005


def test_large_heading_error_turns_nearly_in_place():
    line = Path.from_waypoints([(0.0, 0.0), (20.0, 0.0)])
    trk = PathTracker(line, LIMITS, GAUGE_M)
    v = w = 0.0
    for _ in range(100):
        v, w, status = trk.step(Pose2D(0.5, 0.0, math.pi / 2), NAV_DT_S)  # facing north
    assert v < 0.01
    assert w < -0.1  # turning right, toward east
    assert status.state == TrackerState.FOLLOWING


def test_off_path_stops_and_latches():
    line = Path.from_waypoints([(0.0, 0.0), (20.0, 0.0)])
    trk = PathTracker(line, LIMITS, GAUGE_M, TrackerParams(max_cross_track_m=0.5))
    for _ in range(50):
        trk.step(Pose2D(1.0, 0.0, 0.0), NAV_DT_S)
    v_before, _, _ = trk.step(Pose2D(1.0, 0.0, 0.0), NAV_DT_S)
    assert v_before > 0.1
    for _ in range(100):
        v, w, status = trk.step(Pose2D(2.0, 0.8, 0.0), NAV_DT_S)
    assert status.state == TrackerState.OFF_PATH
    assert (v, w) == (0.0, 0.0)
    v, w, status = trk.step(Pose2D(2.0, 0.0, 0.0), NAV_DT_S)  # back on the path
    assert status.state == TrackerState.OFF_PATH and v == 0.0  # latched
    trk.reset(start_s_m=2.0)
    for _ in range(10):
        v, w, status = trk.step(Pose2D(2.0, 0.0, 0.0), NAV_DT_S)
    assert status.state == TrackerState.FOLLOWING and v > 0.0


def test_deterministic():
    poses = [Pose2D(0.01 * k, -5.0 + 0.001 * k, 0.002 * k) for k in range(300)]
    a = PathTracker(CIRCLE, LIMITS, GAUGE_M)
    b = PathTracker(CIRCLE, LIMITS, GAUGE_M)
    assert [a.step(p, NAV_DT_S) for p in poses] == [b.step(p, NAV_DT_S) for p in poses]


@given(
    steps=st.lists(
        st.tuples(
            st.floats(-3.0, 3.0),  # along-path position, fraction of a lap times 3
            st.floats(-1.5, 1.5),  # lateral offset
            st.floats(-math.pi, math.pi),  # yaw
            st.floats(0.005, 0.2),  # dt
        ),
        min_size=1,
        max_size=40,
    ),
    drum_on=st.booleans(),
)
@settings(max_examples=150, deadline=None)
def test_any_pose_sequence_stays_in_the_envelope(steps, drum_on):
    """Whatever the pose estimates (jumps, any yaw, any dt), every command is finite,
    inside the PLC's speed envelope, never reverses, and moves from the previous one
    by no more than the PLC's accel/decel * dt (linear, angular, each track)."""
    ml = LIMITS.drum_on if drum_on else LIMITS.drum_off
    trk = PathTracker(LEMNISCATE, LIMITS, GAUGE_M, drum_on=drum_on)
    prev = (0.0, 0.0)
    for frac, lateral, yaw, dt in steps:
        p = LEMNISCATE.sample(abs(frac) / 3.0 * LEMNISCATE.length_m)
        x = p.x_m - lateral * math.sin(p.heading_rad)
        y = p.y_m + lateral * math.cos(p.heading_rad)
        v, w, status = trk.step(Pose2D(x, y, yaw), dt)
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


def test_step_time():
    trk = PathTracker(LEMNISCATE, LIMITS, GAUGE_M)
    d = cached("lemniscate", False)
    samples = []
    for x, y, yaw in d.pose[:2000]:
        t0 = time.perf_counter()
        trk.step(Pose2D(x, y, yaw), NAV_DT_S)
        samples.append(time.perf_counter() - t0)
    p50 = statistics.median(samples)
    p99 = sorted(samples)[int(0.99 * len(samples))]
    print(f"tracker step: p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us")
    assert p50 < 2e-3  # generous: a 50 Hz loop has 20 ms


# -- closed loop with sensor noise -------------------------------------------------------


def closed_loop(
    path: Path,
    seed: int,
    delay_s: float = 0.03,
    slip: float = 0.02,
    gp: GnssSimParams | None = None,
) -> dict:
    """Sensors (sim/sensors.py, GNSS as NMEA text) -> EKF -> tracker -> a command
    delay (PLC scan + CAN) -> lagged plant with track slip. Errors against the truth."""
    frame = LocalFrame(48.2082, 16.3738, 171.0)
    gp = gp or GnssSimParams()  # the realistic defaults: correlated RTK error, RTK losses
    gsim = GnssSimulator(gp, frame, seed)
    isim = ImuSimulator(ImuSimParams(), seed + 1)
    esim = EncoderSimulator(EncoderSimParams(slip_mean=slip), seed + 2)
    ekf = PoseEkf(EkfParams())
    parser = NmeaParser()
    trk = PathTracker(path, LIMITS, GAUGE_M)
    p0 = path.sample(0.0)
    x, y, yaw = p0.x_m, p0.y_m, p0.heading_rad
    ekf.initialize(x + 0.01, y - 0.01, yaw + 0.003)
    h = 0.005
    vl = vr = cl = cr = 0.0
    queue: deque = deque()
    errors, omegas, refs = [], [], []
    hint, age, t, k, done_t = 0.0, 0.0, 0.0, 0, None
    while t < 400.0:
        vm, wm = tracks_to_body(vl * (1 - slip), vr * (1 - slip), GAUGE_M)
        if k % 2 == 0:  # IMU and encoders at 100 Hz
            ekf.predict(0.01, isim.gyro(wm, 0.01), esim.body_speed(vm, wm, GAUGE_M, 0.01))
        for line in gsim.step(TrueState(t, x, y, yaw, vm, wm)):
            msg = parser.feed_line(line)
            if isinstance(msg, GgaFix) and msg.has_position:
                e, n, _ = frame.to_enu(msg.lat_deg, msg.lon_deg, msg.h_m)
                age = utc_age_s(msg.utc_s, gp.utc_start_s + t)
                ekf.update_position(e, n, msg.quality, age)
            elif isinstance(msg, HdtHeading):
                ekf.update_heading(msg.yaw_rad, age)
        if k % 4 == 0:  # tracker at 50 Hz
            v, w, status = trk.step(ekf.estimate(), NAV_DT_S)
            queue.append((t + delay_s, body_to_tracks(v, w, GAUGE_M)))
            pr = path.project(x, y, hint)
            hint = pr.s_m
            if t > CONVERGED_S and status.state == TrackerState.FOLLOWING:
                errors.append(pr.cross_track_m)
                omegas.append(w)
                refs.append(v * path.curvature_at(pr.s_m))
            if status.state == TrackerState.DONE and done_t is None:
                done_t = t
        while queue and queue[0][0] <= t:
            cl, cr = queue.popleft()[1]
        a = math.exp(-h / TAU_S)
        vl0, vr0 = vl, vr
        vl, vr = cl + (vl - cl) * a, cr + (vr - cr) * a
        vm, wm = tracks_to_body(
            0.5 * (vl + vl0) * (1 - slip), 0.5 * (vr + vr0) * (1 - slip), GAUGE_M
        )
        x += vm * h * math.cos(yaw + 0.5 * wm * h)
        y += vm * h * math.sin(yaw + 0.5 * wm * h)
        yaw = wrap_angle(yaw + wm * h)
        t += h
        k += 1
        if done_t is not None and t > done_t + 2.0:
            break
    e = np.abs(np.array(errors))
    end = path.sample(path.length_m)
    return {
        "max_m": float(e.max()),
        "rms_m": float(np.sqrt(np.mean(e**2))),
        "end_m": math.hypot(x - end.x_m, y - end.y_m),
        "osc": oscillation_metrics(np.array(omegas), np.array(refs), NAV_DT_S),
        "gated": ekf.counters.position_gated,
    }


@pytest.mark.parametrize(
    ("name", "loss_rate_per_s"), [("circle", None), ("lemniscate", None), ("lemniscate", 0.1)]
)
def test_closed_loop_with_sensor_noise(name, loss_rate_per_s):
    """With RTK noise, heading noise, gyro bias and noise, encoder noise, 2 % slip,
    50 ms GNSS latency and 30 ms command delay: 2D error against the true path
    max < 2 cm and RMS < 1 cm (the paper: < 2 cm on the real machine). Also when
    the RTK fix drops to float or to nothing every ~10 s for ~3 s."""
    path = {"circle": CIRCLE, "lemniscate": LEMNISCATE}[name]
    gp = (
        None
        if loss_rate_per_s is None
        else GnssSimParams(errors=GnssErrorParams(rtk_loss_rate_per_s=loss_rate_per_s))
    )
    r = closed_loop(path, seed=11, gp=gp)
    losses = loss_rate_per_s or GnssErrorParams().rtk_loss_rate_per_s
    osc = r["osc"]
    print(
        f"{name} closed loop (RTK losses {losses:.3f}/s): max {r['max_m'] * 1000:.1f} mm, "
        f"rms {r['rms_m'] * 1000:.1f} mm, end {r['end_m'] * 1000:.1f} mm, spectral peak "
        f"{osc['peak_amplitude_radps'] * 1000:.2f} mrad/s at {osc['peak_frequency_hz']:.2f} Hz"
    )
    assert r["max_m"] < 0.02
    assert r["rms_m"] < 0.01
    assert r["end_m"] < 0.03
    assert r["osc"]["peak_amplitude_radps"] < 2e-3

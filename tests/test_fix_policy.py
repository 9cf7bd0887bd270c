"""Navigation's speed by the fix: RTK float creeps, DGPS/autonomous/no fix stops and
holds, RTK fixed back resumes (nav/fix_policy.py and the follower's degraded state).

The follower runs with its real tracker and the real fusion/EKF on a simulated
machine that does what it is told: the tracks and the gyro follow the command, the
receiver reports the true position at 10 Hz with the GST of its fix quality."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav.ekf import PoseEkf
from nav.fix_policy import FixPolicy, FixPolicyParams, SpeedLevel, classify
from nav.follow import LOG_COLUMNS, Follower, FollowSettings, _progress
from nav.follow_plan import load_plan
from nav.fusion import EncoderSample, GnssSample, ImuSample, SensorFusion
from plc.config import TurnerConfig
from sensing.frames import LocalFrame
from sensing.nmea import FixQuality, GgaFix, GstError
from siteconf.config import DEFAULT_ORIGIN

Q = FixQuality
P = FixPolicyParams()
GST_SIGMA_M = {Q.RTK_FIXED: 0.008, Q.RTK_FLOAT: 0.06, Q.DGPS: 0.4, Q.SINGLE: 1.5}
SPEED_MPS = 0.4
SPROCKET_M = 0.3
DT_S = 0.02


# -- the policy alone -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("quality", "sigma_m", "age_s", "level"),
    [
        (Q.RTK_FIXED, 0.015, 0.1, SpeedLevel.FULL),
        (Q.RTK_FIXED, 0.05, 0.1, SpeedLevel.CREEP),  # sigma above the first bound
        (Q.RTK_FLOAT, 0.02, 0.1, SpeedLevel.CREEP),
        (Q.RTK_FLOAT, 0.15, 0.1, SpeedLevel.STOP),  # above the second
        (Q.DGPS, 0.02, 0.1, SpeedLevel.STOP),
        (Q.SINGLE, 0.02, 0.1, SpeedLevel.STOP),
        (Q.INVALID, 0.02, 0.1, SpeedLevel.STOP),
        (Q.RTK_FIXED, 0.01, 1.5, SpeedLevel.STOP),  # no fix for the stale time
        (Q.RTK_FIXED, 0.01, math.inf, SpeedLevel.STOP),
    ],
)
def test_classify_by_quality_sigma_and_age(quality, sigma_m, age_s, level) -> None:
    got, why = classify(quality, sigma_m, age_s, P)
    assert got == level and why


def test_policy_worse_at_once_better_after_the_settle_time_and_a_stop_is_latched() -> None:
    pol = FixPolicy()
    assert pol.update(0.0, Q.RTK_FIXED, 0.01, 0.1) == SpeedLevel.FULL
    assert pol.update(0.1, Q.RTK_FLOAT, 0.06, 0.1) == SpeedLevel.CREEP
    assert pol.update(0.2, Q.SINGLE, 0.5, 0.1) == SpeedLevel.STOP
    assert pol.update(0.3, Q.RTK_FLOAT, 0.06, 0.1) == SpeedLevel.STOP  # float does not lift it
    t = 0.4
    # Fixed, but the sigma between the bounds' hysteresis: not yet.
    assert pol.update(t, Q.RTK_FIXED, 0.03, 0.1) == SpeedLevel.STOP
    for _ in range(19):
        t += 0.1
        assert pol.update(t, Q.RTK_FIXED, 0.015, 0.1) == SpeedLevel.STOP
        assert "settling" in pol.reason
    t += 0.25  # 2 s since the first good one (at 0.5 s)
    assert pol.update(t, Q.RTK_FIXED, 0.015, 0.1) == SpeedLevel.FULL
    assert pol.spells == {SpeedLevel.CREEP: 1, SpeedLevel.STOP: 1}


def test_bad_bounds_are_refused() -> None:
    with pytest.raises(ValueError, match="resume_sigma_m"):
        FixPolicyParams(slow_sigma_m=0.2, stop_sigma_m=0.1)
    with pytest.raises(ValueError, match="creep_fraction"):
        FixPolicyParams(creep_fraction=1.0)


# -- the follower on a simulated machine --------------------------------------------------


class Machine:
    """The follower, its fusion, and a machine + receiver that do what they are told."""

    def __init__(self, tmp_path) -> None:
        plan_file = tmp_path / "line.toml"
        plan_file.write_text(
            f'path = {{kind = "waypoints", points = [[0, 0], [200, 0]], speed_mps = {SPEED_MPS}}}\n'
        )
        self.frame = LocalFrame(*DEFAULT_ORIGIN)
        self.fusion = SensorFusion(PoseEkf(), self.frame, SPROCKET_M, track_gauge_m=3.3)
        self.fusion.ekf.initialize(0.0, 0.0, 0.0)
        self.follower = Follower(
            FollowSettings(plan=load_plan(plan_file)), TurnerConfig(), self.fusion
        )
        self.follower.plc_mode = "AUTO"
        self.follower.start_requested = True
        self.t = 1_800_000_000.0
        self.x = self.y = self.yaw = 0.0
        self.v = self.w = 0.0
        self.quality: FixQuality | None = Q.RTK_FIXED  # None: the receiver says nothing
        self.k = 0

    def step(self) -> tuple[float, float, bool]:
        self.t += DT_S
        self.k += 1
        self.yaw += self.w * DT_S
        self.x += self.v * DT_S * math.cos(self.yaw)
        self.y += self.v * DT_S * math.sin(self.yaw)
        f = self.fusion
        f.apply(ImuSample(self.t, self.w))
        r = (self.v - 1.65 * self.w) / SPROCKET_M, (self.v + 1.65 * self.w) / SPROCKET_M
        f.apply(EncoderSample(self.t, *r))
        if self.k % 5 == 0 and self.quality is not None:
            lat, lon, h = self.frame.to_geodetic(self.x, self.y, 0.0)
            utc = self.t % 86400.0
            s = GST_SIGMA_M.get(self.quality, 1.5)
            gga = GgaFix(utc, lat, lon, h, self.quality, 16, 0.8, 1.0)
            gst = GstError(utc, None, None, None, None, s, s, 2 * s)
            f.apply(GnssSample(self.t, gga, gst=gst))
        v, w, drum = self.follower.tick(self.t, DT_S)
        self.v, self.w = v, w  # the machine does it (the PLC's ramp is not the mechanism)
        return v, w, drum

    def run(self, seconds: float) -> list[float]:
        return [self.step()[0] for _ in range(round(seconds / DT_S))]

    def row(self) -> dict[str, object]:
        return dict(zip(LOG_COLUMNS, self.follower.log_row(self.t), strict=True))


def _decel_mps2(m: Machine) -> float:
    return m.follower.tracker.active_limits.linear_decel_mps2


def _following_at_full_speed(tmp_path) -> Machine:
    m = Machine(tmp_path)
    m.run(3.0)  # settle at standstill on RTK fixed
    assert m.follower.phase == "follow"
    speeds = m.run(4.0)
    assert speeds[-1] == pytest.approx(SPEED_MPS, abs=0.01)
    assert m.follower.fix_policy.level == SpeedLevel.FULL and m.row()["nav_policy"] == "full"
    return m


def test_float_slows_to_creep_by_the_acceleration_limits_and_fixed_back_resumes(tmp_path) -> None:
    m = _following_at_full_speed(tmp_path)
    m.quality = Q.RTK_FLOAT
    speeds = m.run(4.0)
    creep = P.creep_fraction * SPEED_MPS
    assert speeds[-1] == pytest.approx(creep, abs=1e-6)
    steps = [a - b for a, b in zip(speeds[:-1], speeds[1:], strict=True)]
    assert max(steps) <= _decel_mps2(m) * DT_S + 1e-9  # a ramp, never a step
    assert m.follower.phase == "follow" and not m.follower.degraded  # still following
    row = m.row()
    assert row["nav_policy"] == "creep" and float(row["speed_cap_mps"]) == pytest.approx(creep)
    assert row["fix"] == "RTK_FLOAT" and row["tracker"] == "following"
    line = _progress(m.follower, 7.0)
    assert "CREEP speed x0.25 (fix RTK_FLOAT, sigma" in line
    m.quality = Q.RTK_FIXED
    early = m.run(1.0)
    assert max(early) == pytest.approx(creep, abs=1e-6)  # settling: not yet
    later = m.run(3.0)
    assert later[-1] == pytest.approx(SPEED_MPS, abs=0.01)
    assert m.follower.fix_policy.level == SpeedLevel.FULL and m.row()["speed_cap_mps"] == ""


def test_autonomous_stops_and_holds_and_rtk_fixed_back_resumes(tmp_path) -> None:
    m = _following_at_full_speed(tmp_path)
    m.quality = Q.SINGLE
    speeds = m.run(2.0)
    assert speeds[-1] == 0.0 and speeds[5] > 0.0  # ramped down, not stepped
    steps = [a - b for a, b in zip(speeds[:-1], speeds[1:], strict=True)]
    assert max(steps) <= _decel_mps2(m) * DT_S + 1e-9
    assert m.follower.degraded.startswith("fix SINGLE") and m.follower.degraded_events == 1
    held = [m.step() for _ in range(100)]
    assert all(c == (0.0, 0.0, False) for c in held)
    assert m.follower.degraded.endswith("holding")
    row = m.row()
    assert row["tracker"] == "degraded" and row["nav_policy"] == "stop"
    assert "DEGRADED (fix SINGLE" in _progress(m.follower, 10.0)
    m.quality = Q.RTK_FLOAT  # float back: still held (a stop waits for RTK fixed)
    assert max(m.run(3.0)) == 0.0
    m.quality = Q.RTK_FIXED
    assert max(m.run(1.5)) == 0.0  # settling
    resumed = m.run(4.0)
    assert resumed[-1] == pytest.approx(SPEED_MPS, abs=0.01) and not m.follower.degraded
    ups = [b - a for a, b in zip(resumed[:-1], resumed[1:], strict=True)]
    assert max(ups) <= m.follower.tracker.active_limits.linear_accel_mps2 * DT_S + 1e-9
    assert m.follower.phase == "follow" and m.follower.degraded_events == 1


def test_no_fix_for_the_stale_time_stops(tmp_path) -> None:
    m = _following_at_full_speed(tmp_path)
    m.quality = None  # the receiver silent
    speeds = m.run(0.9)
    assert min(speeds) == pytest.approx(SPEED_MPS, abs=0.01)  # within the stale time
    m.run(2.0)
    assert m.follower.command == (0.0, 0.0, False)
    assert m.follower.degraded.startswith("no fix for")


@settings(max_examples=8, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([Q.RTK_FIXED, Q.RTK_FLOAT, Q.DGPS, Q.SINGLE, Q.INVALID, None]),
            st.floats(0.1, 2.5),
        ),
        min_size=1,
        max_size=5,
    )
)
def test_never_faster_than_the_policy_allows_for_the_fix_it_has(tmp_path_factory, spells) -> None:
    """Whatever the fix does, the command is within the speed the fix it has allows
    (the creep or zero), except for the ramp down to it at the tracker's deceleration."""
    m = _following_at_full_speed(tmp_path_factory.mktemp("m"))
    decel = _decel_mps2(m)
    envelope = SPEED_MPS
    for quality, seconds in spells:
        m.quality = quality
        for _ in range(round(seconds / DT_S)):
            v = m.step()[0]
            f = m.fusion
            est = f.ekf.estimate()
            age = m.t - f.fix_t if f.fix_t is not None else math.inf
            level, _ = classify(f.fix_quality, math.hypot(est.sigma_x_m, est.sigma_y_m), age, P)
            envelope = max(P.fraction(level) * SPEED_MPS, envelope - decel * DT_S)
            assert v <= envelope + 1e-9

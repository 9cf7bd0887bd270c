"""The navigation EKF against simulated truth.

The truth is a kinematic unicycle integrated exactly in the test; the
sensors are sim/sensors.py's models (the bench's own), and GNSS goes the
whole way as NMEA text: simulator -> GGA/HDT sentences -> parser -> local
frame -> filter. The filter is told the simulator's noise figures, so its
covariance must match its errors (NEES), not merely be small.

Two sensor worlds: ``WHITE`` (the textbook receiver: white noise only, flat
ground; the filter's Gauss-Markov states off), and the realistic one
(sim/gnss_errors.py's correlated RTK error, heading wander, IMU attitude
error, bumpy sloping ground with the antenna 2.4 m up), against which the
augmented filter must stay consistent.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pytest
from scipy.stats import chi2

from nav.ekf import EkfParams, PoseEkf
from sensing.frames import LocalFrame, angle_diff, wrap_angle
from sensing.nmea import FixQuality, GgaFix, HdtHeading, NmeaParser, format_gga, utc_age_s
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
from sim.terrain import Terrain, TerrainParams, track_attitude

DT_S = 0.01  # IMU rate; encoders sampled with it
GAUGE_M = 3.3
VIENNA = (48.2082, 16.3738, 171.0)  # UTM 33N: E ~ 601 km, N ~ 5340 km


def speed_default(t: float) -> float:
    return min(0.4, 0.4 * t)  # ramp to the paper's 0.4 m/s in 1 s


def omega_default(t: float) -> float:
    return 0.05 + 0.08 * math.sin(0.2 * t)  # turns both ways


# The textbook receiver of the old bench: 1 cm white per axis, 0.15 deg heading, nothing else.
WHITE = replace(
    GnssErrorParams().ideal(),
    white_m=0.01,
    vertical_white_m=0.015,
    heading_white_rad=math.radians(0.15),
)
WHITE_GNSS = GnssSimParams(errors=WHITE)
FLAT_IMU = replace(ImuSimParams().ideal(), attitude_white_rad=0.0)


def filter_params(gp: GnssSimParams, ip: ImuSimParams, ep: EncoderSimParams, **kw) -> EkfParams:
    """The filter told the simulator's true noise figures."""
    e = gp.errors
    base = dict(
        gyro_noise_radps_rthz=ip.gyro_noise_radps_rthz,
        gyro_bias_rw_radps_rts=ip.gyro_bias_rw_radps_rts,
        speed_noise_mps_rthz=ep.noise_mps_rthz / math.sqrt(2.0),  # mean of two tracks
        gnss_sigma_m={
            FixQuality.RTK_FIXED: e.white_m,
            FixQuality.RTK_FLOAT: e.white_m,
            FixQuality.SINGLE: e.white_m,
        },
        gnss_short_sigma_m=e.short_m,
        gnss_short_tau_s=e.short_tau_s,
        gnss_long_sigma_m=e.long_m,
        gnss_long_tau_s=e.long_tau_s,
        float_sigma_m=e.float_sigma_m,
        float_tau_s=e.float_tau_s,
        single_sigma_m=e.single_sigma_m,
        single_tau_s=e.single_tau_s,
        heading_sigma_rad=e.heading_white_rad,
        heading_wander_rad=e.heading_wander_rad,
        heading_tau_s=e.heading_tau_s,
        attitude_white_rad=ip.attitude_white_rad,
        attitude_wander_rad=ip.attitude_wander_rad,
        attitude_tau_s=ip.attitude_tau_s,
        antenna_vibration_m=e.vibration_m,
        init_bias_sigma_radps=ip.gyro_bias_sigma_radps,
        init_scale_sigma=0.01,
        # The simulated slip is constant unless it wanders: as little walk as that.
        scale_rw_per_rts=ep.slip_sigma * math.sqrt(2.0 / ep.slip_tau_s) or 1e-6,
        antenna_offset_m=gp.antenna_offset_m,
        antenna_height_m=gp.antenna_height_m,
        heading_offset_rad=gp.heading_offset_rad,
    )
    base.update(kw)
    return EkfParams(**base)


@dataclass
class Run:
    t: list[float] = field(default_factory=list)
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    est: list[tuple[float, float, float]] = field(default_factory=list)
    cov: list[np.ndarray] = field(default_factory=list)
    gnss_epoch: list[bool] = field(default_factory=list)  # a position update this step
    nis: list[float] = field(default_factory=list)  # of every accepted position fix
    heading_nis: list[float] = field(default_factory=list)
    ekf: PoseEkf | None = None
    parser: NmeaParser | None = None

    def errors(self) -> np.ndarray:
        tr, es = np.array(self.truth), np.array(self.est)
        err = tr - es
        err[:, 2] = [angle_diff(a, b) for a, b in zip(tr[:, 2], es[:, 2], strict=True)]
        return err


def simulate(
    seed: int,
    duration_s: float,
    speed=speed_default,
    omega=omega_default,
    x0=(0.0, 0.0, 0.3),
    origin=VIENNA,
    gnss: GnssSimParams | None = None,
    imu: ImuSimParams | None = None,
    enc: EncoderSimParams | None = None,
    ekf_kw: dict | None = None,
    inject=None,
    offset_xy=(0.0, 0.0),
    terrain: Terrain | None = None,
    use_attitude: bool = True,
) -> Run:
    """Drive the truth, feed the sensors through NMEA into the filter, log everything.

    ``offset_xy`` shifts the local frame's numbers (a filter state of UTM size);
    ``terrain``: the ground under the machine (roll, pitch, height from the tracks),
    its attitude measured by the IMU and given to the filter (unless not
    ``use_attitude``: then the filter is told the machine stands level).
    """
    gp = gnss or WHITE_GNSS
    ip = imu or FLAT_IMU
    ep = enc or EncoderSimParams()
    rng = np.random.default_rng(seed + 1000)
    frame = LocalFrame(*origin)
    gsim = GnssSimulator(gp, frame, seed)
    isim = ImuSimulator(ip, seed + 1)
    esim = EncoderSimulator(ep, seed + 2)
    ekf = PoseEkf(filter_params(gp, ip, ep, **(ekf_kw or {})))
    parser = NmeaParser()
    ox, oy = offset_xy
    x, y, yaw = x0
    p0 = ekf.params
    ekf.initialize(
        x + ox + rng.normal(0.0, 0.02),
        y + oy + rng.normal(0.0, 0.02),
        yaw + rng.normal(0.0, math.radians(0.5)),
        pos_sigma_m=0.02,
        yaw_sigma_rad=math.radians(0.5),
        speed_scale=1.0,
    )
    assert p0.init_scale_sigma > 0
    run = Run(ekf=ekf, parser=parser)
    last_gga_age = 0.0
    n = round(duration_s / DT_S)
    for k in range(1, n + 1):
        t = k * DT_S
        v, w = speed(t - 0.5 * DT_S), omega(t - 0.5 * DT_S)
        if abs(w) > 1e-12:  # exact arc over the step
            x += v / w * (math.sin(yaw + w * DT_S) - math.sin(yaw))
            y -= v / w * (math.cos(yaw + w * DT_S) - math.cos(yaw))
        else:
            x += v * DT_S * math.cos(yaw)
            y += v * DT_S * math.sin(yaw)
        yaw = wrap_angle(yaw + w * DT_S)
        att = track_attitude(terrain, x, y, yaw) if terrain is not None else None
        if att is None:
            truth = TrueState(t, x, y, yaw, v, w)
            roll_m = pitch_m = 0.0
        else:
            truth = TrueState(t, x, y, yaw, v, w, att.z_m, att.roll_rad, att.pitch_rad)
            roll_m, pitch_m = isim.attitude(att.roll_rad, att.pitch_rad, DT_S)
            if not use_attitude:
                roll_m = pitch_m = 0.0
        ekf.predict(DT_S, isim.gyro(w, DT_S), esim.body_speed(v, w, GAUGE_M, DT_S))
        if inject is not None:
            inject(t, gsim)
        updated = False
        utc_now = gp.utc_start_s + t
        for line in gsim.step(truth):
            msg = parser.feed_line(line)
            if isinstance(msg, GgaFix) and msg.has_position:
                e, nn, _ = frame.to_enu(msg.lat_deg, msg.lon_deg, msg.h_m)
                last_gga_age = utc_age_s(msg.utc_s, utc_now)
                used = ekf.update_position(
                    e + ox, nn + oy, msg.quality, last_gga_age, roll_rad=roll_m, pitch_rad=pitch_m
                )
                updated |= used
                if used:
                    run.nis.append(ekf.last_mahalanobis2)
            elif isinstance(msg, HdtHeading) and ekf.update_heading(msg.yaw_rad, last_gga_age):
                run.heading_nis.append(ekf.last_heading_nis)
        est = ekf.estimate()
        run.t.append(t)
        run.truth.append((x + ox, y + oy, yaw))
        run.est.append((est.x_m, est.y_m, est.yaw_rad))
        run.cov.append(ekf.P[:3, :3])
        run.gnss_epoch.append(updated)
    return run


# -- accuracy ------------------------------------------------------------------------


def test_rtk_position_error_below_2cm_rms():
    run = simulate(seed=1, duration_s=40.0)
    err = run.errors()[200:]  # after 2 s
    pos = np.hypot(err[:, 0], err[:, 1])
    rms = float(np.sqrt(np.mean(pos**2)))
    print(f"RTK 2D error: rms {rms * 1000:.2f} mm, max {pos.max() * 1000:.2f} mm")
    assert rms < 0.02
    assert rms < 0.006  # what it really does with 1 cm RTK noise: the fusion averages
    assert float(np.degrees(np.sqrt(np.mean(err[:, 2] ** 2)))) < 0.1
    assert run.ekf.counters.position_accepted > 380


def test_lever_arm_is_removed():
    """Antenna 1.2 m ahead, 0.6 m left of the reference point: the filter still
    tracks the reference point, not the antenna."""
    gp = replace(WHITE_GNSS, antenna_offset_m=(1.2, 0.6))
    run = simulate(seed=2, duration_s=30.0, gnss=gp)
    err = run.errors()[200:]
    assert float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))) < 0.01
    # Without the lever arm in the filter the error would be the arm itself.
    wrong = simulate(seed=2, duration_s=30.0, gnss=gp, ekf_kw={"antenna_offset_m": (0.0, 0.0)})
    assert np.hypot(*wrong.errors()[-1, :2]) > 0.5


def test_nees_inside_its_chi_square_band():
    """Consistency: over M independent runs, the average NEES of (x, y, yaw) at each
    GNSS epoch lies in the two-sided 95 % band of chi2(3M)/M for about 95 % of the
    epochs, and its grand mean is near 3 (the state dimension).

    The grand mean's band is wide because each run's errors are correlated in time:
    over 60 runs (other seeds) it measured 3.08 +- 0.20 (standard error), so with 24
    runs +-0.8 is about 2.5 standard errors."""
    m_runs, duration = 24, 20.0
    nees = []
    for seed in range(m_runs):
        run = simulate(seed=100 + seed, duration_s=duration)
        err = run.errors()
        cov = np.array(run.cov)
        per_step = np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err)
        nees.append(per_step[np.array(run.gnss_epoch)][:195])  # just after each GNSS update
    nees = np.array(nees)  # (runs, epochs)
    anees = nees[:, 10:].mean(axis=0)  # after the first second
    lo, hi = chi2.ppf([0.025, 0.975], 3 * m_runs) / m_runs
    inside = float(np.mean((anees > lo) & (anees < hi)))
    grand = float(anees.mean())
    print(f"ANEES band [{lo:.2f}, {hi:.2f}]: {inside * 100:.1f} % inside, grand mean {grand:.2f}")
    assert inside >= 0.85
    assert 2.2 < grand < 3.8


# The realistic world: correlated RTK error and heading wander (no fix changes, no
# multipath: those have their own tests), IMU attitude error, a sloping bumpy yard,
# the antenna 2.4 m up at the machine's left side, the heading baseline across it.
REAL_ERRORS = GnssErrorParams(
    rtk_loss_rate_per_s=0.0, heading_dropout_rate_per_s=0.0, reflectors=(), vibration_m=0.0
)
REAL_GNSS = GnssSimParams(
    errors=REAL_ERRORS,
    antenna_offset_m=(0.0, 1.5),
    antenna_height_m=2.4,
    heading_offset_rad=-math.pi / 2,
)


def yard(seed: int) -> Terrain:
    return Terrain(
        TerrainParams(
            slope_east=0.015, slope_north=-0.01, bump_rms_m=0.02, bump_length_m=2.0, seed=seed
        )
    )


def consistency(m_runs: int, duration_s: float, ekf_kw: dict | None = None, seed0: int = 200):
    """ANEES per GNSS epoch over ``m_runs`` realistic runs, and the pooled NIS."""
    nees, nis, hnis = [], [], []
    for k in range(m_runs):
        run = simulate(
            seed=seed0 + k,
            duration_s=duration_s,
            gnss=REAL_GNSS,
            imu=ImuSimParams(),
            terrain=yard(k),
            ekf_kw=ekf_kw,
        )
        err, cov = run.errors(), np.array(run.cov)
        per_step = np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err)
        nees.append(per_step[np.array(run.gnss_epoch)][: int(duration_s * 10) - 5])
        nis += run.nis
        hnis += run.heading_nis
    n = min(len(a) for a in nees)
    anees = np.array([a[:n] for a in nees])[:, 10:].mean(axis=0)
    return anees, np.array(nis), np.array(hnis)


def test_nees_and_nis_inside_their_bands_under_correlated_errors():
    """Consistency with the errors a yard makes (correlated RTK error, heading wander,
    IMU attitude error on bumpy sloping ground, antenna 2.4 m up): the augmented
    filter's ANEES of (x, y, yaw) at each GNSS epoch over M runs lies in the 95 %
    band of chi2(3M)/M for most epochs; the position NIS averages its 2 dof and the
    heading NIS its 1 dof, each within 4 standard errors of chi2 (for the pooled,
    time-correlated fixes a generous +-15 %).

    Measured (2026-12-16, 12 runs x 40 s): ANEES grand mean 2.67, 100 % of epochs
    inside [1.78, 4.54]; position NIS 1.91, heading NIS 0.97."""
    m_runs = 8
    anees, nis, hnis = consistency(m_runs, 30.0)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * m_runs) / m_runs
    inside = float(np.mean((anees > lo) & (anees < hi)))
    print(
        f"\ncorrelated errors: ANEES {anees.mean():.2f}, {inside * 100:.0f} % in [{lo:.2f}, "
        f"{hi:.2f}]; NIS position {nis.mean():.2f}, heading {hnis.mean():.2f}"
    )
    assert inside >= 0.85
    assert 2.0 < anees.mean() < 4.0
    assert nis.mean() == pytest.approx(2.0, rel=0.15)
    assert hnis.mean() == pytest.approx(1.0, rel=0.15)


def test_white_noise_filter_is_overconfident_under_correlated_errors():
    """Why the state is augmented: the same runs through a filter that treats the RTK
    and heading errors as white, its R inflated to their whole variance (the other
    way to tune for coloured noise): its NEES is far above the band, because it
    averages the slow error away in its covariance but not in its estimate."""
    e, ip = REAL_ERRORS, ImuSimParams()
    white = dict(
        gnss_short_sigma_m=0.0,
        gnss_long_sigma_m=0.0,
        heading_wander_rad=0.0,
        attitude_wander_rad=0.0,
        gnss_sigma_m={FixQuality.RTK_FIXED: e.horizontal_sigma_m},
        heading_sigma_rad=e.heading_sigma_rad,
        attitude_white_rad=math.hypot(ip.attitude_white_rad, ip.attitude_wander_rad),
    )
    anees, _, _ = consistency(4, 30.0, ekf_kw=white)
    hi = chi2.ppf(0.975, 3 * 4) / 4
    print(f"\nwhite-noise filter: ANEES {anees.mean():.1f} (band top {hi:.2f})")
    assert anees.mean() > 5 * hi


def test_antenna_tilt_is_compensated_with_the_imu_attitude():
    """On bumpy sloping ground the antenna 2.4 m up swings by centimetres with roll
    and pitch. With the IMU's attitude the filter tracks the reference point on the
    ground to the RTK's own accuracy; told the machine stands level, it is off by
    the tilt (a slope of 1.5 % alone is 36 mm)."""
    kw = dict(gnss=REAL_GNSS, imu=ImuSimParams(), terrain=yard(3))
    good = simulate(seed=11, duration_s=30.0, **kw)
    level = simulate(seed=11, duration_s=30.0, use_attitude=False, **kw)

    def rms(run):
        e = run.errors()[300:]
        return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))

    print(f"\ntilt: with attitude {rms(good) * 1e3:.1f} mm RMS, level {rms(level) * 1e3:.1f} mm")
    assert rms(good) < 0.02
    assert rms(level) > 2.0 * rms(good)


def test_float_episode_is_bridged_without_following_its_error():
    """10 s of RTK float (15 cm of extra error, drawn afresh: the jump) in the middle
    of a run: the filter starts the solution's own error state at the change instead
    of gating the jump, so it follows neither the float error nor the jump back; the
    estimate stays within a few centimetres and is back within the RTK's accuracy
    after the re-fix."""

    def inject(t: float, gsim: GnssSimulator) -> None:
        if t == pytest.approx(15.0, abs=DT_S / 2):
            gsim.force_quality(15.0, 25.0, FixQuality.RTK_FLOAT)

    gp = replace(REAL_GNSS, errors=replace(REAL_ERRORS, float_sigma_m=0.15))
    run = simulate(seed=21, duration_s=35.0, gnss=gp, imu=ImuSimParams(), inject=inject)
    err = run.errors()
    t = np.array(run.t)
    pos = np.hypot(err[:, 0], err[:, 1])
    during = pos[(t > 15.0) & (t < 25.0)]
    after = pos[t > 28.0]
    c = run.ekf.counters
    print(f"\nfloat 10 s: max {during.max() * 1e3:.1f} mm, after {after.max() * 1e3:.1f} mm")
    assert c.fix_changes == 2
    assert c.position_gated <= 2
    assert during.max() < 0.05
    assert after.max() < 0.04


def test_gnss_outage_5s_bounded_drift():
    """5 s without GNSS at 0.4 m/s on a curve, with 3 % track slip learnt beforehand.

    Dead reckoning drifts, per axis, by sigma^2 = sigma_p0^2 + q_v^2 T + (v T sigma_k)^2
    + (v T sigma_yaw0)^2 + v^2 q_g^2 T^3 / 3 + (v sigma_b T^2 / 2)^2 (speed noise density
    q_v, speed-scale, heading, gyro white noise q_g, gyro bias), with the sigmas of
    the filter at the outage's start. The error at the end stays inside 4 sigma of
    that bound, the filter's own covariance grows over the outage and agrees with
    the bound (within x2), and the first fix after it is accepted, not gated.
    """
    t0, t1 = 30.0, 35.0
    gp = replace(WHITE_GNSS, errors=replace(WHITE, outages=((t0, t1),)))
    ep = EncoderSimParams(slip_mean=0.03)
    run = simulate(seed=7, duration_s=40.0, gnss=gp, enc=ep, ekf_kw={"init_scale_sigma": 0.05})
    t = np.array(run.t)
    i0, i1 = int(np.searchsorted(t, t0)), int(np.searchsorted(t, t1)) - 1
    ekf_p = run.ekf.params
    cov = np.array(run.cov)
    # The filter's uncertainty at the start of the outage (bias and scale from a
    # filter state snapshot would need the full P; the yaw/pos ones are logged).
    sig_p0 = math.sqrt(max(cov[i0, 0, 0], cov[i0, 1, 1]))
    sig_yaw0 = math.sqrt(cov[i0, 2, 2])
    v, T = 0.4, t1 - t0
    q_v, q_g = ekf_p.speed_noise_mps_rthz, ekf_p.gyro_noise_radps_rthz
    sig_k, sig_b = 0.002, 2e-4  # upper bounds of what 30 s of RTK leave (checked below)
    sigma = math.sqrt(
        sig_p0**2
        + q_v**2 * T
        + (v * T * sig_k) ** 2
        + (v * T * sig_yaw0) ** 2
        + v**2 * q_g**2 * T**3 / 3.0
        + (v * sig_b * T**2 / 2.0) ** 2
    )
    err = run.errors()
    drift = float(np.hypot(err[i1, 0], err[i1, 1]))
    sig_filter_end = math.sqrt(max(cov[i1, 0, 0], cov[i1, 1, 1]))
    print(
        f"5 s outage: drift {drift * 1000:.1f} mm, bound 4 sigma = {4 * sigma * 1000:.1f} mm, "
        f"filter sigma {sig_p0 * 1000:.1f} -> {sig_filter_end * 1000:.1f} mm"
    )
    assert drift < 4.0 * sigma
    assert drift < 0.05  # the practical figure: < 5 cm after 5 s blind
    trace = cov[i0 : i1 + 1, 0, 0] + cov[i0 : i1 + 1, 1, 1]
    assert np.all(np.diff(trace) > 0.0)  # grows every step while blind
    assert 0.5 * sigma < sig_filter_end < 2.0 * sigma
    # After the outage: the fix is accepted (the gate widened with P) and the
    # error is back to RTK level within a second.
    assert run.ekf.counters.position_gated <= 2
    back = np.hypot(err[i1 + 100 :, 0], err[i1 + 100 :, 1])
    assert back.max() < 0.02
    est = run.ekf.estimate()
    assert est.speed_scale == pytest.approx(0.97, abs=sig_k * 3)


def test_gating_rejects_a_5m_outlier():
    hit = {}

    def inject(t: float, gsim: GnssSimulator) -> None:
        if not hit and t >= 20.0:
            gsim.inject_offset(5.0, 0.0, epochs=1)  # multipath under an RTK-fixed flag
            hit["t"] = t

    run = simulate(seed=3, duration_s=25.0, inject=inject)
    c = run.ekf.counters
    assert c.position_gated >= 1
    assert c.resets == 0
    err = run.errors()
    pos = np.hypot(err[:, 0], err[:, 1])
    i = int(np.searchsorted(run.t, hit["t"]))
    assert pos[i : i + 50].max() < 0.02  # the estimate did not jump toward it
    print(f"gated {c.position_gated} of {c.position_gated + c.position_accepted} fixes")


def test_datum_jump_reseeds_after_a_run_of_rejections():
    """A persistent 3 m jump (new base station) is not an outlier: after
    max_consecutive_rejections the filter re-seeds its position from the fixes."""
    state = {}

    def inject(t: float, gsim: GnssSimulator) -> None:
        if not state and t >= 10.0:
            gsim.inject_offset(3.0, 0.0, epochs=10_000)
            state["t"] = t

    run = simulate(seed=4, duration_s=16.0, inject=inject)
    c = run.ekf.counters
    assert c.resets == 1
    assert c.position_gated == run.ekf.params.max_consecutive_rejections
    err = run.errors()
    assert err[-1, 0] == pytest.approx(-3.0, abs=0.03)  # now following the new datum


def test_heading_wraps_through_pi_without_a_jump():
    """Driving west and turning through yaw = +-pi: the estimate crosses from +pi to
    -pi smoothly (no step other than the wrap), heading fixes near +-pi are used."""
    run = simulate(
        seed=5,
        duration_s=30.0,
        x0=(0.0, 0.0, math.pi - 0.3),
        omega=lambda t: 0.05,  # yaw: pi - 0.3 -> pi + 1.2 (wrapped)
    )
    est = np.array(run.est)
    steps = [abs(angle_diff(b, a)) for a, b in zip(est[:-1, 2], est[1:, 2], strict=True)]
    assert max(steps) < 0.01  # < 0.6 deg between 10 ms steps
    assert np.any(est[:, 2] > 3.0) and np.any(est[:, 2] < -3.0)  # it did cross
    err = run.errors()
    assert float(np.abs(err[100:, 2]).max()) < math.radians(0.3)
    c = run.ekf.counters
    assert c.heading_gated <= 2 and c.heading_accepted > 290
    assert float(np.sqrt(np.mean(err[100:, 0] ** 2 + err[100:, 1] ** 2))) < 0.01


# -- precision of the frame -------------------------------------------------------------


def test_local_frame_round_trip_sub_micrometre():
    frame = LocalFrame(*VIENNA)
    rng = np.random.default_rng(0)
    worst = 0.0
    for e, n, u in rng.uniform([-5000, -5000, -50], [5000, 5000, 50], (500, 3)):
        lat, lon, h = frame.to_geodetic(e, n, u)
        e2, n2, u2 = frame.to_enu(lat, lon, h)
        worst = max(worst, abs(e - e2), abs(n - n2), abs(u - u2))
    assert worst < 1e-6


def test_nmea_path_keeps_millimetres_at_a_utm_sized_site():
    """ENU -> lat/lon -> GGA text -> parser -> ENU at a site ~600 km east and 5340 km
    north in UTM terms: < 0.1 mm lost, far below RTK noise."""
    frame = LocalFrame(*VIENNA)
    parser = NmeaParser()
    rng = np.random.default_rng(1)
    worst = 0.0
    for e, n in rng.uniform(-2000, 2000, (300, 2)):
        lat, lon, h = frame.to_geodetic(e, n, 0.0)
        fix = parser.feed_line(format_gga(0.0, lat, lon, h, FixQuality.RTK_FIXED))
        e2, n2, _ = frame.to_enu(fix.lat_deg, fix.lon_deg, fix.h_m)
        worst = max(worst, abs(e - e2), abs(n - n2))
    assert worst < 1e-4


def test_filter_state_of_utm_size_keeps_mm_precision():
    """The same run with the filter's numbers shifted to UTM size (x ~ 6e5, y ~ 5.3e6):
    the estimate minus the shift matches the small-number run to far below 1 mm."""
    small = simulate(seed=6, duration_s=15.0)
    big = simulate(seed=6, duration_s=15.0, offset_xy=(601_234.0, 5_340_567.0))
    a = np.array(small.est)
    b = np.array(big.est) - np.array([601_234.0, 5_340_567.0, 0.0])
    assert float(np.abs(a[:, :2] - b[:, :2]).max()) < 1e-6
    err = big.errors()[200:]
    assert float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2))) < 0.01


# -- the sensor models the filter is tested against -------------------------------------------


def test_gyro_model_noise_and_bias():
    ip = ImuSimParams(gyro_bias_radps=0.003, gyro_bias_rw_radps_rts=0.0)
    sim = ImuSimulator(ip, seed=4)
    samples = np.array([sim.gyro(0.1, DT_S) for _ in range(20000)])
    assert samples.mean() == pytest.approx(0.103, abs=2e-5)
    assert samples.std() == pytest.approx(ip.gyro_noise_radps_rthz / math.sqrt(DT_S), rel=0.05)
    drawn = [ImuSimulator(ImuSimParams(), seed=s).gyro_bias_radps for s in range(400)]
    assert np.std(drawn) == pytest.approx(ImuSimParams().gyro_bias_sigma_radps, rel=0.15)
    assert ImuSimulator(seed=3).gyro(0.0, DT_S) == ImuSimulator(seed=3).gyro(0.0, DT_S)


def test_encoder_slip_and_noise():
    ep = EncoderSimParams(noise_mps_rthz=1e-3, slip_mean=0.05)
    sim = EncoderSimulator(ep, seed=2)
    samples = np.array([sim.tracks(0.38, 0.38, DT_S) for _ in range(10000)])
    # Ground 0.38 m/s at 5 % slip: the sprocket drives 0.4 m/s.
    assert samples.mean(axis=0) == pytest.approx([0.4, 0.4], abs=1e-3)
    assert samples[:, 0].std() == pytest.approx(1e-3 / math.sqrt(DT_S), rel=0.05)
    wander = EncoderSimulator(EncoderSimParams(slip_mean=0.05, slip_sigma=0.01), seed=1)
    slips = []
    for _ in range(5000):
        wander.tracks(0.4, 0.4, 0.1)
        slips.append(wander.slip)
    assert min(slips) >= 0.0 and np.std(slips) == pytest.approx(0.01, rel=0.5)


# -- the filter's own rules --------------------------------------------------------------


def test_standstill_learns_the_gyro_bias():
    """Both tracks stopped: zero-rate updates estimate the gyro bias and the heading
    does not wander."""
    ip = ImuSimParams(gyro_bias_radps=0.004)
    isim = ImuSimulator(ip, seed=9)
    ekf = PoseEkf(EkfParams(init_bias_sigma_radps=0.01))
    ekf.initialize(0.0, 0.0, 1.0)
    for _ in range(1000):  # 10 s
        ekf.predict(DT_S, isim.gyro(0.0, DT_S), 0.0)
        ekf.update_standstill()
    est = ekf.estimate()
    assert est.gyro_bias_radps == pytest.approx(isim.gyro_bias_radps, abs=3e-4)
    assert abs(angle_diff(est.yaw_rad, 1.0)) < math.radians(0.05)


def test_bad_measurements_refused_and_counted():
    ekf = PoseEkf()
    with pytest.raises(RuntimeError):
        ekf.predict(DT_S, 0.0, 0.0)  # not initialised
    ekf.initialize(1.0, 2.0, 0.0)
    with pytest.raises(ValueError):
        ekf.predict(DT_S, math.nan, 0.0)
    with pytest.raises(ValueError):
        ekf.predict(-DT_S, 0.0, 0.0)
    assert not ekf.update_position(math.nan, 0.0)
    assert not ekf.update_heading(math.inf)
    assert ekf.counters.invalid == 2
    assert not ekf.update_position(1.0, 2.0, FixQuality.INVALID)
    assert not ekf.update_position(1.0, 2.0, FixQuality.ESTIMATED)
    assert ekf.counters.position_unused == 2
    est = ekf.estimate()
    assert (est.x_m, est.y_m) == (1.0, 2.0)


def test_initialises_from_first_fix_and_heading():
    ekf = PoseEkf(EkfParams(antenna_offset_m=(1.0, 0.0)))
    assert not ekf.initialized
    assert not ekf.update_position(11.0, 5.0, FixQuality.RTK_FIXED)  # held until a heading
    assert ekf.update_heading(math.pi / 2)  # north
    assert ekf.initialized
    est = ekf.estimate()
    # Antenna 1 m ahead, facing north: the reference point is 1 m south of it.
    assert (est.x_m, est.y_m, est.yaw_rad) == (
        pytest.approx(11.0),
        pytest.approx(4.0),
        pytest.approx(math.pi / 2),
    )


def test_float_fix_moves_the_estimate_less_than_rtk():
    """Noise from fix quality: the same 10 cm innovation corrects less when float."""

    def jump(quality: FixQuality) -> float:
        ekf = PoseEkf()
        ekf.initialize(0.0, 0.0, 0.0, pos_sigma_m=0.05)
        ekf.update_position(0.1, 0.0, quality)
        return ekf.estimate().x_m

    assert jump(FixQuality.RTK_FIXED) > 0.09
    assert jump(FixQuality.RTK_FLOAT) < 0.03
    assert jump(FixQuality.SINGLE) < 0.001


def test_predict_and_update_are_fast():
    """One predict + one GNSS position update, well under 1 ms (a generous safety
    bound: the figure is printed)."""
    ekf = PoseEkf()
    ekf.initialize(0.0, 0.0, 0.0)
    n = 2000
    samples = []
    for k in range(n):
        t0 = time.perf_counter()
        ekf.predict(DT_S, 0.01, 0.4)
        ekf.update_position(0.004 * k, 0.0, FixQuality.RTK_FIXED, 0.05)
        samples.append(time.perf_counter() - t0)
    t_heading = []
    for _ in range(500):
        t0 = time.perf_counter()
        ekf.update_heading(0.0)
        t_heading.append(time.perf_counter() - t0)
    p50 = statistics.median(samples)
    p99 = sorted(samples)[int(0.99 * n)]
    print(
        f"EKF predict+position update: p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us; "
        f"heading update p50 {statistics.median(t_heading) * 1e6:.0f} us"
    )
    assert p50 < 1e-3

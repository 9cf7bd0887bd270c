"""The simulator's error statistics against their parameters (sim/gnss_errors.py,
sim/sensors.py): mean, sigma and correlation time of every component, the fix
process, multipath, vibration, heading dropouts, IMU attitude.

Each statistic is estimated over many independent, seeded realisations, so the
tests are deterministic and their tolerances sit at 3-4 standard errors of the
estimate (stated per test). If a model's output drifts from its parameters (a
wrong discretisation, a sigma applied twice, a tau in minutes instead of
seconds), a test fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sensing.frames import LocalFrame
from sensing.nmea import FixQuality
from sensing.sensor_specs import (
    RTK_LONG_TAU_S,
    RTK_SHORT_TAU_S,
    heading_sigma_rad,
    rtk_rms_m,
)
from sim.gnss_errors import GaussMarkov, GnssErrorModel, GnssErrorParams, Reflector
from sim.sensors import GnssSimParams, GnssSimulator, ImuSimParams, ImuSimulator, TrueState

QUIET = dict(rtk_loss_rate_per_s=0.0, heading_dropout_rate_per_s=0.0)


def lag1_tau_s(x: np.ndarray, dt_s: float) -> float:
    """Correlation time from the lag-one coefficient over all realisations:
    x has shape (steps, realisations...); a = sum x_k x_k+1 / sum x_k^2 = exp(-dt/tau)."""
    a = float(np.sum(x[1:] * x[:-1]) / np.sum(x[:-1] * x[:-1]))
    return -dt_s / math.log(a)


def run_model(params: GnssErrorParams, seeds: int, steps: int, dt_s: float, key: str):
    """The component ``key`` of ``seeds`` independent models, shape (steps, seeds, 3)."""
    out = np.zeros((steps, seeds, 3))
    for s in range(seeds):
        m = GnssErrorModel(params, seed=1000 + s)
        for k in range(steps):
            m.step(k * dt_s, 0.0, 0.0)
            c = m.components[key]
            out[k, s, : len(c)] = c
    return out


def test_gauss_markov_mean_sigma_and_tau():
    """A first-order Gauss-Markov process is stationary from its first sample: mean 0,
    sigma as set, and exp(-dt/tau) correlation for any step (exact discretisation).
    400 realisations x 400 steps of 5 s (17 tau): sigma within 3 %, tau within 8 %
    (standard errors ~0.5 % and ~2 %), |mean| < 4 standard errors."""
    rng = np.random.default_rng(7)
    gm = GaussMarkov(0.005, 115.0, 400, rng)
    xs = np.array([gm.x.copy()] + [gm.step(5.0).copy() for _ in range(400)])
    assert xs[0].std() == pytest.approx(0.005, rel=0.15)  # the first sample is stationary
    assert xs.std() == pytest.approx(0.005, rel=0.03)
    n_eff = xs.shape[1] * (400 * 5.0) / (2 * 115.0)
    assert abs(xs.mean()) < 4 * 0.005 / math.sqrt(n_eff)
    assert lag1_tau_s(xs, 5.0) == pytest.approx(115.0, rel=0.08)
    # The same process stepped at 1 s has the same correlation time.
    gm1 = GaussMarkov(0.005, 115.0, 400, np.random.default_rng(8))
    xs1 = np.array([gm1.step(1.0).copy() for _ in range(1500)])
    assert lag1_tau_s(xs1, 1.0) == pytest.approx(115.0, rel=0.1)


def test_rtk_total_matches_the_datasheet():
    """RTK fixed, all parts together: 2-D horizontal RMS = 8 mm + 1 ppm of the
    baseline, vertical 15 mm + 1 ppm (the default 2 km baseline: 10 / 17 mm), mean
    zero. 30 runs x 2 h at 10 s steps: within 10 % (the long part's 17 min makes the
    standard error ~4 %)."""
    p = GnssErrorParams(**QUIET)
    steps, seeds = 720, 30
    xs = np.zeros((steps, seeds, 3))
    for s in range(seeds):
        m = GnssErrorModel(p, seed=s)
        for k in range(steps):
            e = m.step(k * 10.0, 0.0, 0.0)
            xs[k, s] = (e.de_m, e.dn_m, e.du_m)
    horizontal = math.sqrt(np.mean(xs[..., 0] ** 2 + xs[..., 1] ** 2))
    assert horizontal == pytest.approx(rtk_rms_m(2.0), rel=0.10)
    assert math.sqrt(np.mean(xs[..., 2] ** 2)) == pytest.approx(rtk_rms_m(2.0, True), rel=0.12)
    assert abs(xs[..., :2].mean()) < 0.0015  # 4 standard errors of the mean


@pytest.mark.parametrize(
    ("key", "sigma", "tau_s", "dt_s", "steps"),
    [
        ("short", "short_m", RTK_SHORT_TAU_S, 5.0, 600),
        ("long", "long_m", RTK_LONG_TAU_S, 20.0, 1500),
    ],
)
def test_correlated_parts_keep_their_sigma_and_correlation_time(key, sigma, tau_s, dt_s, steps):
    """The short (multipath, 115 s) and long (network, 17 min) parts per horizontal
    axis: sigma within 8 %, correlation time within 15 % of the parameter (24 runs,
    > 25 correlation times each), mean within 4 standard errors."""
    p = GnssErrorParams(**QUIET)
    xs = run_model(p, 24, steps, dt_s, key)[..., :2]
    want = getattr(p, sigma)
    assert xs.std() == pytest.approx(want, rel=0.08)
    assert lag1_tau_s(xs, dt_s) == pytest.approx(tau_s, rel=0.15)
    n_eff = 24 * 2 * steps * dt_s / (2 * tau_s)
    assert abs(xs.mean()) < 4 * want / math.sqrt(n_eff)


def test_white_part_is_white_and_vertical_long_part_is_slower():
    p = GnssErrorParams(**QUIET)
    w = run_model(p, 4, 3000, 0.1, "white")
    assert w[..., 0].std() == pytest.approx(p.white_m, rel=0.05)
    assert w[..., 2].std() == pytest.approx(p.vertical_white_m, rel=0.05)
    r1 = float(np.sum(w[1:, :, 0] * w[:-1, :, 0]) / np.sum(w[:-1, :, 0] ** 2))
    assert abs(r1) < 0.05  # no correlation from one epoch to the next
    up = run_model(p, 24, 1500, 30.0, "long")[..., 2]
    assert up.std() == pytest.approx(p.vertical_long_m, rel=0.1)
    assert lag1_tau_s(up, 30.0) == pytest.approx(p.vertical_long_tau_s, rel=0.2)


def test_fix_changes_float_share_and_jumps():
    """RTK losses: a Poisson process of rate r with mean duration m keeps the receiver
    out of RTK fixed for r m / (1 + r m) of the time; a share of them has no fix at
    all. While float, the error has its own decimetre part, drawn afresh at each loss
    (a jump), gone when the fix returns (a jump back)."""
    p = GnssErrorParams(rtk_loss_rate_per_s=1 / 30.0, rtk_loss_mean_s=6.0, float_sigma_m=0.15)
    qualities, fl = [], []
    jumps = []
    for seed in range(4):
        m = GnssErrorModel(p, seed=seed)
        prev = None
        for k in range(20000):  # 4000 s at 5 Hz
            e = m.step(k * 0.2, 0.0, 0.0)
            qualities.append(e.quality)
            if e.quality == FixQuality.RTK_FLOAT:
                fl.append(m.components["fix"][:2])
            if (
                prev is not None
                and prev.quality != e.quality
                and FixQuality.INVALID
                not in (
                    prev.quality,
                    e.quality,
                )
            ):
                jumps.append(math.hypot(e.de_m - prev.de_m, e.dn_m - prev.dn_m))
            prev = e
    q = np.array(qualities)
    lost = float(np.mean(q != FixQuality.RTK_FIXED))
    rm = p.rtk_loss_rate_per_s * p.rtk_loss_mean_s
    assert lost == pytest.approx(rm / (1 + rm), rel=0.2)
    none_share = float(np.mean(q == FixQuality.INVALID)) / lost
    assert none_share == pytest.approx(p.rtk_loss_none_fraction, abs=0.1)
    assert np.std(fl) == pytest.approx(p.float_sigma_m, rel=0.2)
    assert len(jumps) > 100
    assert np.median(jumps) > 0.05  # decimetres, not the millimetres of one epoch's noise


def test_scripted_qualities_and_outages_override_the_process():
    p = GnssErrorParams(outages=((5.0, 6.0),), **QUIET)
    m = GnssErrorModel(p, seed=1)
    m.force_quality(10.0, 12.0, FixQuality.RTK_FLOAT)
    got = {t: m.step(t, 0.0, 0.0).quality for t in (1.0, 5.5, 10.5, 12.5)}
    assert got == {
        1.0: FixQuality.RTK_FIXED,
        5.5: FixQuality.INVALID,
        10.5: FixQuality.RTK_FLOAT,
        12.5: FixQuality.RTK_FIXED,
    }
    assert GnssErrorModel(p, seed=1).step(5.5, 0.0, 0.0).dheading_rad is None


def test_heading_error_sigma_wander_and_dropouts():
    """Heading: white + wander = sigma_baseline / L (0.15 deg for 8 mm over 3 m), the
    wander with its own correlation time; dropouts for rate x mean / (1 + rate x mean)
    of the epochs."""
    p = GnssErrorParams(rtk_loss_rate_per_s=0.0, heading_dropout_rate_per_s=1 / 20.0)
    assert p.heading_sigma_rad == pytest.approx(heading_sigma_rad(3.0), rel=1e-9)
    wander = run_model(p, 24, 600, 5.0, "heading_wander")[..., 0]
    assert wander.std() == pytest.approx(p.heading_wander_rad, rel=0.08)
    assert lag1_tau_s(wander, 5.0) == pytest.approx(p.heading_tau_s, rel=0.15)
    m = GnssErrorModel(p, seed=3)
    got = [m.step(k * 0.2, 0.0, 0.0).dheading_rad for k in range(25000)]
    missing = float(np.mean([h is None for h in got]))
    rm = p.heading_dropout_rate_per_s * p.heading_dropout_mean_s
    assert missing == pytest.approx(rm / (1 + rm), rel=0.2)
    values = np.array([h for h in got if h is not None])
    assert values.std() == pytest.approx(p.heading_sigma_rad, rel=0.15)


def test_multipath_is_strong_at_a_wall_and_gone_far_from_it():
    """A 30 m wall along y = 0: the bias's RMS at 0.5 m is close to the amplitude
    parameter, 3 decay lengths away it is down by e^-3, and moving away from the wall
    it oscillates with a period of lambda / (2 sin e) of distance (19 cm at 30 deg)."""
    p = GnssErrorParams(reflectors=(Reflector(-15.0, 0.0, 15.0, 0.0, 3.0),), **QUIET)
    ys = np.linspace(0.5, 0.7, 400)
    rms_near, rms_far = [], []
    for seed in range(40):
        m = GnssErrorModel(p, seed=seed)
        m.step(0.0, 0.0, 0.5)
        rms_near.append(m.components["multipath"][1])
        m2 = GnssErrorModel(p, seed=seed)
        m2.step(0.0, 0.0, 0.5 + 3 * p.multipath_decay_m)
        rms_far.append(m2.components["multipath"][1])
    near = math.sqrt(np.mean(np.square(rms_near)))
    far = math.sqrt(np.mean(np.square(rms_far)))
    assert near == pytest.approx(p.multipath_sigma_m * math.exp(-0.5 / 3.0), rel=0.3)
    assert far / near == pytest.approx(math.exp(-3.0), rel=0.4)
    from sim.gnss_errors import multipath_bias

    across = multipath_bias(np.zeros_like(ys), ys, 0.0, p, np.zeros((1, 3)))[1]
    crossings = np.count_nonzero(np.diff(np.sign(across)) != 0)
    period = 0.1903 / (2 * math.sin(math.radians(p.multipath_elevation_deg)))
    assert crossings == pytest.approx(2 * (ys[-1] - ys[0]) / period, abs=1)


def test_antenna_vibration_only_with_the_drum():
    p = GnssErrorParams(**QUIET)
    m = GnssErrorModel(p, seed=2)
    off = [m.vibration(k * 0.1, 0.1, 0.0) for k in range(2000)]
    on = np.array([m.vibration(k * 0.1, 0.1, 3.0) for k in range(20000)])
    assert np.abs(off).max() == 0.0
    assert on.std() == pytest.approx(p.vibration_m, rel=0.1)


def test_latency_and_jitter_of_the_sentences():
    gp = GnssSimParams(errors=GnssErrorParams(**QUIET), latency_s=0.05, latency_jitter_s=0.01)
    sim = GnssSimulator(gp, LocalFrame(48.2, 16.37, 171.0), seed=1)
    lat = []
    for k in range(2000):
        m = sim.measure(TrueState(k * 0.1, 0.0, 0.0, 0.0))
        lat.append(m.deliver_s - m.t_s)
    assert np.mean(lat) == pytest.approx(0.055, abs=5e-4)
    assert min(lat) >= 0.05 and max(lat) <= 0.06


def test_antenna_tilt_moves_the_fix_sideways():
    """The antenna 2.4 m up on a machine rolled by 2 deg (left side up) sits
    2.4 sin(2 deg) = 8.4 mm to the machine's right."""
    gp = GnssSimParams(errors=GnssErrorParams(**QUIET).ideal(), antenna_height_m=2.4)
    sim = GnssSimulator(gp, LocalFrame(48.2, 16.37, 171.0), seed=1)
    truth = TrueState(0.0, 1.0, 2.0, math.pi / 2, roll_rad=math.radians(2.0), z_m=0.3)
    antenna = sim.antenna_enu(truth)
    assert antenna[0] == pytest.approx(1.0 + 2.4 * math.sin(math.radians(2.0)), abs=1e-9)
    assert antenna[1] == pytest.approx(2.0, abs=1e-9)
    assert antenna[2] == pytest.approx(0.3 + 2.4 * math.cos(math.radians(2.0)), abs=1e-9)


def test_imu_attitude_error_and_vibration():
    """Roll/pitch errors: 0.2 deg RMS in all (MTi datasheet), the wander with its
    correlation time; the drum adds white attitude noise, broadband accelerometer
    vibration of several m/s^2 and a bounded angular vibration in the gyro."""
    p = ImuSimParams()
    rolls = np.zeros((1200, 24))
    for s in range(24):
        imu = ImuSimulator(p, seed=s)
        for k in range(1200):
            rolls[k, s] = imu.attitude(0.0, 0.0, 1.0)[0]
    assert rolls.std() == pytest.approx(math.radians(0.2), rel=0.08)
    imu = ImuSimulator(ImuSimParams(attitude_wander_rad=0.0), seed=1)
    quiet = np.array([imu.attitude(0.0, 0.0, 0.01)[0] for _ in range(5000)])
    loud = np.array([imu.attitude(0.0, 0.0, 0.01, drum_rps=3.0)[0] for _ in range(5000)])
    assert quiet.std() == pytest.approx(p.attitude_white_rad, rel=0.05)
    assert loud.std() == pytest.approx(
        math.hypot(p.attitude_white_rad, p.attitude_vibration_rad), rel=0.05
    )
    imu = ImuSimulator(ImuSimParams(accel_bias_sigma_mps2=0.0), seed=2)
    acc = np.array([imu.accel(0.0, 0.0, 0.01, drum_rps=3.0) for _ in range(5000)])
    assert acc.std() == pytest.approx(3.0, rel=0.05)
    g = ImuSimulator(ImuSimParams(gyro_bias_radps=0.0, gyro_bias_rw_radps_rts=0.0), seed=3)
    rates = np.array([g.gyro(0.0, 0.01, drum_rps=3.0) for _ in range(20000)])
    assert rates.std() == pytest.approx(math.hypot(0.02, p.gyro_noise_radps_rthz / 0.1), rel=0.1)
    angle = np.cumsum(rates) * 0.01
    assert np.ptp(angle) < 0.01  # the rocking integrates to a bounded wobble, not a drift

"""The ground (sim/terrain.py): the height interface, its statistics, the attitude it gives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.terrain import Flat, Terrain, TerrainParams, rotate_body_to_enu, track_attitude


def test_height_interface_is_vectorised_and_seeded():
    t = Terrain(TerrainParams(slope_east=0.02, bump_rms_m=0.02, seed=3))
    x, y = np.meshgrid(np.linspace(-5, 5, 7), np.linspace(0, 3, 4))
    z = t.height_m(x, y)
    assert z.shape == x.shape
    assert np.array_equal(
        z, Terrain(TerrainParams(slope_east=0.02, bump_rms_m=0.02, seed=3)).height_m(x, y)
    )
    assert np.ndim(t.height_m(np.array(1.0), np.array(2.0))) == 0
    assert Flat().height_m(x, y).shape == x.shape and not Flat().height_m(x, y).any()


def test_bumps_have_their_rms_and_correlation_length():
    """Over many seeds the bump field has the RMS asked for, and its correlation at a
    separation r is exp(-r^2 / (2 l^2)) (Gaussian covariance)."""
    p = TerrainParams(bump_rms_m=0.03, bump_length_m=2.0)
    pts = np.random.default_rng(0).uniform(-50, 50, (2000, 2))
    z0, z1 = [], []
    for seed in range(60):
        t = Terrain(TerrainParams(bump_rms_m=0.03, bump_length_m=2.0, seed=seed))
        z0.append(t.height_m(pts[:, 0], pts[:, 1]))
        z1.append(t.height_m(pts[:, 0] + 2.0, pts[:, 1]))
    z0, z1 = np.array(z0), np.array(z1)
    assert z0.std() == pytest.approx(p.bump_rms_m, rel=0.05)
    rho = float(np.mean(z0 * z1) / np.mean(z0 * z0))
    assert rho == pytest.approx(math.exp(-0.5), abs=0.05)


def test_attitude_on_a_slope():
    """On a 5 % slope rising to the north, a machine facing north pitches nose up
    (negative pitch, right-handed about y-left) by atan(0.05) and does not roll;
    facing east it rolls left side up by the same angle."""
    slope = Terrain(TerrainParams(slope_north=0.05))
    north = track_attitude(slope, 0.0, 10.0, math.pi / 2)
    assert north.pitch_rad == pytest.approx(-math.atan(0.05), abs=1e-9)
    assert north.roll_rad == pytest.approx(0.0, abs=1e-9)
    assert north.z_m == pytest.approx(0.5)
    east = track_attitude(slope, 0.0, 10.0, 0.0)
    assert east.roll_rad == pytest.approx(math.atan(0.05), abs=1e-9)
    assert east.pitch_rad == pytest.approx(0.0, abs=1e-9)


def test_tracks_average_short_bumps():
    """A track bridges bumps much shorter than itself: the machine's pitch is a small
    fraction of the ground's local gradient (RMS rms / length) for 0.3 m bumps, while
    on bumps as long as the machine it follows the ground."""
    short, long = [], []
    for seed in range(20):
        s = Terrain(TerrainParams(bump_rms_m=0.03, bump_length_m=0.3, seed=seed))
        g = Terrain(TerrainParams(bump_rms_m=0.03, bump_length_m=3.0, seed=seed))
        for x in np.linspace(0, 20, 21):
            short.append(track_attitude(s, x, 0.0, 0.0).pitch_rad)
            long.append(track_attitude(g, x, 0.0, 0.0).pitch_rad)
    ratio_short = np.std(short) / (0.03 / 0.3)
    ratio_long = np.std(long) / (0.03 / 3.0)
    assert ratio_short < 0.2 < 0.5 < ratio_long


def test_lever_rotation():
    """Roll lifts the left side: an antenna straight up moves to the right (-y body);
    pitch lowers the nose: it moves forward."""
    h = 2.4
    r = rotate_body_to_enu((0.0, 0.0, h), 0.0, math.radians(1.0), 0.0)
    assert r == pytest.approx(
        [0.0, -h * math.sin(math.radians(1.0)), h * math.cos(math.radians(1.0))]
    )
    p = rotate_body_to_enu((0.0, 0.0, h), 0.0, 0.0, math.radians(1.0))
    assert p[0] == pytest.approx(h * math.sin(math.radians(1.0)))
    y = rotate_body_to_enu((1.0, 0.0, 0.0), math.pi / 2, 0.0, 0.0)
    assert y == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)


def test_soil_slip_is_non_negative_and_zero_without_soil():
    t = Terrain(TerrainParams(soil_slip_rms=0.01, seed=1))
    vals = [t.soil_slip(x, 0.0) for x in np.linspace(0, 100, 200)]
    assert min(vals) >= 0.0 and max(vals) > 0.005
    assert Terrain().soil_slip(3.0, 4.0) == 0.0


def test_invalid_terrain_refused():
    with pytest.raises(ValueError, match="slope_east"):
        TerrainParams(slope_east=0.9)
    with pytest.raises(ValueError, match="bump_rms_m"):
        TerrainParams(bump_rms_m=-1.0)

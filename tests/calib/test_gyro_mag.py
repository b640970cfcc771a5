"""Gyroscope and magnetometer fits: known answers, honest uncertainty, the rig's extra knowledge."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.calib.accel import fit_accel_hybrid
from mavcal.calib.gyro import fit_gyro, fit_gyro_bias
from mavcal.calib.mag import fit_mag, fit_mag_ellipsoid
from mavcal.errors import FitQualityError, InputError
from tests.calib import synthetic as sy
from tests.calib.conftest import assert_exact, z_scores

GYRO_SIGMA = 4.9e-4  # rad/s per sample (0.005 deg/s/sqrt(Hz) over a 31 Hz bandwidth)
MAG_SIGMA = 2e-3  # gauss per sample
START = np.array([0.3, 0.2, 0.1])
MOVES = sy.rotations((45.0, 90.0), 360.0, both_directions=True)


def gyro_data(truth, rng, sigma=GYRO_SIGMA, moves=MOVES):
    statics = sy.static_poses(truth, sy.pose_set("faces_edges"), "gyro", sigma, 200, rng)
    return statics, sy.motions(truth, moves, START, sigma, 100.0, rng)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_gyro_noise_free_recovers_the_truth(seed):
    truth = sy.draw_truth(np.random.default_rng(seed), "gyro")
    assert_exact(fit_gyro(*gyro_data(truth, None, 0.0)), truth)


def test_gyro_noisy_errors_lie_within_sigma():
    truth = sy.draw_truth(np.random.default_rng(4), "gyro")
    z = np.array([z_scores(fit_gyro(*gyro_data(truth, np.random.default_rng(s))), truth) for s in range(40)])
    assert 0.5 < np.sqrt(np.mean(z**2)) < 1.5
    assert np.mean(np.abs(z) < 3) > 0.98


def test_gyro_reports_its_triad_against_the_accelerometer():
    rng = np.random.default_rng(9)
    acc_truth, gyro_truth = sy.draw_truth(rng, "acc"), sy.draw_truth(rng, "gyro")
    accel = fit_accel_hybrid(sy.static_poses(acc_truth, sy.pose_set("faces_edges"), "acc", 0.0, 100, None))
    fit = fit_gyro(*gyro_data(gyro_truth, None, 0.0), accel=accel)
    # both map into the same rig body frame; the relative rotation is that of the two triads
    from scipy.spatial.transform import Rotation

    from mavcal.calib.gyro import triad_rotation

    expected = Rotation.from_matrix(
        triad_rotation(np.linalg.inv(acc_truth.A)).T @ triad_rotation(np.linalg.inv(gyro_truth.A))
    )
    np.testing.assert_allclose(fit.extras["triad_rotation_to_accel_rad"], expected.as_rotvec(), atol=1e-9)


def test_gyro_needs_rotations_about_three_axes():
    truth = sy.draw_truth(np.random.default_rng(4), "gyro")
    one_axis = [m for m in MOVES if m[0] == 2]
    with pytest.raises(FitQualityError, match="three independent axes"):
        fit_gyro(*gyro_data(truth, None, 0.0, moves=one_axis))


def test_gyro_bias_only_is_the_mean_static_reading():
    truth = sy.draw_truth(np.random.default_rng(4), "gyro")
    statics = sy.static_poses(truth, sy.pose_set("faces"), "gyro", 0.0, 100, None)
    np.testing.assert_allclose(fit_gyro_bias(statics).b, -truth.c, atol=1e-12)


def mag_sweep(truth, rng, sigma=MAG_SIGMA):
    return sy.sweep_readings(truth, sy.sweep(4, 7, 72), sy.DEFAULT_FIELD, sigma, rng)


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_mag_noise_free_sweep_recovers_truth_and_field(seed):
    truth = sy.draw_truth(np.random.default_rng(seed), "mag")
    y, euler = mag_sweep(truth, None, 0.0)
    fit = fit_mag(y, np.eye(3) * 1e-6, euler, intensity=0.5)
    assert_exact(fit, truth)
    np.testing.assert_allclose(fit.extras["field_ned_gauss"], sy.DEFAULT_FIELD, atol=1e-9)
    assert fit.extras["fitness_mgauss"] < 1e-6


def test_mag_noise_free_static_poses_recover_truth():
    truth = sy.draw_truth(np.random.default_rng(1), "mag")
    poses = sy.static_poses(truth, sy.pose_set("faces_edges"), "mag", 0.0, 100, None, field=sy.DEFAULT_FIELD)
    fit = fit_mag(
        np.array([p.mean for p in poses]),
        np.array([p.cov for p in poses]),
        np.array([p.euler for p in poses]),
        intensity=0.5,
    )
    assert_exact(fit, truth)


def test_mag_noisy_errors_within_sigma_and_fitness_is_the_noise():
    truth = sy.draw_truth(np.random.default_rng(2), "mag")
    fits = []
    for s in range(8):
        y, euler = mag_sweep(truth, np.random.default_rng(s))
        fits.append(fit_mag(y, np.eye(3) * MAG_SIGMA**2, euler, intensity=0.5))
    z = np.array([z_scores(f, truth) for f in fits])
    assert 0.4 < np.sqrt(np.mean(z**2)) < 1.6
    assert np.mean(np.abs(z) < 3) > 0.97
    assert fits[0].extras["fitness_mgauss"] == pytest.approx(MAG_SIGMA * 1e3, rel=0.15)


def test_ellipsoid_alone_misses_the_rotation_that_the_rig_finds():
    truth = sy.draw_truth(np.random.default_rng(2), "mag")
    y, euler = mag_sweep(truth, None, 0.0)
    alone = fit_mag_ellipsoid(y, np.eye(3) * 1e-6, intensity=0.5)
    # the ellipsoid is right about the magnitude but not the direction
    assert alone.extras["fitness_mgauss"] < 1e-6
    assert np.abs(alone.K @ truth.A - np.eye(3)).max() > 1e-3


def test_mag_bad_input():
    with pytest.raises(FitQualityError, match="at least 12"):
        fit_mag(np.ones((5, 3)), np.eye(3), np.zeros((5, 3)), intensity=0.5)
    with pytest.raises(InputError, match="attitudes of shape"):
        fit_mag(np.ones((20, 3)), np.eye(3), np.zeros((19, 3)), intensity=0.5)


def test_mag_refuses_a_single_attitude():
    truth = sy.draw_truth(np.random.default_rng(0), "mag")
    y = np.tile(truth.apply(np.array([0.2, 0.1, 0.4])), (50, 1)) + np.random.default_rng(2).normal(size=(50, 3)) * 1e-3
    with pytest.raises(FitQualityError, match="too few directions"):
        fit_mag(y, np.eye(3) * 1e-6, np.zeros((50, 3)), intensity=0.5)

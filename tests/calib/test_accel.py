"""Accelerometer fits: known answers, uncertainty that holds, outliers, observability."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.calib.accel import fit_accel_hybrid, fit_accel_offset_scale, fit_accel_regression
from mavcal.conventions.sensor_model import calibration_error
from mavcal.errors import FitQualityError, InputError
from tests.calib import synthetic as sy
from tests.calib.conftest import assert_exact, z_scores

SIGMA = 0.0216  # MPU-6050 class, m/s^2 per sample behind the 20 Hz LPF
N = 200


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), plan=st.sampled_from(["faces_edges", "paper"]))
def test_noise_free_poses_recover_the_truth(seed, plan):
    truth = sy.draw_truth(np.random.default_rng(seed), "acc")
    poses = sy.static_poses(truth, sy.pose_set(plan), "acc", 0.0, N, None)
    assert_exact(fit_accel_regression(poses), truth)
    assert_exact(fit_accel_hybrid(poses), truth)


@pytest.mark.parametrize("fit", [fit_accel_regression, fit_accel_hybrid])
def test_noisy_errors_lie_within_the_reported_sigma(fit):
    truth = sy.draw_truth(np.random.default_rng(7), "acc")
    z = np.array(
        [
            z_scores(
                fit(sy.static_poses(truth, sy.pose_set("faces_edges"), "acc", SIGMA, N, np.random.default_rng(s))),
                truth,
            )
            for s in range(40)
        ]
    )
    assert np.sqrt(np.mean(z**2)) < 1.5  # sigma is honest, not inflated tenfold either
    assert np.sqrt(np.mean(z**2)) > 0.5
    assert np.mean(np.abs(z) < 3) > 0.98


def test_regression_sits_at_the_cramer_rao_bound_on_an_exact_rig():
    truth = sy.draw_truth(np.random.default_rng(3), "acc")
    fit = fit_accel_regression(
        sy.static_poses(truth, sy.pose_set("faces_edges"), "acc", SIGMA, N, np.random.default_rng(1))
    )
    assert fit.crb_ratio == pytest.approx(1.0, abs=0.3)
    # anchors.md §2.3: b bound for 18 poses is sigma/sqrt(N * 18) per axis
    assert fit.crb_sigma_b == pytest.approx(np.full(3, SIGMA / np.sqrt(N * 18)), rel=0.2)


@pytest.mark.parametrize("fit", [fit_accel_regression, fit_accel_hybrid])
@pytest.mark.parametrize("bump", ["reading", "attitude"])
def test_a_bumped_pose_is_rejected_and_reported(fit, bump):
    truth = sy.draw_truth(np.random.default_rng(11), "acc")
    poses = sy.static_poses(truth, sy.pose_set("faces_edges"), "acc", SIGMA, N, np.random.default_rng(2))
    bad = poses[8]
    if bump == "reading":
        poses[8] = replace(bad, mean=bad.mean + np.array([0.3, -0.2, 0.1]))
    else:
        poses[8] = replace(bad, euler=bad.euler + np.radians([4.0, -3.0, 0.0]))
    result = fit(poses)
    assert result.rejected == (8,)
    clean = fit([p for i, p in enumerate(poses) if i != 8])
    np.testing.assert_allclose(result.K, clean.K, atol=1e-12)


def test_six_axis_aligned_poses_are_flagged_for_the_magnitude_fit():
    truth = sy.draw_truth(np.random.default_rng(5), "acc")
    poses = sy.static_poses(truth, sy.pose_set("faces"), "acc", SIGMA, N, np.random.default_rng(0))
    result = fit_accel_hybrid(poses)
    text = " ".join(result.warnings)
    assert "gravity-magnitude fit" in text and "S12" in text and "S13" in text and "S23" in text
    assert "S11" not in text
    assert not fit_accel_hybrid(sy.static_poses(truth, sy.pose_set("faces_edges"), "acc", SIGMA, N, None)).warnings


def test_offset_scale_fit_is_arduPilots_diagonal_model():
    truth = sy.draw_truth(np.random.default_rng(5), "acc")
    diag_truth = replace(truth, A=np.diag(np.diag(truth.A)))
    fit = fit_accel_offset_scale(sy.static_poses(diag_truth, sy.pose_set("faces"), "acc", 0.0, N, None))
    assert_exact(fit, diag_truth)
    assert np.count_nonzero(fit.K - np.diag(np.diag(fit.K))) == 0


def test_bad_input_names_what_is_wrong():
    truth = sy.draw_truth(np.random.default_rng(5), "acc")
    poses = sy.static_poses(truth, sy.pose_set("faces_edges"), "acc", SIGMA, N, None)
    with pytest.raises(FitQualityError, match="at least 4 static poses"):
        fit_accel_regression(poses[:3])
    with pytest.raises(InputError, match="NaN"):
        fit_accel_hybrid([replace(poses[0], mean=np.full(3, np.nan))] + poses[1:])
    gyro_poses = [replace(p, sensor="gyro") for p in poses]
    with pytest.raises(InputError, match="another sensor"):
        fit_accel_regression(gyro_poses)


def test_to_dict_is_json_ready():
    import json

    truth = sy.draw_truth(np.random.default_rng(5), "acc")
    fit = fit_accel_hybrid(sy.static_poses(truth, sy.pose_set("faces"), "acc", SIGMA, N, np.random.default_rng(0)))
    d = json.loads(json.dumps(fit.to_dict()))
    assert d["method"] == "hybrid" and len(d["K"]) == 3 and len(d["sigma_b"]) == 3


@pytest.mark.parametrize("fit", [fit_accel_regression, fit_accel_hybrid])
def test_a_rig_that_never_moved_or_moved_in_one_plane_is_refused(fit):
    truth = sy.draw_truth(np.random.default_rng(5), "acc")
    stuck = sy.static_poses(truth, np.tile([[0.1, 0.2, 0.3]], (8, 1)), "acc", SIGMA, N, np.random.default_rng(1))
    with pytest.raises(FitQualityError, match="too few directions"):
        fit(stuck)
    rolls_only = np.column_stack([np.linspace(-np.pi, np.pi, 12, endpoint=False), np.zeros(12), np.zeros(12)])
    with pytest.raises(FitQualityError, match="too few directions"):
        fit(sy.static_poses(truth, rolls_only, "acc", SIGMA, N, np.random.default_rng(1)))


def test_hybrid_keeps_encoder_errors_out_of_the_bias():
    """anchors.md §0 items 6-7: with the rig's encoder errors the regression's bias suffers, the hybrid's not."""
    b_hybrid, b_regression = [], []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        truth = sy.draw_truth(rng, "acc")
        poses = sy.static_poses(truth, sy.pose_set("faces_edges"), "acc", SIGMA, N, rng, sy.EncoderErrors.draw(rng))
        b_hybrid.append(calibration_error(fit_accel_hybrid(poses).affine, truth)[1])
        b_regression.append(calibration_error(fit_accel_regression(poses).affine, truth)[1])
    assert np.median(b_hybrid) < 0.3 * np.median(b_regression)

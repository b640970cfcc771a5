"""Segmenting a plan run: static poses, motions, clock mapping, int16 truncation, end to end."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.calib.pipeline import FitPolicy, Recording, fit_recording
from mavcal.calib.segments import find_motions, find_statics, truncated_gaussian_mean, truncation_corrected
from mavcal.conventions.frames import specific_force
from mavcal.conventions.sensor_model import calibration_error
from mavcal.errors import FitQualityError, InputError
from mavcal.samples import Series
from tests.calib import synthetic as sy

POSES = sy.pose_set("faces_edges")


def plan_steps(poses=POSES, hold=1.5, move=1.0):
    """Hold at each pose; at the first pose also turn each joint 360 deg both ways (gyro)."""
    steps: list[tuple] = [("hold", hold)]
    here = poses[0]
    for joint in range(3):
        for sign in (1, -1):
            target = here.copy()
            target[joint] += sign * 2 * np.pi
            steps += [("move", target, 4.0), ("hold", hold)]
            here = target
    for p in poses[1:]:
        steps += [("move", p, move), ("hold", hold)]
    return poses[0], steps


def recording(rng=None, sigma=None, encoder=None):
    rng_truth = np.random.default_rng(21)
    truths = {s: sy.draw_truth(rng_truth, s) for s in ("acc", "gyro", "mag")}
    start, steps = plan_steps()
    t, e, r, seg = sy.trajectory(start, steps)
    acc, gyro, mag, rig = sy.imu_recording(truths, t, e, r, seg, sigma or {}, rng, encoder)
    return truths, acc, gyro, mag, rig


def test_statics_are_the_holds_with_exact_means_and_attitudes():
    truths, acc, _, _, rig = recording()
    poses = find_statics(rig, acc)
    assert len(poses) == 6 + len(POSES)
    holds = [p for p in poses if p.index >= 13]  # after the six turns
    np.testing.assert_allclose([p.euler for p in holds], POSES[1:], atol=1e-12)
    for p in poses:
        np.testing.assert_allclose(p.mean, truths["acc"].apply(specific_force(p.euler)), atol=1e-12)
    assert all(p.n >= 120 for p in poses)  # 1.5 s at 100 Hz minus settle and trims


def test_the_imu_overrules_a_rig_that_says_still():
    truths, acc, _, _, rig = recording(np.random.default_rng(0), {"acc": 0.02})
    xyz = acc.xyz.copy()
    hold = np.flatnonzero(rig.segment == 14)
    bump = hold[len(hold) // 2 : len(hold) // 2 + 5]
    xyz[bump] += np.array([2.0, -1.5, 1.0])  # a knock the servos did not see
    poses = find_statics(rig, replace(acc, xyz=xyz))
    pose = next(p for p in poses if p.index == 14)
    assert not (pose.t_fc[0] <= acc.t_fc[bump[0]] <= pose.t_fc[1])
    assert np.abs(pose.mean - truths["acc"].apply(specific_force(pose.euler))).max() < 0.02


def test_everything_is_keyed_on_the_rig_logs_fc_time_not_its_host_time():
    truths, acc, _, _, rig = recording()
    skewed = replace(acc, t_fc=acc.t_fc * (1 + 50e-6) + 3.0)
    on_fc = replace(rig, t_host=rig.t_host + 100.0, t_fc=rig.t_fc * (1 + 50e-6) + 3.0)
    poses = find_statics(on_fc, skewed)
    reference = find_statics(rig, acc)
    assert len(poses) == len(reference)
    np.testing.assert_allclose([p.mean for p in poses], [p.mean for p in reference], atol=1e-12)
    with pytest.raises(InputError, match="not on the FC's clock"):
        find_statics(replace(rig, t_fc=np.full(len(rig), np.nan)), acc)


def test_motions_integrate_the_gyro_against_the_joint_rotation():
    truths, _, gyro, _, rig = recording()
    statics = find_statics(rig, gyro)
    motions = find_motions(rig, gyro, statics)
    assert len(motions) == len(statics) - 1
    turns = motions[:6]
    for m, joint in zip(turns, [0, 0, 1, 1, 2, 2], strict=True):
        assert np.argmax(np.abs(m.joint_delta)) == joint and abs(m.joint_delta[joint]) == pytest.approx(2 * np.pi)
        predicted = truths["gyro"].A @ m.rotation + truths["gyro"].c * m.duration
        np.testing.assert_allclose(m.integral, predicted, atol=2e-4)  # trapezoid at 100 Hz


@settings(max_examples=30, deadline=None)
@given(x=st.floats(-40.0, 40.0), noise_steps=st.floats(0.5, 5.0))
def test_truncation_toward_zero_is_undone_when_noise_dithers(x, noise_steps):
    q = 1e-3 * 9.80665  # one mg, RAW_IMU's step
    true = (x + np.random.default_rng(0).normal(size=5000) * noise_steps) * q
    sent = np.trunc(true / q) * q  # what the firmware's float -> int16 does
    assert abs(truncated_gaussian_mean(sent, q) - true.mean()) < 0.05 * q
    if abs(x) > 3 * noise_steps:  # far from zero the raw mean is half a step toward zero ...
        assert abs(sent.mean() - true.mean()) > 0.4 * q
        # ... and the per-sample midpoint rule (used for moving data) undoes it there
        assert abs(truncation_corrected(sent, q).mean() - true.mean()) < 0.05 * q


def test_truncated_int16_stream_fits_as_well_as_floats():
    truths, acc, _, _, rig = recording(np.random.default_rng(1), {"acc": 0.02})
    q = 9.80665e-3
    int16 = replace(acc, xyz=np.trunc(acc.xyz / q) * q, quantum=q)

    def acc_fit(series):
        return fit_recording(Recording({("acc", 0): series}, rig)).get("acc")

    k_float, b_float = calibration_error(acc_fit(acc).affine, truths["acc"])
    k_int, b_int = calibration_error(acc_fit(int16).affine, truths["acc"])
    naive = acc_fit(replace(int16, quantum=0.0))
    k_naive, _ = calibration_error(naive.affine, truths["acc"])
    # truncation toward zero shrinks every reading by q/2: a scale error of about q/2/g if uncorrected
    assert k_naive > 0.4 * q / 2 / 9.81 * 1.5
    assert k_int < 1.5 * k_float and b_int < 1.5 * b_float


def test_end_to_end_noise_free_recovers_every_sensor():
    truths, acc, gyro, mag, rig = recording()
    series = {("acc", 0): acc, ("gyro", 0): gyro, ("mag", 0): mag}
    # noise-free data: the covariances sit at their numerical floor, so the chi-square has no meaning
    result = fit_recording(Recording(series, rig), FitPolicy(field_intensity=0.5, max_chi2_red=np.inf))
    for sensor, tol in (("acc", 1e-9), ("gyro", 2e-5), ("mag", 1e-9)):  # gyro: trapezoid at 100 Hz
        fit = result.get(sensor)
        assert fit is not None, result.warnings
        assert max(calibration_error(fit.affine, truths[sensor])) < tol, sensor
    assert result.get("acc").method == "hybrid"


def test_bad_series_is_an_input_error():
    _, acc, _, _, rig = recording()
    backwards = replace(acc, t_fc=acc.t_fc[::-1].copy())
    with pytest.raises(InputError, match="backwards"):
        find_statics(rig, backwards)
    with pytest.raises(InputError, match="fewer than 2"):
        find_statics(rig, Series("acc", 0, "RAW_IMU", np.zeros(1), np.zeros(1), np.zeros((1, 3))))


def test_pipeline_falls_back_as_its_policy_says_and_says_why():
    rng_truth = np.random.default_rng(3)
    truths = {s: sy.draw_truth(rng_truth, s) for s in ("acc", "gyro")}
    faces = sy.pose_set("faces")
    steps = [("hold", 1.5)] + [s for p in faces[1:] for s in (("move", p, 1.0), ("hold", 1.5))]
    t, e, r, seg = sy.trajectory(faces[0], steps)
    acc, gyro, _, rig = sy.imu_recording({**truths, "mag": truths["acc"]}, t, e, r, seg, {}, None)
    recording = Recording({("acc", 0): acc, ("gyro", 0): gyro}, rig)
    with pytest.raises(FitQualityError, match="only 6 still poses"):
        fit_recording(recording)
    with pytest.raises(FitQualityError, match="gyro 0.*three independent axes"):
        fit_recording(recording, FitPolicy(min_static_poses=6, max_chi2_red=np.inf))
    lenient = FitPolicy(min_static_poses=6, gyro_without_rotations="bias", max_chi2_red=np.inf)
    result = fit_recording(recording, lenient)
    fit = result.get("acc")
    assert fit.method == "regression" and any("S12" in w for w in fit.warnings)
    assert max(calibration_error(fit.affine, truths["acc"])) < 1e-9
    assert result.get("gyro").method == "bias" and any("gyro0: bias only" in w for w in result.warnings)
    assert result.to_dict()["fits"][0]["sensor"] == "acc"
    strict = fit_recording(recording, replace(lenient, accel_fallback_to_regression=False)).get("acc")
    assert strict.method == "hybrid"


def test_int16_gyro_below_its_step_fits_with_honest_sigmas():
    """SCALED_IMU2's gyro: 1 mrad/s steps over 0.5 mrad/s of noise; the still means cannot average the steps."""
    truths, _, gyro, _, rig = recording(np.random.default_rng(4), {"gyro": 4.9e-4})
    q = 1e-3
    int16 = replace(gyro, xyz=np.trunc(gyro.xyz / q) * q, quantum=q, source="SCALED_IMU2")
    as_raw = replace(int16, xyz=truncation_corrected(int16.xyz, q), quantum=0.0, resolution=q)  # what to_raw hands on
    fit = fit_recording(Recording({("gyro", 1): as_raw}, rig), FitPolicy(mounting_sigma=0.0)).get("gyro", 1)
    assert fit is not None and fit.chi2_red < 3
    expected = truths["gyro"].inverse()
    z = np.concatenate([((fit.K - expected.A) / fit.sigma_K).ravel(), (fit.b - expected.c) / fit.sigma_b])
    assert np.max(np.abs(z)) < 4 and np.median(np.abs(z)) < 1.5


def test_a_secondary_fit_the_chi_square_rejects_is_left_alone_with_a_warning():
    truths, acc, _, _, rig = recording(np.random.default_rng(5), {"acc": 0.02})
    # an error the model has no term for: the reading jumps by ~50 mg from pose to pose (a loose board)
    jumps = np.random.default_rng(6).normal(size=(rig.segment.max() + 1, 3)) * 0.5
    knocked = replace(acc, instance=1, xyz=acc.xyz + jumps[rig.segment])
    recording_ = Recording({("acc", 0): acc, ("acc", 1): knocked}, rig)
    result = fit_recording(recording_, FitPolicy(max_chi2_red=20.0))
    assert result.get("acc", 0) is not None and result.get("acc", 1) is None
    assert any("acc1" in w and "not fitted" in w and "chi-square" in w for w in result.warnings)
    with pytest.raises(FitQualityError, match="acc 0.*chi-square"):
        fit_recording(Recording({("acc", 0): replace(knocked, instance=0)}, rig), FitPolicy(max_chi2_red=20.0))


def test_a_yaw_turn_out_and_back_beside_a_roll_move_is_no_single_joint_motion():
    """A pose the gyro's stream missed joins two moves (SCALED_IMU2 on the bench, CI 2026-12-18: chi-square 1.6e6,
    gyro1 dropped): yaw out 180 deg, then roll 90 while yaw comes back. Net only roll moved; on the way yaw did."""
    truths = {s: sy.draw_truth(np.random.default_rng(22), s) for s in ("acc", "gyro", "mag")}
    steps = [("hold", 1.5), ("move", np.array([0.0, 0.0, np.pi]), 2.0)]
    steps += [("move", np.array([np.pi / 2, 0.0, 0.0]), 2.0), ("hold", 1.5)]
    t, e, r, seg = sy.trajectory(np.zeros(3), steps)
    _, gyro, _, rig = sy.imu_recording(truths, t, e, r, seg, {}, None, None)
    motions = find_motions(rig, gyro, find_statics(rig, gyro))
    assert len(motions) == 1 and np.argmax(np.abs(motions[0].joint_delta)) == 0  # net: the roll joint alone
    assert not motions[0].single_joint

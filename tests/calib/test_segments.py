"""Segmenting a plan run: static poses, motions, clock mapping, int16 truncation, end to end."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.calib import fit_all, prepare
from mavcal.calib import synthetic as sy
from mavcal.calib.segments import find_motions, find_statics, truncated_gaussian_mean, truncation_corrected
from mavcal.conventions.frames import specific_force
from mavcal.conventions.sensor_model import calibration_error
from mavcal.errors import InputError
from mavcal.samples import Series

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


def identity(t):
    return t


def test_statics_are_the_holds_with_exact_means_and_attitudes():
    truths, acc, _, _, rig = recording()
    poses = find_statics(rig, acc, identity)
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
    poses = find_statics(rig, replace(acc, xyz=xyz), identity)
    pose = next(p for p in poses if p.index == 14)
    assert not (pose.t_fc[0] <= acc.t_fc[bump[0]] <= pose.t_fc[1])
    assert np.abs(pose.mean - truths["acc"].apply(specific_force(pose.euler))).max() < 0.02


def test_clock_mapping_keys_everything_on_fc_time():
    truths, acc, _, _, rig = recording()
    skewed = replace(acc, t_fc=acc.t_fc * (1 + 50e-6) + 3.0)
    poses = find_statics(rig, skewed, lambda t_fc: (t_fc - 3.0) / (1 + 50e-6))
    reference = find_statics(rig, acc, identity)
    assert len(poses) == len(reference)
    np.testing.assert_allclose([p.mean for p in poses], [p.mean for p in reference], atol=1e-12)


def test_motions_integrate_the_gyro_against_the_joint_rotation():
    truths, _, gyro, _, rig = recording()
    statics = find_statics(rig, gyro, identity)
    motions = find_motions(rig, gyro, statics, identity)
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
    k_float, b_float = calibration_error(fit_all(prepare(rig, [acc], identity)).get("acc").affine, truths["acc"])
    k_int, b_int = calibration_error(fit_all(prepare(rig, [int16], identity)).get("acc").affine, truths["acc"])
    naive = fit_all(prepare(rig, [replace(int16, quantum=0.0)], identity)).get("acc")
    k_naive, _ = calibration_error(naive.affine, truths["acc"])
    # truncation toward zero shrinks every reading by q/2: a scale error of about q/2/g if uncorrected
    assert k_naive > 0.4 * q / 2 / 9.81 * 1.5
    assert k_int < 1.5 * k_float and b_int < 1.5 * b_float


def test_end_to_end_noise_free_recovers_every_sensor():
    truths, acc, gyro, mag, rig = recording()
    result = fit_all(prepare(rig, [acc, gyro, mag], identity), mag_intensity=0.5)
    for sensor, tol in (("acc", 1e-9), ("gyro", 2e-5), ("mag", 1e-9)):  # gyro: trapezoid at 100 Hz
        fit = result.get(sensor)
        assert fit is not None, result.warnings
        assert max(calibration_error(fit.affine, truths[sensor])) < tol, sensor
    assert result.get("acc").method == "hybrid"


def test_bad_series_is_an_input_error():
    _, acc, _, _, rig = recording()
    backwards = replace(acc, t_fc=acc.t_fc[::-1].copy())
    with pytest.raises(InputError, match="backwards"):
        find_statics(rig, backwards, identity)
    with pytest.raises(InputError, match="fewer than 2"):
        find_statics(rig, Series("acc", 0, "RAW_IMU", np.zeros(1), np.zeros(1), np.zeros((1, 3))), identity)


def test_fit_all_falls_back_and_says_why():
    rng_truth = np.random.default_rng(3)
    truths = {s: sy.draw_truth(rng_truth, s) for s in ("acc", "gyro")}
    faces = sy.pose_set("faces")
    steps = [("hold", 1.5)] + [s for p in faces[1:] for s in (("move", p, 1.0), ("hold", 1.5))]
    t, e, r, seg = sy.trajectory(faces[0], steps)
    acc, gyro, _, rig = sy.imu_recording({**truths, "mag": truths["acc"]}, t, e, r, seg, {}, None)
    result = fit_all(prepare(rig, [acc, gyro], identity))
    fit = result.get("acc")
    assert fit.method == "regression" and any("S12" in w for w in fit.warnings)
    assert max(calibration_error(fit.affine, truths["acc"])) < 1e-9
    assert result.get("gyro").method == "bias" and any("bias only" in w for w in result.warnings)
    assert result.to_dict()["fits"][0]["sensor"] == "acc"

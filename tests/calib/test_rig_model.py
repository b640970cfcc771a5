"""Rig self-calibration (calib.rig_model): the five observable rig errors from the accelerometer's poses."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mavcal.calib.accel import fit_accel_hybrid
from mavcal.calib.gyro import fit_gyro
from mavcal.calib.rig_model import RigGeometry, estimate_geometry, estimate_yaw_play
from mavcal.calib.segments import StaticPose
from mavcal.conventions.frames import G0
from mavcal.errors import FitQualityError
from mavcal.samples import RigLog
from tests.calib import synthetic as sy

#: base tilt N/E, pitch zero, pitch and roll axis errors, roll, pitch and yaw gear play
TRUE = np.deg2rad([0.2, -0.15, 0.4, 0.3, -0.25, 0.25, 0.2, 0.0])  # the yaw play: the gyro's (see below)


def fast_plan_joints() -> np.ndarray:
    corner = np.rad2deg(np.arctan(1 / np.sqrt(2)))
    faces = [(0, 0), (180, 0), (90, 0), (-90, 0), (0, 80), (0, -80)]
    corners = [(r, s * corner) for r in (45, 135, -135, -45) for s in (1, -1)]
    yaws = (0, 90, 180, -90)
    return np.deg2rad([(r, p, yaws[i % 4]) for i, (r, p) in enumerate(faces + corners)])


def poses(joints, geometry, truth, sigma=0.0, rng=None):
    """Still poses, each reached from an alternating side (so the gear play shows)."""
    out = []
    for i, j in enumerate(joints):
        approach = np.array([(-1) ** i, (-1) ** (i // 2), 1.0])
        f = geometry.r_eb(geometry.true_joints(j, approach)).inv().apply([0.0, 0.0, -G0])
        y = truth.apply(f)
        if sigma:
            y = y + rng.normal(size=3) * sigma
        cov = np.eye(3) * max(sigma, 1e-9) ** 2
        out.append(StaticPose("acc", 0, i, j, y, cov, np.full(3, sigma * 10), 100, (i, i + 1), approach=approach))
    return out


def test_body_axes_are_the_derivatives_of_the_attitude():
    geometry = RigGeometry(TRUE)
    joints = np.deg2rad([30.0, -20.0, 110.0])
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1e-7
        turn = (geometry.r_eb(joints).inv() * geometry.r_eb(joints + step)).as_rotvec() / 1e-7
        np.testing.assert_allclose(turn, geometry.body_axis(k, joints), atol=1e-6)
    ideal = RigGeometry()
    np.testing.assert_allclose(ideal.attitude(joints), joints, atol=1e-12)  # the ideal rig: joints are Euler
    played = RigGeometry(np.concatenate([np.zeros(5), np.deg2rad([0.3, 0.2, 0.4])]))
    # reached moving up, the horn rests half the play below the encoder's reading
    np.testing.assert_allclose(played.true_joints(joints, [1, -1, 1]), joints - np.deg2rad([0.15, -0.1, 0.2]))


def test_noise_free_poses_give_the_rig_errors_exactly():
    truth = sy.draw_truth(np.random.default_rng(0), "acc")
    joints = fast_plan_joints()
    data = poses(joints, RigGeometry(TRUE), truth)
    nominal = fit_accel_hybrid(data)  # the shape comes from the magnitudes: the rig errors touch only R
    geometry = estimate_geometry(data, nominal)
    np.testing.assert_allclose(geometry.params, TRUE, atol=1e-9)


def test_noisy_poses_recover_the_pitch_zero_within_its_sigma():
    rng = np.random.default_rng(1)
    truth = sy.draw_truth(rng, "acc")
    joints = np.vstack([fast_plan_joints()] * 2)
    z = []
    for trial in range(8):
        data = poses(joints, RigGeometry(TRUE), truth, sigma=0.003, rng=np.random.default_rng(trial))
        geometry = estimate_geometry(data, fit_accel_hybrid(data))
        z.append((geometry.params - TRUE)[:7] / geometry.sigma[:7])
        assert abs(geometry.params[2] - TRUE[2]) < np.deg2rad(0.05)
    z = np.abs(np.array(z))
    assert z.max() < 4 and 0.3 < np.median(z) < 1.5


def test_a_level_reference_is_a_prior_and_too_few_poses_an_error():
    truth = sy.draw_truth(np.random.default_rng(2), "acc")
    data = poses(fast_plan_joints(), RigGeometry(TRUE), truth)
    fit = fit_accel_hybrid(data)
    rng = np.random.default_rng(3)
    noisy = poses(fast_plan_joints(), RigGeometry(TRUE), truth, sigma=0.01, rng=rng)
    free = estimate_geometry(noisy, fit_accel_hybrid(noisy))
    level = RigGeometry(TRUE).attitude(np.zeros(3))[1]  # a perfect level on the plate at the joints' zero
    held = estimate_geometry(noisy, fit_accel_hybrid(noisy), level_pitch=(level, np.deg2rad(0.005)))
    assert held.sigma[2] < free.sigma[2]
    assert abs(held.params[2] - TRUE[2]) < abs(free.params[2] - TRUE[2]) + np.deg2rad(0.005)
    with pytest.raises(FitQualityError, match="at least 6"):
        estimate_geometry(data[:5], fit)


def test_the_plate_attitude_of_a_rig_log_takes_each_joints_play_on_the_side_it_last_moved_from():
    """Roll goes to +10 deg and back to 0, pitch to -10 and back: at rest after the return the horn sits half
    the play behind the encoder, on the side each joint came from, and the plate's attitude says so."""
    geometry = RigGeometry(np.deg2rad([0.0, 0.0, 0.0, 0.0, 0.0, 0.25, 0.2, 0.0]))
    path = np.deg2rad(np.concatenate([np.linspace(0, 10, 11), np.linspace(10, 0, 11)[1:]]))
    joints = np.column_stack([path, -path, np.zeros_like(path)])
    n = len(path)
    rig = RigLog(np.arange(n, dtype=float), joints, np.zeros((n, 3)), np.ones(n, bool), np.zeros(n, int))
    plate = geometry.plate_attitude(rig).joints
    assert np.allclose(np.rad2deg(plate[-1]), [0.125, -0.1, 0.0], atol=1e-9)  # roll came down, pitch up
    assert np.allclose(np.rad2deg(plate[5]), [5 - 0.125, -5 + 0.1, 0.0], atol=1e-9)  # on the way out
    assert np.allclose(plate[0], 0.0)  # before any move: no side known, the reading as it is


def _turns(truth, play: float, angles_deg: tuple[float, ...]):
    """Gyro still poses and single-joint turns (roll, pitch, then yaw through ``angles_deg``, each reversing the
    joint): a reversing yaw turn rotates the plate its encoder count less the yaw play."""
    zero = np.zeros(3)
    statics = sy.static_poses(truth, np.zeros((6, 3)), "gyro", 0.0, 100, None)
    moves = [(0, 1.0, np.pi), (0, 1.0, -np.pi), (1, 1.0, 1.2), (1, 1.0, -1.2)]
    motions = sy.motions(truth, moves, zero, 0.0, 100.0, None)
    for k, angle in enumerate(np.deg2rad(angles_deg)):
        turn = sy.motions(truth, [(2, 1.5, angle)], zero, 0.0, 100.0, None)[0]
        side = np.sign(angle)
        true = (angle - side * play) * np.array([0.0, 0.0, 1.0])  # level: the yaw joint is body z
        integral = truth.A @ true + truth.c * turn.duration
        start, end = np.array([0.0, 0.0, -side]), np.array([0.0, 0.0, side])
        motions.append(replace(turn, index=4 + k, integral=integral, approach_start=start, approach_end=end))
    return statics, motions


def test_the_yaw_play_comes_from_reversing_turns_of_two_sizes_and_none_from_one_size():
    truth = sy.draw_truth(np.random.default_rng(4), "gyro")
    play = np.deg2rad(0.3)
    statics, motions = _turns(truth, play, (360.0, -360.0, 180.0))
    geometry = estimate_yaw_play(RigGeometry(), statics, motions)
    assert abs(geometry.params[7] - play) < 1e-6 and np.isfinite(geometry.sigma[7])
    fit = fit_gyro([geometry.pose(p) for p in statics], [geometry.motion(m) for m in motions])
    np.testing.assert_allclose(fit.K, np.linalg.inv(truth.A), atol=1e-6)  # the play is no scale error then
    statics, motions = _turns(truth, play, (360.0, -360.0, 360.0))  # one size: the play is a scale error
    assert estimate_yaw_play(RigGeometry(), statics, motions).params[7] == 0.0


def test_turns_that_fit_no_gear_play_are_an_error_not_a_play():
    """A 3 deg shortfall on every reversing yaw turn is beyond any gear play: no estimate pinned on the bound."""
    truth = sy.draw_truth(np.random.default_rng(5), "gyro")
    statics, motions = _turns(truth, np.deg2rad(3.0), (360.0, -360.0, 180.0))
    with pytest.raises(FitQualityError, match="fit no gear play"):
        estimate_yaw_play(RigGeometry(), statics, motions)


def test_the_rig_errors_sigmas_carry_the_accelerometer_shapes_own():
    """The fast plan's 14 poses at 4x an MPU-6050's noise with 1 s holds (0.01 m/s² per pose mean): the
    accelerometer's shape is fitted on the same poses' magnitudes, and its error moves the pitch zero. Without
    the shape's covariance the pitch zero scattered at 2.1 times its sigma."""
    truth = sy.draw_truth(np.random.default_rng(5), "acc")
    z = []
    for trial in range(60):
        data = poses(fast_plan_joints(), RigGeometry(TRUE), truth, sigma=0.01, rng=np.random.default_rng(100 + trial))
        geometry = estimate_geometry(data, fit_accel_hybrid(data))
        z.append((geometry.params - TRUE)[:5] / geometry.sigma[:5])
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((0.6 < rms) & (rms < 1.4)), rms

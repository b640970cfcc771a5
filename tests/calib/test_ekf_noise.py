"""The attitude check on the nine verify maneuvers (calib.attitude, calib.ekf), and the Allan-deviation noise step."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mavcal.calib.attitude import check_attitude, score
from mavcal.calib.ekf import _heading, rotate_to_body
from mavcal.calib.noise import allan_noise
from mavcal.calib.uncertainty import numeric_jacobian
from mavcal.conventions.frames import r_be, rotation_be
from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.samples import RigLog
from tests.calib import synthetic as sy

SIGMA = {"acc": 0.0216, "gyro": 4.9e-4, "mag": 2e-3}
RATE = 100.0


@pytest.fixture(scope="module")
def run():
    rng = np.random.default_rng(0)
    truths = {s: sy.draw_truth(rng, s) for s in ("acc", "gyro", "mag")}
    t, e, r, seg = sy.verify_maneuvers(rate_hz=RATE)
    return truths, sy.imu_recording(truths, t, e, r, seg, SIGMA, rng)


def noise_reports(truths, acc, gyro, mag):
    still = acc.t_fc < 2.0  # the lead-in
    return {
        name: allan_noise(truths[name].inverse().apply(s.xyz[still]), RATE, sensor=name)
        for name, s in (("acc", acc), ("gyro", gyro), ("mag", mag))
    }


def test_rotate_to_body_matches_r_be_and_its_jacobian():
    rng = np.random.default_rng(1)
    for _ in range(5):
        euler = rng.uniform(-3, 3, 3) * np.array([1, 0.5, 1])
        x, y, z, w = rotation_be(euler).inv().as_quat()
        q = np.array([w, x, y, z])
        v = rng.normal(size=3)
        out, jac = rotate_to_body(q, v)
        np.testing.assert_allclose(out, r_be(euler) @ v, atol=1e-12)
        np.testing.assert_allclose(jac, numeric_jacobian(lambda qq, v=v: rotate_to_body(qq, v)[0], q), atol=1e-7)


def test_heading_innovation_jacobian_matches_a_turn_of_the_estimate():
    rng = np.random.default_rng(2)
    field = np.array([0.2, 0.05, 0.4])
    for _ in range(5):
        euler = rng.uniform(-1, 1, 3)
        x, y, z, w = rotation_be(euler).inv().as_quat()
        q = np.array([w, x, y, z])
        mag_b = r_be(euler) @ field + rng.normal(size=3) * 0.05
        innovation, h = _heading(q, mag_b, field)
        d = 1e-6
        x2, y2, z2, w2 = (Rotation.from_rotvec([0, 0, d]) * rotation_be(euler).inv()).as_quat()
        q2 = np.array([w2, x2, y2, z2])
        moved, _ = _heading(q2, mag_b, field)
        # turning the estimate by d about down lowers the innovation (field azimuth - predicted) by d
        assert innovation - moved == pytest.approx(d, rel=1e-4)
        assert (h @ (q2 - q))[0] == pytest.approx(d, rel=1e-4)


def test_true_calibration_holds_attitude_through_the_nine_maneuvers(run):
    truths, (acc, gyro, mag, rig) = run
    started = time.process_time()
    check = check_attitude(
        acc, gyro, mag, rig, {k: v.inverse() for k, v in truths.items()}, noise=noise_reports(truths, acc, gyro, mag)
    )
    assert time.process_time() - started < 10  # 85 s of data at 100 Hz, decimated to 50 Hz
    assert len(check.maneuvers) == 18
    assert [m.axis for m in check.maneuvers[:9]] == ["roll"] * 3 + ["pitch"] * 3 + ["yaw"] * 3
    assert [m.name for m in check.maneuvers[:3]] == ["roll +15 deg #1", "roll +30 deg #1", "roll -30 deg #1"]
    assert check.maneuvers[9].name == "roll +15 deg #2"
    assert check.max_deg < 0.5 and check.rms_deg < 0.2
    d = check.to_dict()
    assert len(d["maneuvers"]) == 18 and len(d["maneuvers"][0]["rms_axis_deg"]) == 3


def test_uncalibrated_sensors_err_by_degrees_and_never_diverge(run):
    truths, (acc, gyro, mag, rig) = run
    # "uncalibrated" here: the FC's own gyro bias removed (it does that at boot), nothing else; the paper's
    # uncalibrated board showed 7-9 deg of cross-axis error
    bias_only = {"gyro": Affine3(np.eye(3), -truths["gyro"].c)}
    check = check_attitude(acc, gyro, mag, rig, bias_only, noise=noise_reports(truths, acc, gyro, mag))
    assert 2.0 < check.max_deg < 20.0
    assert check.rms_deg < 8.0
    assert max(m.cross_axis_max_deg for m in check.maneuvers) > 1.0
    assert check.gated["acc"] > 0  # the uncalibrated accelerometer hits the innovation gate ...
    last = check.maneuvers[-1]
    assert last.max_deg < 20.0  # ... and the filter still follows the rig at the end


def test_the_check_starts_on_the_first_still_pose_whatever_comes_before(run):
    truths, (acc, gyro, mag, rig) = run
    cal = {k: v.inverse() for k, v in truths.items()}
    # the rig is seen moving for the first second: the start waits for the still lead-in's second half
    moving = rig.moving.copy()
    moving[rig.t_host < 1.0] = True
    shaken = replace(rig, moving=moving)
    check = check_attitude(acc, gyro, mag, shaken, cal, noise=noise_reports(truths, acc, gyro, mag))
    assert check.t[0] >= 1.0 and len(check.maneuvers) == 18 and check.max_deg < 0.5
    never_still = replace(rig, moving=np.ones(len(rig), bool))
    with pytest.raises(InputError, match="never holds still"):
        check_attitude(acc, gyro, mag, never_still, cal)


def test_score_per_maneuver_and_heading_alignment():
    t = np.arange(0, 20, 0.02)
    ref = np.zeros((len(t), 3))
    ref[(t > 5) & (t < 10), 1] = np.radians(30)  # a pitch maneuver after a still lead-in
    rig = RigLog(t, ref, np.zeros_like(ref), np.zeros(len(t), bool), np.zeros(len(t), int), t)
    est = ref.copy()
    est[:, 0] += np.radians(0.3)  # constant roll error: cross-axis for the pitch maneuver
    est[:, 2] += 1.0  # a magnetic heading: aligned on the start pose, no error
    check = score(t, est, replace(rig, moving=(t > 3) & (t < 4)))
    assert [m.name for m in check.maneuvers] == ["pitch +30 deg #1"]
    m = check.maneuvers[0]
    assert m.cross_axis_max_deg == pytest.approx(0.3)
    np.testing.assert_allclose(m.rms_axis_deg, [0.3, 0, 0], atol=1e-9)
    assert check.rms_deg == pytest.approx(0.3 / np.sqrt(3))


def test_a_moving_heading_reference_is_aligned_per_maneuver_when_asked():
    """An autopilot whose heading drifts 0.05 deg/s (EKF3 on SITL after converging): scored with one heading
    constant for the phase the drift stays (1.75 deg end to end, about +-0.9 deg around the median); aligned
    on each maneuver's opening still time it is only what drifts within one maneuver."""
    t = np.arange(0, 40, 0.02)
    ref = np.zeros((len(t), 3))
    moving = np.zeros(len(t), bool)
    for start in (5, 15, 25, 35):
        ref[(t > start) & (t < start + 3), 0] = np.radians(30)  # four roll maneuvers, still between
        moving |= (t > start) & (t < start + 3)
    rig = RigLog(t, ref, np.zeros_like(ref), moving, np.zeros(len(t), int), t)
    est = ref.copy()
    est[:, 2] += np.radians(0.05) * t
    once = score(t, est, rig)
    each = score(t, est, rig, heading_per_maneuver=True)
    assert once.maneuvers[0].max_axis_deg[2] > 0.7 and once.maneuvers[-1].max_axis_deg[2] > 0.7
    assert max(m.max_axis_deg[2] for m in each.maneuvers) < 0.5  # at most 10 s since an opening still time
    assert each.maneuvers[0].rms_deg < once.maneuvers[-1].rms_deg


def test_the_heading_constant_comes_from_every_still_instant_not_the_first_pose():
    """An estimate whose heading is off on the first pose alone (a start on a few noisy compass readings: 0.5 deg
    on a board with 4x an HMC5883L's noise): one constant from every still instant leaves the maneuvers' yaw as
    it is, where one from the first pose put that 0.5 deg into every maneuver."""
    t = np.arange(0, 40, 0.02)
    ref = np.zeros((len(t), 3))
    moving = np.zeros(len(t), bool)
    for start in (5, 15, 25, 35):
        ref[(t > start) & (t < start + 3), 2] = np.radians(30)
        moving |= (t > start) & (t < start + 3)
    rig = RigLog(t, ref, np.zeros_like(ref), moving, np.zeros(len(t), int), t)
    est = ref.copy()
    est[t < 5, 2] += np.radians(0.5)
    check = score(t, est, rig)
    assert [m.name for m in check.maneuvers] == [f"yaw +30 deg #{k}" for k in (1, 2, 3, 4)]
    assert max(m.max_deg for m in check.maneuvers) < 1e-9


def test_instants_in_a_rig_log_gap_while_moving_are_marked_unknown_and_not_scored():
    """The report's plots leave out what the statistics leave out: AttitudeCheck.known."""
    t = np.arange(0, 20, 0.02)
    ref = np.zeros((len(t), 3))
    ref[(t > 5) & (t < 10), 1] = np.radians(30)
    moving = (t > 4.5) & (t < 10.5)
    kept = ~((t > 7.0) & (t < 7.6))  # 0.6 s without a servo sample while the plate moves
    rig = RigLog(t[kept], ref[kept], np.zeros_like(ref[kept]), moving[kept], np.zeros(kept.sum(), int), t[kept])
    est = ref.copy()
    est[(t > 7.0) & (t < 7.6), 1] += np.radians(5.0)  # an error only inside the gap
    check = score(t, est, rig)
    assert not check.known[(t > 7.05) & (t < 7.55)].any() and check.known[(t > 11) | (t < 6.9)].all()
    assert check.maneuvers[0].max_deg == pytest.approx(0.0, abs=1e-9)


def test_check_needs_overlapping_sensors(run):
    truths, (acc, gyro, mag, rig) = run
    late = replace(mag, t_fc=mag.t_fc + 1000.0, t_host=mag.t_host + 1000.0)
    with pytest.raises(InputError, match="overlap"):
        check_attitude(acc, gyro, late, rig, {})


def test_allan_deviation_recovers_white_noise_density():
    rate, density = 200.0, 0.004  # units/sqrt(Hz)
    x = np.random.default_rng(3).normal(size=(60 * int(rate), 3)) * density * np.sqrt(rate)
    x[:, 2] += np.cumsum(np.random.default_rng(4).normal(size=len(x))) * 2e-5  # a random walk on z
    report = allan_noise(x, rate, sensor="gyro")
    np.testing.assert_allclose(report.noise_density[:2], density, rtol=0.1)
    assert report.bias_instability[2] > report.bias_instability[0]
    np.testing.assert_allclose(report.std_of_average(1 / rate)[:2], density * np.sqrt(rate), rtol=0.1)


def test_allan_input_errors():
    with pytest.raises(InputError, match="at least 8"):
        allan_noise(np.zeros((3, 3)), 100.0)
    with pytest.raises(InputError, match="positive sample rate"):
        allan_noise(np.zeros((100, 3)), 0.0)

"""The EKF attitude check on the nine verify maneuvers, and the Allan-deviation noise step."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from mavcal.calib import synthetic as sy
from mavcal.calib.ekf import check_attitude, rotate_to_body, verify_attitude
from mavcal.calib.noise import allan_noise
from mavcal.calib.uncertainty import numeric_jacobian
from mavcal.conventions.frames import r_be, rotation_be
from mavcal.errors import InputError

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


def test_true_calibration_holds_attitude_through_the_nine_maneuvers(run):
    truths, (acc, gyro, mag, rig) = run
    started = time.process_time()
    check = verify_attitude(
        acc,
        gyro,
        mag,
        rig,
        lambda t: t,
        {k: v.inverse() for k, v in truths.items()},
        noise=noise_reports(truths, acc, gyro, mag),
    )
    assert time.process_time() - started < 10  # 85 s of data at 100 Hz, decimated to 50 Hz
    assert len(check.maneuvers) == 18
    assert [m.axis for m in check.maneuvers[:9]] == ["roll"] * 3 + ["pitch"] * 3 + ["yaw"] * 3
    assert [round(m.amplitude_deg) for m in check.maneuvers[:3]] == [15, 30, -30]
    assert check.worst_max_deg < 0.5
    assert check.worst_rms_deg < 0.2
    d = check.to_dict()
    assert len(d["maneuvers"]) == 18 and len(d["max_deg"]) == 3


def test_uncalibrated_sensors_show_large_cross_axis_errors(run):
    truths, (acc, gyro, mag, rig) = run
    # "uncalibrated" here: the FC's own gyro bias removed (it does that at boot), nothing else
    bias_only = {"gyro": type(truths["gyro"])(np.eye(3), -truths["gyro"].c)}
    check = verify_attitude(acc, gyro, mag, rig, lambda t: t, bias_only)
    assert check.worst_max_deg > 2.0
    assert max(m.cross_axis_deg for m in check.maneuvers) > 1.0


def test_check_attitude_scores_errors_per_maneuver():
    n = 200
    ref = np.zeros((n, 3))
    ref[50:150, 1] = np.radians(30)  # a pitch maneuver in segment 0
    segment = np.where(np.arange(n) < 100, 0, 1)
    segment[:20] = -1
    est = ref.copy()
    est[:, 0] += np.radians(0.3)  # constant roll error: cross-axis for the pitch maneuver
    check = check_attitude(est, ref, segment)
    assert [m.axis for m in check.maneuvers] == ["pitch", "pitch"]
    assert check.maneuvers[0].cross_axis_deg == pytest.approx(0.3)
    np.testing.assert_allclose(check.rms_deg, [0.3, 0, 0], atol=1e-12)


def test_verify_needs_overlapping_sensors(run):
    truths, (acc, gyro, mag, rig) = run
    late = replace(mag, t_fc=mag.t_fc + 1000.0, t_host=mag.t_host + 1000.0)
    with pytest.raises(InputError, match="overlap"):
        verify_attitude(acc, gyro, late, rig, lambda t: t, {})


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

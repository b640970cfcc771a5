"""The virtual FC's firmware rules in-process: correction formulas, parameter casts, boot gyro cal."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from mavcal.sim.firmware import ArduPilot, Px4
from mavcal.sim.gyro_cal import BootGyroCal
from mavcal.sim.parameters import INT8, INT32, REAL32
from mavcal.sim.truth import Truth


def f32(v: float) -> bytes:
    return struct.pack("<f", v)


@pytest.fixture
def ap():
    return ArduPilot(Truth.ideal(), None)


def test_ardupilot_accel_matches_the_observed_example(ap):
    # ardupilot_observed.md: true x 8.4928, INS_ACCOFFS_X 0.5, INS_ACCSCAL_X 1.05 -> 8.3924
    ap.handle_set("INS_ACCOFFS_X", f32(0.5), REAL32)
    ap.handle_set("INS_ACCSCAL_X", f32(1.05), REAL32)
    y = ap.correct_accel(0, np.array([[8.4928, 0.0, -9.8]]))
    assert y[0, 0] == pytest.approx(8.3924, abs=1e-4)
    assert y[0, 2] == pytest.approx((-9.8 - 0.001) * 1.001, abs=1e-6)


def test_an_estimator_only_offset_sign_fault_leaves_the_streams_right():
    truth = Truth.ideal()
    truth.fc.chain_fault = "estimator_accel_offset_sign"
    fw = ArduPilot(truth, None)
    fw.handle_set("INS_ACCOFFS_X", f32(0.5), REAL32)
    fw.handle_set("INS_ACCSCAL_X", f32(1.05), REAL32)
    x = np.array([[8.4928, 0.0, -9.8]])
    assert fw.correct_accel(0, x)[0, 0] == pytest.approx(8.3924, abs=1e-4)  # what the streams carry
    # the estimator adds the offset: (8.4928 + 0.5) * 1.05, i.e. 2 * 0.5 * 1.05 more than the streams
    assert fw.correct_accel(0, x, estimator=True)[0, 0] == pytest.approx(9.4424, abs=1e-4)
    assert fw.estimator_accel_error(0) == pytest.approx([1.05, 0.002 * 1.001, 0.002 * 1.001], abs=1e-6)
    assert fw.estimator_accel_error(1) is None and ArduPilot(Truth.ideal(), None).estimator_accel_error(0) is None


def test_ardupilot_compass_adds_the_offset_then_scales_then_the_matrix(ap):
    for name, value in [
        ("COMPASS_OFS_X", 50.0),
        ("COMPASS_DIA_Y", 1.1),
        ("COMPASS_ODI_X", 0.05),
        ("COMPASS_SCALE", 1.2),
    ]:
        ap.handle_set(name, f32(value), REAL32)
    raw = np.array([[0.2, -0.1, 0.4]])
    m = np.array([[1.0, 0.05, 0.0], [0.05, 1.1, 0.0], [0.0, 0.0, 1.0]])
    expected = m @ (1.2 * (raw[0] * 1000 + [50.0, 0, 0])) / 1000
    assert ap.correct_mag(0, raw)[0] == pytest.approx(expected, rel=1e-6)
    ap.handle_set("COMPASS_SCALE", f32(2.0), REAL32)  # outside [1/1.5, 1.5]: not applied
    assert ap.correct_mag(0, raw)[0] == pytest.approx(expected / 1.2, rel=1e-6)


@pytest.mark.parametrize(("value", "stored"), [(2.6, 2), (-2.6, -2), (1.995, 2), (300.0, 127), (-300.0, -128)])
def test_ardupilot_integer_set_is_a_rounded_clamped_c_cast(ap, value, stored):
    assert ap.handle_set("COMPASS_ORIENT", f32(value), REAL32) == ["COMPASS_ORIENT"]
    assert ap.params["COMPASS_ORIENT"] == stored
    assert ap.wire_value("COMPASS_ORIENT") == (float(stored), INT8)


def test_ardupilot_ignores_unknown_names_and_non_finite_values(ap):
    assert ap.handle_set("NOPE", f32(1.0), REAL32) is None
    assert ap.handle_set("INS_ACCOFFS_X", f32(math.nan), REAL32) is None
    assert ap.params["INS_ACCOFFS_X"] == 0.001


def test_px4_uses_a_calibration_slot_only_for_its_device_id():
    fw = Px4(Truth.ideal(), None)
    fw.handle_set("CAL_ACC0_XOFF", f32(0.2), REAL32)
    fw.tick(0.0)  # the sensor task's next cycle reloads it
    x = np.array([[1.0, 2.0, -9.0]])
    assert fw.correct_accel(0, x)[0] == pytest.approx([0.8, 2.0, -9.0])
    fw.handle_set("CAL_ACC0_ID", struct.pack("<i", 12345), INT32)
    assert fw.correct_accel(0, x)[0] == pytest.approx([1.0, 2.0, -9.0])  # no slot matches: uncalibrated
    value, ptype = fw.wire_value("CAL_ACC0_ID")
    assert ptype == INT32 and struct.unpack("<i", struct.pack("<f", value))[0] == 12345


def test_px4_reloads_a_calibration_vector_once_a_second_and_only_when_it_moves_by_more_than_0_01():
    """sensor_calibration's setters and VehicleIMU's 1 s parameter_update interval, as PX4 SITL showed (issue 19):
    a 7 mrad/s gyro offset change never acted, nor a nudge set back 84 ms later."""
    fw = Px4(Truth.ideal(), None)
    still = np.zeros((1, 3))

    def put(name: str, value: float, t: float) -> None:
        fw.handle_set(name, f32(value), REAL32)
        fw.tick(t)

    put("CAL_GYRO0_XOFF", 0.007, 0.0)
    assert fw.correct_gyro(0, still)[0] == pytest.approx([0.0, 0.0, 0.0])  # moved by 0.007: kept
    put("CAL_GYRO0_XOFF", 0.04, 0.5)  # seen, but only 1 s after the last change seen
    assert fw.correct_gyro(0, still)[0] == pytest.approx([0.0, 0.0, 0.0])
    put("CAL_GYRO0_XOFF", 0.007, 0.584)  # set back before that: the nudge never acted
    fw.tick(1.0)
    assert fw.correct_gyro(0, still)[0] == pytest.approx([0.0, 0.0, 0.0])
    put("CAL_GYRO0_XOFF", 0.04, 2.5)  # seen at once: the last change seen is older than 1 s
    assert fw.correct_gyro(0, still)[0] == pytest.approx([-0.04, 0.0, 0.0])
    put("CAL_GYRO0_XOFF", 0.007, 2.6)  # set back: seen 1 s after the nudge, and it acts (moved by 0.033)
    assert fw.correct_gyro(0, still)[0] == pytest.approx([-0.04, 0.0, 0.0])
    fw.tick(3.5)
    assert fw.correct_gyro(0, still)[0] == pytest.approx([-0.007, 0.0, 0.0], abs=1e-7)


def test_params_persist_in_the_state_dir(tmp_path):
    ArduPilot(Truth.ideal(), tmp_path).handle_set("INS_GYROFFS_Z", f32(0.25), REAL32)
    assert ArduPilot(Truth.ideal(), tmp_path).params["INS_GYROFFS_Z"] == pytest.approx(0.25)


def test_boot_gyro_cal_converges_when_still_and_waits_while_moving():
    rate, offset = 400.0, np.array([0.1, -0.2, 0.05])
    cal = BootGyroCal(1, rate)
    rng = np.random.default_rng(0)
    for k in range(8):  # 2 s of a swinging plate: accel means jump between windows
        accel = np.tile([0.0, 3.0 * (k % 2), -9.8], (200, 1))
        cal.feed([offset + rng.normal(0, 0.01, (200, 3))], [accel])
    assert cal.result is None
    for _ in range(4):
        cal.feed([offset + rng.normal(0, 0.001, (200, 3))], [np.tile([0.0, 0.0, -9.8], (200, 1))])
    assert cal.converged and cal.result[0] == pytest.approx(offset, abs=1e-3)


def test_truth_round_trips_and_the_ideal_truth_is_noise_free():
    for truth in (Truth.ideal(), Truth.default(3)):
        assert Truth.from_dict(truth.to_dict()).to_dict() == truth.to_dict()
    ideal = Truth.ideal()
    assert all(i.accel_noise_density == i.gyro_noise_density == 0 for i in ideal.imu)
    assert all(c.noise == 0 for c in ideal.compass)
    field = ideal.earth.field_ned
    assert np.linalg.norm(field) == pytest.approx(0.4595)
    assert math.degrees(math.atan2(field[2], math.hypot(field[0], field[1]))) == pytest.approx(56.3)


def test_px4_board_level_offsets_rotate_every_sensor_in_321_order():
    fw = Px4(Truth.ideal(), None)
    fw.handle_set("SENS_BOARD_X_OFF", f32(90.0), REAL32)  # a roll of the whole board by 90 deg
    x = np.array([[0.0, 1.0, 0.0]])
    for correct in (fw.correct_accel, fw.correct_gyro, fw.correct_mag):
        assert correct(0, x)[0] == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)  # Rx(90) @ y = z

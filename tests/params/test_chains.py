"""The correction chains in code, checked against the firmware formulas and observed numbers."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import InputError
from mavcal.params import ardupilot, neutral, px4
from mavcal.params.projection import project
from mavcal.params.rotations import ARDUPILOT_ENUM, PX4_ENUM, enum_matrix, euler_deg_matrix, matrix_euler_deg


def test_observed_ardupilot_accel_number(ap_params):
    """ardupilot_observed.md: true x 8.4928, INS_ACCOFFS_X=0.5, INS_ACCSCAL_X=1.05 reported 8.3924."""
    ap_params |= {"INS_ACCOFFS_X": 0.5, "INS_ACCSCAL_X": 1.05}
    y = ardupilot.chain(ap_params, "acc", 0).apply(np.array([8.4928, 0.0, 0.0]))
    assert y[0] == pytest.approx(8.3924, abs=5e-5)


def test_enum_names_match_their_matrices():
    x = np.array([1.0, 0.0, 0.0])
    assert enum_matrix(ARDUPILOT_ENUM, 2) @ x == pytest.approx([0, 1, 0], abs=1e-12)  # Yaw90: x -> y
    assert enum_matrix(ARDUPILOT_ENUM, 8) @ [0, 0, 1.0] == pytest.approx([0, 0, -1], abs=1e-12)  # Roll180
    assert enum_matrix(PX4_ENUM, 24) @ x == pytest.approx([0, 0, -1], abs=1e-12)  # Pitch90: x -> -z
    for code in range(41):  # the two enums agree where both define an entry
        if code != 38:
            assert np.allclose(enum_matrix(ARDUPILOT_ENUM, code), enum_matrix(PX4_ENUM, code))
    assert matrix_euler_deg(euler_deg_matrix(10.0, -20.0, 30.0)) == pytest.approx((10.0, -20.0, 30.0))


def test_ardupilot_chains_follow_the_formulas(ap_params):
    rng = np.random.default_rng(1)
    ap_params |= {"AHRS_ORIENTATION": 101, "CUST_ROT1_ROLL": 2.0, "CUST_ROT1_PITCH": -1.0, "CUST_ROT1_YAW": 91.0}
    ap_params |= {"INS_ACC2OFFS_X": 0.2, "INS_ACC2SCAL_Z": 0.97, "INS_GYR2OFFS_Y": -0.01}
    ap_params |= {"COMPASS_OFS2_X": 120.0, "COMPASS_DIA2_Y": 1.1, "COMPASS_ODI2_Z": 0.05, "COMPASS_SCALE2": 1.2}
    ap_params |= {"COMPASS_ORIENT2": 4, "COMPASS_OFS_Z": -50.0}
    x = rng.normal(size=(5, 3))
    r_b = euler_deg_matrix(2.0, -1.0, 91.0)
    acc = (x - [0.2, 0.001, 0.001]) * [1.001, 1.001, 0.97] @ r_b.T
    assert np.allclose(ardupilot.chain(ap_params, "acc", 1).apply(x), acc)
    assert np.allclose(ardupilot.chain(ap_params, "gyro", 1).apply(x), (x - [0, -0.01, 0]) @ r_b.T)
    m = np.array([[1, 0, 0], [0, 1.1, 0.05], [0, 0.05, 1]])
    mag = 1.2 * (x @ enum_matrix(ARDUPILOT_ENUM, 4).T + [0.12, 0, 0]) @ m.T  # external: COMPASS_ORIENT2, mGauss
    assert np.allclose(ardupilot.chain(ap_params, "mag", 1).apply(x), mag)
    assert np.allclose(ardupilot.chain(ap_params, "mag", 0).apply(x), x @ r_b.T + [0, 0, -0.05])  # internal


def test_ardupilot_compass_scale_outside_its_range_is_ignored(ap_params):
    ap_params["COMPASS_SCALE"] = 1.6
    assert np.allclose(ardupilot.chain(ap_params, "mag", 0).A, np.eye(3))


def test_px4_chains_follow_the_formulas(px4_params):
    rng = np.random.default_rng(2)
    px4_params |= {"SENS_BOARD_ROT": 2, "SENS_BOARD_X_OFF": 1.5, "SENS_BOARD_Z_OFF": -0.5}
    px4_params |= {"CAL_ACC0_XOFF": 0.3, "CAL_ACC0_YSCALE": 1.02, "CAL_GYRO1_ZOFF": 0.02}
    px4_params |= {"CAL_MAG1_ROT": 100, "CAL_MAG1_YAW": 45, "CAL_MAG1_XODIAG": 0.03, "CAL_MAG1_XOFF": 0.1}
    x = rng.normal(size=(4, 3))
    r = euler_deg_matrix(1.5, 0, -0.5) @ enum_matrix(PX4_ENUM, 2)
    assert np.allclose(px4.chain(px4_params, "acc", 0).apply(x), ((x - [0.3, 0, 0]) * [1, 1.02, 1]) @ r.T)
    assert np.allclose(px4.chain(px4_params, "gyro", 1).apply(x), (x - [0, 0, 0.02]) @ r.T)
    s = np.array([[1, 0.03, 0], [0.03, 1, 0], [0, 0, 1]])
    r_mag = euler_deg_matrix(1.5, 0, -0.5) @ euler_deg_matrix(0, 0, 45)
    assert np.allclose(px4.chain(px4_params, "mag", 1).apply(x), (x - [0.1, 0, 0]) @ s.T @ r_mag.T)


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_neutral_values_make_every_chain_the_identity(flavour, ap_params, px4_params):
    params = ap_params if flavour == "ardupilot" else px4_params
    fw = ardupilot if flavour == "ardupilot" else px4
    params |= {"AHRS_ORIENTATION": 6, "SENS_BOARD_ROT": 6, "INS_ACCSCAL_Y": 1.1, "CAL_ACC1_XSCALE": 0.9}
    plan = neutral.neutral_plan(flavour, params)
    neutralised = params | plan.values
    for sensor in fw.SENSORS:
        for i in fw.instances(params, sensor):
            k = fw.chain(neutralised, sensor, i)
            assert np.allclose(k.A, np.eye(3), atol=0) and not k.c.any(), (sensor, i)
    assert plan.reboot == (("SENS_BOARD_ROT", "IMU_GYRO_CAL_EN", "MBE_ENABLE") if flavour == "px4" else ())


def test_inverse_undoes_the_chain(ap_params):
    ap_params |= {"INS_ACCOFFS_X": 0.5, "INS_ACCSCAL_X": 1.05, "AHRS_ORIENTATION": 12}
    raw = np.random.default_rng(3).normal(size=(10, 3))
    reported = ardupilot.chain(ap_params, "acc", 0).apply(raw)
    assert np.allclose(neutral.raw_from_reported("ardupilot", ap_params, "acc", 0, reported), raw, atol=1e-12)


def test_px4_scaled_imu_mag_is_already_raw_and_highres_is_refused(px4_params):
    px4_params["CAL_MAG0_XOFF"] = 0.2
    k = neutral.stream_chain("px4", px4_params, "mag", 0)
    assert np.array_equal(k.A, np.eye(3)) and not k.c.any()
    with pytest.raises(InputError, match="HIGHRES_IMU"):
        neutral.stream_chain("px4", px4_params, "acc", 0, source="HIGHRES_IMU")


def test_px4s_simulated_fifo_steps_are_undone_for_its_first_imu_only(px4_params):
    """SimulatorMavlink.cpp truncates accel 0 to g/2048 and gyro 0 to 2000/32768 deg/s toward zero; the device
    id (bus type SIMULATION, bus 1, devtype 0x14) names them. Readings regain half a step away from zero,
    tapered across the zero step; any other device, instance or sensor is left alone."""
    assert px4_params["CAL_ACC0_ID"] == 1310988  # PX4 SITL's own accel 0
    step = 9.80665 / 2048
    assert px4.driver_step(px4_params, "acc", 0) == pytest.approx(step)
    assert px4.driver_step(px4_params, "gyro", 0) == pytest.approx(np.radians(2000 / 32768))
    assert px4.driver_step(px4_params, "acc", 1) == 0.0 and px4.driver_step(px4_params, "mag", 0) == 0.0
    reported = np.array([[0.0, 0.25 * step, -9.8]])
    raw = neutral.raw_from_reported("px4", px4_params, "acc", 0, reported)
    np.testing.assert_allclose(raw, [[0.0, 0.375 * step, -9.8 - step / 2]], atol=1e-12)
    px4_params["CAL_ACC0_ID"] = 2753028  # a real board's IMU on SPI
    assert px4.driver_step(px4_params, "acc", 0) == 0.0


def test_missing_and_invalid_parameters_are_named(ap_params):
    del ap_params["INS_ACCSCAL_Y"]
    with pytest.raises(InputError, match="INS_ACCSCAL_Y"):
        ardupilot.chain(ap_params, "acc", 0)
    with pytest.raises(InputError, match="AHRS_ORIENTATION=100"):
        ardupilot.chain(ap_params | {"AHRS_ORIENTATION": 100}, "gyro", 0)
    with pytest.raises(InputError, match="INS_TCAL1_ENABLE"):
        ardupilot.chain(ap_params | {"INS_TCAL1_ENABLE": 1}, "gyro", 0)


def test_compass_priority_maps_by_device_id(ap_params):
    ap_params |= {"COMPASS_PRIO1_ID": 97540, "COMPASS_PRIO2_ID": 97539, "COMPASS_OFS2_X": 100.0}
    assert [ardupilot.compass_for_priority(ap_params, p) for p in (0, 1)] == [1, 0]
    # the primary compass stream (priority 0) carries the second parameter block
    assert neutral.stream_chain("ardupilot", ap_params, "mag", 0).c == pytest.approx([0.1, 0, 0])
    fit = {("mag", 0): Affine3(np.eye(3), [0.05, 0, 0])}
    values = project("ardupilot", fit, ap_params).values
    assert values["COMPASS_OFS2_X"] == pytest.approx(50.0) and "COMPASS_OFS_X" not in values
    with pytest.raises(InputError, match="COMPASS_PRIO1_ID=5 matches no COMPASS_DEV_ID"):
        ardupilot.compass_for_priority(ap_params | {"COMPASS_PRIO1_ID": 5}, 0)


def test_public_names_are_exported_and_the_cli_import_stays_light():
    import subprocess
    import sys

    import mavcal.params as params

    for name in params.__all__:
        assert getattr(params, name) is not None, name
    code = "import sys, mavcal.cli; print(sorted(m for m in sys.modules if m.startswith('mavcal.params.')))"
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip()
        == "[]"
    )

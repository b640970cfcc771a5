"""What the firmware writes by itself (mavcal.params.upload.firmware_owned): the one list every comparison of a
vehicle with its backup or upload leaves out, in the product and in the tests."""

from mavcal.params.upload import firmware_owned

GYRO = {f"INS_GYR{s}OFFS_{a}": 0.0 for s in ("", "2") for a in "XYZ"} | {"INS_GYR_ID": 1, "INS_GYR2_ID": 2}
ARDUPILOT = GYRO | {"INS_ACCOFFS_X": 0.1, "COMPASS_DEC": 0.06, "BARO1_GND_PRESS": 101325.0, "STAT_BOOTCNT": 3,
                    "FORMAT_VERSION": 120}  # fmt: skip


def test_ardupilot_owns_its_counters_ground_pressure_declination_and_the_gyro_offsets_it_relearns_at_boot():
    learning = ARDUPILOT | {"INS_GYR_CAL": 1, "COMPASS_AUTODEC": 1}
    assert firmware_owned("ardupilot", learning) == set(GYRO) - {"INS_GYR_ID", "INS_GYR2_ID"} | {
        "COMPASS_DEC", "BARO1_GND_PRESS", "STAT_BOOTCNT", "FORMAT_VERSION"
    }  # fmt: skip


def test_with_its_learners_off_ardupilot_owns_only_what_it_measures_and_counts():
    still = ARDUPILOT | {"INS_GYR_CAL": 0, "COMPASS_AUTODEC": 0}
    assert firmware_owned("ardupilot", still) == {"BARO1_GND_PRESS", "STAT_BOOTCNT", "FORMAT_VERSION"}


def test_px4_owns_the_gyro_offsets_its_online_calibration_saves():
    params = {f"CAL_GYRO0_{a}OFF": 0.0 for a in "XYZ"} | {"CAL_GYRO0_ID": 7, "CAL_ACC0_XOFF": 0.1}
    assert firmware_owned("px4", params | {"IMU_GYRO_CAL_EN": 1}) == {f"CAL_GYRO0_{a}OFF" for a in "XYZ"}
    assert firmware_owned("px4", params | {"IMU_GYRO_CAL_EN": 0}) == set()

"""Projection of a full fit onto what each autopilot can hold, and the loss it reports."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mavcal.conventions.sensor_model import Affine3
from mavcal.errors import ParamError
from mavcal.params import ardupilot, px4
from mavcal.params.projection import Envelope, project
from mavcal.params.rotations import matrix_euler_deg

FLAVOURS = ["ardupilot", "px4"]


def _rot(roll, pitch, yaw):
    return Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix()


def _representable_fit(seed: int, flavour: str) -> dict[tuple[str, int], Affine3]:
    """A fit every autopilot can hold: one board rotation, diagonal accel scales, symmetric soft iron."""
    rng = np.random.default_rng(seed)
    r = _rot(*rng.uniform(-3, 3, 3))
    s = np.eye(3) + 0.05 * (lambda a: a + a.T)(rng.normal(size=(3, 3)))
    soft = (r @ s) if flavour == "px4" else (s @ r)  # PX4 rotates after S, ArduPilot before (internal compass)
    return {
        ("acc", 0): Affine3(r @ np.diag(rng.uniform(0.95, 1.05, 3)), rng.normal(0, 0.2, 3)),
        ("acc", 1): Affine3(r @ np.diag(rng.uniform(0.95, 1.05, 3)), rng.normal(0, 0.2, 3)),
        ("gyro", 0): Affine3(r, rng.normal(0, 0.01, 3)),
        ("mag", 0): Affine3(soft, rng.normal(0, 0.1, 3)),
    }


@pytest.mark.parametrize("flavour", FLAVOURS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_without_cross_axis_is_held_exactly(flavour, seed, ap_params, px4_params):
    current = ap_params if flavour == "ardupilot" else px4_params
    fit = _representable_fit(seed, flavour)
    result = project(flavour, fit, current)
    fw = ardupilot if flavour == "ardupilot" else px4
    for key, k in fit.items():
        held = fw.chain(current | result.values, *key)  # the firmware formula applied to the uploaded values
        assert np.abs(held.A - k.A).max() < 1e-9 and np.abs(held.c - k.c).max() < 1e-9, key
    assert all(loss.exact for loss in result.losses), result.summary()
    if flavour == "ardupilot":
        assert result.values["AHRS_ORIENTATION"] == 101 and "CUST_ROT1_ROLL" in result.reboot
    else:
        assert result.reboot == () and result.values["SENS_BOARD_ROT"] == 0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(FLAVOURS))
def test_any_representable_fit_round_trips(seed, flavour):
    from tests.params.conftest import ardupilot_defaults, px4_defaults

    current = ardupilot_defaults() if flavour == "ardupilot" else px4_defaults()
    fw = ardupilot if flavour == "ardupilot" else px4
    fit = _representable_fit(seed, flavour)
    values = project(flavour, fit, current).values
    for key, k in fit.items():
        held = fw.chain(current | values, *key)
        assert np.allclose(held.A, k.A, atol=1e-9) and np.allclose(held.c, k.c, atol=1e-9)


def test_cross_axis_is_reported_with_its_tilt_error(ap_params):
    k = np.diag([1.0, 1.0, 1.0])
    k[0, 1] = k[1, 0] = 0.012
    result = project("ardupilot", {("acc", 0): Affine3(k, [0.1, 0.1, 0.1])}, ap_params, envelope=Envelope.sphere())
    (loss,) = result.losses
    assert "cannot hold this accelerometer's 1.2 % cross-axis: up to" in loss.message
    assert "deg of tilt error remains" in loss.message
    # the worst case over the sphere: the angle between K^-1-corrected truth and what the FC outputs
    assert 0.3 < loss.worst_deg < 0.8
    assert result.values["INS_ACCSCAL_X"] == pytest.approx(1.0, abs=1e-3)  # least squares over the sphere
    assert not np.allclose(loss.residual.A, np.eye(3))


def test_gyro_scale_is_lost_and_reported(px4_params):
    result = project("px4", {("gyro", 0): Affine3(np.diag([1.01, 1, 1]), [0.01, 0, 0])}, px4_params)
    (loss,) = result.losses
    assert "1 % scale" in loss.message and "per 90 deg turn" in loss.message
    assert loss.worst_deg == pytest.approx(0.9, rel=0.02)  # 1 % of 90 deg
    assert result.values["CAL_GYRO0_XOFF"] == pytest.approx(-0.01 / 1.01)  # the zero-rate reading


def test_a_second_imu_misaligned_to_the_shared_board_rotation_is_reported(ap_params):
    fit = {("acc", 0): Affine3(np.eye(3), [0.1, 0, 0]), ("acc", 1): Affine3(_rot(0.5, 0, 0), [0.1, 0, 0])}
    result = project("ardupilot", fit, ap_params, envelope=Envelope.sphere())
    assert "deg misalignment" in result.losses[0].message and "deg misalignment" in result.losses[1].message
    assert 0.2 < max(loss.worst_deg for loss in result.losses) < 0.3  # the shared rotation splits 0.5 deg
    assert result.values["AHRS_ORIENTATION"] == 101


def test_without_custom_rotation_the_nearest_enum_is_kept(ap_params):
    fit = {("acc", 0): Affine3(_rot(0, 0, 90.2), [0.1, 0, 0])}
    result = project("ardupilot", fit, ap_params, allow_custom_rotation=False)
    assert result.values["AHRS_ORIENTATION"] == 2 and result.losses[0].worst_deg > 0.1
    assert result.reboot == ()


def test_ardupilot_external_compass_gets_its_own_custom_rotation(ap_params):
    r = _rot(1.0, 2.0, 47.0)
    s = np.array([[1.1, 0.02, 0], [0.02, 0.95, 0.01], [0, 0.01, 1.0]])
    fit = {("mag", 1): Affine3(s @ r, [0.05, -0.1, 0.02])}
    result = project("ardupilot", fit, ap_params)
    assert result.values["COMPASS_ORIENT2"] == 102
    assert matrix_euler_deg(r) == pytest.approx([result.values[n] for n in ardupilot.custom_rotation_names(2)])
    held = ardupilot.chain(ap_params | result.values, "mag", 1)
    assert np.allclose(held.A, fit[("mag", 1)].A, atol=1e-9) and np.allclose(held.c, fit[("mag", 1)].c, atol=1e-9)
    assert result.losses[0].exact


def test_two_external_compasses_do_not_share_one_custom_rotation():
    from tests.params.conftest import ardupilot_defaults

    current = ardupilot_defaults(n_compass=3)  # compasses 1 and 2 are external
    fit = {("mag", i): Affine3(_rot(0, 0, 10.0 * i), [0.05, 0, 0]) for i in (1, 2)}
    result = project("ardupilot", fit, current, envelope=Envelope.sphere())
    assert result.values["COMPASS_ORIENT2"] == 102 and result.values["COMPASS_ORIENT3"] == 0
    assert result.losses[0].exact and "20 deg misalignment: up to 20 deg of heading error" in result.losses[1].message


def test_compass_scale_outside_the_diagonal_range_uses_compass_scale(ap_params):
    fit = {("mag", 0): Affine3(1.3 * np.eye(3), [0.1, 0, 0])}
    values = project("ardupilot", fit, ap_params).values
    assert values["COMPASS_SCALE"] == pytest.approx(1.3) and values["COMPASS_DIA_X"] == pytest.approx(1.0)
    assert values["COMPASS_OFS_X"] == pytest.approx(100 / 1.3)  # mGauss, added before the matrix


def test_a_reflection_is_refused(px4_params):
    with pytest.raises(ParamError, match="reflection"):
        project("px4", {("acc", 0): Affine3(np.diag([1, 1, -1.0]), np.zeros(3))}, px4_params)


def test_a_fit_with_nan_is_refused(ap_params):
    with pytest.raises(ParamError, match="gyro 1: the fit has non-finite"):
        project("ardupilot", {("gyro", 0): Affine3(np.eye(3), [np.nan, 0, 0])}, ap_params)


def test_an_instance_the_vehicle_lacks_is_refused(ap_params):
    with pytest.raises(ParamError, match="no accelerometer 3"):
        project("ardupilot", {("acc", 2): Affine3()}, ap_params)


def test_exactly_zero_ardupilot_accel_offset_is_nudged_for_the_pre_arm_check(ap_params):
    result = project("ardupilot", {("acc", 0): Affine3()}, ap_params, envelope=Envelope.sphere(50))
    assert result.values["INS_ACCOFFS_X"] != 0 and result.notes


def test_offsets_are_refitted_on_the_envelope_as_least_squares_under_the_held_matrix(px4_params):
    """autopilot_facts.md §6: with K' fixed, min sum |K'(x_i - o) - y_i|^2 gives o = mean(x) - K'^-1 mean(y)."""
    rng = np.random.default_rng(7)
    euler = np.column_stack([rng.uniform(-0.6, 0.6, 30), rng.uniform(-0.6, 0.6, 30), rng.uniform(-3, 3, 30)])
    env = Envelope.from_attitudes(euler, np.array([0.2, 0.0, 0.4]))
    k = np.eye(3) + np.array([[0.01, 0.02, 0], [0.02, -0.01, 0], [0, 0, 0.005]])
    fit = Affine3(k, [0.2, -0.1, 0.3])
    values = project("px4", {("acc", 0): fit}, px4_params, envelope=env, level_trim=False).values
    held = px4.chain(px4_params | values, "acc", 0).A
    x = fit.inverse().apply(env.acc)
    expected = x.mean(axis=0) - np.linalg.solve(held, env.acc.mean(axis=0))
    assert [values[f"CAL_ACC0_{a}OFF"] for a in "XYZ"] == pytest.approx(expected, abs=1e-12)
    # and a flight envelope (tilts up to 35 deg) predicts less error than every orientation
    tilted = project("px4", {("acc", 0): fit}, px4_params, envelope=env).losses[0].worst_deg
    assert tilted < project("px4", {("acc", 0): fit}, px4_params, envelope=Envelope.sphere()).losses[0].worst_deg


def test_imus_that_disagree_beyond_the_accel_consistency_limit_are_refused_naming_the_angle(ap_params):
    """One board rotation for IMUs 118.6 deg apart would be 59 deg wrong for both (and for an internal
    compass on it): the message names the pair and the angle, not a consequence further down."""
    fit = {
        ("acc", 0): Affine3(np.eye(3), [0.1, 0, 0]),
        ("acc", 1): Affine3(_rot(118.6, 0, 0), [0.1, 0, 0]),
        ("mag", 1): Affine3(np.eye(3), [0.05, 0, 0]),
    }
    with pytest.raises(ParamError, match=r"accelerometer 1 and accelerometer 2 disagree in orientation by 118.6 deg"):
        project("ardupilot", fit, ap_params | {"COMPASS_EXTERN2": 0.0})


def test_a_compass_far_from_its_rotation_says_how_far(ap_params):
    fit = {("acc", 0): Affine3(np.eye(3), [0.1, 0, 0]), ("mag", 0): Affine3(_rot(0, 0, 70.0), [0.05, 0, 0])}
    with pytest.raises(ParamError, match=r"compass 1: .*its fitted axes are 70.0 deg from the rotation applied to it"):
        project("ardupilot", fit, ap_params)


def _cross_axis_fit() -> dict[tuple[str, int], Affine3]:
    """A board with 2 % accel cross-axis (no firmware holds it) and a small tilt of the chip."""
    k = _rot(0.4, -0.3, 0.0) @ (np.eye(3) + 0.02 * np.array([[0, 1, 1], [1, 0, 1], [1, 1, 0]]))
    return {("acc", 0): Affine3(k, [0.2, -0.1, 0.3])}


def test_the_flight_envelope_holds_level_flight_better_and_the_loss_is_reported_both_ways(ap_params):
    fit = _cross_axis_fit()
    sphere = project("ardupilot", fit, ap_params, envelope=Envelope.sphere(), level_trim=False).losses[0]
    flight = project("ardupilot", fit, ap_params, level_trim=False).losses[0]  # the default envelope
    assert flight.worst_deg < sphere.worst_deg  # fitted for what it will see, it does better there
    assert flight.sphere_deg >= flight.worst_deg and flight.level_deg < sphere.level_deg
    assert "in the flight envelope (level and tilts to 45 deg)" in flight.message
    assert "over every orientation" in flight.message


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_the_level_trim_zeroes_the_tilt_error_at_level(flavour, ap_params, px4_params):
    current = ap_params | {"AHRS_TRIM_X": 0.0, "AHRS_TRIM_Y": 0.0} if flavour == "ardupilot" else px4_params
    fit = _cross_axis_fit()
    untrimmed = project(flavour, fit, current, level_trim=False)
    trimmed = project(flavour, fit, current)
    assert untrimmed.losses[0].level_deg > 0.01 and trimmed.level_untrimmed_deg == pytest.approx(
        untrimmed.losses[0].level_deg
    )
    assert trimmed.losses[0].level_deg < 1e-6
    if flavour == "ardupilot":  # on the attitude: the accel chain is the untrimmed one
        assert abs(trimmed.values["AHRS_TRIM_X"]) > 1e-4 and abs(trimmed.values["AHRS_TRIM_Y"]) > 1e-4
        assert np.allclose(trimmed.held[("acc", 0)].A, untrimmed.held[("acc", 0)].A)
        assert not np.allclose(trimmed.trim, np.eye(3))
    else:  # in the board rotation's level offsets: the chain itself reads level at level
        y = (fit[("acc", 0)].inverse().then(trimmed.held[("acc", 0)])).apply(np.array([[0, 0, -9.80665]]))[0]
        assert np.degrees(np.arctan2(np.hypot(y[0], y[1]), -y[2])) < 1e-6
        assert np.allclose(trimmed.trim, np.eye(3))

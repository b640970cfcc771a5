"""Sign conventions of DESIGN.md §3 against a table of known cases, and round trips."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavcal.conventions.frames import G0, body_rates, euler_from_r_be, r_be, specific_force
from mavcal.conventions.sensor_model import Affine3, calibration_error

D = np.deg2rad

# (roll, pitch, yaw) in deg -> specific force in body FRD, in g
SPECIFIC_FORCE_CASES = [
    ((0, 0, 0), (0, 0, -1)),  # level: z reads -g as ArduPilot reports
    ((0, 0, 90), (0, 0, -1)),  # yaw does not change gravity
    ((90, 0, 0), (0, -1, 0)),  # right wing down: gravity along +y, accel reads -g on y
    ((-90, 0, 0), (0, 1, 0)),
    ((0, 90, 0), (1, 0, 0)),  # nose up: accel reads +g on x
    ((0, -90, 0), (-1, 0, 0)),
    ((180, 0, 0), (0, 0, 1)),  # upside down
]


@pytest.mark.parametrize("euler_deg, expected_g", SPECIFIC_FORCE_CASES)
def test_specific_force_signs(euler_deg, expected_g):
    f = specific_force(D(np.array(euler_deg, dtype=float)))
    np.testing.assert_allclose(f, G0 * np.array(expected_g), atol=1e-12)


def test_north_field_seen_after_yaw_east():
    # Heading east (yaw +90): north lies to the left, i.e. along -y in FRD.
    m = r_be(D(np.array([0.0, 0.0, 90.0]))) @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(m, [0.0, -1.0, 0.0], atol=1e-12)


def test_body_rates_table():
    # Pure roll rate level, pure yaw rate level, yaw rate when rolled 90 deg appears on -q... (3-2-1 matrix)
    np.testing.assert_allclose(body_rates([0, 0, 0], [1, 0, 0]), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(body_rates([0, 0, 0], [0, 0, 1]), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(body_rates([D(90), 0, 0], [0, 0, 1]), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(body_rates([0, D(90), 0], [0, 0, 1]), [-1, 0, 0], atol=1e-12)


def test_body_rates_match_finite_difference_of_rotation():
    e = np.array([0.3, -0.4, 1.1])
    de = np.array([0.2, -0.5, 0.7])
    h = 1e-6
    r0, r1 = r_be(e - de * h), r_be(e + de * h)
    # d(R_BE)/dt = -[w]x R_BE
    w_skew = -(r1 - r0) / (2 * h) @ r_be(e).T
    w = np.array([w_skew[2, 1], w_skew[0, 2], w_skew[1, 0]])
    np.testing.assert_allclose(body_rates(e, de), w, atol=1e-8)


angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))


@given(angles)
def test_euler_round_trip(e):
    e = np.array(e)
    np.testing.assert_allclose(euler_from_r_be(r_be(e)), e, atol=1e-9)


def test_affine_inverse_is_a_perfect_calibration():
    rng = np.random.default_rng(1)
    truth = Affine3(np.eye(3) + 0.02 * rng.standard_normal((3, 3)), rng.standard_normal(3))
    assert max(calibration_error(truth.inverse(), truth)) < 1e-12
    with pytest.raises(ValueError, match="3x3"):
        Affine3(np.eye(2), np.zeros(3))

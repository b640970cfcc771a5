"""Kinematics: a table of known cases for the sign conventions, and hypothesis round trips."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavcal.errors import InputError
from mavcal.rig import kinematics as k

D = np.deg2rad
ZERO = np.array([2048, 2048, 2048])
SIGN = np.array([1, 1, 1])

# (roll, pitch, yaw) deg -> where NED north and down land in the body frame (R_BE @ v)
KNOWN = [
    ((0, 0, 0), [1, 0, 0], [0, 0, 1]),
    ((0, 0, 90), [0, -1, 0], [0, 0, 1]),  # nose east: north is on the left (-y)
    ((0, 90, 0), [0, 0, 1], [-1, 0, 0]),  # nose up: north below, down behind
    ((90, 0, 0), [1, 0, 0], [0, 1, 0]),  # right wing down: down is to the right (+y)
    ((180, 0, 0), [1, 0, 0], [0, 0, -1]),  # upside down
    ((0, -90, 0), [0, 0, -1], [1, 0, 0]),  # nose down
]


@pytest.mark.parametrize(("euler_deg", "north_b", "down_b"), KNOWN)
def test_known_attitudes(euler_deg, north_b, down_b):
    r = k.r_be_from_joints(D(euler_deg))
    assert np.allclose(r @ [1, 0, 0], north_b, atol=1e-12)
    assert np.allclose(r @ [0, 0, 1], down_b, atol=1e-12)


def test_steps_table():
    assert np.allclose(k.joints_from_steps([2048, 3072, 1024], ZERO, SIGN), D([0, 90, -90]))
    assert np.allclose(k.joints_from_steps([3072, 2048, 2048], ZERO, [-1, 1, 1]), D([-90, 0, 0]))
    assert np.allclose(k.joints_from_steps([2048 + 4096, 2048, 2048], ZERO, SIGN), D([360, 0, 0]))  # multi-turn
    assert k.steps_from_joints(D([0, 90, -90]), ZERO, SIGN).tolist() == [2048, 3072, 1024]
    assert k.steps_from_joints(D([90, 0, 0]), [100, 0, 0], [-1, 1, 1]).tolist() == [100 - 1024, 0, 0]


def test_quaternion_table():
    assert np.allclose(k.quaternion_from_joints([0, 0, 0]), [1, 0, 0, 0])
    # yaw 90 deg: body to NED is a +90 deg turn about down
    assert np.allclose(k.quaternion_from_joints(D([0, 0, 90])), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    assert np.allclose(k.quaternion_from_joints(D([90, 0, 0])), [np.sqrt(0.5), np.sqrt(0.5), 0, 0])


def test_body_rates_table():
    # a yaw joint rate with the plate on its side (roll 90) is a body y rate; level it is a body z rate
    assert np.allclose(k.body_rates_from_joints(D([90, 0, 0]), [0, 0, 1.0]), [0, 1.0, 0], atol=1e-12)
    assert np.allclose(k.body_rates_from_joints([0, 0, 0], [0, 0, 1.0]), [0, 0, 1.0])
    assert np.allclose(k.body_rates_from_joints(D([0, 90, 0]), [0, 0, 1.0]), [-1.0, 0, 0], atol=1e-12)
    assert np.allclose(k.body_rates_from_joints(D([30, 20, 10]), [0.5, 0, 0]), [0.5, 0, 0])


def test_gimbal_lock_guard():
    assert k.near_gimbal_lock(D([0, 89.9, 0]))
    assert not k.near_gimbal_lock(D([0, 89.0, 0]))
    with pytest.raises(InputError, match="gimbal lock"):
        k.joints_from_euler(D([10, 90, 0]))
    with pytest.raises(InputError, match="gimbal lock"):
        k.joints_from_r_be(k.r_be_from_joints(D([10, -89.9, 30])))
    assert np.allclose(k.joints_from_euler(D([10, 90, 0]), lock_margin=0.0), D([10, 90, 0]))


angles = st.tuples(
    st.floats(-np.pi + 1e-6, np.pi - 1e-6),
    st.floats(-np.pi / 2 + 0.02, np.pi / 2 - 0.02),
    st.floats(-np.pi + 1e-6, np.pi - 1e-6),
)


@settings(max_examples=200, deadline=None)
@given(angles)
def test_round_trip_r_be_and_quaternion(euler):
    j = np.array(euler)
    assert np.allclose(k.joints_from_r_be(k.r_be_from_joints(j)), j, atol=1e-9)
    assert np.allclose(k.joints_from_quaternion(k.quaternion_from_joints(j)), j, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(-100_000, 100_000), min_size=3, max_size=3),
    st.lists(st.integers(0, 4095), min_size=3, max_size=3),
    st.lists(st.sampled_from([-1, 1]), min_size=3, max_size=3),
)
def test_round_trip_steps(steps, zero, sign):
    j = k.joints_from_steps(steps, zero, sign)
    assert k.steps_from_joints(j, zero, sign).tolist() == steps


@settings(max_examples=100, deadline=None)
@given(angles, st.tuples(*[st.floats(-2, 2)] * 3))
def test_body_rates_match_finite_rotation(euler, rates):
    """The 3-2-1 rate matrix agrees with the rotation between two close attitudes."""
    j, d, h = np.array(euler), np.array(rates), 1e-6
    r0, r1 = k.r_be_from_joints(j - d * h / 2), k.r_be_from_joints(j + d * h / 2)
    omega_skew = -(r1 - r0) @ ((r0 + r1) / 2).T / h  # dR_BE/dt = -[w]x R_BE
    omega = np.array([omega_skew[2, 1], omega_skew[0, 2], omega_skew[1, 0]])
    assert np.allclose(k.body_rates_from_joints(j, d), omega, atol=1e-6)


def test_vectorised_over_a_log():
    """RigLog arrays (N, 3) go straight through: attitude and body rate per sample."""
    joints = D([[0, 0, 0], [90, 0, 0], [30, 20, 10]])
    rates = np.array([[0, 0, 1.0], [0, 0, 1.0], [0.1, 0.2, 0.3]])
    assert k.r_be_from_joints(joints).shape == (3, 3, 3)
    assert k.quaternion_from_joints(joints).shape == (3, 4)
    omega = k.body_rates_from_joints(joints, rates)
    assert np.allclose(omega[:2], [[0, 0, 1.0], [0, 1.0, 0]], atol=1e-12)
    assert np.allclose(omega[2], k.body_rates_from_joints(joints[2], rates[2]))
    assert np.allclose(k.joints_from_r_be(k.r_be_from_joints(joints)), joints)

"""The sim's forward models and filters against independent references (no ports needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import butter, lfilter

from mavcal.conventions.frames import r_be
from mavcal.sim.attitude import Mahony
from mavcal.sim.clock import SimClock
from mavcal.sim.rig_emulator import RigEmulator
from mavcal.sim.rig_truth import RigTruth
from mavcal.sim.sensors import LowPass, PlateSampler
from mavcal.sim.truth import Earth


def test_batch_plate_equals_plate_state_while_moving():
    truth = RigTruth.default(np.random.default_rng(5))  # axis errors, offsets, backlash, nonlinearity
    clock = SimClock(1.0)
    rig = RigEmulator(clock, truth)
    try:
        for servo, goal in zip(rig.servos, (2400, 1800, 3000), strict=True):
            servo.write(64, bytes([1]), clock.now())  # Torque Enable
            servo.write(116, goal.to_bytes(4, "little"), clock.now())  # Goal Position
        ts = np.linspace(0.0, 1.5, 61) + clock.now()
        r, w, ring = PlateSampler(rig)(ts)
        for k, t in enumerate(ts):
            s = rig.plate.state(t)
            assert np.allclose(r[k], s.r_be, atol=1e-12)
            assert np.allclose(w[k], s.omega_b, atol=1e-12)
            assert np.allclose(ring[k], s.ring_r_be, atol=1e-12)
        assert np.ptp(w[:, 0]) > 0.1  # it really moved
    finally:
        rig.stop()


def test_firmware_low_pass_is_the_20hz_butterworth():
    x = np.random.default_rng(0).normal(size=(800, 3))
    x[0] = 0.0  # start from rest: scipy's filter starts with an empty delay line
    lp = LowPass(20.0, 400.0)
    y = np.vstack([lp(x[:7]), lp(x[7:300]), lp(x[300:])])  # batches of any size
    b, a = butter(2, 20.0, fs=400.0)
    assert np.max(np.abs(y - lfilter(b, a, x, axis=0))) < 1e-12


def test_low_pass_starts_settled_on_a_constant():
    lp = LowPass(20.0, 400.0)
    c = np.tile([1.5, -2.0, 9.81], (50, 1))
    assert np.allclose(lp(c), c, atol=1e-12)


@pytest.mark.parametrize("euler_deg", [(0, 0, 0), (30, 0, 0), (10, -20, 60), (-45, 30, -150)])
def test_attitude_filter_converges_to_the_true_attitude(euler_deg):
    earth = Earth()
    r = r_be(np.radians(euler_deg))
    acc, mag = tuple(r @ [0, 0, -earth.gravity]), tuple(r @ earth.field_ned)
    ahrs = Mahony(earth.field_ned)
    ahrs.update(acc, (0.0, 0.0, 0.0), mag, 0.0025)
    assert np.degrees(ahrs.euler()) == pytest.approx(euler_deg, abs=1e-9)  # initialised exactly
    ahrs.q = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]  # knock it 11 deg off in roll
    for _ in range(8000):
        ahrs.update(acc, (0.0, 0.0, 0.0), mag, 0.0025)
    assert np.degrees(ahrs.euler()) == pytest.approx(euler_deg, abs=0.5)


@pytest.fixture
def ideal_rig():
    """An ideal rig's servos and plate, no port needed; its clock at 1x."""
    clock = SimClock(1.0)
    rig = RigEmulator(clock, RigTruth.from_dict({}))
    yield clock, rig
    rig.stop()


def test_body_rate_integrates_to_the_move_even_when_sampled_after_the_goal_was_written(ideal_rig):
    clock, rig = ideal_rig
    roll = rig.servos[0]
    t_write = clock.now() + 0.05
    roll.write(64, bytes([1]), t_write)
    roll.write(116, (2048 + 341).to_bytes(4, "little"), t_write)  # +29.97 deg, unlimited profile
    dt = 1e-5
    ts = np.arange(t_write - 0.02, t_write + 0.2, dt)  # starts in the past of the write
    _, w, _ = PlateSampler(rig)(ts)
    moved = math.degrees(np.sum(w[:, 0]) * dt)
    assert moved == pytest.approx(341 * 360 / 4096, abs=0.01)


def test_a_batch_over_a_move_and_its_return_sampled_after_both_goals_sees_the_move(ideal_rig):
    """A starved bench runs the FC's loop seconds late: the bus has taken the return goal before the batch that
    covers the move out is computed. Its rates must still integrate to the angles (they read 0 before the
    latest goal, and the FC saw the plate turn with a still gyro)."""
    clock, rig = ideal_rig
    roll = rig.servos[0]
    t_out = clock.now() + 0.05
    roll.write(64, bytes([1]), t_out)
    roll.write(112, (40).to_bytes(4, "little"), t_out)  # 9 rpm: 150 steps/s
    roll.write(116, (2048 + 341).to_bytes(4, "little"), t_out)  # +30 deg
    roll.write(116, (2048).to_bytes(4, "little"), t_out + 1.0)  # back, before it arrived
    dt = 1e-4
    ts = np.arange(t_out - 0.02, t_out + 3.0, dt)
    r, w, _ = PlateSampler(rig)(ts)
    angle = np.array([math.atan2(m[1, 2], m[2, 2]) for m in r])  # roll of R_BE
    turned = np.cumsum(w[:, 0]) * dt
    assert np.max(np.abs(turned - (angle - angle[0]))) < math.radians(0.05)
    assert math.degrees(angle.max()) > 10  # it got a good way out before it turned back


def test_imu_noise_and_bias_walk_have_their_stated_sizes():
    from mavcal.sim.sensors import ImuModel
    from mavcal.sim.truth import Imu

    imu = Imu(accel_noise_density=0.004, gyro_noise_density=1e-4, gyro_bias_walk=1e-3)
    model = ImuModel(imu, 9.80665, 400.0, np.random.default_rng(1))
    n = 40000  # 100 s
    still = np.repeat(np.eye(3)[None], n, axis=0)
    accel, gyro = model.sample(still, np.zeros((n, 3)))
    assert np.std(accel, axis=0) == pytest.approx(0.004 * math.sqrt(200), rel=0.03)  # density * sqrt(rate/2)
    assert np.mean(accel, axis=0) == pytest.approx([0, 0, -9.80665], abs=0.003)
    # a random walk of 1e-3 rad/s/sqrt(s) ends 100 s later about 0.01 rad/s away (per axis, 1 sigma)
    assert 0.001 < np.abs(model.gyro_bias).max() < 0.05


def test_ring_disturbance_is_fixed_to_the_roll_ring():
    from mavcal.sim.sensors import CompassModel
    from mavcal.sim.truth import Compass

    d = np.array([0.0, 0.05, 0.0])
    model = CompassModel(Compass(ring_disturbance=d.tolist()), np.zeros(3), np.random.default_rng(0))
    plate = r_be(np.radians([[0.0, 0.0, 0.0], [90.0, 0.0, 0.0]]))
    ring = np.repeat(np.eye(3)[None], 2, axis=0)  # the roll joint turned the plate, not the ring
    m = model.sample(plate, ring)
    assert m[0] == pytest.approx(d)  # plate aligned with its ring
    assert m[1] == pytest.approx(plate[1] @ d)  # rolled 90 deg: the ring's field turns in the body

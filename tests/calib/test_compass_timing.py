"""Fresh compass samples out of streams that repeat them (ArduPilot: read at 10 Hz, sent at 100 Hz)."""

from __future__ import annotations

import numpy as np
import pytest

from mavcal.calib.compass_timing import fresh_compass
from mavcal.conventions.frames import body_rates, rotation_be
from mavcal.samples import Series

FIELD = np.array([0.22, 0.05, -0.52])  # gauss, NED
K = np.array([[1.04, 0.03, -0.02], [0.03, 0.97, 0.015], [-0.02, 0.015, 1.02]])
B = np.array([0.08, -0.045, 0.12])
CHIP_HZ, STREAM_HZ = 400.0, 100.0


def euler_at(t: np.ndarray) -> np.ndarray:
    """Still, then turns about each axis at up to 90 deg/s, with still gaps (a verify-like plan)."""
    e = np.zeros((len(t), 3))
    for axis, start in ((2, 1.0), (0, 4.0), (1, 7.0), (2, 10.0)):
        u = np.clip((t - start) / 2.0, 0.0, 1.0)
        e[:, axis] += np.deg2rad(90.0) * (u - np.sin(2 * np.pi * u) / (2 * np.pi))  # smooth 0 -> 90 deg
    return e


def recording(read_hz: float, phase: float, noise: float = 0.0, seed: int = 3):
    """(mag stream, gyro stream, true latency of each reading's first message after the mean time of
    its chip samples, read times): the chip at 400 Hz, each read publishing the mean of the chip
    samples since the previous read, every 100 Hz message carrying the latest one."""
    rng = np.random.default_rng(seed)
    t_chip = np.arange(0.0, 13.0, 1 / CHIP_HZ)
    e = euler_at(t_chip)
    m_true = rotation_be(e).apply(FIELD)
    chip = m_true @ K.T + B + rng.normal(0.0, noise, m_true.shape)
    reads = np.arange(phase, 13.0, 1 / read_hz)
    published, measured = [], []
    for r0, r1 in zip(reads[:-1], reads[1:], strict=True):
        sel = (t_chip > r0) & (t_chip <= r1)
        published.append((r1, chip[sel].mean(axis=0)))
        measured.append(t_chip[sel].mean())
    t_msg = np.arange(0.0037, 13.0, 1 / STREAM_HZ)
    first = t_msg[np.searchsorted(t_msg, [p[0] for p in published])[:-2]]
    latency = float(np.mean(first - np.array(measured[:-2])))
    k = np.searchsorted([p[0] for p in published], t_msg, side="right") - 1
    xyz = np.array([published[i][1] if i >= 0 else np.zeros(3) for i in k])
    mag = Series("mag", 0, "RAW_IMU", t_msg, t_msg + 0.5, xyz)
    rates = np.gradient(euler_at(t_msg), t_msg, axis=0)
    gyro = Series("gyro", 0, "RAW_IMU", t_msg, t_msg + 0.5, body_rates(euler_at(t_msg), rates))
    return mag, gyro, latency, np.array(measured)


def test_keeps_one_sample_per_read_at_the_time_it_was_measured():
    mag, gyro, latency, measured = recording(read_hz=10.0, phase=0.0412, noise=2e-4)
    fresh, timing = fresh_compass(mag, gyro)
    assert timing.period_s == pytest.approx(0.1, abs=1e-4)
    assert timing.latency_measured
    # 48.75 ms of averaging (40 chip samples) + 2.5 ms to the next message
    assert timing.read_delay_s + timing.averaging_s == pytest.approx(latency, abs=0.003)
    assert timing.total == np.count_nonzero(np.any(mag.xyz != 0, axis=1))
    assert len(fresh) == pytest.approx(timing.total / 10, abs=2)
    # each kept reading sits at the mean time of the chip samples it averaged (not at its message time)
    nearest = measured[np.argmin(np.abs(measured[:, None] - fresh.t_fc[None, :]), axis=0)]
    np.testing.assert_allclose(fresh.t_fc, nearest, atol=0.003)
    assert np.all(np.any(fresh.xyz[1:] != fresh.xyz[:-1], axis=1))  # no repeats left (noisy chip)
    np.testing.assert_allclose(fresh.t_host - fresh.t_fc, 0.5)  # host times shifted alike


def test_equal_reads_of_a_still_plate_are_kept_one_per_hold():
    mag, gyro, _, _ = recording(read_hz=10.0, phase=0.02, noise=0.0)
    fresh, timing = fresh_compass(mag, gyro)
    assert timing.period_s == pytest.approx(0.1, abs=1e-4)
    still = fresh.t_fc < 0.9  # the opening still second: every read equal, one sample per read anyway
    assert np.count_nonzero(still) == pytest.approx(9, abs=1)


def test_a_compass_read_as_often_as_sent_keeps_every_message():
    mag, gyro, _, _ = recording(read_hz=STREAM_HZ, phase=0.001, noise=2e-4)
    fresh, timing = fresh_compass(mag, gyro)
    assert timing.kept == timing.total == len(fresh)
    assert timing.period_s == pytest.approx(0.01, abs=1e-4)


def test_without_motion_the_latency_is_half_a_hold_and_says_so():
    mag, _, _, _ = recording(read_hz=10.0, phase=0.05, noise=2e-4)
    fresh, timing = fresh_compass(mag, None)
    assert not timing.latency_measured
    assert timing.averaging_s == pytest.approx(timing.period_s / 2)
    assert timing.kept == len(fresh)


def test_zero_readings_of_a_compass_not_yet_read_are_dropped():
    mag, gyro, _, _ = recording(read_hz=10.0, phase=0.05, noise=2e-4)
    assert np.all(mag.xyz[0] == 0)  # the first messages precede the first read
    fresh, _ = fresh_compass(mag, gyro)
    assert np.all(np.any(fresh.xyz != 0, axis=1))

import numpy as np

from mavcal.calib.settling import settled


def _decay(t, tau, start_deg):
    return np.deg2rad(np.column_stack([start_deg * np.exp(-t / tau)] * 3))


def test_a_decaying_heading_settles_once_its_last_window_is_flat():
    t = np.arange(0, 30, 0.02)
    euler = _decay(t, 2.0, 18.0)
    # 18 deg * exp(-t/2) moves less than 0.1 deg over the 3 s before t when 18 e^{-(t-3)/2} (1 - e^{-1.5}) < 0.1
    first = next(k for k in range(len(t)) if settled(t[: k + 1], euler[: k + 1]))
    expected = 3 + 2 * np.log(18 * (1 - np.exp(-1.5)) / 0.1)
    assert abs(t[first] - expected) < 0.05


def test_too_short_or_moving_is_not_settled_and_yaw_wraps():
    t = np.arange(0, 2.9, 0.02)
    assert not settled(t, np.zeros((len(t), 3)))
    t = np.arange(0, 10, 0.02)
    ramp = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.deg2rad(0.05) * t])
    assert not settled(t, ramp)
    wrapped = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.where(t % 1 < 0.5, np.pi - 1e-4, -np.pi + 1e-4)])
    assert settled(t, wrapped)

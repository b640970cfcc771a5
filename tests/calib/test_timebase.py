"""The rig's samples on the FC's clock (calib.timebase): exact on clean clocks, unmoved by host stalls,
a clear error when the motion cannot line the clocks up."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mavcal.calib.timebase import align_rig, lower_envelope
from mavcal.errors import FitQualityError
from mavcal.samples import RigLog, Series
from tests.calib import synthetic as sy

FC_OFFSET, FC_DRIFT = 12.5, 40e-6  #: FC clock = offset + (1 + drift) * true time
SERVO_OFFSET = 3.0  #: servo clock = true time - offset


def bench(rng, stall=None, rig_latency=0.017, fc_latency=0.004):
    """A rig turning each joint back and forth, polled at 50 Hz, and its gyro at 100 Hz, with host arrival
    times (latency plus exponential jitter; everything arriving in ``stall`` (t0, t1) waits until t1)."""
    steps = [("hold", 1.0)]
    here = np.zeros(3)
    for joint in range(3):
        for sign in (1, -1, 1, -1):
            target = here.copy()
            target[joint] += sign * np.radians(90)
            steps += [("move", target, 1.0 + 0.3 * joint), ("hold", 0.7)]
            here = target
    t, e, r, seg = sy.trajectory(np.zeros(3), steps, rate_hz=100.0)
    ideal = {name: sy.Affine3() for name in ("acc", "gyro", "mag")}
    _, gyro, _, _ = sy.imu_recording(ideal, t, e, r, seg, {}, None)

    def arrive(true_t, latency):
        host = true_t + latency + rng.exponential(0.002, len(true_t))
        if stall is not None:
            late = (host > stall[0]) & (host < stall[1])
            host[late] = stall[1] + np.arange(late.sum()) * 1e-5
        return host

    poll = np.arange(0, len(t), 2)
    rig = RigLog(
        t_host=arrive(t[poll], rig_latency),
        joints=e[poll],
        joint_rates=r[poll],
        moving=np.any(r[poll] != 0, axis=1),
        segment=seg[poll],
        t_fc=np.full(len(poll), np.nan),
        t_servo=np.round((t[poll] - SERVO_OFFSET) * 1000) / 1000,  # Realtime Tick: 1 ms steps
    )
    t_fc = FC_OFFSET + (1 + FC_DRIFT) * t
    gyro = Series("gyro", 0, "HIGHRES_IMU", t_fc, arrive(t, fc_latency), gyro.xyz)
    return rig, gyro, FC_OFFSET + (1 + FC_DRIFT) * t[poll]


def test_envelope_is_the_line_under_every_point():
    rng = np.random.default_rng(0)
    stamp = np.linspace(0, 100, 5000)
    host = 7.0 + (1 - 0.8) * stamp + rng.exponential(0.01, len(stamp))  # a bench at 5x: servo time runs 5x
    env = lower_envelope(stamp, host)
    assert env.offset == pytest.approx(7.0, abs=1e-3) and env.rate == pytest.approx(-0.8, abs=1e-5)
    assert np.all(host >= env.host(stamp) - 1e-9)


def test_envelope_holds_on_a_backed_up_stream_in_unix_time():
    """A fleet run lost a board to these arrivals (a bench FC's acc0, its stream up to 5 s behind, host times of
    1.8e9 s): the linear programme found no optimum on them. The line is under every point and touches it."""
    data = np.load(Path(__file__).parent / "data" / "backed_up_stream_arrivals.npz")
    stamp, host = data["stamp"], data["host"]
    env = lower_envelope(stamp, host)
    gap = host - env.host(stamp)
    assert gap.min() > -1e-6 and np.sum(gap < 1e-6) >= 2


@pytest.mark.parametrize("stall", [None, (20.0, 20.57), (8.0, 9.2)])
def test_rig_lands_on_the_fc_clock_through_host_stalls(stall):
    rig, gyro, truth = bench(np.random.default_rng(1), stall)
    aligned = align_rig(rig, gyro, gyro)
    assert np.max(np.abs(aligned.t_fc - truth)) < 0.003  # the servo tick's 1 ms steps and the rate match
    np.testing.assert_array_equal(aligned.t_host, rig.t_host)  # host times stay what they were


def test_no_motion_or_no_match_is_a_clear_error():
    rig, gyro, _ = bench(np.random.default_rng(2))
    still = replace(rig, joint_rates=np.zeros_like(rig.joint_rates), moving=np.zeros(len(rig), bool))
    with pytest.raises(FitQualityError, match="did not move"):
        align_rig(still, gyro, gyro)
    unrelated = replace(gyro, xyz=np.random.default_rng(3).normal(size=gyro.xyz.shape))
    with pytest.raises(FitQualityError, match="does not follow the rig"):
        align_rig(rig, gyro, unrelated)
    cut = len(gyro) * 3 // 4
    short = replace(gyro, t_fc=gyro.t_fc[:cut], t_host=gyro.t_host[:cut], xyz=gyro.xyz[:cut])
    with pytest.raises(FitQualityError, match="miss .* of the rig's plan"):
        align_rig(rig, short, short)  # the FC stopped sending a quarter before the plan's end
    late = replace(gyro, t_fc=gyro.t_fc + 0.8)  # FC stamps 0.8 s late, the search +-0.5 s
    with pytest.raises(FitQualityError, match="edge of the"):
        align_rig(rig, gyro, late, search=0.5)

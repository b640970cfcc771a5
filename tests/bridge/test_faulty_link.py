"""A lossy, late, jittery link with an FC clock that is offset and drifts; and a reboot mid-session."""

from __future__ import annotations

import time

import numpy as np
import pytest

from mavcal.mavlink_bridge import ParamClient, connect
from tests.bridge.conftest import SPEEDUP

OFFSET, DRIFT_PPM, LATENCY, JITTER = 1234.5, 2000.0, 0.004, 0.004
#: how well the rate can be checked: the bench sends late by its own varying step time (~1 ms on a
#: loaded machine), which over a few host seconds is a few hundred ppm
RATE_TOLERANCE = 600e-6


def _wait(predicate, host_timeout: float) -> bool:
    deadline = time.monotonic() + host_timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.02)
    return predicate()


@pytest.fixture
def lossy(own_bench):
    link = (
        f"loss = 0.05\nlatency = {LATENCY}\njitter = {JITTER}\nclock_offset = {OFFSET}\nclock_drift_ppm = {DRIFT_PPM}\n"
    )
    return own_bench("ardupilot", link=link)


def test_loss_and_duplicates_are_handled_recording_keeps_going_and_clock_is_recovered(lossy):
    with connect(lossy.fc) as vehicle:
        rec = vehicle.record({"HIGHRES_IMU": 200, "ATTITUDE": 50})
        assert _wait(lambda: rec.count("acc") >= 1200, 6.0 / SPEEDUP + 15)
        lost = rec.lost()
        received = rec.count("acc") + len(rec.attitude()[0])
        assert 0.02 < lost["link"] / (received + lost["link"]) < 0.09, lost
        assert lost["HIGHRES_IMU"] > 0
        assert np.all(np.diff(rec.series("acc").t_fc) > 0)  # duplicated packets were dropped
        report = {s.message: s for s in rec.rate_report()}
        assert report["HIGHRES_IMU"].result == "accepted"  # asked again when a request or its ACK was lost
        assert report["HIGHRES_IMU"].achieved_hz == pytest.approx(0.95 * 200, rel=0.04)
        before = rec.count("acc")
        every = vehicle.params.fetch_all()  # lost PARAM_VALUEs are asked for again by index
        assert len(every) == vehicle.params.count > 50
        assert _wait(lambda: rec.count("acc") >= before + 200, 15.0)  # it kept going meanwhile

        clock = rec.clock
        assert clock.source.startswith("timesync")
        assert clock.rate == pytest.approx(SPEEDUP * (1 + DRIFT_PPM * 1e-6), abs=SPEEDUP * 1e-3)  # 320 ppm seen loaded
        # the FC booted (FC time = OFFSET) between launching the bench and its "ready"
        at_ready = float(clock.host_to_fc(lossy.ready))
        assert OFFSET - 0.05 <= at_ready <= OFFSET + clock.rate * (lossy.ready - lossy.launched) + 0.05
        # samples are received one link delay after the FC stamped them (latency + jitter, host s)
        acc = rec.series("acc")
        delay = acc.t_host - clock.fc_to_host(acc.t_fc)
        assert LATENCY / SPEEDUP < np.median(delay) < (LATENCY + JITTER) / SPEEDUP + 0.05  # + the bench's lag
        assert clock.latency == pytest.approx(np.mean(delay), abs=2e-3)


def test_a_link_that_loses_a_third_of_everything_still_gives_every_parameter(own_bench):
    """Each missing index used to get 5 requests: at 30 % loss both ways one of ~90 failed all five in most reads."""
    bench = own_bench("ardupilot", link="loss = 0.3\n")
    with connect(bench.fc, timeout=30) as vehicle:
        for _ in range(3):
            vehicle.params = ParamClient(vehicle.link, vehicle.target, lambda: vehicle.identity.param_encoding)
            every = vehicle.params.fetch_all()
            assert len(every) == vehicle.params.count


def test_a_reboot_mid_session_is_survived(own_bench):
    bench = own_bench("ardupilot", fc="reboot_time = 2.0\n")
    with connect(bench.fc) as vehicle:
        rec = vehicle.record({"HIGHRES_IMU": 100})
        assert _wait(lambda: rec.count("acc") >= 100, 10.0)
        vehicle.reboot(timeout=20.0)
        after = rec.count("acc")
        assert _wait(lambda: rec.count("acc") >= after + 400, 10.0)  # streams re-requested
        t_fc = rec.series("acc").t_fc
        assert np.sum(np.diff(t_fc) < 0) == 1  # one reset of the FC clock
        assert rec.clock.rate == pytest.approx(SPEEDUP, rel=1e-2)  # mapped from after the reboot
        assert vehicle.params.get("INS_ACC_ID") > 0  # the parameter protocol works again


def test_clock_map_at_a_higher_speedup(own_bench):
    speedup = 5.0
    bench = own_bench(
        "ardupilot",
        speedup=speedup,
        link=f"jitter = {JITTER}\nclock_offset = {OFFSET}\nclock_drift_ppm = {-2 * DRIFT_PPM}\n",
    )
    with connect(bench.fc) as vehicle:
        rec = vehicle.record({"HIGHRES_IMU": 50})
        assert _wait(lambda: rec.count("acc") >= 1000, 20.0)  # 20 FC s, 4 host s
        clock = rec.clock
        assert clock.rate == pytest.approx(speedup * (1 - 2 * DRIFT_PPM * 1e-6), abs=speedup * RATE_TOLERANCE)
        at_ready = float(clock.host_to_fc(bench.ready))
        assert OFFSET - 0.05 <= at_ready <= OFFSET + clock.rate * (bench.ready - bench.launched) + 0.05

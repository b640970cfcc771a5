"""Recorder.catch_up: after the rig stops, the FC's samples still on their way are waited for, however long the
link's backlog, and a vehicle that went silent is told apart (inf) rather than waited for forever."""

from __future__ import annotations

import math
import time

from mavcal.mavlink_bridge import connect
from tests.bridge.conftest import SPEEDUP

RATE_HZ = 50.0


def _newest(rec) -> float:
    return float(rec.series("acc", 0).t_fc[-1])


def _record_until(rec, fc_time: float, host_timeout: float = 60.0) -> None:
    deadline = time.monotonic() + host_timeout
    while rec.count("acc", 0) == 0 or _newest(rec) < fc_time:
        assert time.monotonic() < deadline, "the bench's stream never reached the FC time asked for"
        time.sleep(0.02)


def test_catch_up_waits_for_a_backlog_longer_than_a_reply_takes(own_bench):
    """3 s of one-way latency (bench time): every sample taken before the call is 3 s away when it is made."""
    latency = 3.0
    bench = own_bench(link=f"latency = {latency}")
    with connect(bench.fc, timeout=30) as vehicle:
        rec = vehicle.record({"RAW_IMU": RATE_HZ})
        _record_until(rec, 5.0)
        count, start = rec.count("acc", 0), time.monotonic()
        missing = rec.catch_up(quiet_s=2.0)
        waited = time.monotonic() - start
        arrived = rec.count("acc", 0) - count
        rec.stop()
    assert missing <= rec.catch_up_slack
    assert waited >= 2 * latency / SPEEDUP * 0.9  # the request's way there and the answer's way back
    assert arrived >= latency * RATE_HZ * 0.8  # the samples that were on their way when it was called


def test_catch_up_on_a_vehicle_gone_silent_returns_inf_soon(own_bench):
    silent_from = 12.0  #: bench seconds; nothing gets through after it
    bench = own_bench(link=f"outage = [{silent_from}, 600.0]")
    with connect(bench.fc, timeout=30) as vehicle:
        rec = vehicle.record({"RAW_IMU": RATE_HZ})
        _record_until(rec, silent_from - 1.0)
        time.sleep(2.0 / SPEEDUP)  # host time: the outage has begun
        start = time.monotonic()
        missing = rec.catch_up(quiet_s=2.0)
        waited = time.monotonic() - start
        rec.stop()
    assert missing == math.inf
    assert waited < 6.0

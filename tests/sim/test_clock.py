"""The bench's clock: speedup times the host's, standing still while the autopilot loop is starved."""

from __future__ import annotations

import threading
import time

from mavcal.sim.clock import SimClock


def test_time_stands_still_past_the_lead_until_the_loop_ticks():
    clock = SimClock(speedup=100.0, max_lead=0.5)
    time.sleep(0.05)  # 5 simulated seconds without a tick: the loop is starved
    assert clock.now() == 0.5  # the servos may not run further ahead than the lead
    assert clock.tick() == 0.5  # the loop goes on from there: the time between is dropped
    assert clock.dropped >= 4.5
    assert 0.5 <= clock.now() <= 1.0


def test_time_never_runs_backwards_across_ticks():
    clock = SimClock(speedup=50.0, max_lead=0.05)
    seen: list[float] = []
    stop = threading.Event()

    def reader() -> None:
        while not stop.is_set():
            seen.append(clock.now())
            time.sleep(0.0002)

    thread = threading.Thread(target=reader)
    thread.start()
    for _ in range(200):
        clock.tick()
        time.sleep(0.001 * (_ % 7))  # ticks late and early
    stop.set()
    thread.join()
    assert all(b >= a for a, b in zip(seen, seen[1:], strict=False))
    assert seen[-1] > 0


def test_a_host_that_keeps_up_runs_at_the_speedup():
    clock = SimClock(speedup=4.0, max_lead=1.0)  # 0.25 host s between two ticks: never on a loaded host either
    host0 = time.monotonic()
    while time.monotonic() - host0 < 0.2:
        clock.tick()
    assert clock.dropped == 0.0
    assert clock.now() >= 0.8 * 0.99  # 0.2 host s at 4x

"""How fast the bridge ingests MAVLink: decode + record on one core, and the IMU rate it sustains from the bench.

    python bench/ingest.py [--messages 100000] [--skip-bench]

1. decode+record: the receiver thread's per-message work (parse, decode into arrays, append to a .tlog)
   on pre-encoded packets of a 200 Hz IMU session, pinned to one core; then a replay of that .tlog.
2. from the bench: HIGHRES_IMU + RAW_IMU at 200 Hz (ArduPilot denies faster) with the bench sped up
   until samples go missing; the highest loss-free host message rate is what the link sustains.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavcal.mavlink_bridge import TlogWriter, connect, replay  # noqa: E402
from mavcal.mavlink_bridge._mav import mavutil  # noqa: E402
from mavcal.mavlink_bridge.streams import SampleStore  # noqa: E402


def session_packets(n: int) -> bytes:
    """n packets of a 200 Hz session: HIGHRES_IMU, RAW_IMU, SCALED_IMU2 and ATTITUDE at 50 Hz."""
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray(mav.heartbeat_encode(2, 3, 0, 0, 0).pack(mav))
    k = 0
    while len(out) < 40 * n:
        t_us = k * 5000
        for msg in (
            mav.highres_imu_encode(t_us, 0.1, -0.2, -9.8, 0.01, 0.0, -0.01, 0.2, 0.0, 0.4, 1013, 0, 0, 30, 0x1FF, 0),
            mav.raw_imu_encode(t_us, 10, -20, -1000, 10, 0, -10, 200, 0, 400, 0, 4500),
            mav.scaled_imu2_encode(t_us // 1000, 10, -20, -1000, 10, 0, -10, 200, 0, 400, 4500),
        ) + ((mav.attitude_encode(t_us // 1000, 0.01, -0.02, 1.5, 0, 0, 0),) if k % 4 == 0 else ()):
            out += msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
        k += 1
    return bytes(out)


def decode_and_record(data: bytes, tlog: Path) -> tuple[int, float]:
    mav = mavutil.mavlink.MAVLink(None)
    store, writer = SampleStore(), TlogWriter(tlog)
    count, start = 0, time.perf_counter()
    for i in range(0, len(data), 4096):  # datagram-sized chunks, as the link reads them
        for msg in mav.parse_buffer(data[i : i + 4096]) or ():
            now = time.monotonic()
            writer.write(msg.get_msgbuf())
            store.add(msg, now)
            count += 1
    elapsed = time.perf_counter() - start
    writer.close()
    return count, elapsed


def sustained_rate(speedups: list[float], seconds: float = 3.0) -> list[tuple[float, float, int, int]]:
    from tests.simbench import run_bench

    rows = []
    for speedup in speedups:
        with run_bench(speedup=speedup) as bench, connect(bench.fc) as vehicle:
            rec = vehicle.record({"HIGHRES_IMU": 200, "RAW_IMU": 200})
            deadline = time.monotonic() + 15
            while rec.count("acc") < 50 and time.monotonic() < deadline:
                time.sleep(0.05)
            start_n = rec.count("acc")
            start = time.monotonic()
            time.sleep(seconds)
            got = rec.count("acc") - start_n
            host_rate = 2 * got / (time.monotonic() - start)  # two IMU streams
            lost = rec.lost()
            rec.stop()
            rows.append((speedup, host_rate, lost["link"], lost.get("HIGHRES_IMU", 0) + lost.get("RAW_IMU", 0)))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=100_000)
    parser.add_argument("--skip-bench", action="store_true", help="only the decode figures")
    parser.add_argument("--speedups", default="1,4,8,16")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tlog = Path(tmp) / "ingest.tlog"
        data = session_packets(args.messages)
        affinity = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(affinity)})
        best = None
        for _ in range(3):
            count, elapsed = decode_and_record(data, tlog)
            best = elapsed if best is None else min(best, elapsed)
        print(f"decode+record (parse, SI arrays, .tlog) on one core: {count / best:,.0f} msg/s ({count} messages)")
        start = time.perf_counter()
        rep = replay(tlog)
        elapsed = time.perf_counter() - start
        print(f"replay of the .tlog through the same decoding: {rep.messages / elapsed:,.0f} msg/s")
        os.sched_setaffinity(0, affinity)
    if args.skip_bench:
        return 0
    print("from the bench, HIGHRES_IMU + RAW_IMU at 200 Hz each (FC time):")
    print("  speedup  host msg/s  link lost  samples missing")
    rows = sustained_rate([float(s) for s in args.speedups.split(",")])
    for speedup, host_rate, link_lost, missing in rows:
        print(f"  {speedup:7g}  {host_rate:10.0f}  {link_lost:9d}  {missing:15d}")
    clean = [r for r in rows if r[2] == 0 and r[3] == 0]
    if clean:
        top = max(clean, key=lambda r: r[1])
        print(f"highest loss-free IMU rate: {top[1] / 2:.0f} Hz per stream on the host clock (speedup {top[0]:g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How fast the results store records sessions and answers history/drift, on SQLite and PostgreSQL.

    python bench/store_throughput.py [--sessions 200] [--pg URL]   (URL default: $MAVCAL_TEST_PG_URL)

Prints sessions recorded per second (open + finish with three sensors, 60 parameters, verification),
history and drift queries per second for an FC with N sessions. Not a test: figures only.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from mavcal.fleet.store import Base, Store


def result(rng: np.random.Generator, uid: int) -> dict:
    sensors = {
        name: {
            "K": np.eye(3) + rng.normal(0, 1e-3, (3, 3)),
            "b": rng.normal(0, 0.05, 3),
            "sigma_K": np.full((3, 3), 1e-4),
            "sigma_b": np.full(3, 1e-3),
            "residual_rms": 0.01,
        }
        for name in ("acc0", "gyro0", "mag0")
    }
    params = {f"P{i:02d}": float(rng.normal()) for i in range(60)}
    return {
        "ok": True,
        "exit_code": 0,
        "error": None,
        "bundle": "/tmp/x",
        "identity": {"uid": uid, "autopilot": "ardupilot"},
        "calibration": {"sensors": sensors},
        "params": params,
        "backup": params,
        "verification": {"passed": True, "maneuvers": [{"name": f"m{i}"} for i in range(9)]},
    }


def run(store: Store, label: str, n: int) -> None:
    rng = np.random.default_rng(1)
    uid = 123456789
    start = time.perf_counter()
    for _ in range(n):
        sid = store.open_session(vehicle="v", rig="r", batch="bench")
        store.finish_session(sid, result(rng, uid))
    record = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(10):
        store.history(uid)
    history = (time.perf_counter() - start) / 10
    start = time.perf_counter()
    for _ in range(10):
        drift = store.drift(uid)
    drift_t = (time.perf_counter() - start) / 10
    print(
        f"{label:>10}: {n / record:7.1f} sessions/s recorded; history of {n} sessions {history * 1e3:7.1f} ms; "
        f"drift ({len(drift)} elements) {drift_t * 1e3:7.1f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sessions", type=int, default=200)
    parser.add_argument("--pg", default=os.environ.get("MAVCAL_TEST_PG_URL"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = Store(f"sqlite:///{tmp}/bench.db")
        run(store, "sqlite", args.sessions)
        store.close()
    if args.pg:
        store = Store(args.pg)
        Base.metadata.drop_all(store.engine)
        Base.metadata.create_all(store.engine)
        run(store, "postgresql", args.sessions)
        Base.metadata.drop_all(store.engine)
        store.close()
    else:
        print("postgresql: skipped (no --pg URL and no $MAVCAL_TEST_PG_URL)")


if __name__ == "__main__":
    main()

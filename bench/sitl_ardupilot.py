"""`mavcal calibrate` against real ArduCopter SITL behind the rig twin (../shared/sitl), per truth pair.

Runs the console command for each sensor/rig truth pair of tests/sitl/twin_run.py (example_truth.parm on an
ideal rig; our sensor truths A and B on rig truths A and B), two at a time, one SITL instance each (-I 1..3,
speed-up 2), and prints per pair: exit code, wall time, the convergence waits before each verify phase
(FC seconds), the autopilot's own ATTITUDE error before/after (worst maneuver RMS/max, heading aligned per
maneuver), mavcal's EKF with the full fit (RMS/max), and the fit against the SIM_ truth in sigma (largest
|fit - truth| / sigma over acc0, gyro0, mag0's 12 entries each, through the FC's rotation on the plate).

Usage: python bench/sitl_ardupilot.py [--pairs N | --pair NAME ...] [--instance I] [--out DIR]
       python bench/sitl_ardupilot.py --table DIR     (the table of runs already made into DIR, e.g. by --out or by
                                             tests/sitl/test_ardupilot.py's tmp dir)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.sitl.twin_run import (  # noqa: E402
    Run,
    fit_sigmas,
    load_run,
    pairs,
    plate_rotation_deg,
    run_all,
    sensor_truth,
)

SITL = ROOT.parent / "shared" / "sitl"


def row(run: Run) -> list[str]:
    convergence = run.json("convergence.json")
    summary = run.json("verification.json").get("summary", {})
    calibration = run.json("calibration.json")

    def waited(phase: str) -> str:
        w = convergence.get(phase)
        return "-" if w is None else f"{w['waited_s']:.1f}{'' if w['converged'] else '!'}"

    def err(label: str) -> str:
        s = summary.get(label)
        return "-" if not s or s.get("rms_deg") is None else f"{s['rms_deg']:.2f}/{s['max_deg']:.2f}"

    try:
        truth = sensor_truth(run.pair.sensor)
        z = fit_sigmas(calibration, truth)
        sig = " ".join(f"{k}:{v.max():.1f}" for k, v in z.items())
        rot = f"{plate_rotation_deg(calibration, truth):.2f}"
    except (KeyError, ValueError):
        sig, rot = "-", "-"
    return [
        run.pair.name,
        str(run.exit_code),
        f"{run.wall_s:.0f}",
        waited("verify_before"),
        waited("verify_after"),
        err("autopilot_before"),
        err("autopilot_after"),
        err("ekf_full_fit"),
        sig,
        rot,
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3, help="how many truth pairs (1-3)")
    parser.add_argument("--pair", action="append", help="only this truth pair (by name; may repeat)")
    parser.add_argument("--instance", type=int, default=1, help="the first SITL instance (-I); one per run")
    parser.add_argument("--out", type=Path, help="keep the sessions here (default: a tmp dir)")
    parser.add_argument("--table", type=Path, help="only print the table of the runs in this folder")
    args = parser.parse_args()
    if args.table is not None:
        table([load_run(p.parent) for p in sorted(args.table.glob("run*/run.json"))])
        return 0
    if not (SITL / "bin" / "arducopter").exists():
        print(f"no ArduCopter SITL at {SITL}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="mavcal-sitl-") as tmp:
        base = args.out or Path(tmp)
        chosen = [p for p in pairs(SITL) if p.name in args.pair] if args.pair else pairs(SITL)[: args.pairs]
        if not chosen:
            names = ", ".join(p.name for p in pairs(SITL))
            print(f"no truth pair named {', '.join(args.pair)} ({names})", file=sys.stderr)
            return 2
        todo = [Run(p, args.instance + i, base / f"run{i + 1}") for i, p in enumerate(chosen)]
        table(run_all(SITL, todo))
    return 0


def table(runs: list[Run]) -> None:
    head = ["truth pair", "exit", "wall s", "wait before s", "wait after s", "AP before deg", "AP after deg",
            "full-fit EKF deg", "fit max |err|/sigma", "plate rot deg"]  # fmt: skip
    rows = [head, *(row(r) for r in runs)]
    widths = [max(len(r[k]) for r in rows) for k in range(len(head))]
    for r in rows:
        print(" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    sys.exit(main())

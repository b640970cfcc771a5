"""Rig time and attitude error of the `paper` and `fast` plans, each run end to end on the virtual bench.

For each plan: the rig seconds the plan needs (from the servo profiles, mavcal.rig.plans.rig_time), the
rig seconds it really took on the bench (servo clock), and the attitude error of mavcal's EKF with the full
fit on the verify maneuvers. Prints the ratio paper/fast. Run: python bench/rigtime.py [--speedup 10]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mavcal.rig import config, plans


def run(plan: str, speedup: float, out: Path, truth: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "mavcal",
        "demo",
        "--plan",
        plan,
        "--speedup",
        str(speedup),
        "--truth",
        str(truth),
        "--no-upload",
        "--out",
        str(out),
        "--quiet",
        "--json",
    ]
    subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    result = json.loads((out / "result.json").read_text())
    with np.load(out / "rig_calibration.npz") as z:
        servo_s = float(z["t_servo"][-1] - z["t_servo"][0])
    summary = result.get("verification", {}).get("summary", {})
    return {"ok": result["ok"], "error": result["error"], "servo_s": servo_s, "ekf": summary.get("ekf_full_fit", {})}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    cfg = config.RigConfig().with_port("bench")
    with tempfile.TemporaryDirectory() as tmp:
        truth = Path(tmp) / "truth.toml"
        truth.write_text(
            subprocess.run(
                [sys.executable, "-m", "mavcal", "sim", "--write-default-truth", "--seed", str(args.seed)],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        )
        rows = {}
        for name in ("paper", "fast"):
            planned = plans.rig_time(plans.resolve(name), cfg, 100.0)
            rows[name] = {"planned_s": planned, **run(name, args.speedup, Path(tmp) / name, truth)}
    print(f"{'plan':<6} {'planned s':>10} {'on bench s':>11} {'EKF RMS deg':>12} {'EKF max deg':>12}  verdict")
    for name, r in rows.items():
        e = r["ekf"]
        print(
            f"{name:<6} {r['planned_s']:>10.1f} {r['servo_s']:>11.1f} {e.get('rms_deg', float('nan')):>12.3f} "
            f"{e.get('max_deg', float('nan')):>12.3f}  {'ok' if r['ok'] else r['error']}"
        )
    print(
        f"paper/fast rig time: planned {rows['paper']['planned_s'] / rows['fast']['planned_s']:.2f}x, "
        f"on the bench {rows['paper']['servo_s'] / rows['fast']['servo_s']:.2f}x"
    )


if __name__ == "__main__":
    main()
